//! What travels on the keys: the pose sample (the `GET /status` pose with the
//! capture time and mission state), the events derived from successive status
//! documents, and the publication rate gate. Status and goal feedback are the
//! HTTP types themselves ([`Status`], [`GoalFeedback`]), serialized as JSON.
//!
//! Pure functions of their inputs and `now`; it must not publish or block.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::Serialize;

use crate::control::{GoalRecord, MissionState};
use crate::status::{PoseView, Status, StatusSnapshot};

/// `brittlestar/<rig>/pose`: one per measured pose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseMsg {
    pub rig: String,
    /// Counts the poses this daemon published since it started.
    pub seq: u64,
    /// When the camera frame this pose was measured in was captured: nanoseconds
    /// since the Unix epoch (the daemon's clock).
    pub stamp_ns: u64,
    /// The frame the pose is in (always the tank's world frame).
    pub frame_id: &'static str,
    pub state: MissionState,
    /// `x_m`, `y_m`, `theta_deg`, `age_ms` (at publication), `quality`: the
    /// `pose` of `GET /status`.
    #[serde(flatten)]
    pub pose: PoseView,
}

/// Nanoseconds since the Unix epoch of the instant `at`, reckoned from a pair
/// of readings of both clocks taken together (`now`, `now_unix`).
pub fn unix_ns_of(at: Instant, now: Instant, now_unix: SystemTime) -> u64 {
    let unix = match now.checked_duration_since(at) {
        Some(ago) => now_unix.checked_sub(ago).unwrap_or(UNIX_EPOCH),
        None => now_unix + at.saturating_duration_since(now),
    };
    let ns = unix
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos();
    u64::try_from(ns).unwrap_or(u64::MAX)
}

/// The pose sample for `snap`, when it holds a pose measured at a time other
/// than `last_at` (a pose already published is not sent again).
pub fn pose_msg(
    rig: &str,
    seq: u64,
    snap: &StatusSnapshot,
    last_at: Option<Instant>,
    now: Instant,
    now_unix: SystemTime,
) -> Option<PoseMsg> {
    let at = snap.pose_at?;
    if last_at == Some(at) {
        return None;
    }
    let status = snap.at(now);
    let pose = status.pose?;
    Some(PoseMsg {
        rig: rig.to_string(),
        seq,
        stamp_ns: unix_ns_of(at, now, now_unix),
        frame_id: "world",
        state: status.state,
        pose,
    })
}

/// `brittlestar/<rig>/events`: what changed between two status documents.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventMsg {
    /// The mission state changed.
    State {
        from: MissionState,
        to: MissionState,
    },
    /// A goal ended (the record `GET /goals` lists).
    GoalEnded { goal: GoalRecord },
    /// The e-stop latched (`true`) or was released (`false`).
    Estop { latched: bool },
}

/// Derives [`EventMsg`]s from successive status documents.
#[derive(Debug, Default)]
pub struct EventTracker {
    last: Option<(MissionState, Option<u64>, bool)>,
}

impl EventTracker {
    /// The events since the previous document (none for the first one: it is the
    /// starting point, which the status key already carries).
    pub fn observe(&mut self, s: &Status) -> Vec<EventMsg> {
        let ended = s.last_goal.as_ref().map(|g| g.id);
        let now = (s.state, ended, s.safety.estop);
        let mut out = Vec::new();
        if let Some((state, last_ended, estop)) = self.last {
            if estop != s.safety.estop {
                out.push(EventMsg::Estop {
                    latched: s.safety.estop,
                });
            }
            if state != s.state {
                out.push(EventMsg::State {
                    from: state,
                    to: s.state,
                });
            }
            if ended != last_ended {
                if let Some(g) = &s.last_goal {
                    out.push(EventMsg::GoalEnded { goal: g.clone() });
                }
            }
        }
        self.last = Some(now);
        out
    }
}

/// At most one publication per period (`None`: never).
#[derive(Debug, Clone)]
pub struct RateGate {
    period: Option<Duration>,
    last: Option<Instant>,
}

