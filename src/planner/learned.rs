//! The learned transition model: an online Bayesian estimate of what each primitive
//! really does, in the body frame of the pose it starts from (displacement and
//! rotation), with its covariance.
//!
//! The model is linear-Gaussian, so the update is an exact Kalman update:
//! - displacement of primitive `i`: `d_i = s * n_i + e_i`, where `n_i` is the nominal
//!   displacement (`r`, `phi`), `s` a scale shared by all primitives (the paper's
//!   `r = 5 cm` is a guess; the real robot makes 2.3 cm) and `e_i` the primitive's own
//!   deviation (limbs differ). Prior `s ~ N(1, scale_sigma^2)`, `e_i ~ N(0,
//!   deviation_sigma_m^2 I)`: the nominal model is the prior mean, and one primitive
//!   measured short makes the unmeasured ones expected shorter too.
//! - sequence effects: a primitive that starts while the previous one's springs are
//!   still warm and its limbs still bent does not do what it does from rest. The
//!   displacement gains `t_c * u_i` along the primitive's nominal direction `u_i`,
//!   where the context `c` is "from rest" or the index offset `(i - j) mod n` from
//!   the previous primitive `j`. For a library rotated from one gait template
//!   (primitives in leader order, as `config/primitives.toml`) the offset is the
//!   gait's symmetry: "the same leader again", "the next one clockwise", ... so
//!   the terms are shared by every primitive. Prior `t_c ~ N(0, transition_sigma_m^2)`.
//! - rotation of primitive `i`: `w_i = b + v_i`, a shared drift `b` plus each one's own.
//! - each measurement (poses before and after, from the camera) sees `d_i` and `w_i`
//!   with noise `obs_sigma_m` / `obs_rotation_sigma_deg` (camera noise plus the
//!   primitive's own scatter). A small process noise lets the estimate follow limbs
//!   that change (fatigue); gross outliers (a collision, a tracker glitch) are gated.
//!
//! The estimate persists across runs as JSON, written atomically (temporary file then
//! rename). This module must not plan; it only predicts.

use std::path::Path;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::{Effect, NominalModel, SequenceEffects};
use crate::geometry::Vec2;

/// Prior and noise of the learned model (config `[planner.learned]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnedPriors {
    /// Std of the shared scale on the nominal displacement (1 = nominal).
    pub scale_sigma: f64,
    /// Std of each primitive's own deviation from the scaled nominal, per axis
    /// (how much primitives differ from robot to robot of one build).
    pub deviation_sigma_m: f64,
    /// Std of the shared rotation drift per primitive.
    pub rotation_bias_sigma_deg: f64,
    /// Std of each primitive's own rotation (from robot to robot).
    pub rotation_sigma_deg: f64,
    /// Measurement noise of one displacement (camera noise and the primitive's scatter).
    pub obs_sigma_m: f64,
    /// Measurement noise of one rotation.
    pub obs_rotation_sigma_deg: f64,
    /// Added to each primitive's deviation variance per execution (lets it drift).
    pub process_sigma_m: f64,
    /// A measured displacement longer than this is not a primitive's doing: ignored.
    pub outlier_m: f64,
    /// Std of each sequence-context term (from rest; after the same primitive, the
    /// next one, ...), along the primitive's nominal direction.
    pub transition_sigma_m: f64,
    /// Planning is optimistic by this many standard deviations along each
    /// primitive's mean direction (explores primitives it knows little about; the
    /// optimism fades as the estimate tightens). 0: plan with the plain means.
    pub optimism_sigmas: f64,
}

impl Default for LearnedPriors {
    fn default() -> Self {
        Self {
            scale_sigma: 0.5,
            deviation_sigma_m: 0.01,
            rotation_bias_sigma_deg: 5.0,
            rotation_sigma_deg: 3.0,
            obs_sigma_m: 0.006,
            obs_rotation_sigma_deg: 2.0,
            process_sigma_m: 0.0002,
            outlier_m: 0.15,
            transition_sigma_m: 0.01,
            optimism_sigmas: 0.5,
        }
    }
}

