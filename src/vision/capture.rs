//! Capture sources behind one trait, [`FrameSource`]: OpenCV `VideoCapture` (a V4L2
//! device by index or path, a GStreamer pipeline, a video file), replay of a video
//! file or an image directory at original timing or as fast as possible (the pace is
//! a [`Pacer`]'s, on a clock a test can replace), and a single image. The
//! simulator's camera implements the same trait in `sim::source`.
//!
//! A camera that disconnects is a reported state ([`CaptureError::Disconnected`]),
//! retried with exponential backoff on the next calls; the end of a file is
//! [`CaptureError::EndOfStream`]. Nothing here panics on a bad device or file. It
//! must not interpret pixels.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};

use crate::vision::config::{CaptureConfig, CaptureSourceConfig, ReplayTiming};
use crate::vision::pace::{Clock, Pace, Pacer};

/// One captured image.
#[derive(Debug)]
pub struct Frame {
    /// BGR, CV_8UC3.
    pub image: Mat,
    /// 0, 1, 2, ... per source.
    pub seq: u64,
    /// When the frame was obtained (monotonic), for ages and latency.
    pub captured_at: Instant,
    /// The source's own clock: seconds since the stream started (simulated time
    /// for the simulator, the position in a video file).
    pub timestamp_s: f64,
}

impl Frame {
    /// Wraps an image as frame `seq` at `timestamp_s`, captured now.
    pub fn new(image: Mat, seq: u64, timestamp_s: f64) -> Self {
        Self {
            image,
            seq,
            captured_at: Instant::now(),
            timestamp_s,
        }
    }
}

/// Why no frame came.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CaptureError {
    /// The device is gone or not there yet; the next call retries after `retry_in`.
    #[error("{source_name}: disconnected (attempt {attempt}); retrying in {retry_in:?}")]
    Disconnected {
        source_name: String,
        attempt: u32,
        retry_in: Duration,
    },
    /// A file or recording has no more frames.
    #[error("end of stream")]
    EndOfStream,
    /// The source cannot be opened at all (a missing file, a bad pipeline).
    #[error("cannot open {0}")]
    Open(String),
    /// A frame could not be read or decoded.
    #[error("read failed: {0}")]
    Read(String),
}

/// A source of frames. Blocking: call it from a dedicated thread.
pub trait FrameSource: Send {
    /// The next frame, or why there is none. After `Disconnected` the caller may
    /// call again (the source waits out its backoff); after `EndOfStream` it stays
    /// ended.
    fn next_frame(&mut self) -> Result<Frame, CaptureError>;
    /// A one-line description for logs and status.
    fn describe(&self) -> String;
}

/// Exponential backoff between reconnection attempts.
#[derive(Debug, Clone, PartialEq)]
pub struct Backoff {
    min: Duration,
    max: Duration,
    next: Duration,
    attempt: u32,
}

impl Backoff {
    pub fn new(min: Duration, max: Duration) -> Self {
        let min = min.max(Duration::from_millis(1));
        Self {
            min,
            max: max.max(min),
            next: min,
            attempt: 0,
        }
    }

    /// Records a failure; returns the attempt number and the wait before the next.
    pub fn fail(&mut self) -> (u32, Duration) {
        self.attempt += 1;
        let wait = self.next;
        self.next = (self.next * 2).min(self.max);
        (self.attempt, wait)
    }

    pub fn reset(&mut self) {
        self.next = self.min;
        self.attempt = 0;
    }
}

/// What an OpenCV capture opens.
#[derive(Debug, Clone, PartialEq)]
pub enum CaptureSpec {
    /// `/dev/video{index}` through V4L2.
    Device(i32),
    /// A device path through V4L2.
    V4l2Path(String),
    /// A GStreamer pipeline ending in `appsink`.
    Gstreamer(String),
    /// A video file (any backend).
    File(PathBuf),
}

impl CaptureSpec {
    fn is_live(&self) -> bool {
        !matches!(self, CaptureSpec::File(_))
    }

    fn name(&self) -> String {
        match self {
            CaptureSpec::Device(i) => format!("/dev/video{i}"),
            CaptureSpec::V4l2Path(p) => p.clone(),
            CaptureSpec::Gstreamer(p) => format!("gstreamer `{p}`"),
            CaptureSpec::File(p) => p.display().to_string(),
        }
    }

