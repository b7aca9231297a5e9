//! The `[vision]` configuration section: capture source, colour classes (OpenCV HSV
//! convention), tracker tuning, floor markers for calibration, the robot's two dots
//! and the goal marker. Validation runs while deserialising (`try_from`), so a bad
//! section is refused by `Config::load` with the key named.
//!
//! The floor's part (calibration, floor markers and tags, intrinsics) is in
//! [`floor`]. It must not open devices or compute anything beyond validation.

mod floor;
use floor::default_intrinsics;
pub use floor::{
    default_markers, CalibrationConfig, CalibrationMode, FloorMarkerConfig, FloorTagConfig,
    FloorTagsConfig, IntrinsicsConfig, TagDictionary,
};
use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};

/// Most classes one tracker pass handles (bits of the class mask).
pub const MAX_CLASSES: usize = 16;

/// The whole `[vision]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, try_from = "RawVisionConfig")]
pub struct VisionConfig {
    pub capture: CaptureConfig,
    pub classes: Vec<ColorClassConfig>,
    pub tracker: TrackerConfig,
    pub calibration: CalibrationConfig,
    pub robot: RobotMarkersConfig,
    pub goal: GoalMarkerConfig,
    /// Camera intrinsics, for the correction of marker heights above the floor.
    /// Without them, every marker is mapped as if it lay on the floor.
    pub intrinsics: Option<IntrinsicsConfig>,
    /// Fiducial floor tags (ArUco / AprilTag) beside or instead of the coloured
    /// floor markers: each seen tag gives its four corners to the floor fit.
    pub floor_tags: FloorTagsConfig,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVisionConfig {
    #[serde(default)]
    capture: CaptureConfig,
    #[serde(default = "default_classes")]
    classes: Vec<ColorClassConfig>,
    #[serde(default)]
    tracker: TrackerConfig,
    #[serde(default)]
    calibration: CalibrationConfig,
    #[serde(default)]
    robot: RobotMarkersConfig,
    #[serde(default)]
    goal: GoalMarkerConfig,
    #[serde(default = "default_intrinsics")]
    intrinsics: Option<IntrinsicsConfig>,
    #[serde(default)]
    floor_tags: FloorTagsConfig,
}

impl TryFrom<RawVisionConfig> for VisionConfig {
    type Error = String;
    fn try_from(r: RawVisionConfig) -> Result<Self, String> {
        let c = VisionConfig {
            capture: r.capture,
            classes: r.classes,
            tracker: r.tracker,
            calibration: r.calibration,
            robot: r.robot,
            goal: r.goal,
            intrinsics: r.intrinsics,
            floor_tags: r.floor_tags,
        };
        c.validate()?;
        Ok(c)
    }
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            capture: CaptureConfig::default(),
            classes: default_classes(),
            tracker: TrackerConfig::default(),
            calibration: CalibrationConfig::default(),
            robot: RobotMarkersConfig::default(),
            goal: GoalMarkerConfig::default(),
            intrinsics: default_intrinsics(),
            floor_tags: FloorTagsConfig::default(),
        }
    }
}

impl VisionConfig {
    /// The index of a class by name.
    pub fn class_index(&self, name: &str) -> Option<usize> {
        self.classes.iter().position(|c| c.name == name)
    }

    /// The classes something looks for: the floor markers', the robot's dots' and
    /// the goal's (a class outside it is only tracked, never missed).
    pub fn used_classes(&self) -> BTreeSet<&str> {
        self.calibration
            .markers
            .iter()
            .map(|m| m.class.as_str())
            .chain([
                self.robot.center_class.as_str(),
                self.robot.leg0_class.as_str(),
                self.goal.class.as_str(),
            ])
            .collect()
    }

    /// Checks ranges and cross-references; the message names the offending key.
    pub fn validate(&self) -> Result<(), String> {
        self.validate_parts(Parts::ALL)
    }

