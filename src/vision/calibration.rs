//! Floor calibration: the `world_from_image` homography from floor markers at known
//! world positions, by normalised DLT (nalgebra's SVD) inside RANSAC (both written
//! here; OpenCV's `find_homography` is only the reference the tests compare
//! against), with the
//! reprojection error in world millimetres, refusal of degenerate or poor fits with
//! the markers seen named, and the correction for points above the floor (the
//! robot's dots, the goal ball) from the camera intrinsics. [`error`] checks each
//! accepted fit: whether it can see its own error, and a bound on its error over
//! the whole tank floor.
//!
//! It must not track pixels; it takes detections and gives transforms.

pub mod error;
mod homography;
mod pose;
use homography::minimal_set_degenerate;
pub use homography::{
    fit_homography_dlt, fit_homography_ransac, is_degenerate, Homography, RansacFit,
};
use pose::{decompose, pose_by_pnp};

use std::fmt::Write as _;

use nalgebra::{Dyn, Matrix2, Matrix3, OMatrix, Vector3, U9};
use serde::Serialize;

use crate::geometry::{self, Rect, Vec2};
use crate::vision::config::{
    CalibrationConfig, FloorMarkerConfig, FloorTagConfig, IntrinsicsConfig,
};
use crate::vision::fiducials::TagDetection;
use crate::vision::tracker::Detections;

/// Why a homography was not accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration refused: {seen_count} of {total} floor markers seen ({seen}); missing {missing}; at least 4 are needed (a floor tag gives 4 corners, but one tag alone fits exactly and cannot be checked)")]
    TooFewMarkers {
        seen_count: usize,
        total: usize,
        seen: String,
        missing: String,
    },
    #[error("calibration refused: the markers seen ({seen}) lie on one line (degenerate)")]
    Degenerate { seen: String },
    #[error("calibration refused: reprojection error {error_mm:.2} mm exceeds {max_error_mm:.2} mm (worst: {worst}); markers used: {seen}")]
    HighError {
        error_mm: f64,
        max_error_mm: f64,
        worst: String,
        seen: String,
    },
    #[error("calibration refused: fewer than 4 markers agree within {threshold_mm:.1} mm ({seen}); a marker may be misplaced or misdetected")]
    NoConsensus { threshold_mm: f64, seen: String },
    #[error("calibration refused: cannot tell the {class} markers apart by layout ({seen})")]
    Ambiguous { class: String, seen: String },
    #[error("calibration refused: the 4 markers that agree ({used}) fit any homography exactly, and the markers RANSAC rejected disagree ({rejected}): residual over all markers {error_mm:.2} mm exceeds {max_error_mm:.2} mm; is the lens distortion in [vision.intrinsics]?")]
    Unverifiable {
        error_mm: f64,
        max_error_mm: f64,
        used: String,
        rejected: String,
    },
    #[error("homography fit failed: {0}")]
    Numeric(String),
}

/// One marker's part in a fit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MarkerResidual {
    pub name: String,
    pub marker_in_image: Vec2,
    pub marker_in_world: Vec2,
    /// Distance between the mapped image point and the world position.
    pub error_mm: f64,
    pub inlier: bool,
}

/// An accepted floor calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub world_from_image: Homography,
    pub image_from_world: Homography,
    /// RMS over the inlier markers of |world_from_image(marker_in_image) - marker_in_world|;
    /// over all markers seen when the inliers are only four (they fit exactly, so
    /// their own residual says nothing).
    pub error_mm: f64,
    pub markers: Vec<MarkerResidual>,
    /// RMS over every marker matched, RANSAC's outliers included.
    pub all_markers_error_mm: f64,
    /// Set when markers were rejected (named, with their errors).
    pub warning: Option<String>,
    /// Whether the fit can see its own error, and its error bound over the floor.
    pub check: error::FloorCheck,
    /// Camera extrinsics recovered from the homography with the intrinsics:
    /// `[r1 r2 r3 t]` columns (world axes and origin in camera coordinates).
    camera: Option<(Matrix3<f64>, Vector3<f64>, Matrix3<f64>)>,
}

