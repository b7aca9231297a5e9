//! The status document from what the pilot knows: [`snapshot`] turns a
//! [`PilotView`] (mission state, link status, the latest vision sample and pose,
//! the last primitive) and `now` into the [`StatusSnapshot`] the pilot publishes,
//! with readiness (`waiting_for`) and the camera's `starting`/`ok`/`lost` state.
//! [`empty_status`] is the document before anything is known.
//!
//! It is a pure function of its inputs and the clock it is given: it must not
//! read channels, publish, or decide anything about motion.

use std::time::{Duration, Instant};

use super::vision_thread::VisionSample;
use crate::geometry::Rect;
use crate::link::{LinkState, LinkStatus};
use crate::pilot::CoreView;
use crate::status::{
    CalibrationView, CameraView, LinkView, PoseView, SafetyView, Status, StatusSnapshot, TankView,
};

/// How long without any frame the camera counts as `starting` rather than `lost`.
const CAMERA_STARTUP: Duration = Duration::from_secs(3);

/// What the pilot knows, borrowed for one snapshot: its core's view and what
/// the actor adds (the link, the supervisor's trips, the latest vision sample).
#[derive(Debug, Clone)]
pub struct PilotView<'a> {
    /// The mission, the goal, the last pose and primitive, as the core has them
    /// (an e-stop latched by the direct path already folded in).
    pub core: CoreView<'a>,
    pub link: &'a LinkStatus,
    /// Host-side safety trips since start (the robot's come from `link`).
    pub safety_trips: u64,
    pub sample: Option<&'a VisionSample>,
    pub port: &'a str,
    pub tank: Rect,
    /// When the pilot started (the camera is `starting` for a while after).
    pub started: Instant,
    /// No frame for longer than this: the camera is `lost`.
    pub camera_timeout: Duration,
}

fn tank_view(tank: Rect) -> TankView {
    TankView {
        min_m: [tank.min.x, tank.min.y],
        max_m: [tank.max.x, tank.max.y],
    }
}

/// The status document before anything is known.
pub fn empty_status(port: &str, tank: Rect) -> Status {
    Status::initial(port, tank_view(tank))
}