    /// The `[vision]` table of a file for tracking alone (`brittlestar track`):
    /// like the strict parse, except that a `[vision.robot]`, `[vision.goal]` or
    /// `[vision.calibration]` the table leaves out, and whose defaults name
    /// classes it does not have, is skipped instead of refused. Returns the
    /// config and one sentence per skipped part (empty: nothing skipped). A
    /// skipped calibration has no markers.
    pub fn for_tracking(vision: &toml::Table) -> Result<(Self, Vec<String>), String> {
        let raw: RawVisionConfig = toml::Value::Table(vision.clone())
            .try_into()
            .map_err(|e| format!("[vision]: {e}"))?;
        let mut c = VisionConfig {
            capture: raw.capture,
            classes: raw.classes,
            tracker: raw.tracker,
            calibration: raw.calibration,
            robot: raw.robot,
            goal: raw.goal,
            intrinsics: raw.intrinsics,
            floor_tags: raw.floor_tags,
        };
        let names: BTreeSet<&str> = c.classes.iter().map(|k| k.name.as_str()).collect();
        let given = |k: &str| vision.contains_key(k);
        let robot = given("robot")
            || (names.contains(c.robot.center_class.as_str())
                && names.contains(c.robot.leg0_class.as_str()));
        let goal = given("goal") || names.contains(c.goal.class.as_str());
        let calibration = given("calibration")
            || c.calibration
                .markers
                .iter()
                .all(|m| names.contains(m.class.as_str()));
        let mut skipped = Vec::new();
        if !calibration {
            c.calibration.markers.clear();
            skipped.push(
                "no [vision.calibration] (floor markers): no floor calibration, so no world \
                 coordinates (no robot pose, no goal position)"
                    .to_string(),
            );
        }
        if !robot {
            skipped.push(format!(
                "no [vision.robot] (its default classes `{}` and `{}` are not among the classes): \
                 no robot pose",
                c.robot.center_class, c.robot.leg0_class
            ));
        }
        if !goal {
            skipped.push(format!(
                "no [vision.goal] (its default class `{}` is not among the classes): no goal position",
                c.goal.class
            ));
        }
        c.validate_parts(Parts {
            robot,
            goal,
            calibration,
        })?;
        Ok((c, skipped))
    }

    fn validate_parts(&self, parts: Parts) -> Result<(), String> {
        if self.classes.is_empty() {
            return Err("vision.classes: at least one colour class is needed".into());
        }
        if self.classes.len() > MAX_CLASSES {
            return Err(format!(
                "vision.classes: {} classes given, at most {MAX_CLASSES} are supported",
                self.classes.len()
            ));
        }
        let mut names = BTreeSet::new();
        for (i, c) in self.classes.iter().enumerate() {
            let key = format!("vision.classes[{i}] (`{}`)", c.name);
            if !names.insert(c.name.as_str()) {
                return Err(format!("{key}: duplicate class name"));
            }
            if c.hue_min > 179 || c.hue_max > 179 {
                return Err(format!(
                    "{key}: hue_min/hue_max must be 0..=179 (OpenCV HSV); \
                     a range through red is written hue_min > hue_max, e.g. 170..10"
                ));
            }
            if c.sat_min > c.sat_max || c.val_min > c.val_max {
                return Err(format!(
                    "{key}: sat_min <= sat_max and val_min <= val_max are required"
                ));
            }
            if c.min_area_px == 0 || c.min_area_px > c.max_area_px {
                return Err(format!(
                    "{key}: need 0 < min_area_px <= max_area_px (got {} and {})",
                    c.min_area_px, c.max_area_px
                ));
            }
            if !(0.0..=1.0).contains(&c.min_roundness) {
                return Err(format!("{key}: min_roundness must be within 0..=1"));
            }
        }
        let t = &self.tracker;
        if !(4..=8).contains(&t.lut_bits) {
            return Err("vision.tracker.lut_bits must be 4..=8".into());
        }
        if !(1..=16).contains(&t.grid_step_px) {
            return Err("vision.tracker.grid_step_px must be 1..=16".into());
        }
        let need = |key: &str, name: &str| -> Result<(), String> {
            if names.contains(name) {
                Ok(())
            } else {
                Err(format!(
                    "{key} = \"{name}\" is not one of vision.classes ({})",
                    names.iter().cloned().collect::<Vec<_>>().join(", ")
                ))
            }
        };
        if parts.goal {
            need("vision.goal.class", &self.goal.class)?;
        }
        if parts.robot {
            self.validate_robot(&need)?;
        }
        if parts.calibration {
            self.validate_calibration(&need)?;
        }
        self.floor_tags.validate()?;
        self.validate_intrinsics()
    }

