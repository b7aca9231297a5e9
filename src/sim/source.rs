//! The simulated camera as a capture source: [`SimCameraSource`] renders the
//! scene a [`SceneFeed`] gives (the physics' latest [`SceneSnapshot`], with the goal
//! ball on its scripted path) and hands it out through the same
//! [`FrameSource`] trait as a real camera, paced at the camera's frame rate (a
//! [`Pacer`], on a clock a test can replace).
//!
//! It must hand the daemon nothing but frames: no snapshot, pose or other
//! simulator state crosses it.

use std::time::{Duration, Instant};

use crate::sim::raster::{CameraError, Renderer};
use crate::sim::scene::SceneSnapshot;
use crate::sim::SimSections;
use crate::vision::capture::{CaptureError, Frame, FrameSource};
use crate::vision::pace::{Clock, Pace, Pacer};

/// Where a [`SimCameraSource`] gets the scene from: the physics' latest snapshot.
pub trait SceneFeed: Send {
    /// The latest snapshot, or `None` when the simulation has ended.
    fn snapshot(&mut self) -> Option<SceneSnapshot>;
}

impl SceneFeed for tokio::sync::watch::Receiver<SceneSnapshot> {
    fn snapshot(&mut self) -> Option<SceneSnapshot> {
        if self.has_changed().is_err() {
            return None;
        }
        Some(self.borrow_and_update().clone())
    }
}

impl<F: FnMut() -> Option<SceneSnapshot> + Send> SceneFeed for F {
    fn snapshot(&mut self) -> Option<SceneSnapshot> {
        self()
    }
}

/// The camera over a running simulated device: renders its latest snapshots,
/// with the goal ball on `[camera.goal_path]` (the physics knows nothing of the
/// floating goal; the ball follows the path on the simulation clock). Paced at
/// the camera's frame rate. Used by the daemon (simulator in-process) and by
/// `brittlestar sim` (simulator in its own process, frames over a socket).
pub fn device_camera(
    config: SimSections<'_>,
    mut snapshots: tokio::sync::watch::Receiver<SceneSnapshot>,
) -> Result<SimCameraSource<impl SceneFeed + use<>>, CameraError> {
    let renderer = Renderer::from_config(config)?;
    let goal_path = config.camera.goal_path.clone();
    let feed = move || {
        let mut snap = SceneFeed::snapshot(&mut snapshots)?;
        if let Some(path) = &goal_path {
            snap.goal_in_world = Some(path.goal_at(snap.t_s));
        }
        Some(snap)
    };
    Ok(SimCameraSource::new(renderer, feed, true))
}

/// The simulator's camera as a capture source: renders whatever the feed says,
/// paced at the camera's frame rate (or as fast as asked when `paced` is false).
pub struct SimCameraSource<F: SceneFeed> {
    renderer: Renderer,
    feed: F,
    seq: u64,
    pacer: Pacer,
}

impl<F: SceneFeed> SimCameraSource<F> {
    pub fn new(renderer: Renderer, feed: F, paced: bool) -> Self {
        let fps = renderer.config().fps;
        let pace = if paced && fps > 0.0 {
            Pace::Period(Duration::from_secs_f64(1.0 / fps))
        } else {
            Pace::Free
        };
        Self {
            renderer,
            feed,
            seq: 0,
            pacer: Pacer::new(pace),
        }
    }

    /// The same camera, paced on `clock`.
    pub fn with_clock(mut self, clock: impl Clock + 'static) -> Self {
        self.pacer = self.pacer.with_clock(clock);
        self
    }

    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }
}

impl<F: SceneFeed> FrameSource for SimCameraSource<F> {
    fn next_frame(&mut self) -> Result<Frame, CaptureError> {
        // The next snapshot is taken when the frame is due (`Period` has no stamp).
        self.pacer.wait(0.0);
        let snap = self.feed.snapshot().ok_or(CaptureError::EndOfStream)?;
        let image = self
            .renderer
            .render(&snap)
            .map_err(|e| CaptureError::Read(e.to_string()))?;
        let frame = Frame {
            image,
            seq: self.seq,
            captured_at: Instant::now(),
            timestamp_s: snap.t_s,
        };
        self.seq += 1;
        Ok(frame)
    }

    fn describe(&self) -> String {
        let (w, h) = self.renderer.size();
        format!("simulated camera {w}x{h}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::raster::{CameraConfig, RenderScene};
    use crate::tank::TankConfig;
    use crate::vision::config::VisionConfig;
    use opencv::prelude::*;

    #[test]
    fn frames_follow_the_feed_and_end_with_it() {
        let c = CameraConfig {
            width_px: 96,
            height_px: 64,
            fx_px: 80.0,
            fy_px: 80.0,
            ..CameraConfig::default()
        };
        let scene =
            RenderScene::from_parts(&TankConfig::default(), &VisionConfig::default(), &c).unwrap();
        let renderer = Renderer::new(&c, scene).unwrap();
        let mut left = vec![1.5, 0.5];
        let feed = move || {
            left.pop().map(|t_s| SceneSnapshot {
                t_s,
                ..SceneSnapshot::default()
            })
        };
        let mut src = SimCameraSource::new(renderer, feed, false);
        let a = src.next_frame().unwrap();
        let b = src.next_frame().unwrap();
        assert_eq!((a.seq, b.seq), (0, 1));
        assert_eq!((a.timestamp_s, b.timestamp_s), (0.5, 1.5));
        assert_eq!((a.image.cols(), a.image.rows()), (96, 64));
        assert!(matches!(src.next_frame(), Err(CaptureError::EndOfStream)));
        assert_eq!(src.describe(), "simulated camera 96x64");
    }
}