/// The snapshot to publish at `now`.
pub fn snapshot(v: &PilotView<'_>, now: Instant) -> StatusSnapshot {
    let link = v.link;
    let sample = v.sample;
    let camera_state = match sample {
        None if now.saturating_duration_since(v.started) < CAMERA_STARTUP => "starting",
        None => "lost",
        Some(s) if now.saturating_duration_since(s.captured_at) > v.camera_timeout => "lost",
        Some(_) => "ok",
    };
    let calibrated = sample.is_some_and(|s| s.image_from_world.is_some());
    let unverified = sample.and_then(|s| s.calibration_unverified.clone());
    let pose = v.core.last_pose.map(|fix| PoseView {
        x_m: fix.pose.position.x,
        y_m: fix.pose.position.y,
        theta_deg: fix.pose.theta_deg(),
        age_ms: 0,
        quality: fix.quality,
    });
    let distance_m = match (v.core.last_pose, v.core.goal_point) {
        (Some(fix), Some(g)) => Some(fix.pose.position.distance(g)),
        _ => None,
    };
    let mut waiting_for = Vec::new();
    if link.state != LinkState::Up {
        waiting_for.push(format!("link ({})", link.state.as_str()));
    }
    if camera_state != "ok" {
        waiting_for.push("camera".into());
    }
    if !calibrated {
        waiting_for.push("calibration".into());
    }
    let status = Status {
        state: v.core.state,
        pose,
        goal: v.core.goal,
        goal_feedback: v.core.feedback.clone(),
        last_goal: v.core.goals.back().cloned(),
        distance_m,
        primitives_run: v.core.primitives_run,
        primitive_running: v.core.primitive_running,
        last_primitive: v.core.last_primitive.cloned(),
        link: LinkView {
            state: link.state.as_str().into(),
            detail: link.detail.clone(),
            port: v.port.to_string(),
            robot_protocol_version: link.robot_version,
            rtt_ms: link.rtt.map(|d| d.as_secs_f64() * 1000.0),
            reconnects: link.counters.reconnects,
            frames_tx: link.counters.frames_tx,
            frames_rx: link.counters.frames_rx,
            frames_dropped: link.counters.decode.dropped(),
            retries: link.counters.retries,
            timeouts: link.counters.timeouts,
            robot_uptime_ms: link.robot_uptime_ms,
        },
        camera: CameraView {
            state: camera_state.into(),
            source: sample.map(|s| s.source.clone()).unwrap_or_default(),
            frames: sample.map(|s| s.frames).unwrap_or(0),
            fps: sample.map(|s| s.fps).unwrap_or(0.0),
            frame_age_ms: None,
        },
        calibration: CalibrationView {
            state: match (calibrated, &unverified) {
                (false, _) => "uncalibrated",
                (true, Some(_)) => "unverified",
                (true, None) => "ok",
            }
            .into(),
            error_m: sample
                .filter(|_| calibrated)
                .and_then(|s| s.calibration_error_mm)
                .map(|mm| mm / 1000.0),
            verified: calibrated && unverified.is_none(),
            unverified_reason: unverified.filter(|_| calibrated),
            markers_seen: sample.map(|s| s.markers_seen).unwrap_or(0),
            image_from_world: sample.and_then(|s| s.image_from_world),
        },
        safety: SafetyView {
            on_mask: link.on.bits(),
            estop: v.core.estop,
            trips: v.safety_trips + link.counters.trips,
        },
        tank: tank_view(v.tank),
    };
    StatusSnapshot {
        status,
        pose_at: v.core.last_pose.map(|fix| fix.at),
        frame_at: sample.map(|s| s.captured_at),
        decode_errors: link.counters.decode.by_kind(),
        waiting_for,
        goals: v.core.goals.iter().cloned().collect(),
    }
}

#[cfg(test)]
mod tests {
    use brittlestar_protocol::Mask;

    use super::*;
    use crate::control::{GoalRecord, GoalSpec, MissionState};
    use crate::geometry::{Pose2, Vec2};
    use crate::link::LinkCounters;
    use crate::pilot::PoseFix;

    fn link(state: LinkState) -> LinkStatus {
        LinkStatus {
            state,
            detail: None,
            port: "sim".into(),
            robot_version: Some(1),
            robot_uptime_ms: Some(5),
            rtt: Some(Duration::from_micros(1500)),
            on: Mask::EMPTY.with(3),
            tripped: Mask::EMPTY,
            limits: None,
            central_link_up: None,
            counters: LinkCounters {
                trips: 2,
                ..LinkCounters::default()
            },
        }
    }

    fn sample(at: Instant, calibrated: bool) -> VisionSample {
        VisionSample {
            seq: 7,
            captured_at: at,
            robot: None,
            robot_detected: false,
            goal: None,
            calibration_error_mm: calibrated.then_some(2.0),
            calibration_unverified: None,
            image_from_world: calibrated.then_some([
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ]),
            markers_seen: 4,
            source: "sim".into(),
            frames: 7,
            fps: 30.0,
        }
    }

    fn tank() -> Rect {
        Rect {
            min: Vec2::new(-0.5, -0.3),
            max: Vec2::new(0.5, 0.3),
        }
    }

    fn view<'a>(l: &'a LinkStatus, s: Option<&'a VisionSample>, t0: Instant) -> PilotView<'a> {
        static NO_GOALS: std::sync::OnceLock<std::collections::VecDeque<GoalRecord>> =
            std::sync::OnceLock::new();
        PilotView {
            core: CoreView {
                feedback: None,
                goals: NO_GOALS.get_or_init(Default::default),
                state: MissionState::Seeking,
                goal: Some(GoalSpec::Point { x_m: 0.3, y_m: 0.0 }),
                goal_point: Some(Vec2::new(0.3, 0.0)),
                estop: false,
                last_pose: Some(PoseFix {
                    pose: Pose2::new(0.0, 0.0, 0.0),
                    quality: 0.9,
                    at: t0,
                }),
                primitives_run: 3,
                last_primitive: None,
                primitive_running: false,
            },
            link: l,
            safety_trips: 1,
            sample: s,
            port: "/dev/ttyACM0",
            tank: tank(),
            started: t0,
            camera_timeout: Duration::from_millis(500),
        }
    }

