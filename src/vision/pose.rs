//! Pose estimation: the robot's `[x, y, theta]` from its two dots and the goal's
//! position from the goal marker, in the world frame, each stamped with its frame
//! time and a quality (detected, predicted briefly from the last motion, or lost).
//!
//! Convention (see `geometry::Pose2`): leg 0 points along theta + 90 deg; the dots'
//! body-frame offsets come from config. It must not touch pixels beyond mapping
//! dot centroids through the calibration.

use serde::Serialize;

use crate::geometry::{wrap_angle, Pose2, Vec2};
use crate::vision::calibration::Calibration;
use crate::vision::config::{GoalMarkerConfig, RobotMarkersConfig};
use crate::vision::tracker::Detection;

/// How an estimate was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Quality {
    /// Measured in this frame.
    Detected,
    /// Extrapolated from the last measured motion (markers briefly unseen).
    Predicted,
    /// Unknown: unseen for longer than the prediction horizon, or never seen.
    Lost,
}

/// The robot's pose in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RobotEstimate {
    pub robot_in_world: Pose2,
    pub quality: Quality,
    /// The frame's source time.
    pub timestamp_s: f64,
    /// Time since the last detection (0 when detected).
    pub age_s: f64,
}

/// The goal's position in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GoalEstimate {
    pub goal_in_world: Vec2,
    pub quality: Quality,
    pub timestamp_s: f64,
    pub age_s: f64,
}

#[derive(Debug, Clone, Copy)]
struct Track {
    t: f64,
    pose: Pose2,
}

/// Robot pose from two dots, with short prediction.
#[derive(Debug, Clone)]
pub struct RobotEstimator {
    cfg: RobotMarkersConfig,
    last: Option<Track>,
    /// (vx, vy, omega) from the last two detections.
    velocity: Option<(f64, f64, f64)>,
}

impl RobotEstimator {
    pub fn new(cfg: &RobotMarkersConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            last: None,
            velocity: None,
        }
    }

    fn offsets(&self) -> (Vec2, Vec2) {
        let c = Vec2::new(self.cfg.center_offset_m[0], self.cfg.center_offset_m[1]);
        let l = Vec2::new(self.cfg.leg0_offset_m[0], self.cfg.leg0_offset_m[1]);
        (c, l)
    }

    /// The pose that puts the dots at `center` and `leg0` (world).
    pub fn pose_from_dots(&self, center: Vec2, leg0: Vec2) -> Pose2 {
        let (oc, ol) = self.offsets();
        let theta = wrap_angle((leg0 - center).angle() - (ol - oc).angle());
        let position = center - oc.rotated(theta);
        Pose2 {
            position,
            theta_rad: theta,
        }
    }

    /// Updates with this frame's dots (world-mapped via `calibration`).
    pub fn update(
        &mut self,
        t: f64,
        centers: &[Detection],
        legs: &[Detection],
        calibration: Option<&Calibration>,
    ) -> RobotEstimate {
        let measured = calibration.and_then(|cal| self.measure(centers, legs, cal));
        match measured {
            Some(pose) => {
                if let Some(prev) = self.last {
                    let dt = t - prev.t;
                    if dt > 1e-6 {
                        let d = pose.position - prev.pose.position;
                        let dth = wrap_angle(pose.theta_rad - prev.pose.theta_rad);
                        self.velocity = Some((d.x / dt, d.y / dt, dth / dt));
                    }
                }
                self.last = Some(Track { t, pose });
                RobotEstimate {
                    robot_in_world: pose,
                    quality: Quality::Detected,
                    timestamp_s: t,
                    age_s: 0.0,
                }
            }
            None => self.predict(t),
        }
    }

    fn predict(&self, t: f64) -> RobotEstimate {
        match self.last {
            Some(last) if t - last.t <= self.cfg.predict_for_s && t >= last.t => {
                let dt = t - last.t;
                let (vx, vy, w) = self.velocity.unwrap_or((0.0, 0.0, 0.0));
                let p = Pose2 {
                    position: last.pose.position + Vec2::new(vx, vy) * dt,
                    theta_rad: wrap_angle(last.pose.theta_rad + w * dt),
                };
                RobotEstimate {
                    robot_in_world: p,
                    quality: Quality::Predicted,
                    timestamp_s: t,
                    age_s: dt,
                }
            }
            Some(last) => RobotEstimate {
                robot_in_world: last.pose,
                quality: Quality::Lost,
                timestamp_s: t,
                age_s: (t - last.t).max(0.0),
            },
            None => RobotEstimate {
                robot_in_world: Pose2::default(),
                quality: Quality::Lost,
                timestamp_s: t,
                age_s: f64::INFINITY,
            },
        }
    }

    /// The best centre/leg pair: the one whose world distance is closest to the
    /// configured dot spacing, within tolerance.
    fn measure(
        &self,
        centers: &[Detection],
        legs: &[Detection],
        cal: &Calibration,
    ) -> Option<Pose2> {
        let (oc, ol) = self.offsets();
        let spacing = oc.distance(ol);
        let h = self.cfg.dot_height_m;
        let mut best: Option<(f64, Vec2, Vec2)> = None;
        for c in centers {
            let Some(cw) = cal.world_from_pixel_at_height(Vec2::new(c.x_px, c.y_px), h) else {
                continue;
            };
            for l in legs {
                let Some(lw) = cal.world_from_pixel_at_height(Vec2::new(l.x_px, l.y_px), h) else {
                    continue;
                };
                let err = (cw.distance(lw) - spacing).abs();
                if err <= self.cfg.pair_tolerance_m && best.is_none_or(|(e, _, _)| err < e) {
                    best = Some((err, cw, lw));
                }
            }
        }
        best.map(|(_, c, l)| self.pose_from_dots(c, l))
    }
}