impl RateGate {
    /// `hz` per second; 0 (or less) never opens.
    pub fn per_second(hz: f64) -> Self {
        let period = (hz.is_finite() && hz > 0.0).then(|| Duration::from_secs_f64(1.0 / hz));
        Self { period, last: None }
    }

    /// Whether a publication may go out at `now` (and if so, it is counted).
    pub fn due(&mut self, now: Instant) -> bool {
        let Some(period) = self.period else {
            return false;
        };
        match self.last {
            Some(last) if now.saturating_duration_since(last) < period => false,
            _ => {
                self.last = Some(now);
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{GoalOutcome, GoalPlan, GoalSpec};
    use crate::status::TankView;

    pub(crate) fn status(state: MissionState) -> Status {
        Status {
            state,
            pose: Some(PoseView {
                x_m: 0.1,
                y_m: -0.05,
                theta_deg: 30.0,
                age_ms: 0,
                quality: 0.9,
            }),
            ..Status::initial("/dev/ttyACM0", TankView::default())
        }
    }

    fn snapshot(pose_at: Option<Instant>) -> StatusSnapshot {
        StatusSnapshot {
            status: status(MissionState::Seeking),
            pose_at,
            frame_at: pose_at,
            decode_errors: Vec::new(),
            waiting_for: Vec::new(),
            goals: Vec::new(),
        }
    }

    #[test]
    fn a_pose_is_stamped_with_its_capture_time_and_sent_once() {
        let t0 = Instant::now();
        let unix0 = UNIX_EPOCH + Duration::from_secs(1_700_000_000);
        let snap = snapshot(Some(t0));
        let now = t0 + Duration::from_millis(40);
        let m = pose_msg(
            "tank-1",
            7,
            &snap,
            None,
            now,
            unix0 + Duration::from_millis(40),
        )
        .expect("a new pose");
        assert_eq!(m.stamp_ns, 1_700_000_000 * 1_000_000_000);
        assert_eq!(m.pose.age_ms, 40);
        assert_eq!(m.seq, 7);
        let v = serde_json::to_value(&m).unwrap();
        assert_eq!(v["x_m"], 0.1);
        assert_eq!(v["state"], "seeking");
        assert_eq!(v["rig"], "tank-1");
        assert_eq!(v["frame_id"], "world");
        assert!(pose_msg("tank-1", 8, &snap, Some(t0), now, unix0).is_none());
        assert!(pose_msg("tank-1", 8, &snapshot(None), None, now, unix0).is_none());
    }

    #[test]
    fn events_say_what_changed() {
        let mut t = EventTracker::default();
        assert!(t.observe(&status(MissionState::Idle)).is_empty());
        assert!(t.observe(&status(MissionState::Idle)).is_empty());
        let mut s = status(MissionState::Reached);
        s.last_goal = Some(GoalRecord {
            id: 3,
            plan: GoalPlan::Goal {
                goal: GoalSpec::Point { x_m: 0.1, y_m: 0.0 },
            },
            outcome: GoalOutcome::Reached,
            reason: None,
            primitives: 2,
            elapsed_s: 9.0,
            waypoints_reached: 1,
            final_distance_m: Some(0.01),
            tag: None,
        });
        s.safety.estop = true;
        let ev = t.observe(&s);
        assert_eq!(ev.len(), 3, "{ev:?}");
        let v = serde_json::to_value(&ev).unwrap();
        assert_eq!(v[0], serde_json::json!({"kind": "estop", "latched": true}));
        assert_eq!(
            v[1],
            serde_json::json!({"kind": "state", "from": "idle", "to": "reached"})
        );
        assert_eq!(v[2]["kind"], "goal_ended");
        assert_eq!(v[2]["goal"]["id"], 3);
        assert!(t.observe(&s).is_empty());
    }

    #[test]
    fn the_rate_gate_opens_once_per_period() {
        let t0 = Instant::now();
        let mut g = RateGate::per_second(2.0);
        assert!(g.due(t0));
        assert!(!g.due(t0 + Duration::from_millis(499)));
        assert!(g.due(t0 + Duration::from_millis(500)));
        let mut never = RateGate::per_second(0.0);
        assert!(!never.due(t0));
    }
}
