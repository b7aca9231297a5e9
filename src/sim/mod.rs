//! The simulator that stands in for PATRICK, its tank and the camera: physics of the
//! SMA-driven limbs and body, the simulated device speaking the wire protocol through
//! the real onboard logic, and a renderer of camera frames.
//!
//! It must not offer the daemon any path to its state other than the byte stream
//! (link) and rendered frames (camera).

pub mod camera;
pub mod scene;