    fn validate_robot(
        &self,
        need: &dyn Fn(&str, &str) -> Result<(), String>,
    ) -> Result<(), String> {
        need("vision.robot.center_class", &self.robot.center_class)?;
        need("vision.robot.leg0_class", &self.robot.leg0_class)?;
        if self.robot.center_class == self.robot.leg0_class {
            return Err("vision.robot: center_class and leg0_class must differ".into());
        }
        let d = [
            self.robot.leg0_offset_m[0] - self.robot.center_offset_m[0],
            self.robot.leg0_offset_m[1] - self.robot.center_offset_m[1],
        ];
        if d[0].hypot(d[1]) < 0.005 {
            return Err(
                "vision.robot: the two dots must be at least 5 mm apart (center_offset_m, leg0_offset_m)"
                    .into(),
            );
        }
        Ok(())
    }

    fn validate_calibration(
        &self,
        need: &dyn Fn(&str, &str) -> Result<(), String>,
    ) -> Result<(), String> {
        let cal = &self.calibration;
        let mut marker_names = BTreeSet::new();
        for (i, m) in cal.markers.iter().enumerate() {
            need(&format!("vision.calibration.markers[{i}].class"), &m.class)?;
            if !marker_names.insert(m.name.as_str()) {
                return Err(format!(
                    "vision.calibration.markers[{i}]: duplicate marker name `{}`",
                    m.name
                ));
            }
            if !(m.x_m.is_finite() && m.y_m.is_finite()) || m.radius_m <= 0.0 {
                return Err(format!(
                    "vision.calibration.markers[{i}] (`{}`): finite x_m, y_m and radius_m > 0 needed",
                    m.name
                ));
            }
        }
        let tags = self.floor_tags.tags.len();
        if cal.markers.len() < 4 && tags < 2 {
            return Err(format!(
                "vision.calibration.markers: {} given (and {tags} vision.floor_tags.tags), at least 4 floor markers or 2 floor tags are needed for a homography",
                cal.markers.len()
            ));
        }
        if cal.max_error_mm <= 0.0 || cal.ransac_threshold_mm <= 0.0 {
            return Err(
                "vision.calibration: max_error_mm and ransac_threshold_mm must be > 0".into(),
            );
        }
        Ok(())
    }

    fn validate_intrinsics(&self) -> Result<(), String> {
        if let Some(k) = &self.intrinsics {
            if !(k.fx_px > 0.0 && k.fy_px > 0.0 && k.cx_px.is_finite() && k.cy_px.is_finite()) {
                return Err("vision.intrinsics: fx_px, fy_px > 0 and finite cx_px, cy_px".into());
            }
            if k.distortion()
                .iter()
                .any(|v| !v.is_finite() || v.abs() > 10.0)
            {
                return Err(
                    "vision.intrinsics: k1, k2, p1, p2, k3 must be finite and within -10..10"
                        .into(),
                );
            }
        }
        Ok(())
    }
}

/// Which parts of the section [`VisionConfig::validate_parts`] checks.
#[derive(Debug, Clone, Copy)]
struct Parts {
    robot: bool,
    goal: bool,
    calibration: bool,
}

impl Parts {
    const ALL: Parts = Parts {
        robot: true,
        goal: true,
        calibration: true,
    };
}

