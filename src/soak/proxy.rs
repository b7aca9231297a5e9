//! The soak's camera proxy: the daemon reads its frames from this Unix socket,
//! the proxy from the simulator's, record by record
//! ([`crate::vision::frame_stream`] format). Switched to [`CameraMode::Cut`] it
//! closes the daemon's connection and refuses new ones (camera loss); to
//! [`CameraMode::Blank`] it forwards frames with every pixel grey (the robot and
//! the markers occluded: pose loss). It notes when it last finished handing the
//! daemon an unchanged frame ([`CameraProxy::last_pass_ms`]): a frame already
//! under way at a switch still arrives whole, and the daemon's pose and camera
//! timeouts count from the frames it got. It owns its socket file and thread;
//! it must not change a frame in [`CameraMode::Pass`].

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::vision::frame_stream::{HEADER_LEN, MAX_SIDE_PX};

/// What the proxy does with the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraMode {
    Pass = 0,
    Blank = 1,
    Cut = 2,
}

/// The running proxy.
pub struct CameraProxy {
    mode: Arc<AtomicU8>,
    stop: Arc<AtomicBool>,
    /// When the last unchanged frame was written whole (ms since `epoch`, f64 bits).
    last_pass: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
    path: PathBuf,
}

impl CameraProxy {
    /// Listens on `listen`, forwarding from the simulator's socket `upstream`;
    /// [`CameraProxy::last_pass_ms`] counts from `epoch`.
    pub fn start(listen: &Path, upstream: &Path, epoch: Instant) -> std::io::Result<CameraProxy> {
        let _ = std::fs::remove_file(listen);
        let listener = UnixListener::bind(listen)?;
        listener.set_nonblocking(true)?;
        let mode = Arc::new(AtomicU8::new(CameraMode::Pass as u8));
        let stop = Arc::new(AtomicBool::new(false));
        let last_pass = Arc::new(AtomicU64::new(f64::NAN.to_bits()));
        let thread = {
            let (mode, stop, upstream) = (mode.clone(), stop.clone(), upstream.to_path_buf());
            let ctx = Ctx {
                mode,
                stop,
                last_pass: last_pass.clone(),
                epoch,
            };
            std::thread::Builder::new()
                .name("soak-camera".into())
                .spawn(move || serve(&listener, &upstream, &ctx))?
        };
        Ok(CameraProxy {
            mode,
            stop,
            last_pass,
            thread: Some(thread),
            path: listen.to_path_buf(),
        })
    }

    pub fn set(&self, mode: CameraMode) {
        self.mode.store(mode as u8, Ordering::SeqCst);
    }

    /// When the daemon last got an unchanged frame whole (ms since the epoch
    /// given to [`CameraProxy::start`]; NaN before the first).
    pub fn last_pass_ms(&self) -> f64 {
        f64::from_bits(self.last_pass.load(Ordering::SeqCst))
    }

    pub fn stop(mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_file(&self.path);
    }
}

fn mode_of(m: &AtomicU8) -> CameraMode {
    match m.load(Ordering::SeqCst) {
        1 => CameraMode::Blank,
        2 => CameraMode::Cut,
        _ => CameraMode::Pass,
    }
}

/// What the proxy's thread shares with its handle.
struct Ctx {
    mode: Arc<AtomicU8>,
    stop: Arc<AtomicBool>,
    last_pass: Arc<AtomicU64>,
    epoch: Instant,
}

fn serve(listener: &UnixListener, upstream: &Path, ctx: &Ctx) {
    let (mode, stop) = (&*ctx.mode, &*ctx.stop);
    let mut pixels = Vec::new();
    while !stop.load(Ordering::SeqCst) {
        let client = match listener.accept() {
            Ok((c, _)) => c,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
        };
        if mode_of(mode) == CameraMode::Cut {
            continue; // refused: dropped at once
        }
        let Ok(up) = UnixStream::connect(upstream) else {
            std::thread::sleep(Duration::from_millis(100));
            continue;
        };
        let _ = forward(up, client, &mut pixels, ctx);
    }
}

/// Forwards records until either side goes, the mode is `Cut` or the soak stops.
fn forward(
    mut up: UnixStream,
    mut client: UnixStream,
    pixels: &mut Vec<u8>,
    ctx: &Ctx,
) -> std::io::Result<()> {
    let (mode, stop) = (&*ctx.mode, &*ctx.stop);
    up.set_read_timeout(Some(Duration::from_secs(2)))?;
    client.set_nonblocking(false)?;
    client.set_write_timeout(Some(Duration::from_secs(2)))?;
    let mut header = [0u8; HEADER_LEN];
    while !stop.load(Ordering::SeqCst) {
        up.read_exact(&mut header)?;
        let w = u32::from_le_bytes([header[8], header[9], header[10], header[11]]);
        let h = u32::from_le_bytes([header[12], header[13], header[14], header[15]]);
        if w == 0 || h == 0 || w > MAX_SIDE_PX || h > MAX_SIDE_PX {
            return Err(std::io::Error::other("bad frame header"));
        }
        pixels.resize(w as usize * h as usize * 3, 0);
        up.read_exact(pixels)?;
        let pass = match mode_of(mode) {
            CameraMode::Cut => return Ok(()),
            CameraMode::Blank => {
                pixels.fill(0x80);
                false
            }
            CameraMode::Pass => true,
        };
        client.write_all(&header)?;
        client.write_all(pixels)?;
        if pass {
            let ms = ctx.epoch.elapsed().as_secs_f64() * 1e3;
            ctx.last_pass.store(ms.to_bits(), Ordering::SeqCst);
        }
    }
    Ok(())
}
