//! The key expressions: `brittlestar/<rig>/<leaf>` for every rig, the wildcards a
//! fleet observer subscribes to, and reading `<rig>` back out of a key.
//!
//! It owns the names only (docs/zenoh.md lists them); it must not know payloads.

/// The first chunk of every key.
pub const PREFIX: &str = "brittlestar";

/// Leaves a rig publishes or serves.
pub const POSE: &str = "pose";
pub const STATUS: &str = "status";
pub const EVENTS: &str = "events";
pub const FEEDBACK: &str = "goal/feedback";
pub const FRAME: &str = "frame";
/// The pose as `geometry_msgs/msg/PoseStamped` in CDR (for ROS 2's Zenoh bridge).
pub const ROS_POSE: &str = "ros/pose";
/// The rig's liveliness token (present while its daemon runs).
pub const ALIVE: &str = "alive";
/// Leaves a rig subscribes to, and where it answers them.
pub const GOAL: &str = "goal";
pub const GOAL_REPLY: &str = "goal/reply";
pub const STOP: &str = "stop";
pub const STOP_REPLY: &str = "stop/reply";

/// `brittlestar/<rig>/<leaf>`.
pub fn key(rig: &str, leaf: &str) -> String {
    format!("{PREFIX}/{rig}/{leaf}")
}

/// `brittlestar/*/<leaf>`: that leaf of every rig.
pub fn every_rig(leaf: &str) -> String {
    format!("{PREFIX}/*/{leaf}")
}

/// The `<rig>` of `brittlestar/<rig>/<leaf>`, when `key` is exactly that.
pub fn rig_of<'a>(key: &'a str, leaf: &str) -> Option<&'a str> {
    let rest = key.strip_prefix(PREFIX)?.strip_prefix('/')?;
    let rig = rest.strip_suffix(leaf)?.strip_suffix('/')?;
    (!rig.is_empty() && !rig.contains('/')).then_some(rig)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_and_foreign_keys_do_not_match() {
        assert_eq!(key("tank-1", POSE), "brittlestar/tank-1/pose");
        assert_eq!(key("tank-1", GOAL_REPLY), "brittlestar/tank-1/goal/reply");
        assert_eq!(every_rig(ALIVE), "brittlestar/*/alive");
        assert_eq!(rig_of("brittlestar/tank-1/pose", POSE), Some("tank-1"));
        assert_eq!(
            rig_of("brittlestar/tank-1/goal/reply", GOAL_REPLY),
            Some("tank-1")
        );
        assert_eq!(rig_of("brittlestar/tank-1/goal/reply", GOAL), None);
        assert_eq!(rig_of("brittlestar/a/b/pose", POSE), None);
        assert_eq!(rig_of("brittlestar//pose", POSE), None);
        assert_eq!(rig_of("other/tank-1/pose", POSE), None);
        assert_eq!(rig_of("brittlestarx/tank-1/pose", POSE), None);
    }
}
