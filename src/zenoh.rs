//! Several rigs on one Zenoh network (docs/zenoh.md): each daemon publishes its
//! pose, status, events, goal feedback and camera frames under
//! `brittlestar/<rig>/`, answers status queries, and obeys goals and stops that
//! carry its token; every daemon (and `brittlestar fleet`) also hears the others
//! and keeps the fleet table behind `/fleet`.
//!
//! The rules are sans-IO and compiled always: key expressions ([`keys`]),
//! payloads and events ([`payload`]), the pose as ROS 2 CDR ([`cdr`]), whether a command is obeyed ([`command`]),
//! the fleet table with `now` ([`table`]) and the `[zenoh]` section ([`config`]).
//! The async shell over the `zenoh` crate ([`shell`]) exists only with the
//! `zenoh` cargo feature. This module must not decide motion
//! (the mission does, through the [`ControlHandle`]) and takes from the daemon
//! only what HTTP takes: the status and frame watches and the control handle.

pub mod cdr;
pub mod command;
pub mod config;
pub mod keys;
pub mod payload;
#[cfg(feature = "zenoh")]
pub mod shell;
pub mod table;

pub use config::{ZenohConfig, ZenohMode, ZENOH_TOKEN_ENV};

use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use crate::control::ControlHandle;
use crate::fleet::FleetHandle;
use crate::geometry::Rect;
use crate::http::JpegFrame;
use crate::status::StatusSnapshot;

/// What the daemon hands its Zenoh actor: exactly what HTTP gets.
pub struct RigInputs {
    pub status: watch::Receiver<StatusSnapshot>,
    /// The annotated camera view; the vision thread makes it only while someone
    /// wants it, so with `frame_rate_hz > 0` the actor marks `view` at that rate.
    pub frames: watch::Receiver<Option<JpegFrame>>,
    pub view: std::sync::Arc<crate::http::view_demand::ViewDemand>,
    pub control: ControlHandle,
}

/// The actor and the fleet it hears.
pub type Started = (FleetHandle, tokio::task::JoinHandle<()>);

/// Starts the daemon's Zenoh actor when `[zenoh] enabled` (`None` otherwise); it
/// runs until `cancel`. Goals must lie in `tank`.
pub async fn start(
    cfg: &ZenohConfig,
    tank: Rect,
    inputs: RigInputs,
    cancel: CancellationToken,
) -> anyhow::Result<Option<Started>> {
    if !cfg.enabled {
        return Ok(None);
    }
    #[cfg(feature = "zenoh")]
    {
        shell::spawn_rig(cfg, tank, inputs, cancel).await.map(Some)
    }
    #[cfg(not(feature = "zenoh"))]
    {
        let _ = (tank, inputs, cancel);
        anyhow::bail!(NOT_BUILT)
    }
}

/// Joins the network as an observer only (`brittlestar fleet`).
pub async fn observe(cfg: &ZenohConfig, cancel: CancellationToken) -> anyhow::Result<Started> {
    #[cfg(feature = "zenoh")]
    {
        shell::observe(cfg, cancel).await
    }
    #[cfg(not(feature = "zenoh"))]
    {
        let _ = (cfg, cancel);
        anyhow::bail!(NOT_BUILT)
    }
}

#[cfg(not(feature = "zenoh"))]
const NOT_BUILT: &str = "this brittlestar was built without the `zenoh` cargo feature, which \
     `[zenoh] enabled = true` and `brittlestar fleet` need";