impl LearnedPriors {
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let fields: [(&'static str, f64, bool); 10] = [
            ("learned.scale_sigma", self.scale_sigma, false),
            ("learned.deviation_sigma_m", self.deviation_sigma_m, false),
            (
                "learned.rotation_bias_sigma_deg",
                self.rotation_bias_sigma_deg,
                false,
            ),
            ("learned.rotation_sigma_deg", self.rotation_sigma_deg, false),
            ("learned.obs_sigma_m", self.obs_sigma_m, false),
            (
                "learned.obs_rotation_sigma_deg",
                self.obs_rotation_sigma_deg,
                false,
            ),
            ("learned.process_sigma_m", self.process_sigma_m, true),
            ("learned.outlier_m", self.outlier_m, false),
            ("learned.transition_sigma_m", self.transition_sigma_m, false),
            ("learned.optimism_sigmas", self.optimism_sigmas, true),
        ];
        for (key, v, zero_ok) in fields {
            let ok = v.is_finite() && (v > 0.0 || (zero_ok && v == 0.0));
            if !ok {
                return Err((key, format!("must be a positive number, got {v}")));
            }
        }
        Ok(())
    }
}

/// One row of an observation matrix: (state index, coefficient) pairs.
type SparseRow = [(usize, f64); 3];

/// A multivariate Gaussian with dense covariance (small: at most 17 dimensions).
/// Persisted as `{ mean, cov }` with `cov` row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(into = "GaussianFile", try_from = "GaussianFile")]
struct Gaussian {
    mean: DVector<f64>,
    cov: DMatrix<f64>,
}

/// [`Gaussian`] as written to the state file.
#[derive(Serialize, Deserialize)]
struct GaussianFile {
    mean: Vec<f64>,
    /// Row-major `n x n`.
    cov: Vec<f64>,
}

impl From<Gaussian> for GaussianFile {
    fn from(g: Gaussian) -> Self {
        Self {
            mean: g.mean.as_slice().to_vec(),
            cov: g.cov.transpose().as_slice().to_vec(),
        }
    }
}

impl TryFrom<GaussianFile> for Gaussian {
    type Error = String;
    fn try_from(f: GaussianFile) -> Result<Self, String> {
        let n = f.mean.len();
        if f.cov.len() != n * n {
            return Err(format!(
                "the covariance has {} entries, a {n}-dimensional mean needs {}",
                f.cov.len(),
                n * n
            ));
        }
        Ok(Self {
            cov: DMatrix::from_row_slice(n, n, &f.cov),
            mean: DVector::from_vec(f.mean),
        })
    }
}

impl Gaussian {
    fn n(&self) -> usize {
        self.mean.len()
    }

    fn diag(mean: Vec<f64>, var: &[f64]) -> Self {
        Self {
            mean: DVector::from_vec(mean),
            cov: DMatrix::from_diagonal(&DVector::from_column_slice(var)),
        }
    }

    /// `H x` for a sparse row `h` (pairs of index and coefficient).
    fn project(&self, h: &[(usize, f64)]) -> f64 {
        h.iter().map(|&(j, c)| c * self.mean[j]).sum()
    }

    /// The observation matrix of sparse rows (`k x n`).
    fn observation(&self, rows: &[&[(usize, f64)]]) -> DMatrix<f64> {
        let mut h = DMatrix::zeros(rows.len(), self.n());
        for (a, row) in rows.iter().enumerate() {
            for &(j, c) in row.iter() {
                h[(a, j)] += c;
            }
        }
        h
    }

    /// Mean and covariance of `H x` for sparse rows.
    fn marginal(&self, rows: &[&[(usize, f64)]]) -> (DVector<f64>, DMatrix<f64>) {
        let h = self.observation(rows);
        (&h * &self.mean, &h * &self.cov * h.transpose())
    }

    /// Kalman update with `k` (1 or 2) sparse observation rows, measurement `z`,
    /// noise variance `r` on each. Returns the squared Mahalanobis distance of the
    /// innovation; when it exceeds `gate` the update is skipped.
    fn update(&mut self, rows: &[&[(usize, f64)]], z: &[f64], r: f64, gate: f64) -> Option<f64> {
        let k = rows.len();
        let h = self.observation(rows);
        // P H^T (n x k); S = H P H^T + R (k x k).
        let ph = &self.cov * h.transpose();
        let s = &h * &ph + DMatrix::<f64>::identity(k, k) * r;
        let det = s.determinant();
        if det.is_nan() || det.abs() <= 1e-300 {
            return None;
        }
        let s_inv = s.try_inverse()?;
        let y = DVector::from_column_slice(z) - &h * &self.mean;
        let d2 = (y.transpose() * &s_inv * &y)[(0, 0)];
        if !(d2.is_finite() && d2 <= gate) {
            return None;
        }
        let gain = &ph * s_inv;
        self.mean += &gain * y;
        // P <- P - K (H P), with H P = (P H^T)^T since P is symmetric.
        self.cov -= gain * ph.transpose();
        // Keep it symmetric against round-off.
        self.cov = (&self.cov + self.cov.transpose()) * 0.5;
        Some(d2)
    }

