//! The floor's part of `[vision]`: how and how often the floor is calibrated
//! (`[vision.calibration]`), the coloured floor markers and the fiducial tags at
//! their world positions (`[[vision.floor_markers]]`, `[vision.floor_tags]`), and the
//! camera's intrinsics and lens (`[vision.intrinsics]`). Checked while deserialising,
//! like the rest of the section; it must not fit or detect anything.

use super::*;

/// When the pipeline refits the homography.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CalibrationMode {
    /// Refit every `refit_interval_ms` of frame time on a frame that shows enough
    /// markers (every frame with 0); keep the last good fit otherwise.
    #[default]
    Continuous,
    /// Fit once, keep it until `VisionPipeline::recalibrate`.
    Once,
}

/// Floor markers and acceptance limits of the world-from-image homography.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    #[serde(default = "default_markers")]
    pub markers: Vec<FloorMarkerConfig>,
    /// A fit whose RMS reprojection error (world) exceeds this is refused.
    #[serde(default = "default_max_error_mm")]
    pub max_error_mm: f64,
    /// RANSAC inlier distance in the world.
    #[serde(default = "default_ransac_mm")]
    pub ransac_threshold_mm: f64,
    #[serde(default)]
    pub mode: CalibrationMode,
    /// `continuous`: at most one refit per this much frame time (ms; 0, the
    /// default: every frame). A fixed camera over a fixed floor gains little from
    /// a refit per frame, and the fit (RANSAC, the tag search) is the dearest part
    /// of one; but with an interval the fit in use on a recorded frame came from an
    /// unrecorded one, so `replay` is no longer bit-exact (docs/camera.md).
    #[serde(default = "default_refit_interval_ms")]
    pub refit_interval_ms: u64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            markers: default_markers(),
            max_error_mm: default_max_error_mm(),
            ransac_threshold_mm: default_ransac_mm(),
            mode: CalibrationMode::default(),
            refit_interval_ms: default_refit_interval_ms(),
        }
    }
}

pub(super) fn default_refit_interval_ms() -> u64 {
    0
}

pub(super) fn default_max_error_mm() -> f64 {
    3.0
}

pub(super) fn default_ransac_mm() -> f64 {
    6.0
}

/// One floor marker: a coloured disc at a measured world position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FloorMarkerConfig {
    pub name: String,
    pub class: String,
    pub x_m: f64,
    pub y_m: f64,
    #[serde(default = "default_marker_radius")]
    pub radius_m: f64,
}

pub(super) fn default_marker_radius() -> f64 {
    0.015
}

pub(super) fn marker(name: &str, class: &str, x_m: f64, y_m: f64) -> FloorMarkerConfig {
    FloorMarkerConfig {
        name: name.into(),
        class: class.into(),
        x_m,
        y_m,
        radius_m: default_marker_radius(),
    }
}

/// Six markers inside the default 1.0 m x 0.6 m tank.
pub fn default_markers() -> Vec<FloorMarkerConfig> {
    vec![
        marker("north_west", "marker_red", -0.42, 0.22),
        marker("north_east", "marker_green", 0.42, 0.22),
        marker("south_east", "marker_blue", 0.42, -0.22),
        marker("south_west", "marker_purple", -0.42, -0.22),
        marker("north", "marker_orange", 0.0, 0.25),
        marker("south", "marker_orange", 0.0, -0.25),
    ]
}

/// The `[vision.floor_tags]` table: a dictionary and the tags laid on the floor.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FloorTagsConfig {
    #[serde(default)]
    pub dictionary: TagDictionary,
    /// `[[vision.floor_tags.tags]]`, each at a measured world position.
    #[serde(default)]
    pub tags: Vec<FloorTagConfig>,
}