/// Where frames come from (the daemon's choice; `brittlestar track` takes a path).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureConfig {
    pub source: CaptureSourceConfig,
    /// Requested frame size from a device (0 = the device's default).
    #[serde(default)]
    pub width_px: u32,
    #[serde(default)]
    pub height_px: u32,
    /// Requested (devices) or replay (image directories) frame rate.
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// First and largest wait between reconnection attempts of a device.
    #[serde(default = "default_reconnect_min_ms")]
    pub reconnect_min_ms: u64,
    #[serde(default = "default_reconnect_max_ms")]
    pub reconnect_max_ms: u64,
}

impl Default for CaptureConfig {
    fn default() -> Self {
        Self {
            source: CaptureSourceConfig::Sim,
            width_px: 0,
            height_px: 0,
            fps: default_fps(),
            reconnect_min_ms: default_reconnect_min_ms(),
            reconnect_max_ms: default_reconnect_max_ms(),
        }
    }
}

fn default_fps() -> f64 {
    30.0
}
fn default_reconnect_min_ms() -> u64 {
    250
}
fn default_reconnect_max_ms() -> u64 {
    5000
}

/// One capture source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum CaptureSourceConfig {
    /// The simulator's renderer (the `[camera]` section).
    Sim,
    /// A V4L2 device by index (`/dev/video{index}`).
    Device { index: i32 },
    /// A V4L2 device by path, e.g. `/dev/v4l/by-id/...`.
    V4l2 { path: String },
    /// A GStreamer pipeline string ending in `appsink`.
    Gstreamer { pipeline: String },
    /// Replay of a video file.
    File {
        path: String,
        #[serde(default)]
        timing: ReplayTiming,
    },
    /// Replay of a directory of images, in file-name order, at `capture.fps`.
    Images {
        dir: String,
        #[serde(default)]
        timing: ReplayTiming,
    },
    /// Raw frames from a Unix socket (`vision::frame_stream`): the simulator's
    /// camera when the simulator runs as its own process (`brittlestar sim`).
    FrameStream { path: String },
}

/// Replay pace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplayTiming {
    /// Frames are delivered at the times they were recorded.
    #[default]
    Original,
    /// Frames are delivered as fast as the consumer asks.
    Fast,
}

/// One colour class. Hue, saturation and value use OpenCV's 8-bit HSV convention:
/// H 0..=179 (degrees / 2), S and V 0..=255. `hue_min > hue_max` wraps through red.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColorClassConfig {
    pub name: String,
    pub hue_min: u8,
    pub hue_max: u8,
    #[serde(default = "default_sat_min")]
    pub sat_min: u8,
    #[serde(default = "u8_max")]
    pub sat_max: u8,
    #[serde(default = "default_val_min")]
    pub val_min: u8,
    #[serde(default = "u8_max")]
    pub val_max: u8,
    /// Blob area limits (full-resolution pixels).
    #[serde(default = "default_min_area")]
    pub min_area_px: u32,
    #[serde(default = "default_max_area")]
    pub max_area_px: u32,
    /// 0..1: axis ratio times fill ratio of the blob's ellipse; 1 is a perfect disc.
    #[serde(default = "default_min_roundness")]
    pub min_roundness: f64,
    /// How many blobs of this class the scene holds (the largest are kept);
    /// 0 means any number.
    #[serde(default = "default_expected")]
    pub expected_count: usize,
}

fn default_sat_min() -> u8 {
    100
}
fn default_val_min() -> u8 {
    60
}
fn u8_max() -> u8 {
    255
}
fn default_min_area() -> u32 {
    12
}
fn default_max_area() -> u32 {
    20_000
}
fn default_min_roundness() -> f64 {
    0.55
}
fn default_expected() -> usize {
    1
}

impl ColorClassConfig {
    /// A class with default saturation, value, area and shape limits.
    pub fn new(name: &str, hue_min: u8, hue_max: u8, expected_count: usize) -> Self {
        Self {
            name: name.to_string(),
            hue_min,
            hue_max,
            sat_min: default_sat_min(),
            sat_max: 255,
            val_min: default_val_min(),
            val_max: 255,
            min_area_px: default_min_area(),
            max_area_px: default_max_area(),
            min_roundness: default_min_roundness(),
            expected_count,
        }
    }