    /// The same Gaussian with `k` more independent dimensions (mean 0, variance `var`).
    fn extended(&self, k: usize, var: f64) -> Self {
        let n = self.n();
        let m = n + k;
        let mut cov = DMatrix::zeros(m, m);
        cov.view_mut((0, 0), (n, n)).copy_from(&self.cov);
        for i in n..m {
            cov[(i, i)] = var;
        }
        Self {
            mean: self.mean.clone().resize_vertically(m, 0.0),
            cov,
        }
    }

    fn add_variance(&mut self, i: usize, v: f64) {
        self.cov[(i, i)] += v;
    }
}

/// Squared Mahalanobis gates (chi-square, 99.9 %): 2 and 1 degrees of freedom.
const GATE_2D: f64 = 13.8;
const GATE_1D: f64 = 10.8;

/// Errors loading or saving the persisted estimate.
#[derive(Debug, thiserror::Error)]
pub enum LearnedError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a learned-model file: {source}")]
    Format {
        path: String,
        #[source]
        source: serde_json::Error,
    },
    #[error(
        "{path}: the estimate was learned for another primitive library ({detail}); \
         delete the file to start again from the nominal model"
    )]
    Mismatch { path: String, detail: String },
}

/// Version 2 added the sequence-context terms; a version-1 file loads with them
/// at their prior.
const FORMAT_VERSION: u32 = 2;

/// The online estimate of every primitive's effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnedModel {
    version: u32,
    nominal: Vec<NominalModel>,
    priors: LearnedPriors,
    /// `[s, e0x, e0y, e1x, e1y, ..., t_rest, t_0, ..., t_{n-1}]`
    displacement: Gaussian,
    /// `[b, v0, v1, ...]` in radians.
    rotation: Gaussian,
    /// Accepted measurements per primitive.
    observations: Vec<u32>,
    /// Measurements ignored as outliers, per primitive.
    rejected: Vec<u32>,
    /// The primitive observed last (the context of the next [`observe`]); not
    /// persisted: a new run starts from rest.
    ///
    /// [`observe`]: LearnedModel::observe
    #[serde(skip)]
    last: Option<usize>,
}

impl LearnedModel {
    /// The prior: the nominal model, with the configured uncertainty.
    pub fn new(nominal: &[NominalModel], priors: &LearnedPriors) -> Self {
        let n = nominal.len();
        let mut dmean = vec![0.0; 3 * n + 2];
        dmean[0] = 1.0;
        let mut dvar = vec![priors.deviation_sigma_m.powi(2); 3 * n + 2];
        dvar[0] = priors.scale_sigma.powi(2);
        for v in &mut dvar[1 + 2 * n..] {
            *v = priors.transition_sigma_m.powi(2);
        }
        let mut rvar = vec![priors.rotation_sigma_deg.to_radians().powi(2); 1 + n];
        rvar[0] = priors.rotation_bias_sigma_deg.to_radians().powi(2);
        Self {
            version: FORMAT_VERSION,
            nominal: nominal.to_vec(),
            priors: priors.clone(),
            displacement: Gaussian::diag(dmean, &dvar),
            rotation: Gaussian::diag(vec![0.0; 1 + n], &rvar),
            observations: vec![0; n],
            rejected: vec![0; n],
            last: None,
        }
    }

    pub fn len(&self) -> usize {
        self.nominal.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nominal.is_empty()
    }

    /// State index of the sequence-context term of primitive `i` after `prev`.
    fn context_index(&self, prev: Option<usize>, i: usize) -> usize {
        let n = self.len();
        match prev {
            Some(j) if j < n => 2 + 2 * n + (i + n - j) % n,
            _ => 1 + 2 * n,
        }
    }

    fn rows(&self, prev: Option<usize>, i: usize) -> (SparseRow, SparseRow) {
        let n = self.nominal[i].effect().displacement_in_body;
        let u = Vec2::from_angle(self.nominal[i].phi_rad);
        let c = self.context_index(prev, i);
        (
            [(0, n.x), (1 + 2 * i, 1.0), (c, u.x)],
            [(0, n.y), (2 + 2 * i, 1.0), (c, u.y)],
        )
    }