impl FloorTagsConfig {
    pub(super) fn validate(&self) -> Result<(), String> {
        let mut ids = BTreeSet::new();
        let n = self.dictionary.size();
        for (i, t) in self.tags.iter().enumerate() {
            let key = format!("vision.floor_tags.tags[{i}] (id {})", t.id);
            if t.id >= n {
                return Err(format!(
                    "{key}: id must be below {n}, the size of the {} dictionary",
                    self.dictionary.name()
                ));
            }
            if !ids.insert(t.id) {
                return Err(format!("{key}: duplicate tag id"));
            }
            if !(t.x_m.is_finite() && t.y_m.is_finite() && t.rotation_deg.is_finite()) {
                return Err(format!("{key}: x_m, y_m and rotation_deg must be finite"));
            }
            if !(t.size_m > 0.0 && t.size_m <= 1.0) {
                return Err(format!(
                    "{key}: size_m (the black square's side) must be within 0..=1 m"
                ));
            }
        }
        Ok(())
    }
}

/// OpenCV's predefined tag dictionaries this build offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TagDictionary {
    /// AprilTag 36h11 (587 tags, 6x6 bits): robust, the common choice. Spelled
    /// `apriltag_36h11` (as `calibrate-camera` and the docs spell it);
    /// `apriltag36h11`, the spelling of earlier configs, is still accepted.
    #[default]
    #[serde(rename = "apriltag_36h11", alias = "apriltag36h11")]
    Apriltag36h11,
    /// ArUco 4x4 with 50 tags: large cells, for small or far tags.
    Aruco4x4_50,
    /// ArUco 6x6 with 250 tags.
    Aruco6x6_250,
}

impl TagDictionary {
    /// Number of tags (valid ids are `0..size`).
    pub fn size(self) -> u32 {
        match self {
            TagDictionary::Apriltag36h11 => 587,
            TagDictionary::Aruco4x4_50 => 50,
            TagDictionary::Aruco6x6_250 => 250,
        }
    }

    /// Inner bits per side (the black border adds one cell each side).
    pub fn bits(self) -> u32 {
        match self {
            TagDictionary::Apriltag36h11 | TagDictionary::Aruco6x6_250 => 6,
            TagDictionary::Aruco4x4_50 => 4,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            TagDictionary::Apriltag36h11 => "apriltag_36h11",
            TagDictionary::Aruco4x4_50 => "aruco4x4_50",
            TagDictionary::Aruco6x6_250 => "aruco6x6_250",
        }
    }
}

/// One printed tag on the floor. `size_m` is the side of its black square (the
/// code with its one-cell black border; print it on white with a white margin of
/// at least one cell). At `rotation_deg = 0` the tag's top edge (as printed) faces
/// world +Y; the rotation is counter-clockwise seen from above.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FloorTagConfig {
    pub id: u32,
    pub x_m: f64,
    pub y_m: f64,
    pub size_m: f64,
    #[serde(default)]
    pub rotation_deg: f64,
}

impl FloorTagConfig {
    /// World positions of the tag's corners in OpenCV's detection order: the
    /// printed tag's top-left, top-right, bottom-right, bottom-left.
    pub fn corners_in_world(&self) -> [(f64, f64); 4] {
        let h = self.size_m / 2.0;
        let (s, c) = self.rotation_deg.to_radians().sin_cos();
        [(-h, h), (h, h), (h, -h), (-h, -h)]
            .map(|(x, y)| (self.x_m + c * x - s * y, self.y_m + s * x + c * y))
    }
}

/// Pinhole intrinsics in pixels and the lens distortion, in OpenCV's model
/// (radial `k1, k2, k3`, tangential `p1, p2`; all 0: an ideal pinhole).
/// `brittlestar calibrate-camera` writes this section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsConfig {
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

impl IntrinsicsConfig {
    /// A pinhole without distortion.
    pub fn pinhole(fx_px: f64, fy_px: f64, cx_px: f64, cy_px: f64) -> Self {
        Self {
            fx_px,
            fy_px,
            cx_px,
            cy_px,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        }
    }

    /// OpenCV's order: `[k1, k2, p1, p2, k3]`.
    pub fn distortion(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    pub fn has_distortion(&self) -> bool {
        self.distortion().iter().any(|v| *v != 0.0)
    }
}

/// The intrinsics of the default simulated camera (1280x720, f = 1000 px).
pub(super) fn default_intrinsics() -> Option<IntrinsicsConfig> {
    Some(IntrinsicsConfig::pinhole(1000.0, 1000.0, 639.5, 359.5))
}