    #[test]
    fn camera_is_starting_then_lost_without_frames_and_ok_with_fresh_ones() {
        let t0 = Instant::now();
        let down = link(LinkState::Down);
        let snap = snapshot(&view(&down, None, t0), t0 + Duration::from_secs(1));
        assert_eq!(snap.status.camera.state, "starting");
        assert_eq!(
            snap.waiting_for,
            ["link (down)", "camera", "calibration"],
            "{snap:?}"
        );
        let snap = snapshot(&view(&down, None, t0), t0 + Duration::from_secs(4));
        assert_eq!(snap.status.camera.state, "lost");

        let up = link(LinkState::Up);
        let fresh = sample(t0 + Duration::from_secs(4), true);
        let snap = snapshot(
            &view(&up, Some(&fresh), t0),
            t0 + Duration::from_millis(4100),
        );
        assert_eq!(snap.status.camera.state, "ok");
        assert!(snap.waiting_for.is_empty(), "{:?}", snap.waiting_for);
        assert_eq!(snap.frame_at, Some(fresh.captured_at));
        let snap = snapshot(&view(&up, Some(&fresh), t0), t0 + Duration::from_secs(5));
        assert_eq!(
            snap.status.camera.state, "lost",
            "older than camera_timeout"
        );
    }

    #[test]
    fn the_document_carries_link_pose_distance_safety_and_tank() {
        let t0 = Instant::now();
        let up = link(LinkState::Up);
        let s = sample(t0, false);
        let snap = snapshot(&view(&up, Some(&s), t0), t0);
        let st = &snap.status;
        assert_eq!(st.state, MissionState::Seeking);
        assert_eq!(st.link.state, "up");
        assert_eq!(st.link.port, "/dev/ttyACM0");
        assert_eq!(st.link.rtt_ms, Some(1.5));
        assert_eq!(st.distance_m, Some(0.3));
        assert_eq!(st.pose.as_ref().map(|p| p.quality), Some(0.9));
        assert_eq!(st.safety.on_mask, 1 << 3);
        assert_eq!(st.safety.trips, 3, "host trips + robot trips");
        assert_eq!(st.calibration.state, "uncalibrated");
        assert_eq!(st.calibration.markers_seen, 4);
        assert_eq!(st.tank, empty_status("x", tank()).tank);
        assert_eq!(snap.waiting_for, ["calibration"]);
        assert_eq!(snap.pose_at, Some(t0));
    }

    #[test]
    fn a_fit_that_cannot_see_its_error_is_unverified_with_no_figure() {
        let t0 = Instant::now();
        let up = link(LinkState::Up);
        let mut s = sample(t0, true);
        s.calibration_error_mm = None;
        s.calibration_unverified = Some("the fit has 4 points".into());
        let snap = snapshot(&view(&up, Some(&s), t0), t0);
        let c = &snap.status.calibration;
        assert_eq!(c.state, "unverified");
        assert!(!c.verified);
        assert_eq!(c.error_m, None, "never a figure for an unverified fit");
        assert_eq!(c.unverified_reason.as_deref(), Some("the fit has 4 points"));
        assert!(snap.waiting_for.is_empty(), "a fit is in use");
        let s = sample(t0, true);
        let c = snapshot(&view(&up, Some(&s), t0), t0).status.calibration;
        assert_eq!((c.state.as_str(), c.verified), ("ok", true));
        assert_eq!(c.error_m, Some(0.002));
        assert_eq!(c.unverified_reason, None);
    }
}
