//! The status the daemon publishes: the `GET /status` document and its views of
//! the link, camera, calibration and safety ([`Status`]), and the snapshot the
//! mission actor sends on its watch ([`StatusSnapshot`]) for `/status`, `/events`,
//! `/metrics` and `/readyz`.
//!
//! It is the contract between the pilot, which builds these values, and HTTP (and
//! the page), which serve them: both import this module, neither imports the other.
//! It holds plain data; it must not decide anything, serve anything, or import the
//! daemon or HTTP.

use std::time::Instant;

use serde::Serialize;
use utoipa::ToSchema;

use crate::control::{GoalFeedback, GoalRecord, GoalSpec, MissionState};

/// `GET /status`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Status {
    pub state: MissionState,
    /// The robot's latest measured pose, or `null` when it was never seen.
    pub pose: Option<PoseView>,
    /// The active point: the goal, or the active waypoint of a mission.
    pub goal: Option<GoalSpec>,
    /// The active goal's id, plan, progress and (once ended) result; `null`
    /// without a goal. The same document as `GET /goal`.
    pub goal_feedback: Option<GoalFeedback>,
    /// The result of the goal that ended last (kept after it is cleared).
    pub last_goal: Option<GoalRecord>,
    /// Distance from the robot to the goal, metres.
    pub distance_m: Option<f64>,
    /// Primitives executed since the daemon started.
    pub primitives_run: u64,
    /// A primitive is being played right now, or wound down after a cancel,
    /// a new goal or a hold (its closing all-off not yet acknowledged): `state`
    /// may already say `idle` while this is still `true`.
    pub primitive_running: bool,
    pub last_primitive: Option<PrimitiveRun>,
    pub link: LinkView,
    pub camera: CameraView,
    pub calibration: CalibrationView,
    pub safety: SafetyView,
    /// The tank floor (world frame): goals must lie inside it.
    pub tank: TankView,
}

/// The tank floor's corners in the world frame, metres.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema, Default)]
pub struct TankView {
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
}

/// The robot's pose in the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct PoseView {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_deg: f64,
    /// How old the measurement is, milliseconds (at the time of the response).
    pub age_ms: u64,
    /// Tracker confidence in `[0, 1]`.
    pub quality: f64,
}

/// The last primitive that ran.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct PrimitiveRun {
    pub name: String,
    /// Predicted displacement `[dx, dy]` in the world frame, metres.
    pub predicted_m: [f64; 2],
    /// Measured displacement, metres (`null` until the pose after it is known).
    pub measured_m: Option<[f64; 2]>,
    /// How it ended.
    pub outcome: PrimitiveOutcome,
    /// The fault's reason (`faulted`: `estop`, `stale_pose`, `link_lost`,
    /// `shutdown`) or the link's error (`link_failed`); `null` otherwise.
    pub outcome_detail: Option<String>,
    /// From its launch to its closing all-off, seconds (the settle tail after it
    /// is not included).
    pub duration_s: f64,
}

/// How a primitive's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PrimitiveOutcome {
    /// Played to the end.
    Completed,
    /// Stopped on request (a new goal, a cancel, a hold).
    Cancelled,
    /// Stopped by the safety supervisor (`outcome_detail` says why).
    Faulted,
    /// The link failed under it (`outcome_detail` says how).
    LinkFailed,
    /// The springs it needs would not cool in time; it never started.
    NotCooled,
}

impl PrimitiveOutcome {
    pub fn as_str(self) -> &'static str {
        match self {
            PrimitiveOutcome::Completed => "completed",
            PrimitiveOutcome::Cancelled => "cancelled",
            PrimitiveOutcome::Faulted => "faulted",
            PrimitiveOutcome::LinkFailed => "link_failed",
            PrimitiveOutcome::NotCooled => "not_cooled",
        }
    }
}

/// The serial link to the robot.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema, Default)]
pub struct LinkView {
    /// `connecting`, `handshaking`, `up`, `down` or `version_mismatch`.
    pub state: String,
    /// Why it is not up, when it is not.
    pub detail: Option<String>,
    /// The port the daemon opens.
    pub port: String,
    pub robot_protocol_version: Option<u16>,
    /// Latest round-trip time of an acknowledged frame, milliseconds.
    pub rtt_ms: Option<f64>,
    pub reconnects: u64,
    pub frames_tx: u64,
    pub frames_rx: u64,
    /// Frames dropped by the decoder (corrupt, truncated, unknown, ...).
    pub frames_dropped: u64,
    pub retries: u64,
    pub timeouts: u64,
    pub robot_uptime_ms: Option<u32>,
}