    /// Whether an OpenCV-convention HSV triple is in this class.
    pub fn contains_hsv(&self, h: u8, s: u8, v: u8) -> bool {
        let hue_ok = if self.hue_min <= self.hue_max {
            h >= self.hue_min && h <= self.hue_max
        } else {
            h >= self.hue_min || h <= self.hue_max
        };
        hue_ok && s >= self.sat_min && s <= self.sat_max && v >= self.val_min && v <= self.val_max
    }
}

/// The eight default classes: six floor markers (two share orange and are told apart
/// by layout), the robot's two dots and the yellow goal ball.
pub fn default_classes() -> Vec<ColorClassConfig> {
    vec![
        ColorClassConfig::new("marker_red", 172, 6, 1),
        ColorClassConfig::new("marker_orange", 10, 20, 2),
        ColorClassConfig::new("goal", 24, 36, 1),
        ColorClassConfig::new("marker_green", 50, 75, 1),
        ColorClassConfig::new("dot_leg0", 82, 98, 1),
        ColorClassConfig::new("marker_blue", 104, 124, 1),
        ColorClassConfig::new("marker_purple", 130, 147, 1),
        ColorClassConfig::new("dot_center", 153, 169, 1),
    ]
}

/// Tracker tuning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// Bits per channel of the BGR -> class lookup table (6: 512 KiB table).
    #[serde(default = "default_lut_bits")]
    pub lut_bits: u32,
    /// The coarse scan reads every k-th pixel of every k-th row. Blobs narrower
    /// than about 1.5 k pixels can be missed by the full-frame search.
    #[serde(default = "default_grid_step")]
    pub grid_step_px: u32,
    /// Margin around the last known blob searched first in the next frame.
    #[serde(default = "default_roi_margin")]
    pub roi_margin_px: u32,
    /// Weight boundary pixels by their estimated coverage for the centroid.
    #[serde(default = "default_true")]
    pub subpixel: bool,
    /// Force a full-frame search every n frames even when all blobs were found in
    /// their regions (0: only as fallback).
    #[serde(default = "default_full_every")]
    pub full_search_every_n_frames: u32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            lut_bits: default_lut_bits(),
            grid_step_px: default_grid_step(),
            roi_margin_px: default_roi_margin(),
            subpixel: true,
            full_search_every_n_frames: default_full_every(),
        }
    }
}

fn default_lut_bits() -> u32 {
    6
}
fn default_grid_step() -> u32 {
    4
}
fn default_roi_margin() -> u32 {
    24
}
fn default_true() -> bool {
    true
}
fn default_full_every() -> u32 {
    30
}

/// The robot's two dots, in the body frame (leg 0 along body +Y, theta + 90 deg).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotMarkersConfig {
    #[serde(default = "default_center_class")]
    pub center_class: String,
    #[serde(default = "default_leg0_class")]
    pub leg0_class: String,
    /// Body-frame position of the centre dot `[x_m, y_m]`.
    #[serde(default)]
    pub center_offset_m: [f64; 2],
    /// Body-frame position of the dot towards leg 0.
    #[serde(default = "default_leg0_offset")]
    pub leg0_offset_m: [f64; 2],
    /// Height of the dots above the floor (top of the hub).
    #[serde(default = "default_dot_height")]
    pub dot_height_m: f64,
    /// Dot radius (used by the simulator's renderer).
    #[serde(default = "default_dot_radius")]
    pub dot_radius_m: f64,
    /// A pair whose distance differs from the configured one by more than this is
    /// not the robot.
    #[serde(default = "default_pair_tolerance")]
    pub pair_tolerance_m: f64,
    /// How long a pose may be predicted from the last motion before it is lost.
    #[serde(default = "default_predict_for")]
    pub predict_for_s: f64,
}