impl Calibration {
    /// World floor point of a pixel.
    pub fn world_from_pixel(&self, p: Vec2) -> Option<Vec2> {
        self.world_from_image.apply(p)
    }

    /// World (x, y) of a pixel that images a point `height_m` above the floor. With
    /// no intrinsics this is the floor mapping (an error of about
    /// `height * offset_from_nadir / camera_height`).
    pub fn world_from_pixel_at_height(&self, p: Vec2, height_m: f64) -> Option<Vec2> {
        let Some((k, t, r)) = &self.camera else {
            return self.world_from_pixel(p);
        };
        if height_m == 0.0 {
            return self.world_from_pixel(p);
        }
        // image_from_plane(h) = K [r1 r2 (t + h r3)]
        let t = t + r.column(2) * height_m;
        let g =
            k * Matrix3::from_columns(&[r.column(0).clone_owned(), r.column(1).clone_owned(), t]);
        Homography(geometry::try_inverse3(&g)?).apply(p)
    }

    /// Whether the height correction is available.
    pub fn has_camera_pose(&self) -> bool {
        self.camera.is_some()
    }

    /// The camera's extrinsics, when known: `(r, t)` with `p_camera = r p_world + t`
    /// (row-major `r`), for the recorder's world→camera transform.
    pub fn camera_from_world(&self) -> Option<([[f64; 3]; 3], [f64; 3])> {
        let (_, t, r) = self.camera.as_ref()?;
        let rows = [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]);
        Some((rows, [t[0], t[1], t[2]]))
    }

    /// The upper estimate of the world error anywhere on the tank floor,
    /// millimetres; `None` when the fit cannot see its own error
    /// ([`Self::unverified`] says why).
    pub fn floor_error_mm(&self) -> Option<f64> {
        self.check.floor_error_mm
    }

    /// Why the fit cannot see its own error (`None`: it can).
    pub fn unverified(&self) -> Option<&str> {
        self.check.unverified.as_deref()
    }

    /// Names of the markers the fit used.
    pub fn markers_used(&self) -> Vec<&str> {
        self.markers
            .iter()
            .filter(|m| m.inlier)
            .map(|m| m.name.as_str())
            .collect()
    }
}