/// Goal position from the goal marker, with short prediction.
#[derive(Debug, Clone)]
pub struct GoalEstimator {
    cfg: GoalMarkerConfig,
    last: Option<(f64, Vec2)>,
    velocity: Option<Vec2>,
}

impl GoalEstimator {
    pub fn new(cfg: &GoalMarkerConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            last: None,
            velocity: None,
        }
    }

    pub fn update(
        &mut self,
        t: f64,
        goals: &[Detection],
        calibration: Option<&Calibration>,
    ) -> GoalEstimate {
        let measured = calibration.and_then(|cal| {
            goals.first().and_then(|g| {
                cal.world_from_pixel_at_height(Vec2::new(g.x_px, g.y_px), self.cfg.height_m)
            })
        });
        if let Some(p) = measured {
            if let Some((t0, p0)) = self.last {
                if t - t0 > 1e-6 {
                    self.velocity = Some((p - p0) * (1.0 / (t - t0)));
                }
            }
            self.last = Some((t, p));
            return GoalEstimate {
                goal_in_world: p,
                quality: Quality::Detected,
                timestamp_s: t,
                age_s: 0.0,
            };
        }
        match self.last {
            Some((t0, p0)) if t - t0 <= self.cfg.predict_for_s && t >= t0 => GoalEstimate {
                goal_in_world: p0 + self.velocity.unwrap_or(Vec2::ZERO) * (t - t0),
                quality: Quality::Predicted,
                timestamp_s: t,
                age_s: t - t0,
            },
            Some((t0, p0)) => GoalEstimate {
                goal_in_world: p0,
                quality: Quality::Lost,
                timestamp_s: t,
                age_s: (t - t0).max(0.0),
            },
            None => GoalEstimate {
                goal_in_world: Vec2::ZERO,
                quality: Quality::Lost,
                timestamp_s: t,
                age_s: f64::INFINITY,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn theta_convention_leg0_along_theta_plus_90() {
        let e = RobotEstimator::new(&RobotMarkersConfig::default());
        // Leg dot straight up (+Y) from the centre: theta = 0.
        let p = e.pose_from_dots(Vec2::new(0.1, 0.1), Vec2::new(0.1, 0.125));
        assert!(p.theta_rad.abs() < 1e-12 && (p.position - Vec2::new(0.1, 0.1)).norm() < 1e-12);
        // Leg dot towards -X: leg 0 at 180 deg = theta + 90 -> theta = 90 deg.
        let p = e.pose_from_dots(Vec2::ZERO, Vec2::new(-0.025, 0.0));
        assert!((p.theta_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn offset_centre_dot_is_accounted_for() {
        let cfg = RobotMarkersConfig {
            center_offset_m: [0.01, 0.0],
            leg0_offset_m: [0.01, 0.03],
            ..RobotMarkersConfig::default()
        };
        let e = RobotEstimator::new(&cfg);
        let truth = Pose2::new(0.2, -0.1, 0.7);
        let c = truth.transform(Vec2::new(0.01, 0.0));
        let l = truth.transform(Vec2::new(0.01, 0.03));
        let p = e.pose_from_dots(c, l);
        assert!((p.position - truth.position).norm() < 1e-12);
        assert!((p.theta_rad - truth.theta_rad).abs() < 1e-12);
    }

    #[test]
    fn unseen_robot_is_predicted_then_lost() {
        let mut e = RobotEstimator::new(&RobotMarkersConfig::default());
        assert_eq!(e.update(0.0, &[], &[], None).quality, Quality::Lost);
        e.last = Some(Track {
            t: 1.0,
            pose: Pose2::new(0.0, 0.0, 0.0),
        });
        e.velocity = Some((0.01, 0.0, 0.0));
        let p = e.update(1.2, &[], &[], None);
        assert_eq!(p.quality, Quality::Predicted);
        assert!((p.robot_in_world.position.x - 0.002).abs() < 1e-12);
        assert_eq!(e.update(2.0, &[], &[], None).quality, Quality::Lost);
    }
}