impl Default for RobotMarkersConfig {
    fn default() -> Self {
        Self {
            center_class: default_center_class(),
            leg0_class: default_leg0_class(),
            center_offset_m: [0.0, 0.0],
            leg0_offset_m: default_leg0_offset(),
            dot_height_m: default_dot_height(),
            dot_radius_m: default_dot_radius(),
            pair_tolerance_m: default_pair_tolerance(),
            predict_for_s: default_predict_for(),
        }
    }
}

fn default_center_class() -> String {
    "dot_center".into()
}
fn default_leg0_class() -> String {
    "dot_leg0".into()
}
fn default_leg0_offset() -> [f64; 2] {
    [0.0, 0.025]
}
fn default_dot_height() -> f64 {
    0.02
}
fn default_dot_radius() -> f64 {
    0.008
}
fn default_pair_tolerance() -> f64 {
    0.008
}
fn default_predict_for() -> f64 {
    0.5
}

/// The goal marker (the yellow ball).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalMarkerConfig {
    #[serde(default = "default_goal_class")]
    pub class: String,
    /// Height of the ball's centre above the floor.
    #[serde(default = "default_goal_height")]
    pub height_m: f64,
    /// Ball radius (used by the simulator's renderer).
    #[serde(default = "default_goal_radius")]
    pub radius_m: f64,
    #[serde(default = "default_predict_for")]
    pub predict_for_s: f64,
}

impl Default for GoalMarkerConfig {
    fn default() -> Self {
        Self {
            class: default_goal_class(),
            height_m: default_goal_height(),
            radius_m: default_goal_radius(),
            predict_for_s: default_predict_for(),
        }
    }
}

fn default_goal_class() -> String {
    "goal".into()
}
fn default_goal_height() -> f64 {
    0.02
}
fn default_goal_radius() -> f64 {
    0.02
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate() {
        VisionConfig::default().validate().unwrap();
    }

    #[test]
    fn hue_wraps_through_red() {
        let c = ColorClassConfig::new("red", 170, 10, 1);
        assert!(c.contains_hsv(175, 200, 200));
        assert!(c.contains_hsv(3, 200, 200));
        assert!(!c.contains_hsv(90, 200, 200));
        assert!(!c.contains_hsv(3, 20, 200), "low saturation is not red");
    }

    #[test]
    fn unknown_class_reference_is_named() {
        let mut c = VisionConfig::default();
        c.goal.class = "banana".into();
        let e = c.validate().unwrap_err();
        assert!(
            e.contains("vision.goal.class") && e.contains("banana"),
            "{e}"
        );
    }

    #[test]
    fn bad_hue_is_refused() {
        let text = "[[classes]]\nname = \"x\"\nhue_min = 200\nhue_max = 10\n";
        let r: Result<VisionConfig, _> = toml::from_str(text);
        let e = r.unwrap_err().to_string();
        assert!(e.contains("hue_min"), "{e}");
    }

    #[test]
    fn the_tag_dictionary_is_spelled_as_calibrate_camera_spells_it_and_the_old_spelling_still_parses(
    ) {
        for (spelling, want) in [
            ("apriltag_36h11", TagDictionary::Apriltag36h11),
            ("apriltag36h11", TagDictionary::Apriltag36h11),
            ("aruco4x4_50", TagDictionary::Aruco4x4_50),
            ("aruco6x6_250", TagDictionary::Aruco6x6_250),
        ] {
            let text = format!("dictionary = \"{spelling}\"\n");
            let t: FloorTagsConfig =
                toml::from_str(&text).unwrap_or_else(|e| panic!("{spelling}: {e}"));
            assert_eq!(t.dictionary, want, "{spelling}");
        }
        // Written out (and named in messages) one way.
        let text = toml::to_string(&FloorTagsConfig::default()).unwrap();
        assert!(text.contains("\"apriltag_36h11\""), "{text}");
        assert_eq!(TagDictionary::Apriltag36h11.name(), "apriltag_36h11");
    }
}
