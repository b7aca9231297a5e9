//! `brittlestar sim`: the simulated robot, tank and camera as a process of their
//! own, so that a daemon (or any other client of the wire protocol) drives it as
//! it would a rig: the robot behind a pty (optionally under a stable symlink,
//! like a udev name for the central board), the camera as raw frames on a Unix
//! socket ([`crate::vision::frame_stream`]). Killing the daemon then leaves the
//! robot to its own safety timers, exactly as on hardware.
//!
//! On stdout it prints one JSON object per line: `ready` (with the paths) once,
//! then `robot` whenever the onboard logic's gates, session, trips, trip reasons
//! or watchdog state change (the robot's own view, from the device's event
//! stream, so even a change that lasts less than a physics step is printed;
//! `events_lost` if this printer ever fell behind), `clock` every 100 ms (the
//! robot's uptime `t_ms` as last published, beside the host's wall clock
//! `unix_ms` read at the same moment, so a reader can map its own times to
//! the robot's even when the simulated clock slips under load), and `stopped` at the end
//! (with the reply frames sent and those the transmit FIFO dropped whole). It owns the device, the symlink and the socket file,
//! and removes both files when it stops. It must not talk to the daemon in any
//! other way.

use std::io::Write;
use std::os::unix::net::UnixListener;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use brittlestar_protocol::Status;
use serde_json::json;

use super::device::{SimDevice, SimError};
use crate::vision::capture::FrameSource;
use crate::vision::frame_stream::write_frame;

/// Where the standalone simulator offers its robot and camera.
#[derive(Debug, Clone, Default)]
pub struct StandaloneOptions {
    /// A symlink to create to the robot's pty (the daemon's `[link] port`).
    pub link: Option<PathBuf>,
    /// A Unix socket to serve camera frames on (the daemon's
    /// `[vision.capture] source = { kind = "frame_stream", path = … }`).
    pub frames: Option<PathBuf>,
}

/// Why the simulator could not start.
#[derive(Debug, thiserror::Error)]
pub enum StandaloneError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("the simulated robot has no pty")]
    NoPty,
    #[error("{path}: exists and is not a symlink or socket this simulator made; remove it or choose another path")]
    Occupied { path: PathBuf },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("camera: {0}")]
    Camera(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StandaloneError + '_ {
    move |source| StandaloneError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Removes `path` if it is a symlink (`want_socket` false) or a socket (true);
/// refuses anything else.
fn clear_path(path: &Path, want_socket: bool) -> Result<(), StandaloneError> {
    use std::os::unix::fs::FileTypeExt;
    match std::fs::symlink_metadata(path) {
        Ok(m) => {
            let ours = if want_socket {
                m.file_type().is_socket()
            } else {
                m.file_type().is_symlink()
            };
            if !ours {
                return Err(StandaloneError::Occupied {
                    path: path.to_path_buf(),
                });
            }
            std::fs::remove_file(path).map_err(io_err(path))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io_err(path)(e)),
    }
}

/// The robot's state as one `robot` event line (built only when it changed).
fn robot_event(s: &Status) -> serde_json::Value {
    let reasons: serde_json::Map<String, serde_json::Value> = s
        .trip_reasons
        .iter()
        .enumerate()
        .filter(|(i, _)| s.tripped.contains(*i))
        .filter_map(|(i, r)| r.map(|r| (i.to_string(), json!(format!("{r:?}")))))
        .collect();
    json!({
        "event": "robot",
        "t_ms": s.uptime_ms,
        "on_mask": s.on.bits(),
        "session": s.session,
        "host_silent": s.host_silent,
        "tripped": s.tripped.bits(),
        "trip_reasons": reasons,
        "rx_frames": s.counters.rx_frames,
        "rx_errors": s.counters.rx_errors,
    })
}

/// How often the printer pairs the robot's clock with the host's.
const CLOCK_EVERY: Duration = Duration::from_millis(100);

/// The robot's uptime (as of the device's last 10 ms publication) beside the
/// host's wall clock now.
fn clock_event(s: &Status) -> serde_json::Value {
    let unix_ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3);
    json!({"event": "clock", "t_ms": s.uptime_ms, "unix_ms": unix_ms})
}

fn emit(out: &mut impl Write, v: &serde_json::Value) {
    // Stdout gone (the reader closed it): the simulation goes on regardless.
    let _ = writeln!(out, "{v}").and_then(|()| out.flush());
}