    /// The mean effect of primitive `i` right after `prev` (`None`: from rest);
    /// `None` for no such primitive.
    pub fn mean_after(&self, prev: Option<usize>, i: usize) -> Option<Effect> {
        if i >= self.len() {
            return None;
        }
        let (hx, hy) = self.rows(prev, i);
        let rot = self.rotation.project(&[(0, 1.0), (1 + i, 1.0)]);
        Some(Effect {
            displacement_in_body: Vec2::new(
                self.displacement.project(&hx),
                self.displacement.project(&hy),
            ),
            rotation_rad: rot,
        })
    }

    /// The mean effect of primitive `i` in operation: right after the primitive
    /// observed last (from rest before any). `None`: no such primitive.
    pub fn mean(&self, i: usize) -> Option<Effect> {
        self.mean_after(self.last, i)
    }

    /// Mean effects of all primitives, right after the primitive observed last.
    pub fn means(&self) -> Vec<Effect> {
        self.means_after(self.last)
    }

    /// Mean effects of all primitives right after `prev`.
    pub fn means_after(&self, prev: Option<usize>) -> Vec<Effect> {
        (0..self.len())
            .filter_map(|i| self.mean_after(prev, i))
            .collect()
    }

    /// The effects to plan with, after `prev`: each mean displacement lengthened by
    /// `optimism_sigmas` standard deviations along its own direction.
    pub fn planning_effects_after(&self, prev: Option<usize>) -> Vec<Effect> {
        let k = self.priors.optimism_sigmas;
        (0..self.len())
            .filter_map(|i| {
                let mut e = self.mean_after(prev, i)?;
                let (hx, hy) = self.rows(prev, i);
                let (_, c) = self.displacement.marginal(&[&hx, &hy]);
                let d = e.displacement_in_body;
                let len = d.norm();
                if k > 0.0 && len > 1e-9 {
                    let u = d * (1.0 / len);
                    let var =
                        u.x * u.x * c[(0, 0)] + 2.0 * u.x * u.y * c[(0, 1)] + u.y * u.y * c[(1, 1)];
                    e.displacement_in_body = u * (len + k * var.max(0.0).sqrt());
                }
                Some(e)
            })
            .collect()
    }

    /// The planning effects right after the primitive observed last.
    pub fn planning_effects(&self) -> Vec<Effect> {
        self.planning_effects_after(self.last)
    }

    /// The planning effects in every sequence context (from rest, after each).
    pub fn planning_sequence_effects(&self) -> SequenceEffects {
        let rows = std::iter::once(None)
            .chain((0..self.len()).map(Some))
            .map(|prev| self.planning_effects_after(prev))
            .collect();
        SequenceEffects::new(rows).unwrap_or_else(|_| SequenceEffects::uniform(Vec::new()))
    }

    /// The mean effects in every sequence context (from rest, after each).
    pub fn sequence_effects(&self) -> SequenceEffects {
        let rows = std::iter::once(None)
            .chain((0..self.len()).map(Some))
            .map(|prev| self.means_after(prev))
            .collect();
        SequenceEffects::new(rows).unwrap_or_else(|_| SequenceEffects::uniform(Vec::new()))
    }

    /// The start of a run on another robot of the same build (or one that may have
    /// changed since the estimate was made): a Kalman prediction step in which
    /// what is the robot's own (each primitive's deviation and rotation) may have
    /// changed by the prior's spread (`deviation_sigma_m`, `rotation_sigma_deg`),
    /// while what is the build's (the shared scale, the sequence terms, the
    /// rotation drift) carries over as it is. The means are kept: the estimate
    /// becomes a prior that a few measurements of the new robot correct.
    /// Observation counts are kept; the next primitive is from rest.
    pub fn relaxed(&self) -> Self {
        let n = self.len();
        let mut m = self.clone();
        let dv = self.priors.deviation_sigma_m.powi(2);
        for i in 1..1 + 2 * n {
            m.displacement.add_variance(i, dv);
        }
        let rv = self.priors.rotation_sigma_deg.to_radians().powi(2);
        for i in 1..1 + n {
            m.rotation.add_variance(i, rv);
        }
        m.last = None;
        m
    }

    /// Covariance `[[xx, xy], [yx, yy]]` of primitive `i`'s mean displacement (m^2).
    pub fn displacement_covariance(&self, i: usize) -> Option<[[f64; 2]; 2]> {
        self.displacement_covariance_after(self.last, i)
    }

