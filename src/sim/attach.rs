//! The one boundary between the daemon and the simulator: [`attach`] reads the
//! config and gives the daemon the serial port its link opens and the frame
//! source its vision thread reads. With `[link] port = "sim"` it starts the
//! simulated robot in-process behind a pty ([`SimRobot`], opaque), and with
//! `[vision.capture] source = { kind = "sim" }` the camera renders that robot's
//! scene; otherwise it opens the real port's path and the configured camera.
//!
//! It must not give the daemon any simulator state: a path, frames, the
//! simulator's control port (placing the robot, which answers only where it
//! put it) and (for tests) the fault-injection handle are all that cross it.

use crate::sim::device::{SimDevice, SimError, SimFaults};
use crate::sim::raster::CameraError;
use crate::sim::SimSections;
use crate::vision::capture::{CaptureError, FrameSource};
use crate::vision::config::CaptureSourceConfig;

/// The link port value that starts the simulated robot in-process behind a pty.
pub const SIM_PORT: &str = "sim";

/// Why the daemon's link path or camera could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum AttachError {
    #[error("cannot start the simulated robot")]
    Robot(#[from] SimError),
    #[error("cannot start the simulated robot: the simulator has no pty")]
    NoPty,
    #[error(
        "[vision.capture] source is the in-process simulator's camera, but the simulator is \
         not running: set [link] port = \"sim\", or read a separate `brittlestar sim --frames \
         PATH` with source = {{ kind = \"frame_stream\", path = \"PATH\" }}, or choose a real \
         camera"
    )]
    NoSimulator,
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error(transparent)]
    Capture(#[from] CaptureError),
}

/// The simulated robot running in-process (its own thread, behind a pty). Opaque:
/// the daemon keeps it alive, may hand out its fault handle, and stops it last.
pub struct SimRobot {
    device: SimDevice,
    path: String,
}

impl SimRobot {
    /// The pty the link opens.
    pub fn serial_path(&self) -> &str {
        &self.path
    }

    /// Fault injection (tests): unplug the robot, cover it from the camera.
    pub fn faults(&self) -> SimFaults {
        self.device.faults()
    }

    /// The simulator's control port (`POST /sim/reset`): places the robot.
    pub fn control(&self) -> crate::sim::SimControl {
        self.device.control()
    }

    /// Stops the robot's thread and waits for it (dropping it does the same).
    pub fn shutdown(self) {
        self.device.shutdown();
    }
}

/// What the daemon runs against.
pub struct Attachment {
    /// The serial port the link opens: the simulated robot's pty, or `[link] port`.
    pub port_path: String,
    /// The camera: the simulated one over the in-process robot, or the configured
    /// source.
    pub frames: Box<dyn FrameSource>,
    /// The in-process simulated robot, when `[link] port = "sim"`.
    pub robot: Option<SimRobot>,
}

/// Sets up the daemon's link path and frame source from the config's simulator
/// sections and its `[link] port` (see the module's documentation). On an error
/// nothing is left running.
pub fn attach(config: SimSections<'_>, link_port: &str) -> Result<Attachment, AttachError> {
    let robot = if link_port == SIM_PORT {
        let device = SimDevice::spawn_pty(config.sim, config.tank, config.sim.seed)?;
        let path = device
            .serial_path()
            .map(|p| p.display().to_string())
            .ok_or(AttachError::NoPty)?;
        tracing::info!(pty = %path, "simulated robot started");
        Some(SimRobot { device, path })
    } else {
        None
    };
    let frames: Box<dyn FrameSource> = match &config.vision.capture.source {
        CaptureSourceConfig::Sim => {
            let robot = robot.as_ref().ok_or(AttachError::NoSimulator)?;
            Box::new(crate::sim::source::device_camera(
                config,
                robot.device.snapshots(),
            )?)
        }
        _ => crate::vision::capture::open_configured(&config.vision.capture)?,
    };
    let port_path = match &robot {
        Some(r) => r.path.clone(),
        None => link_port.to_string(),
    };
    Ok(Attachment {
        port_path,
        frames,
        robot,
    })
}