/// The camera.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema, Default)]
pub struct CameraView {
    /// `starting`, `ok` or `lost`.
    pub state: String,
    pub source: String,
    pub frames: u64,
    /// Frames per second over the last second or so.
    pub fps: f64,
    /// Age of the latest frame, milliseconds.
    pub frame_age_ms: Option<u64>,
}

/// The floor homography.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema, Default)]
pub struct CalibrationView {
    /// `uncalibrated`, `ok` (a fit that can see its own error) or `unverified`
    /// (a fit in use that cannot: as many points as unknowns, fewer than 3
    /// discs or tags, or markers bunched on part of the floor; see
    /// `unverified_reason`).
    pub state: String,
    /// Upper estimate of the world error anywhere on the tank floor, metres
    /// (from leave-one-out refits); `null` when uncalibrated or unverified,
    /// never a 0 from a fit that passes exactly through its points.
    pub error_m: Option<f64>,
    /// Whether the fit in use can see its own error (`false` when uncalibrated).
    pub verified: bool,
    /// Why the fit in use cannot see its own error; `null` otherwise.
    pub unverified_reason: Option<String>,
    pub markers_seen: u32,
    /// The floor homography, pixels from world metres (row-major 3x3:
    /// `point_in_image ~ image_from_world * [x_m, y_m, 1]`), when calibrated.
    pub image_from_world: Option<[[f64; 3]; 3]>,
}

/// The safety supervisor.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema, Default)]
pub struct SafetyView {
    /// The 20-bit mask of SMAs the robot reports on (bit i = SMA i).
    pub on_mask: u32,
    pub estop: bool,
    /// Safety trips (host and robot side) since start.
    pub trips: u64,
}

/// What the mission actor publishes for `GET /status`, `/readyz` and `/metrics`.
#[derive(Debug, Clone)]
pub struct StatusSnapshot {
    /// The status document; `pose.age_ms` and `camera.frame_age_ms` are filled from
    /// the instants below at response time.
    pub status: Status,
    pub pose_at: Option<Instant>,
    pub frame_at: Option<Instant>,
    /// Decoder drops by kind, for the metrics.
    pub decode_errors: Vec<(&'static str, u64)>,
    /// What readiness still waits for (empty: ready).
    pub waiting_for: Vec<String>,
    /// The results of the last goals, oldest first (`GET /goals`).
    pub goals: Vec<GoalRecord>,
}

impl Status {
    /// The document before anything is known: idle, the link connecting on
    /// `port`, the camera starting, the floor uncalibrated.
    pub fn initial(port: &str, tank: TankView) -> Status {
        Status {
            state: MissionState::Idle,
            pose: None,
            goal: None,
            goal_feedback: None,
            last_goal: None,
            distance_m: None,
            primitives_run: 0,
            primitive_running: false,
            last_primitive: None,
            link: LinkView {
                state: "connecting".into(),
                port: port.to_string(),
                ..LinkView::default()
            },
            camera: CameraView {
                state: "starting".into(),
                ..CameraView::default()
            },
            calibration: CalibrationView {
                state: "uncalibrated".into(),
                ..CalibrationView::default()
            },
            safety: SafetyView::default(),
            tank,
        }
    }
}

impl StatusSnapshot {
    /// The document as served now.
    pub fn at(&self, now: Instant) -> Status {
        let mut s = self.status.clone();
        if let (Some(p), Some(at)) = (s.pose.as_mut(), self.pose_at) {
            p.age_ms = ms_since(now, at);
        }
        if let Some(at) = self.frame_at {
            s.camera.frame_age_ms = Some(ms_since(now, at));
        }
        s
    }
}

fn ms_since(now: Instant, then: Instant) -> u64 {
    u64::try_from(now.saturating_duration_since(then).as_millis()).unwrap_or(u64::MAX)
}
