//! The tank: the `[tank]` section, the floor rectangle in the world frame, in
//! metres. Goals, the planner's bounds, the simulator and the renderer all read it.
//!
//! It is plain data below every module that uses it; it must not import
//! [`crate::config`] or anything that acts.

use serde::Deserialize;

use crate::geometry::{Rect, Vec2};

/// The tank: the floor rectangle in the world frame, in metres.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct TankConfig {
    /// Floor corners `[x_m, y_m]` (world frame, origin where the floor markers say).
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
}

impl Default for TankConfig {
    fn default() -> Self {
        // A 1.0 m x 0.6 m tank centred on the world origin.
        Self {
            min_m: [-0.5, -0.3],
            max_m: [0.5, 0.3],
        }
    }
}

impl TankConfig {
    /// The section's own rule: finite corners, `max_m` above `min_m` on both axes
    /// (the key within `[tank]` and the message, for `config::section_check`).
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let ok = self.min_m.iter().chain(&self.max_m).all(|v| v.is_finite())
            && self.max_m[0] > self.min_m[0]
            && self.max_m[1] > self.min_m[1];
        if ok {
            Ok(())
        } else {
            Err((
                "max_m",
                "the tank must have finite corners with max_m greater than min_m on both axes"
                    .to_string(),
            ))
        }
    }

    pub fn floor(&self) -> Rect {
        Rect {
            min: Vec2::new(self.min_m[0], self.min_m[1]),
            max: Vec2::new(self.max_m[0], self.max_m[1]),
        }
    }
}