    fn open(&self, want: (u32, u32, f64)) -> Result<VideoCapture, String> {
        let cap = match self {
            CaptureSpec::Device(i) => VideoCapture::new(*i, videoio::CAP_V4L2),
            CaptureSpec::V4l2Path(p) => VideoCapture::from_file(p, videoio::CAP_V4L2),
            CaptureSpec::Gstreamer(p) => VideoCapture::from_file(p, videoio::CAP_GSTREAMER),
            CaptureSpec::File(p) => VideoCapture::from_file(&p.to_string_lossy(), videoio::CAP_ANY),
        };
        let mut cap = cap.map_err(|e| e.to_string())?;
        if !cap.is_opened().map_err(|e| e.to_string())? {
            return Err(format!("{} did not open", self.name()));
        }
        if self.is_live() {
            // Requests; a device may ignore them.
            if want.0 > 0 {
                let _ = cap.set(videoio::CAP_PROP_FRAME_WIDTH, want.0 as f64);
            }
            if want.1 > 0 {
                let _ = cap.set(videoio::CAP_PROP_FRAME_HEIGHT, want.1 as f64);
            }
            if want.2 > 0.0 {
                let _ = cap.set(videoio::CAP_PROP_FPS, want.2);
            }
        }
        Ok(cap)
    }
}

/// OpenCV `VideoCapture` with reconnection for live sources and paced replay for files.
pub struct OpenCvCapture {
    spec: CaptureSpec,
    want: (u32, u32, f64),
    cap: Option<VideoCapture>,
    backoff: Backoff,
    retry_at: Option<Instant>,
    /// A file's replay pace (a live source is paced by its camera), on the
    /// clock the reconnect waits keep to as well.
    pacer: Pacer,
    seq: u64,
    /// A live source's first frame, the origin of its timestamps.
    started: Option<Instant>,
    ended: bool,
}

impl OpenCvCapture {
    /// Opens a source now. A live device that is absent is not an error here: the
    /// first `next_frame` reports it as disconnected and retries. A file that
    /// cannot be opened is an error.
    pub fn open(
        spec: CaptureSpec,
        config: &CaptureConfig,
        timing: ReplayTiming,
    ) -> Result<Self, CaptureError> {
        let want = (config.width_px, config.height_px, config.fps);
        let cap = match spec.open(want) {
            Ok(c) => Some(c),
            Err(e) if !spec.is_live() => return Err(CaptureError::Open(e)),
            Err(e) => {
                tracing::warn!("camera {}: {e}; will retry", spec.name());
                None
            }
        };
        Ok(Self {
            want,
            cap,
            backoff: Backoff::new(
                Duration::from_millis(config.reconnect_min_ms),
                Duration::from_millis(config.reconnect_max_ms),
            ),
            retry_at: None,
            pacer: Pacer::new(match timing {
                ReplayTiming::Original if !spec.is_live() => Pace::Timestamps,
                _ => Pace::Free,
            }),
            spec,
            seq: 0,
            started: None,
            ended: false,
        })
    }

    /// The same source on `clock`: its replay's pace and a live camera's
    /// reconnect waits.
    pub fn with_clock(mut self, clock: impl Clock + 'static) -> Self {
        self.pacer = self.pacer.with_clock(clock);
        self
    }

    fn disconnected(&mut self) -> CaptureError {
        self.cap = None;
        let (attempt, retry_in) = self.backoff.fail();
        self.retry_at = Some(self.pacer.now() + retry_in);
        CaptureError::Disconnected {
            source_name: self.spec.name(),
            attempt,
            retry_in,
        }
    }
}