/// Markers as `name (class)`, then tags as `tag ID`; `none` for neither.
fn names_with_tags(items: &[&FloorMarkerConfig], tags: &[&FloorTagConfig]) -> String {
    if items.is_empty() && tags.is_empty() {
        return "none".into();
    }
    items
        .iter()
        .map(|m| format!("{} ({})", m.name, m.class))
        .chain(tags.iter().map(|t| format!("tag {}", t.id)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Turns detections into a calibration.
#[derive(Debug, Clone)]
pub struct Calibrator {
    cfg: CalibrationConfig,
    intrinsics: Option<IntrinsicsConfig>,
    /// Fiducial floor tags (`[vision.floor_tags]`), matched by id.
    tags: Vec<FloorTagConfig>,
    /// The tank floor the error bound covers (`None`: around the markers).
    floor: Option<Rect>,
}

impl Calibrator {
    pub fn new(cfg: &CalibrationConfig, intrinsics: Option<IntrinsicsConfig>) -> Self {
        Self {
            cfg: cfg.clone(),
            intrinsics,
            tags: Vec::new(),
            floor: None,
        }
    }

    /// The tank floor (world frame) over which each fit's error is bounded.
    pub fn with_floor(mut self, floor: Rect) -> Self {
        self.floor = Some(floor);
        self
    }

    /// The floor the error bound covers: the one given, or else the configured
    /// markers' and tags' bounding box grown by a quarter each way.
    pub fn floor(&self) -> Rect {
        if let Some(f) = self.floor {
            return f;
        }
        let pts: Vec<Vec2> = self
            .cfg
            .markers
            .iter()
            .map(|m| Vec2::new(m.x_m, m.y_m))
            .chain(
                self.tags
                    .iter()
                    .flat_map(|t| t.corners_in_world())
                    .map(|(x, y)| Vec2::new(x, y)),
            )
            .collect();
        let lo = pts
            .iter()
            .fold(Vec2::new(f64::INFINITY, f64::INFINITY), |a, p| {
                Vec2::new(a.x.min(p.x), a.y.min(p.y))
            });
        let hi = pts
            .iter()
            .fold(Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| {
                Vec2::new(a.x.max(p.x), a.y.max(p.y))
            });
        if !(lo.is_finite() && hi.is_finite()) {
            return Rect {
                min: Vec2::new(-0.5, -0.5),
                max: Vec2::new(0.5, 0.5),
            };
        }
        let grow = (hi - lo) * 0.25;
        Rect {
            min: lo - grow,
            max: hi + grow,
        }
    }

    /// With fiducial floor tags beside (or instead of) the coloured markers.
    pub fn with_tags(mut self, tags: &[FloorTagConfig]) -> Self {
        self.tags = tags.to_vec();
        self
    }

    pub fn tags(&self) -> &[FloorTagConfig] {
        &self.tags
    }

    pub fn markers(&self) -> &[FloorMarkerConfig] {
        &self.cfg.markers
    }

    /// Matches markers (by class; markers sharing a class by layout) and fits.
    pub fn calibrate(&self, dets: &Detections) -> Result<Calibration, CalibrationError> {
        self.calibrate_with_tags(dets, &[])
    }

    /// [`Calibrator::calibrate`] with the floor tags seen in the frame (ideal
    /// pixels, like the detections): each configured tag seen adds its four
    /// corners to the fit (named `tag ID cK` in the residuals); unknown ids are
    /// ignored.
    pub fn calibrate_with_tags(
        &self,
        dets: &Detections,
        seen_tags: &[TagDetection],
    ) -> Result<Calibration, CalibrationError> {
        let markers = &self.cfg.markers;
        let tags_seen: Vec<(&FloorTagConfig, &TagDetection)> = self
            .tags
            .iter()
            .filter_map(|t| seen_tags.iter().find(|d| d.id == t.id).map(|d| (t, d)))
            .collect();
        let tag_cfgs: Vec<&FloorTagConfig> = tags_seen.iter().map(|(t, _)| *t).collect();
        // Group markers by class.
        let mut classes: Vec<&str> = markers.iter().map(|m| m.class.as_str()).collect();
        classes.dedup();
        classes.sort();
        classes.dedup();
        let mut unique: Vec<(usize, Vec2)> = Vec::new(); // (marker index, pixel)
        let mut shared: Vec<(Vec<usize>, Vec<Vec2>)> = Vec::new();
        for class in &classes {
            let idx: Vec<usize> = (0..markers.len())
                .filter(|&i| markers[i].class == *class)
                .collect();
            let seen: Vec<Vec2> = dets
                .get(class)
                .iter()
                .map(|d| Vec2::new(d.x_px, d.y_px))
                .collect();
            if seen.is_empty() {
                continue;
            }
            if idx.len() == 1 {
                unique.push((idx[0], seen[0]));
            } else {
                shared.push((idx, seen));
            }
        }
        let seen_count = unique.len()
            + shared
                .iter()
                .map(|(i, s)| i.len().min(s.len()))
                .sum::<usize>();
        let mut seen_markers: Vec<&FloorMarkerConfig> =
            unique.iter().map(|(i, _)| &markers[*i]).collect();
        let seen_classes: Vec<&str> = shared
            .iter()
            .map(|(i, _)| markers[i[0]].class.as_str())
            .collect();
        let lone_tag = seen_count == 0 && tags_seen.len() == 1;
        if seen_count + 4 * tags_seen.len() < 4 || lone_tag {
            let seen_set: Vec<&str> = seen_markers.iter().map(|m| m.name.as_str()).collect();
            let mut seen_desc = names_with_tags(&seen_markers, &tag_cfgs);
            for (idx, s) in &shared {
                let _ = write!(
                    seen_desc,
                    "; {} of the {} `{}` markers",
                    s.len().min(idx.len()),
                    idx.len(),
                    markers[idx[0]].class
                );
            }
            let missing: Vec<&FloorMarkerConfig> = markers
                .iter()
                .filter(|m| {
                    !seen_set.contains(&m.name.as_str())
                        && !seen_classes.contains(&m.class.as_str())
                })
                .collect();
            let missing_tags: Vec<&FloorTagConfig> = self
                .tags
                .iter()
                .filter(|t| !tag_cfgs.iter().any(|s| s.id == t.id))
                .collect();
            return Err(CalibrationError::TooFewMarkers {
                seen_count: seen_count + tags_seen.len(),
                total: markers.len() + self.tags.len(),
                seen: seen_desc,
                missing: names_with_tags(&missing, &missing_tags),
            });
        }
        let mut pairs: Vec<(usize, Vec2)> = unique.clone();
        if !shared.is_empty() {
            // With tags enough for a fit on their own, shared markers the layout
            // cannot place are left out rather than refusing the fit.
            match self.assign_shared(&unique, &shared) {
                Ok(assigned) => pairs.extend(assigned),
                Err(_) if tags_seen.len() >= 2 => {}
                Err(e) => return Err(e),
            }
            seen_markers = pairs.iter().map(|(i, _)| &markers[*i]).collect();
        }
        // Every point of the fit: the markers, then each tag's four corners.
        let mut point_names: Vec<String> = pairs
            .iter()
            .map(|(i, _)| markers[*i].name.clone())
            .collect();
        let mut img: Vec<Vec2> = pairs.iter().map(|(_, p)| *p).collect();
        let mut world: Vec<Vec2> = pairs
            .iter()
            .map(|(i, _)| Vec2::new(markers[*i].x_m, markers[*i].y_m))
            .collect();
        // Each disc is a site of its own, each tag one site for its four corners.
        let mut site: Vec<usize> = (0..pairs.len()).collect();
        let mut site_names: Vec<String> = point_names.clone();
        for (t, d) in &tags_seen {
            for (k, (w, p)) in t.corners_in_world().iter().zip(&d.corners_px).enumerate() {
                point_names.push(format!("tag {} c{k}", t.id));
                img.push(*p);
                world.push(Vec2::new(w.0, w.1));
                site.push(site_names.len());
            }
            site_names.push(format!("tag {}", t.id));
        }
        let seen_desc = names_with_tags(&seen_markers, &tag_cfgs);
        if is_degenerate(&world) || is_degenerate(&img) {
            return Err(CalibrationError::Degenerate { seen: seen_desc });
        }
        let fit = fit_homography_ransac(&img, &world, self.cfg.ransac_threshold_mm / 1000.0)
            .map_err(|_| CalibrationError::NoConsensus {
                threshold_mm: self.cfg.ransac_threshold_mm,
                seen: seen_desc.clone(),
            })?;
        let world_from_image = fit.dst_from_src;
        let mut residuals = Vec::new();
        let (mut ss, mut n) = (0.0, 0usize);
        for (k, (name, p)) in point_names.iter().zip(&img).enumerate() {
            let e = world_from_image
                .apply(*p)
                .map(|q| q.distance(world[k]) * 1000.0)
                .unwrap_or(f64::INFINITY);
            if fit.inliers[k] {
                ss += e * e;
                n += 1;
            }
            residuals.push(MarkerResidual {
                name: name.clone(),
                marker_in_image: *p,
                marker_in_world: world[k],
                error_mm: e,
                inlier: fit.inliers[k],
            });
        }
        // The residual of the markers the fit used is only a check when they
        // over-determine it: four points fit a homography exactly (0.00 mm) however
        // wrong it is. Then the rejected markers are the only check there is, and
        // the residual over all markers seen is the honest figure.
        let rejected: Vec<&MarkerResidual> = residuals.iter().filter(|r| !r.inlier).collect();
        let all_rms = (residuals.iter().map(|r| r.error_mm.powi(2)).sum::<f64>()
            / residuals.len().max(1) as f64)
            .sqrt();
        let determined = n <= 4;
        let error_mm = if determined && !rejected.is_empty() {
            all_rms
        } else {
            (ss / n.max(1) as f64).sqrt()
        };
        let rejected_desc = rejected
            .iter()
            .map(|r| format!("{} {:.1} mm", r.name, r.error_mm))
            .collect::<Vec<_>>()
            .join(", ");
        if determined && !rejected.is_empty() && error_mm > self.cfg.max_error_mm {
            return Err(CalibrationError::Unverifiable {
                error_mm,
                max_error_mm: self.cfg.max_error_mm,
                used: residuals
                    .iter()
                    .filter(|r| r.inlier)
                    .map(|r| r.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                rejected: rejected_desc,
            });
        }
        if error_mm.is_nan() || error_mm > self.cfg.max_error_mm {
            let worst = residuals
                .iter()
                .max_by(|a, b| a.error_mm.total_cmp(&b.error_mm))
                .map(|r| format!("{} {:.1} mm", r.name, r.error_mm))
                .unwrap_or_default();
            return Err(CalibrationError::HighError {
                error_mm,
                max_error_mm: self.cfg.max_error_mm,
                worst,
                seen: seen_desc,
            });
        }
        let image_from_world = world_from_image
            .inverse()
            .ok_or_else(|| CalibrationError::Numeric("singular homography".into()))?;
        let mut check = {
            let inl = |k: &usize| fit.inliers[*k];
            let idx: Vec<usize> = (0..img.len()).filter(inl).collect();
            let (img_in, world_in, site_in): (Vec<Vec2>, Vec<Vec2>, Vec<usize>) = (
                idx.iter().map(|&k| img[k]).collect(),
                idx.iter().map(|&k| world[k]).collect(),
                idx.iter().map(|&k| site[k]).collect(),
            );
            let worst_inlier = residuals
                .iter()
                .filter(|r| r.inlier)
                .map(|r| r.error_mm)
                .fold(0.0, f64::max);
            error::check_floor(
                error::FitPoints {
                    img: &img_in,
                    world: &world_in,
                    site: &site_in,
                    site_names: &site_names,
                },
                &world_from_image,
                self.floor(),
                worst_inlier,
            )
        };
        if let (Some(why), false) = (check.unverified.as_mut(), rejected_desc.is_empty()) {
            let _ = write!(
                why,
                "; RANSAC rejected {rejected_desc} (residual over all markers {all_rms:.2} mm): is the lens distortion in [vision.intrinsics]?"
            );
        }
        let camera = self.intrinsics.as_ref().and_then(|k| {
            let (img_in, world_in): (Vec<Vec2>, Vec<Vec2>) = img
                .iter()
                .zip(&world)
                .zip(&fit.inliers)
                .filter(|(_, &k)| k)
                .map(|((a, b), _)| (*a, *b))
                .unzip();
            let guess = decompose(&image_from_world.0, k);
            guess
                .as_ref()
                .and_then(|g| pose_by_pnp(&img_in, &world_in, k, g))
                .or(guess)
        });
        let warning = (!rejected_desc.is_empty()).then(|| {
            format!(
                "markers rejected by RANSAC as outliers: {rejected_desc}; residual over all markers {all_rms:.2} mm"
            )
        });
        Ok(Calibration {
            world_from_image,
            image_from_world,
            error_mm,
            all_markers_error_mm: all_rms,
            warning,
            markers: residuals,
            check,
            camera,
        })
    }

    /// Where marker `i` of the config is on the floor.
    fn world_of(&self, i: usize) -> Vec2 {
        let m = &self.cfg.markers[i];
        Vec2::new(m.x_m, m.y_m)
    }

    /// Assigns detections of classes shared by several markers.
    fn assign_shared(
        &self,
        unique: &[(usize, Vec2)],
        shared: &[(Vec<usize>, Vec<Vec2>)],
    ) -> Result<Vec<(usize, Vec2)>, CalibrationError> {
        // Otherwise: try every assignment, keep the one with the smallest fit error.
        let mut options: Vec<Vec<Vec<(usize, Vec2)>>> = Vec::new();
        let mut total = 1usize;
        for (idx, seen) in shared {
            let mut opts = Vec::new();
            permutations(idx, seen, &mut opts);
            total = total.saturating_mul(opts.len().max(1));
            options.push(opts);
            if total > 20_000 {
                break;
            }
        }
        if total > 20_000 {
            return self.assign_by_prediction(unique, shared);
        }
        let mut best: Option<(f64, Vec<(usize, Vec2)>)> = None;
        let mut choice = vec![0usize; options.len()];
        loop {
            let mut pairs: Vec<(usize, Vec2)> = unique.to_vec();
            for (k, c) in choice.iter().enumerate() {
                if let Some(o) = options[k].get(*c) {
                    pairs.extend(o.iter().cloned());
                }
            }
            if pairs.len() >= 4 {
                let img: Vec<Vec2> = pairs.iter().map(|(_, p)| *p).collect();
                let world: Vec<Vec2> = pairs.iter().map(|(i, _)| self.world_of(*i)).collect();
                if !is_degenerate(&world) {
                    if let Ok(h) = fit_homography_dlt(&img, &world) {
                        let err: f64 = img
                            .iter()
                            .zip(&world)
                            .map(|(p, w)| {
                                h.apply(*p)
                                    .map(|q| q.distance(*w).powi(2))
                                    .unwrap_or(f64::INFINITY)
                            })
                            .sum();
                        if best.as_ref().is_none_or(|(e, _)| err < *e) {
                            best = Some((err, pairs[unique.len()..].to_vec()));
                        }
                    }
                }
            }
            // Next combination.
            let mut k = 0;
            loop {
                if k == choice.len() {
                    return best
                        .map(|(_, p)| p)
                        .ok_or_else(|| CalibrationError::Ambiguous {
                            class: self.cfg.markers[shared[0].0[0]].class.clone(),
                            seen: "no assignment gives a valid homography".into(),
                        });
                }
                choice[k] += 1;
                if choice[k] < options[k].len().max(1) {
                    break;
                }
                choice[k] = 0;
                k += 1;
            }
        }
    }

    /// Too many assignments to try: predict where shared markers are from the
    /// unique ones (>= 4 needed) and take the nearest detection to each.
    fn assign_by_prediction(
        &self,
        unique: &[(usize, Vec2)],
        shared: &[(Vec<usize>, Vec<Vec2>)],
    ) -> Result<Vec<(usize, Vec2)>, CalibrationError> {
        if unique.len() >= 4 {
            let img: Vec<Vec2> = unique.iter().map(|(_, p)| *p).collect();
            let world: Vec<Vec2> = unique.iter().map(|(i, _)| self.world_of(*i)).collect();
            if !is_degenerate(&world) {
                if let Ok(h) = fit_homography_dlt(&img, &world) {
                    let mut out = Vec::new();
                    for (idx, seen) in shared {
                        let mut taken = vec![false; seen.len()];
                        for &m in idx {
                            let best = seen
                                .iter()
                                .enumerate()
                                .filter(|(k, _)| !taken[*k])
                                .filter_map(|(k, p)| {
                                    h.apply(*p).map(|q| (k, q.distance(self.world_of(m))))
                                })
                                .min_by(|a, b| a.1.total_cmp(&b.1));
                            if let Some((k, d)) = best {
                                // Accept generously; RANSAC judges the fit.
                                if d < 0.05 {
                                    taken[k] = true;
                                    out.push((m, seen[k]));
                                }
                            }
                        }
                    }
                    return Ok(out);
                }
            }
        }
        Err(CalibrationError::Ambiguous {
            class: self.cfg.markers[shared[0].0[0]].class.clone(),
            seen: format!(
                "{} detections; too many to try and fewer than 4 unique markers to predict from",
                shared.iter().map(|(_, s)| s.len()).sum::<usize>()
            ),
        })
    }
}

/// Every injective assignment of detections to markers (as many pairs as both allow).
fn permutations(markers: &[usize], seen: &[Vec2], out: &mut Vec<Vec<(usize, Vec2)>>) {
    if seen.len() <= markers.len() {
        for p in k_permutations(markers.len(), seen.len()) {
            out.push(p.iter().zip(seen).map(|(&m, s)| (markers[m], *s)).collect());
        }
    } else {
        for p in k_permutations(seen.len(), markers.len()) {
            out.push(
                markers
                    .iter()
                    .zip(&p)
                    .map(|(&m, &k)| (m, seen[k]))
                    .collect(),
            );
        }
    }
}

/// All ordered selections of `k` distinct indices out of `n`.
fn k_permutations(n: usize, k: usize) -> Vec<Vec<usize>> {
    fn rec(n: usize, k: usize, cur: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
        if cur.len() == k {
            out.push(cur.clone());
            return;
        }
        for i in 0..n {
            if !cur.contains(&i) {
                cur.push(i);
                rec(n, k, cur, out);
                cur.pop();
            }
        }
    }
    let mut out = Vec::new();
    rec(n, k, &mut Vec::new(), &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::config::{default_classes, CalibrationConfig};
    use crate::vision::tracker::{ClassDetections, Detection, PixelBox};

    fn h_true() -> Matrix3<f64> {
        #[rustfmt::skip]
        let h = Matrix3::new(
            0.0011, 0.00002, -0.7,
            0.00001, -0.00105, 0.38,
            0.00001, 0.00002, 1.0,
        );
        h
    }

    /// Four corners and two inner points of a 0.8 x 0.4 m floor.
    fn six_points() -> Vec<Vec2> {
        [
            (-0.4, 0.2),
            (0.4, 0.2),
            (0.4, -0.2),
            (-0.4, -0.2),
            (0.0, 0.25),
            (0.1, -0.1),
        ]
        .map(|(x, y)| Vec2::new(x, y))
        .to_vec()
    }

    fn img_of(world: Vec2) -> Vec2 {
        Homography(geometry::try_inverse3(&h_true()).unwrap())
            .apply(world)
            .unwrap()
    }

    #[test]
    fn dlt_recovers_a_known_homography_and_matches_opencv() {
        use opencv::core::{Mat, Point2f, Vector};
        use opencv::prelude::*;
        let world = six_points();
        let img: Vec<Vec2> = world.iter().map(|w| img_of(*w)).collect();
        let h = fit_homography_dlt(&img, &world).unwrap();
        for (p, w) in img.iter().zip(&world) {
            assert!(h.apply(*p).unwrap().distance(*w) < 1e-9);
        }
        let src: Vector<Point2f> = img
            .iter()
            .map(|p| Point2f::new(p.x as f32, p.y as f32))
            .collect();
        let dst: Vector<Point2f> = world
            .iter()
            .map(|p| Point2f::new(p.x as f32, p.y as f32))
            .collect();
        let mut mask = Mat::default();
        let cv = opencv::calib3d::find_homography(&src, &dst, &mut mask, 0, 3.0).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let a = *cv.at_2d::<f64>(i, j).unwrap();
                let b = h.0[(i as usize, j as usize)];
                assert!(
                    (a - b).abs() < 1e-5 * (1.0 + b.abs()),
                    "H[{i}][{j}] opencv {a} ours {b}"
                );
            }
        }
    }

    #[test]
    fn ransac_rejects_an_outlier() {
        let mut world = six_points();
        world.push(Vec2::new(-0.2, 0.0));
        let mut img: Vec<Vec2> = world.iter().map(|w| img_of(*w)).collect();
        img[4] = img[4] + Vec2::new(40.0, -25.0);
        let fit = fit_homography_ransac(&img, &world, 0.005).unwrap();
        assert!(!fit.inliers[4]);
        assert_eq!(fit.inliers.iter().filter(|k| **k).count(), 6);
        assert!(fit.dst_from_src.apply(img[0]).unwrap().distance(world[0]) < 1e-6);
    }

    fn dets(points: &[(&str, Vec<Vec2>)]) -> Detections {
        Detections {
            classes: default_classes()
                .iter()
                .map(|c| ClassDetections {
                    name: c.name.clone(),
                    blobs: points
                        .iter()
                        .filter(|(n, _)| *n == c.name)
                        .flat_map(|(_, ps)| ps.iter())
                        .map(|p| Detection {
                            x_px: p.x,
                            y_px: p.y,
                            area_px: 100,
                            bbox: PixelBox {
                                x0: 0,
                                y0: 0,
                                x1: 1,
                                y1: 1,
                            },
                            roundness: 1.0,
                        })
                        .collect(),
                    expected: c.expected_count,
                })
                .collect(),
            full_search: true,
        }
    }

    /// A colour class and the markers of it seen, by name.
    type Seen = (&'static str, &'static [&'static str]);
    const RED: Seen = ("marker_red", &["north_west"]);
    const GREEN: Seen = ("marker_green", &["north_east"]);
    const BLUE: Seen = ("marker_blue", &["south_east"]);
    const PURPLE: Seen = ("marker_purple", &["south_west"]);
    /// The two orange markers given in the "wrong" order: layout decides.
    const ORANGE: Seen = ("marker_orange", &["south", "north"]);
    const SIX: [Seen; 5] = [RED, GREEN, BLUE, PURPLE, ORANGE];

    /// Detections of `markers` where `cfg` puts them, one of them moved by
    /// `moved` pixels.
    fn seen(cfg: &CalibrationConfig, markers: &[Seen], moved: Option<(&str, Vec2)>) -> Detections {
        let points: Vec<(&str, Vec<Vec2>)> = markers
            .iter()
            .map(|(class, names)| {
                let px = names.iter().map(|n| {
                    let off = moved
                        .filter(|(m, _)| m == n)
                        .map_or(Vec2::new(0.0, 0.0), |m| m.1);
                    marker_px(cfg, n) + off
                });
                (*class, px.collect())
            })
            .collect();
        dets(&points)
    }

    fn marker_px(cfg: &CalibrationConfig, name: &str) -> Vec2 {
        let m = cfg.markers.iter().find(|m| m.name == name).unwrap();
        img_of(Vec2::new(m.x_m, m.y_m))
    }

    #[test]
    fn calibrates_from_colours_and_layout() {
        let cfg = CalibrationConfig::default();
        let cal = Calibrator::new(&cfg, None);
        let d = seen(&cfg, &SIX, None);
        let c = cal.calibrate(&d).unwrap();
        assert!(c.error_mm < 1e-3, "{}", c.error_mm);
        assert_eq!(c.markers_used().len(), 6);
        // Only three unique + two shared: brute-force layout matching.
        let d = seen(&cfg, &[RED, GREEN, BLUE, ORANGE], None);
        let c = cal.calibrate(&d).unwrap();
        assert!(c.error_mm < 1e-3, "{}", c.error_mm);
    }

    #[test]
    fn too_few_and_collinear_are_refused_with_names() {
        let cfg = CalibrationConfig::default();
        let cal = Calibrator::new(&cfg, None);
        let d = dets(&[
            ("marker_red", vec![marker_px(&cfg, "north_west")]),
            ("marker_green", vec![marker_px(&cfg, "north_east")]),
        ]);
        let e = cal.calibrate(&d).unwrap_err().to_string();
        assert!(
            e.contains("2 of 6") && e.contains("north_west") && e.contains("south_east"),
            "{e}"
        );
        // Four markers on one line.
        let mut cfg2 = cfg.clone();
        for (k, m) in cfg2.markers.iter_mut().enumerate() {
            m.x_m = -0.3 + 0.1 * k as f64;
            m.y_m = 0.1;
        }
        let cal2 = Calibrator::new(&cfg2, None);
        let d = seen(&cfg2, &[RED, GREEN, BLUE, PURPLE], None);
        let e = cal2.calibrate(&d).unwrap_err();
        assert!(matches!(e, CalibrationError::Degenerate { .. }), "{e}");
        assert!(e.to_string().contains("north_west"), "{e}");
    }

    #[test]
    fn a_misplaced_marker_gives_a_high_error_refusal() {
        // RANSAC accepts everything, so the misplaced marker stays in the fit.
        let cfg = CalibrationConfig {
            ransac_threshold_mm: 1000.0,
            ..CalibrationConfig::default()
        };
        let cal = Calibrator::new(&cfg, None);
        // The purple marker 72 px off where it should be.
        let d = seen(&cfg, &SIX, Some(("south_west", Vec2::new(60.0, 40.0))));
        let e = cal.calibrate(&d).unwrap_err();
        assert!(matches!(e, CalibrationError::HighError { .. }), "{e}");
        assert!(
            e.to_string().contains("mm") && e.to_string().contains("south_west"),
            "{e}"
        );
        // With a sane RANSAC threshold the bad marker is dropped and the fit accepted.
        let cal = Calibrator::new(&CalibrationConfig::default(), None);
        let c = cal.calibrate(&d).unwrap();
        assert!(
            !c.markers_used().contains(&"south_west"),
            "{:?}",
            c.markers_used()
        );
    }
}
