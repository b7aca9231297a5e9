//! What the simulated camera can see, as one plain snapshot per rendered frame: the
//! robot's body pose, the shape of each limb, the goal ball and any occluder.
//!
//! The physics (`src/sim/`) fills it; the renderer (`src/sim/camera.rs`) draws it.
//! It must not hold physics state or any reference back into the simulator, so the
//! renderer can never leak ground truth into the daemon by another path.

use crate::geometry::{Pose2, Vec2};

/// Number of limbs on PATRICK.
pub const LIMBS: usize = 5;

/// One limb as the camera sees it: a chain of points from the hub edge to the tip,
/// in the body frame (metres), with each point's height above the floor.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LimbShape {
    /// Centre line from root to tip, in the body frame.
    pub centerline_in_body: Vec<Vec2>,
    /// Height above the floor of each centre-line point (metres).
    pub height_m: Vec<f64>,
    /// Limb half-width (metres), for drawing.
    pub half_width_m: f64,
}

/// An object between the camera and the floor that hides what is under it.
#[derive(Debug, Clone, PartialEq)]
pub enum Occluder {
    /// A disc (a hand, seen from above) at a height above the floor.
    Disc {
        center_in_world: Vec2,
        radius_m: f64,
        height_m: f64,
    },
    /// A straight cable between two floor points, drawn at a height.
    Cable {
        from_in_world: Vec2,
        to_in_world: Vec2,
        half_width_m: f64,
        height_m: f64,
    },
}

/// Everything the renderer needs for one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SceneSnapshot {
    /// Simulated time of the snapshot (seconds since the simulation started).
    pub t_s: f64,
    /// The robot body's pose in the world.
    pub robot_in_world: Pose2,
    /// Hub radius (metres).
    pub hub_radius_m: f64,
    /// The five limbs, in protocol order (limb 0 is the leg along theta + 90 deg).
    pub limbs: Vec<LimbShape>,
    /// The goal ball's centre in the world, if it is in the tank.
    pub goal_in_world: Option<Vec2>,
    /// Things in the way this frame.
    pub occluders: Vec<Occluder>,
}