impl FrameSource for OpenCvCapture {
    fn next_frame(&mut self) -> Result<Frame, CaptureError> {
        if self.ended {
            return Err(CaptureError::EndOfStream);
        }
        if self.cap.is_none() {
            if let Some(at) = self.retry_at {
                self.pacer.sleep_until(at);
            }
            match self.spec.open(self.want) {
                Ok(c) => {
                    tracing::info!("camera {}: connected", self.spec.name());
                    self.cap = Some(c);
                }
                Err(e) => {
                    tracing::debug!("camera {}: {e}", self.spec.name());
                    return Err(self.disconnected());
                }
            }
        }
        let Some(cap) = self.cap.as_mut() else {
            return Err(self.disconnected());
        };
        let mut image = Mat::default();
        let ok = cap.read(&mut image).unwrap_or(false);
        if !ok || image.empty() {
            if self.spec.is_live() {
                return Err(self.disconnected());
            }
            self.ended = true;
            return Err(CaptureError::EndOfStream);
        }
        self.backoff.reset();
        let now = Instant::now();
        let pos_ms = cap.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(0.0);
        let timestamp_s = if self.spec.is_live() {
            let t0 = *self.started.get_or_insert(now);
            now.duration_since(t0).as_secs_f64()
        } else {
            let fps = cap.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
            let ts = if pos_ms > 0.0 {
                pos_ms / 1000.0
            } else if fps > 0.0 {
                self.seq as f64 / fps
            } else {
                0.0
            };
            self.pacer.wait(ts);
            ts
        };
        let image = to_bgr(image).map_err(CaptureError::Read)?;
        let frame = Frame {
            image,
            seq: self.seq,
            captured_at: Instant::now(),
            timestamp_s,
        };
        self.seq += 1;
        Ok(frame)
    }

    fn describe(&self) -> String {
        format!("opencv capture {}", self.spec.name())
    }
}

/// Converts grey or BGRA images to BGR; BGR passes through.
pub fn to_bgr(image: Mat) -> Result<Mat, String> {
    use opencv::core::{CV_8UC1, CV_8UC3, CV_8UC4};
    use opencv::imgproc;
    let code = match image.typ() {
        t if t == CV_8UC3 => return Ok(image),
        t if t == CV_8UC1 => imgproc::COLOR_GRAY2BGR,
        t if t == CV_8UC4 => imgproc::COLOR_BGRA2BGR,
        t => {
            return Err(format!(
                "unsupported image type {t} (want 8-bit BGR, grey or BGRA)"
            ))
        }
    };
    let mut out = Mat::default();
    imgproc::cvt_color(&image, &mut out, code, 0).map_err(|e| e.to_string())?;
    Ok(out)
}

/// File extensions read as images.
pub const IMAGE_EXTENSIONS: &[&str] = &[
    "png", "jpg", "jpeg", "bmp", "tif", "tiff", "ppm", "pgm", "webp",
];

pub fn is_image_path(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// Reads one image file as BGR.
pub fn read_image(path: &Path) -> Result<Mat, CaptureError> {
    let name = path.to_string_lossy();
    let m = opencv::imgcodecs::imread(&name, opencv::imgcodecs::IMREAD_COLOR)
        .map_err(|e| CaptureError::Read(format!("{name}: {e}")))?;
    if m.empty() {
        return Err(CaptureError::Read(format!("{name}: not a readable image")));
    }
    to_bgr(m).map_err(|e| CaptureError::Read(format!("{name}: {e}")))
}

/// Replay of image files (a directory in name order, or one file) at a fixed rate.
pub struct ImageSequence {
    files: Vec<PathBuf>,
    next: usize,
    fps: f64,
    pacer: Pacer,
    label: String,
}

impl ImageSequence {
    /// Every image file of `dir`, sorted by name.
    pub fn from_dir(dir: &Path, fps: f64, timing: ReplayTiming) -> Result<Self, CaptureError> {
        let rd = std::fs::read_dir(dir)
            .map_err(|e| CaptureError::Open(format!("{}: {e}", dir.display())))?;
        let mut files: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image_path(p))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(CaptureError::Open(format!(
                "{}: no image files ({})",
                dir.display(),
                IMAGE_EXTENSIONS.join(", ")
            )));
        }
        Ok(Self {
            files,
            next: 0,
            fps,
            pacer: Pacer::new(match timing {
                ReplayTiming::Original => Pace::Timestamps,
                ReplayTiming::Fast => Pace::Free,
            }),
            label: format!("image directory {}", dir.display()),
        })
    }

    /// A single image as a one-frame stream.
    pub fn single(file: &Path) -> Self {
        Self {
            files: vec![file.to_path_buf()],
            next: 0,
            fps: 1.0,
            pacer: Pacer::new(Pace::Free),
            label: format!("image {}", file.display()),
        }
    }

    /// The same sequence, its replay paced on `clock`.
    pub fn with_clock(mut self, clock: impl Clock + 'static) -> Self {
        self.pacer = self.pacer.with_clock(clock);
        self
    }

    pub fn len(&self) -> usize {
        self.files.len()
    }

    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl FrameSource for ImageSequence {
    fn next_frame(&mut self) -> Result<Frame, CaptureError> {
        let Some(path) = self.files.get(self.next).cloned() else {
            return Err(CaptureError::EndOfStream);
        };
        let seq = self.next as u64;
        self.next += 1;
        let ts = if self.fps > 0.0 {
            seq as f64 / self.fps
        } else {
            0.0
        };
        self.pacer.wait(ts);
        let image = read_image(&path)?;
        Ok(Frame {
            image,
            seq,
            captured_at: Instant::now(),
            timestamp_s: ts,
        })
    }

    fn describe(&self) -> String {
        self.label.clone()
    }
}

