//! The paper's Algorithm 1: for each primitive predict the next position with the
//! nominal model `x + [r cos(theta + phi), r sin(theta + phi)]`, pick the one whose
//! prediction is closest (Euclidean) to the goal. One step, no learning. The only
//! addition is the tank rule every planner obeys: a primitive predicted to leave
//! the tank minus the margin is not a candidate.
//!
//! It must stay exactly this: it is the baseline the other planners are judged by.

use super::{Choice, Effect, NominalModel, PlanContext, Planner};

/// Algorithm 1 over the nominal model.
#[derive(Debug, Clone)]
pub struct GreedyPlanner {
    nominal: Vec<NominalModel>,
}

impl GreedyPlanner {
    pub fn new(nominal: Vec<NominalModel>) -> Self {
        Self { nominal }
    }
}

impl Planner for GreedyPlanner {
    fn name(&self) -> &str {
        "greedy"
    }

    fn choose(&mut self, ctx: &PlanContext) -> Option<Choice> {
        let x = ctx.robot_in_world;
        let mut best: Option<(f64, Choice)> = None;
        for (i, m) in self.nominal.iter().enumerate() {
            // x_hat = x + F(x, a_i); theta unchanged (the paper's model).
            let predicted = m.effect().apply(&x);
            if !ctx.admissible(x.position, predicted.position) {
                continue;
            }
            let cost = predicted.position.distance(ctx.goal_in_world);
            // argmin; ties go to the lower index (strict `<`).
            if best.as_ref().is_none_or(|(c, _)| cost < *c) {
                best = Some((
                    cost,
                    Choice {
                        primitive: i,
                        predicted_robot_in_world: predicted,
                        // Algorithm 1 never rests.
                        rest_ms: 0,
                    },
                ));
            }
        }
        best.map(|(_, c)| c)
    }

    fn model(&self) -> Vec<Effect> {
        self.nominal.iter().map(NominalModel::effect).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Pose2, Rect, Vec2};
    use crate::planner::testing::ctx;
    use crate::planner::Bounds;

    /// Algorithm 1 written out literally, without tank bounds.
    fn algorithm1(robot: Pose2, goal: Vec2) -> usize {
        let phi = [90.0f64, 18.0, 306.0, 234.0, 162.0];
        let mut best = (f64::INFINITY, 0);
        for (i, p) in phi.iter().enumerate() {
            let a = robot.theta_rad + p.to_radians();
            let x = robot.position.x + 0.05 * a.cos();
            let y = robot.position.y + 0.05 * a.sin();
            let c = ((x - goal.x).powi(2) + (y - goal.y).powi(2)).sqrt();
            if c < best.0 {
                best = (c, i);
            }
        }
        best.1
    }

    #[test]
    fn picks_what_algorithm_1_picks() {
        let mut g = GreedyPlanner::new(NominalModel::paper());
        // A deterministic sweep of poses and goals well inside the tank.
        for k in 0..500 {
            let t = k as f64;
            let robot = Pose2::new(
                0.1 * (t * 0.37).sin(),
                0.05 * (t * 0.71).cos(),
                crate::geometry::wrap_angle(t * 1.3),
            );
            let goal = Vec2::new(0.2 * (t * 0.53).cos(), 0.1 * (t * 0.29).sin());
            let c = g.choose(&ctx(robot, goal)).unwrap();
            assert_eq!(c.primitive, algorithm1(robot, goal), "case {k}");
            assert_eq!(c.predicted_robot_in_world.theta_rad, robot.theta_rad);
        }
    }

    #[test]
    fn leg_zero_leads_towards_plus_y_at_theta_zero() {
        let mut g = GreedyPlanner::new(NominalModel::paper());
        let c = g
            .choose(&ctx(Pose2::new(0.0, -0.1, 0.0), Vec2::new(0.0, 0.1)))
            .unwrap();
        assert_eq!(c.primitive, 0);
        assert!((c.predicted_robot_in_world.position - Vec2::new(0.0, -0.05)).norm() < 1e-12);
    }

    #[test]
    fn never_picks_a_step_that_leaves_the_tank() {
        let mut g = GreedyPlanner::new(NominalModel::paper());
        // At the top margin (y = 0.2 is the limit), goal beyond the wall: leg 0
        // (+Y) would be best but leaves; another primitive is chosen instead.
        let robot = Pose2::new(0.0, 0.18, 0.0);
        let c = ctx(robot, Vec2::new(0.0, 0.5));
        let choice = g.choose(&c).unwrap();
        assert_ne!(choice.primitive, 0);
        assert!(c.bounds.violation(choice.predicted_robot_in_world.position) == 0.0);
        // In a corner, pointing so that every step leaves: nothing to choose.
        let tiny = PlanContext {
            bounds: Bounds {
                floor: Rect {
                    min: Vec2::new(-0.11, -0.11),
                    max: Vec2::new(0.11, 0.11),
                },
                margin_m: 0.1,
            },
            ..c
        };
        let none = g.choose(&PlanContext {
            robot_in_world: Pose2::new(0.0, 0.0, 0.0),
            ..tiny
        });
        assert_eq!(none, None);
    }
}