    /// Covariance of primitive `i`'s mean displacement right after `prev`.
    pub fn displacement_covariance_after(
        &self,
        prev: Option<usize>,
        i: usize,
    ) -> Option<[[f64; 2]; 2]> {
        if i >= self.len() {
            return None;
        }
        let (hx, hy) = self.rows(prev, i);
        let (_, s) = self.displacement.marginal(&[&hx, &hy]);
        Some([[s[(0, 0)], s[(0, 1)]], [s[(1, 0)], s[(1, 1)]]])
    }

    /// Accepted measurements of primitive `i`.
    pub fn observations(&self, i: usize) -> u32 {
        self.observations.get(i).copied().unwrap_or(0)
    }

    /// Measurements of primitive `i` rejected as outliers.
    pub fn rejected(&self, i: usize) -> u32 {
        self.rejected.get(i).copied().unwrap_or(0)
    }

    /// Bayesian update with one measured effect of primitive `i`, executed right
    /// after the primitive observed last (from rest before any). Returns whether
    /// it was used (false: unknown primitive, non-finite, or an outlier).
    pub fn observe(&mut self, i: usize, measured: &Effect) -> bool {
        self.observe_after(self.last, i, measured)
    }

    /// The robot has rested: the next primitive starts from cool springs.
    pub fn rested(&mut self) {
        self.last = None;
    }

    /// Bayesian update with one measured effect of primitive `i` executed right
    /// after `prev` (`None`: from rest). Returns whether it was used.
    pub fn observe_after(&mut self, prev: Option<usize>, i: usize, measured: &Effect) -> bool {
        if i >= self.len() {
            return false;
        }
        self.last = Some(i);
        let z = measured.displacement_in_body;
        if !(z.is_finite() && measured.rotation_rad.is_finite()) || z.norm() > self.priors.outlier_m
        {
            self.rejected[i] += 1;
            return false;
        }
        let q = self.priors.process_sigma_m.powi(2);
        self.displacement.add_variance(1 + 2 * i, q);
        self.displacement.add_variance(2 + 2 * i, q);
        let (hx, hy) = self.rows(prev, i);
        let r = self.priors.obs_sigma_m.powi(2);
        if self
            .displacement
            .update(&[&hx, &hy], &[z.x, z.y], r, GATE_2D)
            .is_none()
        {
            self.rejected[i] += 1;
            return false;
        }
        let rr = self.priors.obs_rotation_sigma_deg.to_radians().powi(2);
        // A rotation outlier alone does not void the displacement.
        let _ = self.rotation.update(
            &[&[(0, 1.0), (1 + i, 1.0)]],
            &[measured.rotation_rad],
            rr,
            GATE_1D,
        );
        self.observations[i] += 1;
        true
    }