/// Runs the simulator until `stop` is set. Events go to `out`.
pub fn run<'a>(
    config: impl Into<super::SimSections<'a>>,
    opts: &StandaloneOptions,
    stop: Arc<AtomicBool>,
    mut out: impl Write,
) -> Result<(), StandaloneError> {
    let config = config.into();
    let device = SimDevice::spawn_pty(config.sim, config.tank, config.sim.seed)?;
    let pty = device
        .serial_path()
        .ok_or(StandaloneError::NoPty)?
        .to_path_buf();
    if let Some(link) = &opts.link {
        clear_path(link, false)?;
        std::os::unix::fs::symlink(&pty, link).map_err(io_err(link))?;
    }
    let mut camera = None;
    if let Some(path) = &opts.frames {
        clear_path(path, true)?;
        let listener = UnixListener::bind(path).map_err(io_err(path))?;
        listener.set_nonblocking(true).map_err(io_err(path))?;
        let source = super::source::device_camera(config, device.snapshots())
            .map_err(|e| StandaloneError::Camera(e.to_string()))?;
        let stop = stop.clone();
        let thread = std::thread::Builder::new()
            .name("sim-camera".into())
            .spawn(move || serve_frames(listener, source, &stop))
            .map_err(|e| StandaloneError::Camera(format!("cannot start the camera thread: {e}")))?;
        camera = Some(thread);
    }
    emit(
        &mut out,
        &json!({
            "event": "ready",
            "pty": pty.display().to_string(),
            "link": opts.link.as_ref().map(|p| p.display().to_string()),
            "frames": opts.frames.as_ref().map(|p| p.display().to_string()),
        }),
    );
    tracing::info!(pty = %pty.display(), "simulated robot running");
    // The device's own event stream: one item per change of gates, trips or
    // their reasons, session or watchdog, however short (each received frame
    // and each tick is checked), so no poll can miss one.
    let events = device.robot_events();
    let mut lost = 0;
    let mut last_clock: Option<std::time::Instant> = None;
    while !stop.load(Ordering::SeqCst) {
        match events.recv_timeout(Duration::from_millis(20)) {
            Ok(status) => emit(&mut out, &robot_event(&status)),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
        if last_clock.is_none_or(|t| t.elapsed() >= CLOCK_EVERY) {
            last_clock = Some(std::time::Instant::now());
            emit(&mut out, &clock_event(&device.robot_status()));
        }
        let now_lost = device.robot_events_lost();
        if now_lost != lost {
            lost = now_lost;
            emit(&mut out, &json!({"event": "events_lost", "count": lost}));
        }
    }
    while let Ok(status) = events.try_recv() {
        emit(&mut out, &robot_event(&status));
    }
    let tx = device.tx_stats();
    if let Some(t) = camera {
        if t.join().is_err() {
            tracing::error!("the camera thread panicked");
        }
    }
    device.shutdown();
    for p in [&opts.link, &opts.frames].into_iter().flatten() {
        let _ = std::fs::remove_file(p);
    }
    emit(
        &mut out,
        &json!({
            "event": "stopped",
            "tx_frames": tx.frames_queued,
            "tx_frames_dropped": tx.frames_dropped,
        }),
    );
    Ok(())
}

/// Serves rendered frames to one client at a time, rendering only while one is
/// connected; a client that goes away is simply dropped.
fn serve_frames(listener: UnixListener, mut source: impl FrameSource, stop: &AtomicBool) {
    while !stop.load(Ordering::SeqCst) {
        let stream = match listener.accept() {
            Ok((s, _)) => s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
            Err(e) => {
                tracing::warn!("camera socket: accept failed: {e}");
                std::thread::sleep(Duration::from_millis(200));
                continue;
            }
        };
        if let Err(e) = stream
            .set_nonblocking(false)
            .and_then(|()| stream.set_write_timeout(Some(Duration::from_secs(2))))
        {
            tracing::warn!("camera socket: {e}");
            continue;
        }
        tracing::info!("camera client connected");
        let mut w = std::io::BufWriter::with_capacity(1 << 20, stream);
        while !stop.load(Ordering::SeqCst) {
            let frame = match source.next_frame() {
                Ok(f) => f,
                Err(e) => {
                    tracing::warn!("camera: {e}");
                    return;
                }
            };
            if let Err(e) = write_frame(&mut w, &frame).and_then(|()| w.flush()) {
                tracing::info!("camera client gone: {e}");
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_that_is_not_ours_is_refused_and_left_alone() {
        let dir = std::env::temp_dir().join(format!("bs-standalone-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("robot.tty");
        std::fs::write(&file, "precious").unwrap();
        assert!(matches!(
            clear_path(&file, false),
            Err(StandaloneError::Occupied { .. })
        ));
        assert!(matches!(
            clear_path(&file, true),
            Err(StandaloneError::Occupied { .. })
        ));
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "precious");
        let link = dir.join("old-link");
        std::os::unix::fs::symlink("/dev/null", &link).unwrap();
        clear_path(&link, false).unwrap();
        assert!(std::fs::symlink_metadata(&link).is_err());
        clear_path(&dir.join("missing"), true).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }
}