/// Opens the source a `[vision.capture]` section names. `Sim` is not handled here
/// (the simulator's camera lives in `sim::source`); it is an error to ask.
pub fn open_configured(config: &CaptureConfig) -> Result<Box<dyn FrameSource>, CaptureError> {
    Ok(match &config.source {
        CaptureSourceConfig::Sim => return Err(CaptureError::Open(
            "capture source `sim` is the simulator's camera; build it with sim::SimCameraSource"
                .into(),
        )),
        CaptureSourceConfig::Device { index } => Box::new(OpenCvCapture::open(
            CaptureSpec::Device(*index),
            config,
            ReplayTiming::Original,
        )?),
        CaptureSourceConfig::V4l2 { path } => Box::new(OpenCvCapture::open(
            CaptureSpec::V4l2Path(path.clone()),
            config,
            ReplayTiming::Original,
        )?),
        CaptureSourceConfig::Gstreamer { pipeline } => Box::new(OpenCvCapture::open(
            CaptureSpec::Gstreamer(pipeline.clone()),
            config,
            ReplayTiming::Original,
        )?),
        CaptureSourceConfig::File { path, timing } => Box::new(OpenCvCapture::open(
            CaptureSpec::File(PathBuf::from(path)),
            config,
            *timing,
        )?),
        CaptureSourceConfig::Images { dir, timing } => Box::new(ImageSequence::from_dir(
            Path::new(dir),
            config.fps,
            *timing,
        )?),
        CaptureSourceConfig::FrameStream { path } => {
            Box::new(super::frame_stream::FrameStreamSource::new(
                path,
                Duration::from_millis(config.reconnect_min_ms),
                Duration::from_millis(config.reconnect_max_ms),
            ))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_to_its_cap_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_millis(350));
        assert_eq!(b.fail(), (1, Duration::from_millis(100)));
        assert_eq!(b.fail(), (2, Duration::from_millis(200)));
        assert_eq!(b.fail(), (3, Duration::from_millis(350)));
        assert_eq!(b.fail(), (4, Duration::from_millis(350)));
        b.reset();
        assert_eq!(b.fail(), (1, Duration::from_millis(100)));
    }

    #[test]
    fn a_missing_device_is_reported_disconnected_and_retried_after_its_backoff() {
        let cfg = CaptureConfig {
            reconnect_min_ms: 500,
            reconnect_max_ms: 1500,
            ..CaptureConfig::default()
        };
        let clock = crate::vision::pace::ManualClock::new();
        let mut cap = OpenCvCapture::open(
            CaptureSpec::V4l2Path("/dev/brittlestar-no-such-camera".into()),
            &cfg,
            ReplayTiming::Original,
        )
        .unwrap()
        .with_clock(clock.clone());
        let ms = Duration::from_millis;
        for (want, wait) in [(1, ms(500)), (2, ms(1000)), (3, ms(1500)), (4, ms(1500))] {
            match cap.next_frame() {
                Err(CaptureError::Disconnected {
                    attempt, retry_in, ..
                }) => assert_eq!((attempt, retry_in), (want, wait)),
                other => panic!("expected a disconnect, got {other:?}"),
            }
        }
        // Each retry waited out the backoff the failure before it announced, on
        // the source's clock (the first attempt is at once).
        assert_eq!(clock.slept(), vec![ms(500), ms(1000), ms(1500)]);
    }

    #[test]
    fn a_missing_file_is_an_open_error() {
        let r = OpenCvCapture::open(
            CaptureSpec::File("/nonexistent/clip.avi".into()),
            &CaptureConfig::default(),
            ReplayTiming::Fast,
        );
        assert!(matches!(r, Err(CaptureError::Open(_))));
        assert!(matches!(
            ImageSequence::from_dir(Path::new("/nonexistent-dir"), 30.0, ReplayTiming::Fast),
            Err(CaptureError::Open(_))
        ));
    }
}