    /// Loads a persisted estimate; it must be for the same nominal library.
    /// The priors in the file are replaced by `priors` for future updates.
    pub fn load(
        path: &Path,
        nominal: &[NominalModel],
        priors: &LearnedPriors,
    ) -> Result<Self, LearnedError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| LearnedError::Io {
            path: p.clone(),
            source,
        })?;
        let mut m: LearnedModel =
            serde_json::from_str(&text).map_err(|source| LearnedError::Format {
                path: p.clone(),
                source,
            })?;
        let n = m.nominal.len();
        if m.version == 1 && m.displacement.mean.len() == 1 + 2 * n {
            // Version 1 had no sequence terms: add them at their prior.
            let t = priors.transition_sigma_m.powi(2);
            m.displacement = m.displacement.extended(n + 1, t);
            m.version = FORMAT_VERSION;
        }
        let shapes_ok = m.version == FORMAT_VERSION
            && m.displacement.mean.len() == 3 * n + 2
            && m.displacement.cov.len() == (3 * n + 2).pow(2)
            && m.rotation.mean.len() == 1 + n
            && m.rotation.cov.len() == (1 + n).pow(2)
            && m.observations.len() == n
            && m.rejected.len() == n
            && m.displacement.mean.iter().all(|v| v.is_finite())
            && m.displacement.cov.iter().all(|v| v.is_finite());
        if !shapes_ok {
            return Err(LearnedError::Mismatch {
                path: p,
                detail: format!("format version {} or array sizes are wrong", m.version),
            });
        }
        let same = n == nominal.len()
            && m.nominal
                .iter()
                .zip(nominal)
                .all(|(a, b)| (a.r_m - b.r_m).abs() < 1e-9 && (a.phi_rad - b.phi_rad).abs() < 1e-9);
        if !same {
            return Err(LearnedError::Mismatch {
                path: p,
                detail: format!(
                    "{} primitives in the file, {} in the library, or their nominal r/phi differ",
                    n,
                    nominal.len()
                ),
            });
        }
        m.priors = priors.clone();
        Ok(m)
    }

    /// Loads `path` if it exists, else the prior.
    pub fn load_or_prior(
        path: &Path,
        nominal: &[NominalModel],
        priors: &LearnedPriors,
    ) -> Result<Self, LearnedError> {
        if path.exists() {
            Self::load(path, nominal, priors)
        } else {
            Ok(Self::new(nominal, priors))
        }
    }

    /// Writes the estimate atomically: a temporary file in the same directory,
    /// flushed, then renamed over `path`. A crash leaves the old file or the new one.
    pub fn save(&self, path: &Path) -> Result<(), LearnedError> {
        use std::io::Write;
        let p = path.display().to_string();
        let io = |source| LearnedError::Io {
            path: p.clone(),
            source,
        };
        let text = serde_json::to_string_pretty(self).map_err(|source| LearnedError::Format {
            path: p.clone(),
            source,
        })?;
        let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
        tmp_name.push(format!(".tmp.{}", std::process::id()));
        let tmp = path.with_file_name(tmp_name);
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(text.as_bytes()).map_err(io)?;
        f.sync_all().map_err(io)?;
        drop(f);
        std::fs::rename(&tmp, path).map_err(io)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn effect(x: f64, y: f64, rotation_rad: f64) -> Effect {
        Effect {
            displacement_in_body: Vec2::new(x, y),
            rotation_rad,
        }
    }

    /// The paper's nominal models, the default priors and a model of them.
    fn fresh() -> (Vec<NominalModel>, LearnedPriors, LearnedModel) {
        let nominal = NominalModel::paper();
        let priors = LearnedPriors::default();
        let m = LearnedModel::new(&nominal, &priors);
        (nominal, priors, m)
    }

    /// A new directory of this test's own and the estimate's path in it.
    fn scratch_file(name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!("bs-learned-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("learned.json");
        (dir, path)
    }
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        // Box-Muller
        let u1: f64 = rng.random::<f64>().max(1e-12);
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    #[test]
    fn prior_mean_is_the_nominal_model() {
        let nominal = NominalModel::paper();
        let m = LearnedModel::new(&nominal, &LearnedPriors::default());
        for (i, n) in nominal.iter().enumerate() {
            let e = m.mean(i).unwrap();
            assert!((e.displacement_in_body - n.effect().displacement_in_body).norm() < 1e-12);
            assert_eq!(e.rotation_rad, 0.0);
        }
    }

    #[test]
    fn converges_to_the_true_displacement_on_a_synthetic_model() {
        let nominal = NominalModel::paper();
        // The "robot": shorter than nominal, each primitive off in its own way.
        let truth: Vec<Effect> = nominal
            .iter()
            .enumerate()
            .map(|(i, n)| Effect {
                displacement_in_body: Vec2::from_angle(n.phi_rad + 0.15 * (i as f64 - 2.0))
                    * (0.018 + 0.003 * i as f64),
                rotation_rad: (2.0 - i as f64).to_radians(),
            })
            .collect();
        // No process noise: a fixed robot, so the estimate must converge.
        let priors = LearnedPriors {
            process_sigma_m: 0.0,
            ..LearnedPriors::default()
        };
        let mut m = LearnedModel::new(&nominal, &priors);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for k in 0..400 {
            let i = k % 5;
            let t = truth[i];
            let z = Effect {
                displacement_in_body: t.displacement_in_body
                    + Vec2::new(gauss(&mut rng), gauss(&mut rng)) * 0.005,
                rotation_rad: t.rotation_rad + gauss(&mut rng) * 0.02,
            };
            assert!(m.observe(i, &z), "observation {k} rejected");
        }
        for (i, t) in truth.iter().enumerate() {
            // Observed in one context only: right after the primitive before it.
            let e = m.mean_after(Some((i + 4) % 5), i).unwrap();
            let err = (e.displacement_in_body - t.displacement_in_body).norm();
            assert!(err < 0.0015, "primitive {i}: error {err} m");
            assert!((e.rotation_rad - t.rotation_rad).abs() < 0.5f64.to_radians());
            let c = m
                .displacement_covariance_after(Some((i + 4) % 5), i)
                .unwrap();
            assert!(c[0][0].sqrt() < 0.002 && c[1][1].sqrt() < 0.002, "{c:?}");
            assert_eq!(m.observations(i), 80);
        }
    }

    /// A robot whose primitives move half as far when the previous leader was two
    /// or three limbs away (the springs they reuse are still warm): the model
    /// learns it from measurements in random order, for every primitive.
    #[test]
    fn learns_a_sequence_effect() {
        let nominal = NominalModel::paper();
        let base = |i: usize| Vec2::from_angle(nominal[i].phi_rad) * 0.018;
        let truth = |prev: Option<usize>, i: usize| match prev {
            None => base(i) * 1.3,
            Some(j) if matches!((i + 5 - j) % 5, 2 | 3) => base(i) * 0.5,
            Some(_) => base(i),
        };
        let mut m = LearnedModel::new(&nominal, &LearnedPriors::default());
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut prev = None;
        for k in 0..600 {
            if k % 50 == 0 {
                m.rested();
                prev = None;
            }
            let i = (rng.random::<u64>() % 5) as usize;
            let z = Effect {
                displacement_in_body: truth(prev, i)
                    + Vec2::new(gauss(&mut rng), gauss(&mut rng)) * 0.004,
                rotation_rad: 0.0,
            };
            assert!(m.observe(i, &z), "observation {k} rejected");
            prev = Some(i);
        }
        for i in 0..5 {
            for prev in std::iter::once(None).chain((0..5).map(Some)) {
                let e = m.mean_after(prev, i).unwrap().displacement_in_body;
                let err = (e - truth(prev, i)).norm();
                assert!(err < 0.002, "primitive {i} after {prev:?}: error {err} m");
            }
        }
        // `observe` used the context it tracks: `means` is the context of now.
        assert_eq!(m.means(), m.means_after(prev));
    }

    /// A robot with one weak primitive (30 % of the others' stride), met by an
    /// estimate that had converged on a healthy robot and was relaxed for the new
    /// one (as `sim-bench` and a lab's persisted file start): a handful of the weak
    /// primitive's measurements pull its estimate well below the healthy stride,
    /// while the strong ones stay put. Priors as `config/sim.toml`.
    #[test]
    fn a_weak_primitive_is_noticed_within_a_few_observations() {
        let nominal = NominalModel::paper();
        let priors = LearnedPriors {
            deviation_sigma_m: 0.005,
            ..LearnedPriors::default()
        };
        let stride = 0.023;
        let healthy = |i: usize| Vec2::from_angle(nominal[i].phi_rad) * stride;
        let mut m = LearnedModel::new(&nominal, &priors);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let feed = |m: &mut LearnedModel, i: usize, d: Vec2, rng: &mut ChaCha8Rng| {
            let z = Effect {
                displacement_in_body: d + Vec2::new(gauss(rng), gauss(rng)) * 0.004,
                rotation_rad: 0.0,
            };
            m.observe(i, &z)
        };
        for k in 0..200 {
            assert!(feed(&mut m, k % 5, healthy(k % 5), &mut rng), "healthy {k}");
        }
        let mut m = m.relaxed();
        let weak = 2;
        // In the context the healthy robot was measured in: right after the
        // primitive before it (the zigzag below plays the weak one after 1).
        let len = |m: &LearnedModel, i: usize| {
            m.mean_after(Some((i + 4) % 5), i)
                .unwrap()
                .displacement_in_body
                .norm()
        };
        assert!(len(&m, weak) > 0.02, "starts healthy: {}", len(&m, weak));
        let mut prev_len = len(&m, weak);
        for k in 0..4 {
            // The weak one, then a strong one (its neighbour in the zigzag).
            let d = healthy(weak) * 0.3;
            assert!(
                feed(&mut m, weak, d, &mut rng),
                "weak observation {k} gated out"
            );
            assert!(feed(&mut m, 1, healthy(1), &mut rng));
            let now = len(&m, weak);
            assert!(
                now < prev_len + 0.002,
                "estimate went up: {prev_len} -> {now}"
            );
            prev_len = now;
        }
        // After 4 measurements: well below the healthy stride and below the
        // nominal model's scaled length; the strong primitives unchanged.
        assert!(
            len(&m, weak) < 0.6 * stride,
            "weak primitive at {} m",
            len(&m, weak)
        );
        for i in [0, 1, 3, 4] {
            assert!(
                (len(&m, i) - stride).abs() < 0.004,
                "primitive {i}: {}",
                len(&m, i)
            );
        }
        assert_eq!(m.observations(weak), 44);
    }

    /// A version-1 file (no sequence terms) loads with the terms at their prior.
    #[test]
    fn loads_a_version_1_file() {
        let (dir, path) = scratch_file("v1");
        let (nominal, priors, mut m) = fresh();
        m.observe(1, &effect(0.015, 0.004, 0.0));
        let mut v = serde_json::to_value(&m).unwrap();
        let n1 = 1 + 2 * nominal.len();
        let n2 = 3 * nominal.len() + 2;
        v["version"] = 1.into();
        let mean: Vec<f64> = serde_json::from_value(v["displacement"]["mean"].clone()).unwrap();
        let cov: Vec<f64> = serde_json::from_value(v["displacement"]["cov"].clone()).unwrap();
        let cov1: Vec<f64> = (0..n1)
            .flat_map(|i| cov[i * n2..i * n2 + n1].to_vec())
            .collect();
        v["displacement"]["mean"] = serde_json::to_value(&mean[..n1]).unwrap();
        v["displacement"]["cov"] = serde_json::to_value(&cov1).unwrap();
        std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();
        let back = LearnedModel::load(&path, &nominal, &priors).unwrap();
        // From rest the terms are at their prior mean (0): the v1 means.
        for i in 0..5 {
            let a = back.mean_after(None, i).unwrap().displacement_in_body;
            let b = LearnedModel {
                displacement: Gaussian {
                    mean: {
                        let mut x = mean[..n1].to_vec();
                        x.resize(n2, 0.0);
                        DVector::from_vec(x)
                    },
                    cov: m.displacement.cov.clone(),
                },
                ..m.clone()
            }
            .mean_after(None, i)
            .unwrap()
            .displacement_in_body;
            assert!((a - b).norm() < 1e-12);
        }
        assert_eq!(back.observations(1), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn one_short_primitive_makes_the_others_expected_shorter() {
        let nominal = NominalModel::paper();
        let mut m = LearnedModel::new(&nominal, &LearnedPriors::default());
        let z = Effect {
            displacement_in_body: nominal[0].effect().displacement_in_body * 0.45,
            rotation_rad: 0.0,
        };
        assert!(m.observe(0, &z));
        let r1 = m.mean(1).unwrap().displacement_in_body.norm();
        assert!(r1 < 0.04, "unobserved primitive still predicted at {r1} m");
    }

    #[test]
    fn outliers_are_ignored() {
        let nominal = NominalModel::paper();
        let mut m = LearnedModel::new(&nominal, &LearnedPriors::default());
        let before = m.clone();
        let far = effect(0.4, 0.0, 0.0);
        assert!(!m.observe(0, &far));
        let nan = effect(f64::NAN, 0.0, 0.0);
        assert!(!m.observe(0, &nan));
        assert!(!m.observe(9, &nan));
        assert_eq!(m.rejected(0), 2);
        assert_eq!(m.means(), before.means());
    }

    #[test]
    fn persists_atomically_and_refuses_another_library() {
        let (dir, path) = scratch_file("persist");
        let (nominal, priors, mut m) = fresh();
        m.observe(2, &effect(0.01, -0.02, 0.01));
        m.save(&path).unwrap();
        let back = LearnedModel::load(&path, &nominal, &priors).unwrap();
        assert_eq!(back.sequence_effects(), m.sequence_effects());
        assert_eq!(back.observations(2), 1);
        // No temporary file left behind.
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(names.len(), 1);
        let other = vec![NominalModel::from_deg(0.05, 0.0); 3];
        let err = LearnedModel::load(&path, &other, &priors).unwrap_err();
        assert!(matches!(err, LearnedError::Mismatch { .. }), "{err}");
        std::fs::write(&path, "{not json").unwrap();
        assert!(matches!(
            LearnedModel::load(&path, &nominal, &priors),
            Err(LearnedError::Format { .. })
        ));
        let missing = dir.join("none.json");
        assert_eq!(
            LearnedModel::load_or_prior(&missing, &nominal, &priors)
                .unwrap()
                .means(),
            LearnedModel::new(&nominal, &priors).means()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
