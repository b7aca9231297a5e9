//! Scene scripting for the simulated camera: what moves in the tank besides the
//! robot, on the simulation clock. The floating goal's path ([`GoalPath`]) and the
//! hands and cables that pass over the tank now and then ([`OccluderSchedule`]),
//! both seeded and deterministic, plus the small seeded generator they and the
//! renderer's noise share.
//!
//! It must not draw, project or read simulator state: it answers "where is it at
//! time t" and nothing else.

use serde::{Deserialize, Serialize};

use crate::geometry::{Rect, Vec2};
use crate::sim::scene::Occluder;

/// Occasional occluders drawn by the camera over the scene: every `every_s`
/// seconds, for `duration_s`, a hand or a cable at a seeded place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OccluderSchedule {
    /// 0: never.
    pub every_s: f64,
    pub duration_s: f64,
    pub kind: OccluderKind,
}

impl Default for OccluderSchedule {
    fn default() -> Self {
        Self {
            every_s: 0.0,
            duration_s: 1.5,
            kind: OccluderKind::Hand,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OccluderKind {
    Hand,
    Cable,
}

impl OccluderSchedule {
    /// The scheduled occluder at time `t_s`, if one is in view.
    pub fn occluder_at(&self, t_s: f64, tank: &Rect, seed: u64) -> Option<Occluder> {
        if self.every_s <= 0.0 || !t_s.is_finite() || t_s < 0.0 {
            return None;
        }
        let n = (t_s / self.every_s).floor();
        if t_s - n * self.every_s >= self.duration_s {
            return None;
        }
        let mut rng = SplitMix(seed ^ (n as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut pick = |lo: f64, hi: f64| lo + (hi - lo) * rng.next_f64();
        let p = Vec2::new(pick(tank.min.x, tank.max.x), pick(tank.min.y, tank.max.y));
        Some(match self.kind {
            OccluderKind::Hand => Occluder::Disc {
                center_in_world: p,
                radius_m: 0.05,
                height_m: 0.15,
            },
            OccluderKind::Cable => {
                let a = pick(0.0, std::f64::consts::PI);
                let d = Vec2::from_angle(a) * 2.0;
                Occluder::Cable {
                    from_in_world: p - d,
                    to_in_world: p + d,
                    half_width_m: 0.004,
                    height_m: 0.06,
                }
            }
        })
    }
}

/// The path of the floating goal ball (the paper's "floating goal").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum GoalPath {
    Fixed {
        x_m: f64,
        y_m: f64,
    },
    /// From `from_m` to `to_m` at `speed_m_s`, then back if `back_and_forth`
    /// (otherwise it stays at `to_m`).
    Line {
        from_m: [f64; 2],
        to_m: [f64; 2],
        speed_m_s: f64,
        #[serde(default)]
        back_and_forth: bool,
    },
    Circle {
        center_m: [f64; 2],
        radius_m: f64,
        period_s: f64,
    },
    /// Through the points at `speed_m_s`; `looped` returns to the first point.
    Waypoints {
        points_m: Vec<[f64; 2]>,
        speed_m_s: f64,
        #[serde(default)]
        looped: bool,
    },
}

impl GoalPath {
    /// Where the goal is at time `t_s`.
    pub fn goal_at(&self, t_s: f64) -> Vec2 {
        let v = |p: [f64; 2]| Vec2::new(p[0], p[1]);
        let t = t_s.max(0.0);
        match self {
            GoalPath::Fixed { x_m, y_m } => Vec2::new(*x_m, *y_m),
            GoalPath::Line {
                from_m,
                to_m,
                speed_m_s,
                back_and_forth,
            } => {
                let (a, b) = (v(*from_m), v(*to_m));
                let len = a.distance(b);
                if len <= 0.0 || *speed_m_s <= 0.0 {
                    return a;
                }
                let mut s = t * speed_m_s;
                if *back_and_forth {
                    s %= 2.0 * len;
                    if s > len {
                        s = 2.0 * len - s;
                    }
                } else {
                    s = s.min(len);
                }
                a + (b - a) * (s / len)
            }
            GoalPath::Circle {
                center_m,
                radius_m,
                period_s,
            } => {
                let phase = if *period_s > 0.0 {
                    2.0 * std::f64::consts::PI * t / period_s
                } else {
                    0.0
                };
                v(*center_m) + Vec2::from_angle(phase) * *radius_m
            }
            GoalPath::Waypoints {
                points_m,
                speed_m_s,
                looped,
            } => {
                let pts: Vec<Vec2> = points_m.iter().map(|p| v(*p)).collect();
                let Some(&first) = pts.first() else {
                    return Vec2::ZERO;
                };
                let mut legs: Vec<(Vec2, Vec2)> = pts.windows(2).map(|w| (w[0], w[1])).collect();
                if *looped && pts.len() > 1 {
                    legs.push((pts[pts.len() - 1], first));
                }
                let total: f64 = legs.iter().map(|(a, b)| a.distance(*b)).sum();
                if total <= 0.0 || *speed_m_s <= 0.0 {
                    return first;
                }
                let mut s = t * speed_m_s;
                if *looped {
                    s %= total;
                } else if s >= total {
                    return pts[pts.len() - 1];
                }
                for (a, b) in legs {
                    let l = a.distance(b);
                    if s <= l {
                        return a + (b - a) * (s / l.max(1e-12));
                    }
                    s -= l;
                }
                pts[pts.len() - 1]
            }
        }
    }
}

/// SplitMix64: a small, fast, seedable generator for noise and schedules.
#[derive(Debug, Clone)]
pub(super) struct SplitMix(pub(super) u64);

impl SplitMix {
    pub(super) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub(super) fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tank::TankConfig;

    #[test]
    fn goal_paths_move_as_configured() {
        let line = GoalPath::Line {
            from_m: [0.0, 0.0],
            to_m: [0.2, 0.0],
            speed_m_s: 0.1,
            back_and_forth: true,
        };
        assert!((line.goal_at(1.0).x - 0.1).abs() < 1e-12);
        assert!((line.goal_at(3.0).x - 0.1).abs() < 1e-12);
        let circle = GoalPath::Circle {
            center_m: [0.0, 0.0],
            radius_m: 0.1,
            period_s: 4.0,
        };
        assert!((circle.goal_at(1.0).y - 0.1).abs() < 1e-12);
        let wp = GoalPath::Waypoints {
            points_m: vec![[0.0, 0.0], [0.1, 0.0], [0.1, 0.1]],
            speed_m_s: 0.1,
            looped: false,
        };
        assert!((wp.goal_at(1.5) - Vec2::new(0.1, 0.05)).norm() < 1e-12);
        assert!((wp.goal_at(10.0) - Vec2::new(0.1, 0.1)).norm() < 1e-12);
    }

    #[test]
    fn occluder_schedule_is_occasional() {
        let s = OccluderSchedule {
            every_s: 10.0,
            duration_s: 1.0,
            kind: OccluderKind::Hand,
        };
        let tank = TankConfig::default().floor();
        assert!(s.occluder_at(0.5, &tank, 1).is_some());
        assert!(s.occluder_at(5.0, &tank, 1).is_none());
        assert_eq!(s.occluder_at(10.2, &tank, 1), s.occluder_at(10.7, &tank, 1));
    }
}
