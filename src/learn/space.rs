//! The gait as a point in a search space (`config/gait-space.toml`, format in
//! docs/learning.md): which times of the template are free and their bounds,
//! which stay shared across the five leaders and which may differ per leader,
//! and the structural choices (a step kept or dropped, its limbs, its role). A
//! point of the space becomes the text of a primitive library, which the
//! library's own loader ([`PrimitiveLibrary::parse`]) and safety validation
//! ([`validate_library`]) must accept before anything runs it; a point they
//! refuse is an [`Infeasible`] with their message.
//!
//! It owns the space's TOML, the mapping point -> library text and the start
//! point. It must not run a candidate, and it must not make a safety limit a
//! parameter: the limits (`[safety]` max on, min off, duty, simultaneous) come
//! from the caller's configuration, and the space's TOML has no key for them
//! (an unknown key is refused).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::optim::{Infeasible, Param, Space};
use crate::primitives::validate::validate_library;
use crate::primitives::{PrimitiveLibrary, RelRole, TimingConfig};
use crate::safety::SafetyConfig;
use crate::toml_source::{load_toml, ConfigError};

/// A number of the space file: fixed, or free in `[min, max]` from `start`.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum RawNum {
    Fixed(i64),
    Free(RawFree),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFree {
    min: i64,
    max: i64,
    start: i64,
    #[serde(default)]
    per_leader: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum RawLimbs {
    Fixed(Vec<i64>),
    Choice(RawChoice<Vec<i64>>),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum RawRole {
    Fixed(String),
    Choice(RawChoice<String>),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChoice<T> {
    choices: Vec<T>,
    /// Index of the start choice.
    #[serde(default)]
    start: usize,
    #[serde(default)]
    per_leader: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawKeep {
    /// Whether the step is there at the start point (false: a step the search
    /// may add).
    start: bool,
    #[serde(default)]
    per_leader: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStepSpace {
    id: String,
    limbs: RawLimbs,
    role: RawRole,
    start_ms: RawNum,
    duration_ms: RawNum,
    /// Present: the step may be dropped (or added); absent: always there.
    keep: Option<RawKeep>,
    /// `start_ms` counts from the end of this earlier step (of the same
    /// primitive, whether it is kept or not) instead of from 0.
    after: Option<String>,
    /// `start_ms` counts from the start of this earlier step.
    with: Option<String>,
}

/// A free factor: `{ min, max, start }`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFactor {
    min: f64,
    max: f64,
    start: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpace {
    /// The library whose `[timing]` and `[[primitives]]` (names, leaders,
    /// nominal model) every candidate keeps; relative to the space file.
    base: PathBuf,
    /// Free times are rounded to a multiple of this (ms).
    #[serde(default = "default_quantum")]
    quantum_ms: u32,
    /// CMA-ES's first step, as a fraction of each parameter's range: 0.25 for
    /// a search from a hand-made gait; smaller when the start point is already
    /// a learned gait and the search should look around it.
    #[serde(default = "default_search_step")]
    search_step: f64,
    /// One factor on every time (steps and settle) before rounding: the
    /// one-factor scaling as a single direction of the search.
    time_scale: Option<RawFactor>,
    settle_ms: RawNum,
    steps: Vec<RawStepSpace>,
}

fn default_quantum() -> u32 {
    10
}

fn default_search_step() -> f64 {
    0.25
}

/// Where a value of the template comes from.
#[derive(Debug, Clone, PartialEq)]
enum Slot<T> {
    Fixed(T),
    /// Parameter `index` (plus the primitive's position when per leader).
    Free {
        index: usize,
        per_leader: bool,
    },
}

#[derive(Debug, Clone)]
struct NumSlot {
    slot: Slot<i64>,
    min: i64,
    max: i64,
}

#[derive(Debug, Clone)]
struct StepSpace {
    id: String,
    limbs: Slot<Vec<i64>>,
    limb_choices: Vec<Vec<i64>>,
    role: Slot<String>,
    role_choices: Vec<String>,
    start_ms: NumSlot,
    duration_ms: NumSlot,
    keep: Slot<bool>,
    /// The earlier step `start_ms` counts from: its index, and whether from
    /// its end (`after`) or its start (`with`).
    after: Option<(usize, bool)>,
}

/// One primitive of the base library: what every candidate keeps of it.
#[derive(Debug, Clone)]
struct BasePrimitive {
    name: String,
    leader: usize,
    r_m: f64,
    phi_deg: f64,
}

/// The search space of gaits.
#[derive(Debug, Clone)]
pub struct GaitSpace {
    file: PathBuf,
    base_file: PathBuf,
    timing: TimingConfig,
    primitives: Vec<BasePrimitive>,
    quantum_ms: u32,
    search_step: f64,
    /// Parameter index of the time scale, if free.
    time_scale: Option<usize>,
    settle: NumSlot,
    steps: Vec<StepSpace>,
    space: Space,
    start: Vec<f64>,
}

/// One step of one primitive, as a point decodes it.
#[derive(Debug, Clone, PartialEq)]
struct StepValues {
    limbs: Vec<i64>,
    role: String,
    start_ms: i64,
    duration_ms: i64,
}

/// A candidate the loader and the safety validation accepted.
#[derive(Debug, Clone)]
pub struct Candidate {
    /// The library's TOML text (what `--primitives` would load).
    pub text: String,
    pub library: PrimitiveLibrary,
}

/// The file name candidates are parsed under (never read from disk).
pub const CANDIDATE_FILE: &str = "<candidate>";

struct Builder<'a> {
    params: Vec<Param>,
    start: Vec<f64>,
    n_prims: usize,
    file: &'a Path,
}

impl Builder<'_> {
    fn err(&self, key: &str, msg: String) -> ConfigError {
        ConfigError::new(self.file, msg).with_key(key.to_string())
    }

    fn push(&mut self, name: &str, lo: f64, hi: f64, start: f64, per_leader: bool) -> usize {
        let index = self.params.len();
        let copies = if per_leader { self.n_prims } else { 1 };
        for k in 0..copies {
            let n = if per_leader {
                format!("{name}@{k}")
            } else {
                name.to_string()
            };
            self.params.push(Param::new(n, lo, hi));
            self.start.push(start);
        }
        index
    }

    fn num(&mut self, key: &str, raw: &RawNum, relative: bool) -> Result<NumSlot, ConfigError> {
        Ok(match raw {
            RawNum::Fixed(v) => NumSlot {
                slot: Slot::Fixed(*v),
                min: *v,
                max: *v,
            },
            RawNum::Free(f) => {
                if !(f.min < f.max && f.min <= f.start && f.start <= f.max) {
                    return Err(self.err(
                        key,
                        format!(
                            "needs min < max and start within them; got min {}, max {}, start {}",
                            f.min, f.max, f.start
                        ),
                    ));
                }
                if f.min < 0 && !relative {
                    return Err(self.err(
                        key,
                        format!(
                            "min {} is negative (allowed only for a start `after` a step)",
                            f.min
                        ),
                    ));
                }
                let index = self.push(
                    key,
                    f.min as f64,
                    f.max as f64,
                    f.start as f64,
                    f.per_leader,
                );
                NumSlot {
                    slot: Slot::Free {
                        index,
                        per_leader: f.per_leader,
                    },
                    min: f.min,
                    max: f.max,
                }
            }
        })
    }

    fn choice<T: Clone>(
        &mut self,
        key: &str,
        c: &RawChoice<T>,
    ) -> Result<(Slot<T>, Vec<T>), ConfigError> {
        if c.choices.is_empty() || c.start >= c.choices.len() {
            return Err(self.err(
                key,
                format!(
                    "needs at least one choice and start an index into them; got {} choices, start {}",
                    c.choices.len(),
                    c.start
                ),
            ));
        }
        let n = c.choices.len() as f64;
        let index = self.push(key, 0.0, n, c.start as f64 + 0.5, c.per_leader);
        Ok((
            Slot::Free {
                index,
                per_leader: c.per_leader,
            },
            c.choices.clone(),
        ))
    }
}

impl GaitSpace {
    /// Loads a space file and the base library it names.
    pub fn load(file: &Path) -> Result<GaitSpace, ConfigError> {
        let raw: RawSpace = load_toml(file)?;
        let dir = file.parent().unwrap_or(Path::new("."));
        let base_file = if raw.base.is_absolute() {
            raw.base.clone()
        } else {
            dir.join(&raw.base)
        };
        let base = PrimitiveLibrary::load(&base_file)?;
        Self::build(file, &base_file, &base, &raw)
    }

    fn build(
        file: &Path,
        base_file: &Path,
        base: &PrimitiveLibrary,
        raw: &RawSpace,
    ) -> Result<GaitSpace, ConfigError> {
        let mut b = Builder {
            params: Vec::new(),
            start: Vec::new(),
            n_prims: base.primitives.len(),
            file,
        };
        if raw.quantum_ms == 0 {
            return Err(b.err("quantum_ms", "quantum_ms must be at least 1".into()));
        }
        if !(raw.search_step > 0.0 && raw.search_step <= 1.0) {
            return Err(b.err(
                "search_step",
                format!(
                    "search_step must lie in (0, 1] (a fraction of each range); got {}",
                    raw.search_step
                ),
            ));
        }
        if matches!(&raw.settle_ms, RawNum::Free(f) if f.per_leader) {
            return Err(b.err(
                "settle_ms",
                "the settle tail is the template's, shared by every primitive: per_leader is not \
                 available for it"
                    .into(),
            ));
        }
        let time_scale = match &raw.time_scale {
            None => None,
            Some(f) => {
                if !(f.min > 0.0
                    && f.min < f.max
                    && f.min <= f.start
                    && f.start <= f.max
                    && f.max <= 10.0)
                {
                    return Err(b.err(
                        "time_scale",
                        format!(
                            "needs 0 < min < max <= 10 and start within them; got min {}, max {}, start {}",
                            f.min, f.max, f.start
                        ),
                    ));
                }
                Some(b.push("time_scale", f.min, f.max, f.start, false))
            }
        };
        let settle = b.num("settle_ms", &raw.settle_ms, false)?;
        let mut steps = Vec::new();
        for (i, s) in raw.steps.iter().enumerate() {
            let key = |f: &str| format!("steps[{i}].{f}");
            if raw.steps[..i].iter().any(|t| t.id == s.id) {
                return Err(b.err(&key("id"), format!("step id `{}` is used twice", s.id)));
            }
            let (limbs, limb_choices) = match &s.limbs {
                RawLimbs::Fixed(v) => (Slot::Fixed(v.clone()), vec![v.clone()]),
                RawLimbs::Choice(c) => b.choice(&format!("{}.limbs", s.id), c)?,
            };
            let (role, role_choices) = match &s.role {
                RawRole::Fixed(v) => (Slot::Fixed(v.clone()), vec![v.clone()]),
                RawRole::Choice(c) => b.choice(&format!("{}.role", s.id), c)?,
            };
            for r in &role_choices {
                if RelRole::parse(r).is_none() {
                    return Err(b.err(
                        &key("role"),
                        format!("unknown role `{r}` (lift, press, ccw, cw, fore or back)"),
                    ));
                }
            }
            let after = match (&s.after, &s.with) {
                (None, None) => None,
                (Some(_), Some(_)) => {
                    return Err(b.err(
                        &key("with"),
                        format!("step `{}`: give `after` or `with`, not both", s.id),
                    ))
                }
                (Some(a), None) | (None, Some(a)) => {
                    let word = if s.after.is_some() { "after" } else { "with" };
                    let k = raw.steps[..i]
                        .iter()
                        .position(|t| &t.id == a)
                        .ok_or_else(|| {
                            b.err(
                                &key(word),
                                format!(
                                    "step `{}`: `{word} = {a:?}` must name an earlier step",
                                    s.id
                                ),
                            )
                        })?;
                    Some((k, s.after.is_some()))
                }
            };
            let start_ms = b.num(&format!("{}.start_ms", s.id), &s.start_ms, after.is_some())?;
            let duration_ms = b.num(&format!("{}.duration_ms", s.id), &s.duration_ms, false)?;
            if duration_ms.min <= 0 {
                return Err(b.err(
                    &key("duration_ms"),
                    format!("step `{}`: durations must be positive", s.id),
                ));
            }
            let keep = match &s.keep {
                None => Slot::Fixed(true),
                Some(k) => {
                    let index = b.push(
                        &format!("{}.keep", s.id),
                        0.0,
                        1.0,
                        if k.start { 0.75 } else { 0.25 },
                        k.per_leader,
                    );
                    Slot::Free {
                        index,
                        per_leader: k.per_leader,
                    }
                }
            };
            steps.push(StepSpace {
                id: s.id.clone(),
                limbs,
                limb_choices,
                role,
                role_choices,
                start_ms,
                duration_ms,
                keep,
                after,
            });
        }
        if steps.is_empty() {
            return Err(b.err("steps", "the space declares no [[steps]]".into()));
        }
        let space = Space::new(b.params.clone())
            .map_err(|e| ConfigError::new(file, format!("the search space: {e}")))?;
        Ok(GaitSpace {
            file: file.to_path_buf(),
            base_file: base_file.to_path_buf(),
            timing: base.timing,
            primitives: base
                .primitives
                .iter()
                .map(|p| BasePrimitive {
                    name: p.name.clone(),
                    leader: p.leader,
                    r_m: p.nominal.r_m,
                    phi_deg: p.nominal.phi_deg,
                })
                .collect(),
            quantum_ms: raw.quantum_ms,
            search_step: raw.search_step,
            time_scale,
            settle,
            steps,
            space,
            start: b.start,
        })
    }

    /// The optimiser's box (one parameter per free value; per-leader ones once
    /// per primitive, named `step.field@k`).
    pub fn space(&self) -> &Space {
        &self.space
    }

    /// The names of the optimiser's parameters, in its order.
    pub fn parameter_names(&self) -> Vec<String> {
        self.space.params().iter().map(|p| p.name.clone()).collect()
    }

    /// The start point the space file declares (its `start` values).
    pub fn start(&self) -> &[f64] {
        &self.start
    }

    /// The same space started from `point` instead (a warm restart from an
    /// earlier search's best, `--start-from`): it must have one value per
    /// parameter, each inside its range.
    pub fn with_start(mut self, point: Vec<f64>) -> Result<Self, String> {
        let params = self.space.params();
        if point.len() != params.len() {
            return Err(format!(
                "{} values for the {} parameters of {}",
                point.len(),
                params.len(),
                self.file.display()
            ));
        }
        for (p, v) in params.iter().zip(&point) {
            if !(v.is_finite() && (p.lo..=p.hi).contains(v)) {
                return Err(format!(
                    "{} = {v} is outside its range {}..{} in {}",
                    p.name,
                    p.lo,
                    p.hi,
                    self.file.display()
                ));
            }
        }
        self.start = point;
        Ok(self)
    }

    /// CMA-ES's first step the space file declares (`search_step`, a fraction
    /// of each parameter's range).
    pub fn search_step(&self) -> f64 {
        self.search_step
    }

    pub fn file(&self) -> &Path {
        &self.file
    }

    pub fn base_file(&self) -> &Path {
        &self.base_file
    }

    fn value(point: &[f64], index: usize, per_leader: bool, prim: usize) -> f64 {
        point
            .get(index + if per_leader { prim } else { 0 })
            .copied()
            .unwrap_or(f64::NAN)
    }

    /// The time scale of `point` (1 when not free).
    fn scale(&self, point: &[f64]) -> f64 {
        match self.time_scale {
            Some(i) => point
                .get(i)
                .copied()
                .filter(|x| x.is_finite() && *x > 0.0)
                .unwrap_or(1.0),
            None => 1.0,
        }
    }

    /// A time of `point`: its value within its bounds, times the scale, rounded
    /// to the quantum.
    fn num(&self, s: &NumSlot, point: &[f64], prim: usize) -> i64 {
        let raw = match s.slot {
            Slot::Fixed(v) => v as f64,
            Slot::Free { index, per_leader } => {
                let x = Self::value(point, index, per_leader, prim);
                if x.is_finite() {
                    x.clamp(s.min as f64, s.max as f64)
                } else {
                    s.min as f64
                }
            }
        };
        let q = f64::from(self.quantum_ms);
        ((raw * self.scale(point) / q).round() * q) as i64
    }

    fn pick<T: Clone>(slot: &Slot<T>, choices: &[T], point: &[f64], prim: usize) -> T {
        match slot {
            Slot::Fixed(v) => v.clone(),
            Slot::Free { index, per_leader } => {
                let x = Self::value(point, *index, *per_leader, prim);
                let i = if x.is_finite() {
                    x.floor().max(0.0) as usize
                } else {
                    0
                };
                choices[i.min(choices.len() - 1)].clone()
            }
        }
    }

    fn kept(slot: &Slot<bool>, point: &[f64], prim: usize) -> bool {
        match slot {
            Slot::Fixed(v) => *v,
            Slot::Free { index, per_leader } => {
                Self::value(point, *index, *per_leader, prim) >= 0.5
            }
        }
    }

    /// Per primitive, its steps' values (`None`: dropped).
    fn decode(&self, point: &[f64]) -> Vec<Vec<Option<StepValues>>> {
        (0..self.primitives.len())
            .map(|p| {
                // Every step's times first (a step counts from an earlier
                // one's end, kept or not), then which are kept.
                let mut times: Vec<(i64, i64)> = Vec::with_capacity(self.steps.len());
                for s in &self.steps {
                    let base = s
                        .after
                        .and_then(|(a, from_end)| {
                            times
                                .get(a)
                                .map(|(st, d)| if from_end { st + d } else { *st })
                        })
                        .unwrap_or(0);
                    let start = (base + self.num(&s.start_ms, point, p)).max(0);
                    times.push((start, self.num(&s.duration_ms, point, p).max(1)));
                }
                self.steps
                    .iter()
                    .zip(times)
                    .map(|(s, (start_ms, duration_ms))| {
                        Self::kept(&s.keep, point, p).then(|| StepValues {
                            limbs: Self::pick(&s.limbs, &s.limb_choices, point, p),
                            role: Self::pick(&s.role, &s.role_choices, point, p),
                            start_ms,
                            duration_ms,
                        })
                    })
                    .collect()
            })
            .collect()
    }

    /// The library text of `point`: the template holds each step as the first
    /// primitive that keeps it has it, and each primitive edits or removes what
    /// differs. `r_m` replaces the nominal displacements when given (one per
    /// primitive, m); `header` lines go first as comments.
    pub fn library_text(&self, point: &[f64], r_m: Option<&[f64]>, header: &[String]) -> String {
        let values = self.decode(point);
        let settle = self.num(&self.settle, point, 0);
        let mut t = String::new();
        for h in header {
            let _ = writeln!(t, "# {h}");
        }
        if !header.is_empty() {
            t.push('\n');
        }
        let _ = writeln!(
            t,
            "[timing]\nlease_margin_ms = {}\nrenew_every_ms = {}\n\n[template]\nsettle_ms = {settle}",
            self.timing.lease_margin_ms, self.timing.renew_every_ms
        );
        let fmt_limbs = |l: &[i64]| {
            l.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mut template: Vec<Option<StepValues>> = Vec::with_capacity(self.steps.len());
        for (si, s) in self.steps.iter().enumerate() {
            let first = values.iter().find_map(|v| v[si].clone());
            if let Some(v) = &first {
                let _ = writeln!(
                    t,
                    "\n[[template.steps]]\nid = {:?}\nlimbs = [{}]\nrole = {:?}\nstart_ms = {}\nduration_ms = {}",
                    s.id,
                    fmt_limbs(&v.limbs),
                    v.role,
                    v.start_ms,
                    v.duration_ms
                );
            }
            template.push(first);
        }
        for (pi, p) in self.primitives.iter().enumerate() {
            let r = r_m.and_then(|r| r.get(pi).copied()).unwrap_or(p.r_m);
            let _ = writeln!(
                t,
                "\n[[primitives]]\nname = {:?}\nleader = {}\nr_m = {:.4}\nphi_deg = {:?}",
                p.name, p.leader, r, p.phi_deg
            );
            let removed: Vec<String> = self
                .steps
                .iter()
                .enumerate()
                .filter(|(si, _)| template[*si].is_some() && values[pi][*si].is_none())
                .map(|(_, s)| format!("{:?}", s.id))
                .collect();
            if !removed.is_empty() {
                let _ = writeln!(t, "remove = [{}]", removed.join(", "));
            }
            for (si, s) in self.steps.iter().enumerate() {
                let (Some(tv), Some(v)) = (&template[si], &values[pi][si]) else {
                    continue;
                };
                if tv == v {
                    continue;
                }
                let _ = writeln!(t, "[[primitives.edit]]\nid = {:?}", s.id);
                if tv.limbs != v.limbs {
                    let _ = writeln!(t, "limbs = [{}]", fmt_limbs(&v.limbs));
                }
                if tv.role != v.role {
                    let _ = writeln!(t, "role = {:?}", v.role);
                }
                if tv.start_ms != v.start_ms {
                    let _ = writeln!(t, "start_ms = {}", v.start_ms);
                }
                if tv.duration_ms != v.duration_ms {
                    let _ = writeln!(t, "duration_ms = {}", v.duration_ms);
                }
            }
        }
        t
    }

    /// The candidate of `point`, through the library's loader and the safety
    /// validation against `limits`; refused (with their message) otherwise.
    pub fn candidate(&self, point: &[f64], limits: &SafetyConfig) -> Result<Candidate, Infeasible> {
        let text = self.library_text(point, None, &[]);
        let library = checked(&text, limits)?;
        Ok(Candidate { text, library })
    }
}

/// Parses library text and validates it as the daemon would ([`PrimitiveLibrary::parse`],
/// [`validate_library`]); the refusal's message is theirs.
pub fn checked(text: &str, limits: &SafetyConfig) -> Result<PrimitiveLibrary, Infeasible> {
    let library = PrimitiveLibrary::parse(Path::new(CANDIDATE_FILE), text)
        .map_err(|e| Infeasible(e.to_string()))?;
    validate_library(&library, limits).map_err(|e| Infeasible(e.to_string()))?;
    Ok(library)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> GaitSpace {
        GaitSpace::load(Path::new("config/gait-space.toml")).expect("the shipped space loads")
    }

    /// A warm restart's start must fit the space: one value per parameter,
    /// each in its range; a point that does becomes the start.
    #[test]
    fn a_warm_start_is_checked_against_the_space() {
        let space = shipped();
        let n = space.space().dim();
        let short = space.clone().with_start(vec![0.5; n - 1]).unwrap_err();
        assert!(
            short.contains(&format!("for the {n} parameters")),
            "{short}"
        );
        let mut far = space.start().to_vec();
        far[0] = space.space().params()[0].hi + 1.0;
        let far = space.clone().with_start(far).unwrap_err();
        assert!(far.contains("outside its range"), "{far}");
        let mut moved = space.start().to_vec();
        let p = &space.space().params()[0];
        moved[0] = 0.5 * (p.lo + p.hi);
        let warm = space.with_start(moved.clone()).expect("inside the box");
        assert_eq!(warm.start(), &moved[..]);
    }

    /// The start point of the shipped space is the paper's gait, step for step.
    #[test]
    fn the_shipped_start_point_is_the_papers_library() {
        let space = shipped();
        let c = space
            .candidate(space.start(), &SafetyConfig::default())
            .expect("the paper's gait passes");
        let paper = PrimitiveLibrary::load(Path::new("config/primitives.toml")).expect("paper");
        assert_eq!(c.library.primitives.len(), paper.primitives.len());
        for (a, b) in c.library.primitives.iter().zip(&paper.primitives) {
            assert_eq!(a.schedule(), b.schedule(), "{}", a.name);
            assert_eq!(a.settle_ms, b.settle_ms);
            assert_eq!(a.nominal, b.nominal);
        }
    }

    /// The per-robot space starts from the learned library that ships, mask
    /// for mask, looks around it (`search_step`), and a `search_step` outside
    /// (0, 1] is refused with the file and the key.
    #[test]
    fn the_per_robot_space_starts_from_the_shipped_learned_gait() {
        let space = GaitSpace::load(Path::new("config/gait-space-per-robot.toml")).expect("loads");
        assert_eq!(space.search_step(), 0.1);
        assert_eq!(shipped().search_step(), 0.25);
        let c = space
            .candidate(space.start(), &SafetyConfig::default())
            .expect("the learned gait passes");
        let learned =
            PrimitiveLibrary::load(Path::new("config/primitives-learned.toml")).expect("learned");
        for (a, b) in c.library.primitives.iter().zip(&learned.primitives) {
            assert_eq!(a.schedule(), b.schedule(), "{}", a.name);
            assert_eq!(a.settle_ms, b.settle_ms);
        }
        let text = std::fs::read_to_string("config/gait-space-per-robot.toml").unwrap();
        let dir = std::env::temp_dir().join(format!("gait-space-step-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("space.toml");
        let base = std::fs::canonicalize("config/primitives-learned.toml").unwrap();
        let bad = text
            .replace("search_step = 0.1", "search_step = 0.0")
            .replace(
                "base = \"primitives-learned.toml\"",
                &format!("base = {:?}", base.display().to_string()),
            );
        std::fs::write(&f, bad).unwrap();
        let e = GaitSpace::load(&f)
            .expect_err("a zero step is refused")
            .to_string();
        assert!(e.contains("search_step") && e.contains("space.toml"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Every point of the box maps to library text; each is either accepted by
    /// the loader and the validation (and then equals what `--primitives` would
    /// load from that text), or refused with their message. Never a panic.
    #[test]
    fn every_candidate_goes_through_the_loader_and_the_validation() {
        use rand::{RngExt, SeedableRng};
        let space = shipped();
        let limits = SafetyConfig::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let (mut ok, mut refused) = (0, 0);
        for _ in 0..300 {
            let unit: Vec<f64> = (0..space.space().dim())
                .map(|_| rng.random::<f64>())
                .collect();
            let point = space.space().point_from_unit(&unit);
            let text = space.library_text(&point, None, &[]);
            match space.candidate(&point, &limits) {
                Ok(c) => {
                    ok += 1;
                    assert_eq!(c.text, text);
                    let again = PrimitiveLibrary::parse(Path::new(CANDIDATE_FILE), &text).unwrap();
                    assert!(validate_library(&again, &limits).is_ok());
                    assert_eq!(again, c.library);
                }
                Err(Infeasible(why)) => {
                    refused += 1;
                    let by_loader = PrimitiveLibrary::parse(Path::new(CANDIDATE_FILE), &text)
                        .map_err(|e| e.to_string())
                        .and_then(|l| validate_library(&l, &limits).map_err(|e| e.to_string()));
                    assert_eq!(by_loader, Err(why));
                }
            }
        }
        assert!(ok > 0 && refused > 0, "{ok} accepted, {refused} refused");
    }

    /// The safety limits are never parameters: no parameter is named after
    /// one, the space file has no key for them, and a candidate is checked
    /// against the caller's limits (tighter limits refuse what looser accept).
    #[test]
    fn the_safety_limits_are_never_search_parameters() {
        let space = shipped();
        for p in space.space().params() {
            for limit in ["max_on", "min_off", "duty", "simultaneous", "lease"] {
                assert!(!p.name.contains(limit), "{}", p.name);
            }
        }
        let text = std::fs::read_to_string("config/gait-space.toml").unwrap();
        for extra in ["max_on_ms = 5000\n", "[safety]\nmax_duty_percent = 100.0\n"] {
            let bad = format!("{extra}{text}");
            let dir = std::env::temp_dir().join(format!("gait-space-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let f = dir.join("space.toml");
            std::fs::write(
                &f,
                bad.replace(
                    "base = \"primitives.toml\"",
                    &format!(
                        "base = {:?}",
                        std::fs::canonicalize("config/primitives.toml")
                            .unwrap()
                            .display()
                            .to_string()
                    ),
                ),
            )
            .unwrap();
            let e = GaitSpace::load(&f).expect_err("a limit is not a space key");
            assert!(e.to_string().contains("unknown field"), "{e}");
            std::fs::remove_dir_all(&dir).ok();
        }
        let tight = SafetyConfig {
            max_simultaneous: 4,
            ..SafetyConfig::default()
        };
        let e = space
            .candidate(space.start(), &tight)
            .expect_err("8 on at once > 4");
        assert!(e.0.contains("max_simultaneous = 4"), "{}", e.0);
    }

    /// Dropping a step is a structural choice: the fore sweep's keep parameter
    /// below one half removes it from every primitive.
    #[test]
    fn a_keep_parameter_drops_the_step() {
        let space = shipped();
        let i = space
            .space()
            .params()
            .iter()
            .position(|p| p.name == "inner-fore.keep")
            .expect("the fore sweep may be dropped");
        let mut point = space.start().to_vec();
        point[i] = 0.1;
        let c = space
            .candidate(&point, &SafetyConfig::default())
            .expect("valid");
        for p in &c.library.primitives {
            assert!(p.steps.iter().all(|s| s.id != "inner-fore"), "{}", p.name);
            assert!(p.steps.iter().any(|s| s.id == "outer-fore"));
        }
        assert!(!c.text.contains("inner-fore"), "{}", c.text);
    }
}
