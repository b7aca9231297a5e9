//! The fleet table: every rig heard on `brittlestar/*/pose`, `*/status` and the
//! `*/alive` liveliness tokens, with the time it was last heard, turned into the
//! [`FleetView`] at a given `now` (a rig whose token went away, or that was not
//! heard for `gone_after`, is shown gone).
//!
//! Sans-IO: samples and `now` in, a view out; it must not subscribe to anything.
//! Payloads it cannot read are counted and otherwise ignored (a foreign
//! publisher must not break the table).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use crate::fleet::{FleetPose, FleetView, RigView};

/// Rigs heard at most; past it, new names are ignored (and counted).
pub const MAX_RIGS: usize = 256;

#[derive(Debug, Clone, Default)]
struct Entry {
    heard_at: Option<Instant>,
    alive: bool,
    state: Option<String>,
    pose: Option<FleetPose>,
    link: Option<String>,
    goal_id: Option<u64>,
    distance_m: Option<f64>,
}

/// The table.
#[derive(Debug, Clone)]
pub struct FleetTable {
    this_rig: Option<String>,
    gone_after: Duration,
    rigs: BTreeMap<String, Entry>,
    /// Samples that were not JSON of the expected shape, or over [`MAX_RIGS`].
    pub ignored: u64,
}

impl FleetTable {
    pub fn new(this_rig: Option<String>, gone_after: Duration) -> Self {
        Self {
            this_rig,
            gone_after,
            rigs: BTreeMap::new(),
            ignored: 0,
        }
    }

    fn entry(&mut self, rig: &str) -> Option<&mut Entry> {
        if !self.rigs.contains_key(rig) && self.rigs.len() >= MAX_RIGS {
            self.ignored += 1;
            return None;
        }
        Some(self.rigs.entry(rig.to_string()).or_default())
    }

    /// A sample on `brittlestar/<rig>/pose`.
    pub fn on_pose(&mut self, rig: &str, payload: &[u8], now: Instant) {
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(payload) else {
            self.ignored += 1;
            return;
        };
        let num = |k: &str| v.get(k).and_then(serde_json::Value::as_f64);
        let (Some(x_m), Some(y_m), Some(theta_deg)) = (num("x_m"), num("y_m"), num("theta_deg"))
        else {
            self.ignored += 1;
            return;
        };
        let state = v.get("state").and_then(|s| s.as_str()).map(String::from);
        if let Some(e) = self.entry(rig) {
            e.heard_at = Some(now);
            e.pose = Some(FleetPose {
                x_m,
                y_m,
                theta_deg,
            });
            if state.is_some() {
                e.state = state;
            }
        }
    }

    /// A sample on `brittlestar/<rig>/status` (the `GET /status` document).
    pub fn on_status(&mut self, rig: &str, payload: &[u8], now: Instant) {
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(payload) else {
            self.ignored += 1;
            return;
        };
        let Some(state) = v.get("state").and_then(|s| s.as_str()).map(String::from) else {
            self.ignored += 1;
            return;
        };
        let link = v
            .pointer("/link/state")
            .and_then(|s| s.as_str())
            .map(String::from);
        let goal_id = v.pointer("/goal_feedback/id").and_then(|s| s.as_u64());
        let distance_m = v.get("distance_m").and_then(|s| s.as_f64());
        let pose = v.get("pose").and_then(|p| {
            Some(FleetPose {
                x_m: p.get("x_m")?.as_f64()?,
                y_m: p.get("y_m")?.as_f64()?,
                theta_deg: p.get("theta_deg")?.as_f64()?,
            })
        });
        if let Some(e) = self.entry(rig) {
            e.heard_at = Some(now);
            e.state = Some(state);
            e.link = link;
            e.goal_id = goal_id;
            e.distance_m = distance_m;
            if pose.is_some() {
                e.pose = pose;
            }
        }
    }

    /// The rig's liveliness token appeared (`alive`) or went away.
    pub fn on_alive(&mut self, rig: &str, alive: bool, now: Instant) {
        if let Some(e) = self.entry(rig) {
            e.alive = alive;
            if alive {
                e.heard_at = Some(now);
            }
        }
    }

