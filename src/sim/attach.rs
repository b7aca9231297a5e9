//! The one boundary between the daemon and the simulator: [`attach`] reads the
//! config and gives the daemon the serial port its link opens and the frame
//! source its vision thread reads. With `[link] port = "sim"` it starts the
//! simulated robot in-process behind a pty ([`SimRobot`], opaque), and with
//! `[vision.capture] source = { kind = "sim" }` the camera renders that robot's
//! scene; otherwise it opens the real port's path and the configured camera.
//!
//! It must not give the daemon any simulator state: a path, frames, and (for
//! tests) the fault-injection handle are all that cross it.

use crate::config::Config;
use crate::sim::device::{SimDevice, SimError, SimFaults};
use crate::sim::raster::CameraError;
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

/// Sets up the daemon's link path and frame source from the config (see the
/// module's documentation). On an error nothing is left running.
pub fn attach(config: &Config) -> Result<Attachment, AttachError> {
    let robot = if config.link.port == SIM_PORT {
        let device = SimDevice::spawn_pty(&config.sim, &config.tank, config.sim.seed)?;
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
        None => config.link.port.clone(),
    };
    Ok(Attachment {
        port_path,
        frames,
        robot,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::prelude::*;
    use std::path::Path;

    fn config(port: &str) -> Config {
        let mut c = Config::load(Path::new("config/sim.toml")).expect("config/sim.toml loads");
        c.link.port = port.into();
        c.camera.width_px = 160;
        c.camera.height_px = 120;
        c.camera.fx_px = 130.0;
        c.camera.fy_px = 130.0;
        c.camera.fps = 0.0;
        c
    }

    #[test]
    fn sim_port_starts_the_robot_behind_a_pty_and_renders_its_scene() {
        let a = attach(&config(SIM_PORT)).unwrap();
        let robot = a.robot.as_ref().expect("the in-process robot");
        assert_eq!(a.port_path, robot.serial_path());
        assert!(Path::new(&a.port_path).exists(), "{}", a.port_path);
        let mut frames = a.frames;
        let f = frames.next_frame().unwrap();
        assert_eq!((f.image.cols(), f.image.rows()), (160, 120));
        assert!(frames.describe().contains("simulated camera 160x120"));
        if let Some(r) = a.robot {
            r.shutdown();
        }
    }

    #[test]
    fn the_simulated_camera_without_the_simulated_robot_is_refused() {
        let e = match attach(&config("/dev/ttyACM-absent")) {
            Err(e) => e,
            Ok(_) => panic!("a sim camera without the sim robot was accepted"),
        };
        assert!(matches!(e, AttachError::NoSimulator), "{e}");
        assert!(e.to_string().contains("[link] port = \"sim\""), "{e}");
    }

    #[test]
    fn a_real_port_and_camera_are_passed_through() {
        let dir = std::env::temp_dir().join(format!("bs-attach-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let img = opencv::core::Mat::new_rows_cols_with_default(
            48,
            64,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(90.0),
        )
        .unwrap();
        let file = dir.join("0001.png");
        assert!(opencv::imgcodecs::imwrite(
            file.to_str().unwrap(),
            &img,
            &opencv::core::Vector::new()
        )
        .unwrap());
        let mut c = config("/dev/ttyACM-absent");
        c.vision.capture.source = CaptureSourceConfig::Images {
            dir: dir.display().to_string(),
            timing: Default::default(),
        };
        let a = attach(&c).unwrap();
        assert_eq!(a.port_path, "/dev/ttyACM-absent");
        assert!(a.robot.is_none());
        let mut frames = a.frames;
        let f = frames.next_frame().unwrap();
        assert_eq!((f.image.cols(), f.image.rows()), (64, 48));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