    /// Whether `rig` counts as live at `now`.
    pub fn live(&self, rig: &str, now: Instant) -> bool {
        self.rigs.get(rig).is_some_and(|e| self.is_live(e, now))
    }

    fn is_live(&self, e: &Entry, now: Instant) -> bool {
        e.alive
            && e.heard_at
                .is_some_and(|at| now.saturating_duration_since(at) < self.gone_after)
    }

    /// The view at `now`, rigs by name.
    pub fn view(&self, now: Instant) -> FleetView {
        FleetView {
            this_rig: self.this_rig.clone(),
            gone_after_ms: u64::try_from(self.gone_after.as_millis()).unwrap_or(u64::MAX),
            rigs: self
                .rigs
                .iter()
                .map(|(rig, e)| RigView {
                    rig: rig.clone(),
                    live: self.is_live(e, now),
                    last_heard_ms: e.heard_at.map_or(u64::MAX, |at| {
                        u64::try_from(now.saturating_duration_since(at).as_millis())
                            .unwrap_or(u64::MAX)
                    }),
                    state: e.state.clone(),
                    pose: e.pose.clone(),
                    link: e.link.clone(),
                    goal_id: e.goal_id,
                    distance_m: e.distance_m,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const POSE: &[u8] = br#"{"rig":"a","seq":1,"stamp_ns":1,"frame_id":"world","state":"seeking","x_m":0.1,"y_m":0.2,"theta_deg":30.0,"age_ms":5,"quality":0.9}"#;
    const STATUS: &[u8] = br#"{"state":"idle","pose":{"x_m":0.3,"y_m":0.1,"theta_deg":5.0},"link":{"state":"up"},"goal_feedback":null,"distance_m":null}"#;

    #[test]
    fn a_rig_is_live_while_heard_and_its_token_is_present() {
        let t0 = Instant::now();
        let mut t = FleetTable::new(Some("me".into()), Duration::from_secs(3));
        t.on_alive("a", true, t0);
        t.on_pose("a", POSE, t0);
        t.on_alive("b", true, t0);
        t.on_status("b", STATUS, t0 + Duration::from_secs(1));
        let v = t.view(t0 + Duration::from_millis(2500));
        assert_eq!(v.this_rig.as_deref(), Some("me"));
        assert_eq!(v.rigs.len(), 2);
        let (a, b) = (&v.rigs[0], &v.rigs[1]);
        assert!(a.live && b.live);
        assert_eq!(
            a.pose,
            Some(FleetPose {
                x_m: 0.1,
                y_m: 0.2,
                theta_deg: 30.0
            })
        );
        assert_eq!(a.state.as_deref(), Some("seeking"));
        assert_eq!(a.last_heard_ms, 2500);
        assert_eq!(
            (b.state.as_deref(), b.link.as_deref()),
            (Some("idle"), Some("up"))
        );
        // Silent for the bound: gone.
        let v = t.view(t0 + Duration::from_secs(3));
        assert!(!v.rigs[0].live && v.rigs[1].live);
        // The token went away: gone at once, though heard just now.
        t.on_pose("b", POSE, t0 + Duration::from_secs(3));
        t.on_alive("b", false, t0 + Duration::from_secs(3));
        assert!(!t.live("b", t0 + Duration::from_secs(3)));
        // Back.
        t.on_alive("b", true, t0 + Duration::from_secs(4));
        assert!(t.live("b", t0 + Duration::from_secs(4)));
    }

    #[test]
    fn a_rig_heard_without_a_token_is_not_live_and_garbage_is_ignored() {
        let t0 = Instant::now();
        let mut t = FleetTable::new(None, Duration::from_secs(3));
        t.on_pose("a", POSE, t0);
        assert!(!t.live("a", t0));
        t.on_pose("a", b"not json", t0);
        t.on_pose("a", br#"{"x_m":1}"#, t0);
        t.on_status("a", br#"{"pose":1}"#, t0);
        assert_eq!(t.ignored, 3);
        assert_eq!(t.view(t0).rigs.len(), 1);
        for i in 0..MAX_RIGS + 5 {
            t.on_alive(&format!("r{i}"), true, t0);
        }
        assert_eq!(t.view(t0).rigs.len(), MAX_RIGS);
    }
}
