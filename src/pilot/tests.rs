//! The pilot core on a fake clock: one test per lifecycle transition (goal set,
//! replaced, cancelled, reached, unreachable, waypoints and dwell, rests, the
//! executor's outcomes, stale pose, camera and link loss, e-stop and resume,
//! planner switch, manual primitive, reload, fault, shutdown).

use super::*;
use crate::control::{FollowTarget, MissionRequest, Waypoint};
use crate::planner::{Effect, PlanContext, Planner};
use crate::safety::TripReason;

use super::fake_clock::Clock;

fn library() -> Arc<PrimitiveLibrary> {
    Arc::new(
        PrimitiveLibrary::load(std::path::Path::new("config/primitives.toml"))
            .expect("config/primitives.toml loads"),
    )
}

fn tank() -> Rect {
    Rect {
        min: Vec2::new(-0.6, -0.4),
        max: Vec2::new(0.6, 0.4),
    }
}

fn settings(planner: PlannerConfig) -> PilotSettings {
    let t = tank();
    let m = planner.tank_margin_m;
    PilotSettings {
        limits: MissionLimits {
            reachable: Some(Rect {
                min: t.min + Vec2::new(m, m),
                max: t.max - Vec2::new(m, m),
            }),
            tolerance_m: planner.tolerance_m,
            hold_abort_after: Duration::from_secs(10),
            max_waypoints: 10,
        },
        planner,
        tank: t,
        pose_timeout: Duration::from_millis(1000),
        camera_timeout: Duration::from_millis(1000),
    }
}

fn greedy_with(config: PlannerConfig) -> PilotCore {
    let lib = library();
    let planner = planner::build(
        PlannerKind::Greedy,
        &lib.nominal_models(),
        &config,
        None,
        None,
    )
    .expect("greedy");
    let mut core = PilotCore::new(settings(config), lib, planner, false);
    core.handle(Input::Link { up: true }, Instant::now());
    core.drain();
    core
}

fn greedy() -> PilotCore {
    greedy_with(PlannerConfig::default())
}

/// A planner that always asks for primitive 0 after a rest of `rest_ms`.
struct Resting {
    rest_ms: u32,
}
impl Planner for Resting {
    fn name(&self) -> &str {
        "resting"
    }
    fn choose(&mut self, ctx: &PlanContext) -> Option<Choice> {
        Some(Choice {
            primitive: 0,
            predicted_robot_in_world: ctx.robot_in_world,
            rest_ms: self.rest_ms,
        })
    }
    fn model(&self) -> Vec<Effect> {
        vec![Effect::default(); 5]
    }
}

fn resting(rest_ms: u32) -> PilotCore {
    let config = PlannerConfig::default();
    let mut core = PilotCore::new(
        settings(config),
        library(),
        Box::new(Resting { rest_ms }),
        false,
    );
    core.handle(Input::Link { up: true }, Instant::now());
    core.drain();
    core
}

fn seen(x: f64, y: f64, at: Instant) -> Input {
    Input::Sample(Sample {
        captured_at: at,
        robot: Some((Pose2::new(x, y, 0.0), 1.0)),
        goal: None,
    })
}

fn marker(robot: (f64, f64), goal: Option<(f64, f64)>, at: Instant) -> Input {
    Input::Sample(Sample {
        captured_at: at,
        robot: Some((Pose2::new(robot.0, robot.1, 0.0), 1.0)),
        goal: goal.map(|(x, y)| Vec2::new(x, y)),
    })
}

fn point(x: f64, y: f64) -> GoalSpec {
    GoalSpec::Point { x_m: x, y_m: y }
}

/// The robot seen at `from` at 0 s, then a goal at `goal` set at 0 s: its id.
fn seek(core: &mut PilotCore, c: &Clock, from: (f64, f64), goal: (f64, f64)) -> u64 {
    core.handle(seen(from.0, from.1, c.at(0.0)), c.at(0.0));
    core.set_goal(point(goal.0, goal.1), None, c.at(0.0))
        .expect("the goal is accepted")
}

/// [`seek`] from the origin to `(x, 0)`, the first primitive launched: the outputs.
fn launched(core: &mut PilotCore, c: &Clock, x: f64) -> Vec<Output> {
    seek(core, c, (0.0, 0.0), (x, 0.0));
    core.drain()
}

fn ended(outcome: RunOutcome) -> Input {
    Input::FlightEnded(FlightEnd { outcome })
}

fn launches(out: &[Output]) -> Vec<&Launch> {
    out.iter()
        .filter_map(|o| match o {
            Output::Launch(l) => Some(l),
            _ => None,
        })
        .collect()
}

/// The one launch in `out`.
fn only_launch(out: &[Output]) -> &Launch {
    let l = launches(out);
    assert_eq!(l.len(), 1, "launches: {l:?}");
    l[0]
}

/// The decision basis of a frame captured at `captured_s`, decided on at `decided_s`.
fn basis(c: &Clock, captured_s: f64, decided_s: f64) -> Option<DecisionBasis> {
    Some(DecisionBasis {
        captured: c.at(captured_s),
        decided: c.at(decided_s),
    })
}

fn count(out: &[Output], f: impl Fn(&Output) -> bool) -> usize {
    out.iter().filter(|o| f(o)).count()
}

fn aborts(out: &[Output]) -> usize {
    count(out, |o| matches!(o, Output::Abort))
}

fn all_offs(out: &[Output]) -> usize {
    count(out, |o| matches!(o, Output::AllOff))
}

fn measured(out: &[Output]) -> Vec<[f64; 2]> {
    out.iter()
        .filter_map(|o| match o {
            Output::Record(RecordEvent::Primitive { measured_m, .. }) => *measured_m,
            _ => None,
        })
        .collect()
}

fn last_outcome(core: &PilotCore) -> GoalRecord {
    core.mission()
        .history()
        .back()
        .cloned()
        .expect("a goal ended")
}

/// The settle tail of the library's primitives (all share the template's).
fn settle_s() -> f64 {
    f64::from(library().primitives[0].settle_ms) / 1000.0
}

#[test]
fn goal_set_launches_the_choice_with_the_frame_it_was_decided_on() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.01));
    let id = core.set_goal(point(0.2, 0.0), None, c.at(0.02)).unwrap();
    assert_eq!(id, 1);
    let out = core.drain();
    // Decided on the goal command, on the pose of the frame before it: the
    // path is timed from the command (the frame's 20 ms of age were a wait).
    assert_eq!(only_launch(&out).basis, basis(&c, 0.02, 0.02));
    assert!(out
        .iter()
        .any(|o| matches!(o, Output::Record(RecordEvent::RunStart { .. }))));
    assert_eq!(core.mission().state(), MissionState::Seeking);
    assert!(core.primitive_running());
}

#[test]
fn no_launch_before_a_pose_then_the_first_pose_launches() {
    let c = Clock::new();
    let mut core = greedy();
    core.set_goal(point(0.2, 0.0), None, c.at(0.0)).unwrap();
    assert!(launches(&core.drain()).is_empty());
    core.handle(seen(0.0, 0.0, c.at(0.1)), c.at(0.104));
    let out = core.drain();
    // Decided on the frame's arrival: timed from its capture.
    assert_eq!(only_launch(&out).basis, basis(&c, 0.1, 0.104));
}

#[test]
fn one_flight_at_a_time_samples_in_flight_launch_nothing() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.2);
    for i in 1..20 {
        let t = c.at(0.05 * f64::from(i));
        core.handle(seen(0.0, 0.0, t), t);
        core.handle(Input::Tick, t);
    }
    assert!(launches(&core.drain()).is_empty());
}

#[test]
fn a_primitive_is_measured_on_the_first_pose_after_its_settle_tail() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    core.handle(ended(RunOutcome::Completed), c.at(2.0));
    assert_eq!(core.next_due(), Some(c.at(2.0 + settle_s())));
    // Still relaxing: not measured, nothing launched.
    core.handle(seen(0.01, 0.0, c.at(2.05)), c.at(2.05));
    let out = core.drain();
    assert!(measured(&out).is_empty() && launches(&out).is_empty());
    assert!(core.measuring());
    // After the tail: measured, learned from, and the next primitive goes.
    let t = c.at(2.0 + settle_s());
    core.handle(seen(0.02, 0.001, t), t);
    let out = core.drain();
    let m = measured(&out);
    assert_eq!(m.len(), 1);
    assert!((m[0][0] - 0.02).abs() < 1e-12);
    assert_eq!(launches(&out).len(), 1);
    assert_eq!(core.navigator().executed(), 1);
    let lp = core.view(t).last_primitive.cloned().unwrap();
    assert_eq!(lp.outcome, PrimitiveOutcome::Completed);
    assert_eq!(lp.measured_m, Some(m[0]));
    assert!((lp.duration_s - 2.0).abs() < 1e-9);
}

#[test]
fn a_goal_within_tolerance_is_reached_once_and_nothing_moves() {
    let c = Clock::new();
    let mut core = greedy();
    seek(&mut core, &c, (0.19, 0.0), (0.2, 0.0));
    let out = core.drain();
    assert!(launches(&out).is_empty());
    let rec = last_outcome(&core);
    assert_eq!(rec.outcome, GoalOutcome::Reached);
    assert!(out.iter().any(
        |o| matches!(o, Output::Record(RecordEvent::RunEnd { reason }) if reason == "reached")
    ));
    assert_eq!(core.mission().state(), MissionState::Reached);
    core.handle(seen(0.19, 0.0, c.at(1.0)), c.at(1.0));
    assert!(launches(&core.drain()).is_empty());
    assert_eq!(core.mission().history().len(), 1, "reached once");
}

#[test]
fn reached_after_a_primitive_is_measured_there() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.04);
    core.handle(ended(RunOutcome::Completed), c.at(2.0));
    let t = c.at(3.0);
    core.handle(seen(0.03, 0.0, t), t);
    let out = core.drain();
    assert!(launches(&out).is_empty());
    assert_eq!(last_outcome(&core).outcome, GoalOutcome::Reached);
    assert_eq!(last_outcome(&core).primitives, 1);
}

/// A goal set once the last one was reached launches its first primitive in
/// the same turn, without the all-off the old goal's end asks for: nothing
/// flies, and that all-off could reach the link after the launch's first mask
/// and supersede it.
#[test]
fn a_goal_after_a_reached_one_launches_without_an_all_off_beside_it() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    core.set_goal(point(0.01, 0.0), None, c.at(0.0)).unwrap();
    core.drain();
    assert_eq!(last_outcome(&core).outcome, GoalOutcome::Reached);
    core.set_goal(point(0.3, 0.0), None, c.at(0.1)).unwrap();
    let out = core.drain();
    assert_eq!(launches(&out).len(), 1);
    assert_eq!(all_offs(&out), 0, "{out:?}");
    // With nothing launched, the old goal's end still turns everything off.
    core.handle(ended(RunOutcome::Completed), c.at(2.0));
    core.drain();
    core.clear_goal(c.at(2.1)).unwrap();
    assert_eq!(all_offs(&core.drain()), 1);
}

#[test]
fn a_new_goal_supersedes_the_old_and_aborts_its_primitive() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    let id = core.set_goal(point(-0.3, 0.0), None, c.at(1.0)).unwrap();
    assert_eq!(id, 2);
    let out = core.drain();
    assert_eq!(aborts(&out), 1);
    assert_eq!(
        all_offs(&out),
        0,
        "the executor's closing all-off is the one"
    );
    assert_eq!(last_outcome(&core).outcome, GoalOutcome::Superseded);
    // The aborted primitive ends, is measured, and the new goal's primitive goes.
    core.handle(ended(RunOutcome::Cancelled), c.at(1.1));
    let t = c.at(1.1 + settle_s());
    core.handle(seen(0.0, 0.0, t), t);
    let out = core.drain();
    assert_eq!(launches(&out).len(), 1);
    assert_eq!(
        core.view(t).last_primitive.unwrap().outcome,
        PrimitiveOutcome::Cancelled
    );
}

#[test]
fn cancel_aborts_the_flight_or_sends_all_off() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    core.clear_goal(c.at(0.5)).unwrap();
    let out = core.drain();
    assert_eq!((aborts(&out), all_offs(&out)), (1, 0));
    assert_eq!(last_outcome(&core).outcome, GoalOutcome::Cancelled);
    assert_eq!(core.mission().state(), MissionState::Idle);
    assert!(core.view(c.at(0.5)).primitive_running, "winding down");
    core.handle(ended(RunOutcome::Cancelled), c.at(0.6));
    assert!(!core.view(c.at(0.6)).primitive_running);
    // With nothing in flight, a cancel turns everything off directly.
    core.set_goal(point(0.3, 0.0), None, c.at(3.0)).unwrap();
    core.handle(ended(RunOutcome::Completed), c.at(5.0));
    core.drain();
    core.clear_goal(c.at(5.1)).unwrap();
    let out = core.drain();
    assert_eq!((aborts(&out), all_offs(&out)), (0, 1));
}

#[test]
fn an_unreachable_goal_or_waypoint_is_refused_and_nothing_moves() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    let e = core
        .set_goal(point(0.55, 0.0), None, c.at(0.0))
        .unwrap_err();
    assert!(matches!(e, ControlError::Unreachable(_)), "{e}");
    assert!(e.to_string().contains("x_m must be in"), "{e}");
    let mission = MissionRequest {
        waypoints: vec![Waypoint {
            x_m: 0.1,
            y_m: 0.35,
            tolerance_m: None,
            dwell_s: 0.0,
        }],
        looped: false,
        tag: None,
    };
    assert!(matches!(
        core.set_mission(mission, c.at(0.1)),
        Err(ControlError::Unreachable(_))
    ));
    assert!(core.drain().iter().all(|o| !matches!(o, Output::Launch(_))));
    assert_eq!(core.mission().state(), MissionState::Idle);
}

#[test]
fn waypoints_advance_after_their_dwell_then_the_mission_is_reached() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    let mission = MissionRequest {
        waypoints: vec![
            Waypoint {
                x_m: 0.01,
                y_m: 0.0,
                tolerance_m: None,
                dwell_s: 2.0,
            },
            Waypoint {
                x_m: 0.2,
                y_m: 0.0,
                tolerance_m: None,
                dwell_s: 0.0,
            },
        ],
        looped: false,
        tag: Some("tour".into()),
    };
    core.set_mission(mission, c.at(0.0)).unwrap();
    let out = core.drain();
    assert!(
        launches(&out).is_empty(),
        "the first waypoint is already reached"
    );
    assert!(out.iter().any(|o| matches!(
        o,
        Output::Record(RecordEvent::Lifecycle {
            event: "waypoint_reached",
            ..
        })
    )));
    assert_eq!(core.next_due(), Some(c.at(2.0)));
    core.handle(Input::Tick, c.at(1.0));
    assert!(launches(&core.drain()).is_empty(), "dwelling");
    core.handle(seen(0.0, 0.0, c.at(2.0)), c.at(2.0));
    core.handle(Input::Tick, c.at(2.0));
    let out = core.drain();
    assert_eq!(launches(&out).len(), 1, "towards the second waypoint");
    assert_eq!(core.goal_point(), Some(Vec2::new(0.2, 0.0)));
    core.handle(ended(RunOutcome::Completed), c.at(4.0));
    let t = c.at(5.0);
    core.handle(seen(0.19, 0.0, t), t);
    assert!(launches(&core.drain()).is_empty());
    let rec = last_outcome(&core);
    assert_eq!(rec.outcome, GoalOutcome::Reached);
    assert_eq!(rec.waypoints_reached, 2);
}

#[test]
fn a_waypoints_own_tolerance_decides_reached() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    let mission = MissionRequest {
        waypoints: vec![Waypoint {
            x_m: 0.08,
            y_m: 0.0,
            tolerance_m: Some(0.1),
            dwell_s: 0.0,
        }],
        looped: false,
        tag: None,
    };
    core.set_mission(mission, c.at(0.0)).unwrap();
    assert!(launches(&core.drain()).is_empty(), "0.08 m is within 0.1 m");
    assert_eq!(last_outcome(&core).outcome, GoalOutcome::Reached);
}

#[test]
fn a_rest_is_waited_out_then_the_same_choice_launches_from_the_frame_it_was_made_on() {
    let c = Clock::new();
    let mut core = resting(800);
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    core.set_goal(point(0.2, 0.0), None, c.at(0.1)).unwrap();
    assert!(launches(&core.drain()).is_empty());
    assert!(core.resting());
    assert_eq!(core.next_due(), Some(c.at(0.9)));
    core.handle(seen(0.0, 0.0, c.at(0.5)), c.at(0.5));
    assert!(launches(&core.drain()).is_empty(), "still resting");
    core.handle(Input::Tick, c.at(0.9));
    let out = core.drain();
    assert_eq!(
        only_launch(&out).basis,
        basis(&c, 0.1, 0.1),
        "decided on the goal command (timed from it); the rest is not frame-to-mask latency"
    );
    assert!(!core.resting());
}

#[test]
fn a_hold_drops_the_rest() {
    let c = Clock::new();
    let mut core = resting(800);
    launched(&mut core, &c, 0.2);
    core.handle(Input::Link { up: false }, c.at(0.3));
    assert!(!core.resting());
    assert_eq!(core.mission().state(), MissionState::Paused);
    core.handle(Input::Tick, c.at(1.0));
    assert!(launches(&core.drain()).is_empty());
}

#[test]
fn a_faulted_primitive_is_reported_typed_and_still_measured() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    core.handle(ended(RunOutcome::Faulted(TripReason::TooManyOn)), c.at(1.0));
    let lp = core.view(c.at(1.0)).last_primitive.cloned().unwrap();
    assert_eq!(lp.outcome, PrimitiveOutcome::Faulted);
    assert_eq!(lp.outcome_detail.as_deref(), Some("too_many_on"));
    let t = c.at(1.0 + settle_s());
    core.handle(seen(0.005, 0.0, t), t);
    let out = core.drain();
    assert!(out.iter().any(|o| matches!(
        o,
        Output::Record(RecordEvent::Primitive { outcome, .. }) if outcome == "faulted:too_many_on"
    )));
}

#[test]
fn a_stale_pose_holds_the_robot_and_aborts_the_flight() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    // Frames keep coming, the robot's markers do not.
    for i in 1..=12 {
        let t = c.at(0.1 * f64::from(i));
        core.handle(
            Input::Sample(Sample {
                captured_at: t,
                robot: None,
                goal: None,
            }),
            t,
        );
        core.handle(Input::Tick, t);
    }
    let out = core.drain();
    assert_eq!(aborts(&out), 1);
    assert_eq!(core.mission().holds(), vec![HoldReason::PoseStale]);
    assert_eq!(core.mission().state(), MissionState::Paused);
}

#[test]
fn the_pose_back_clears_the_hold_and_seeking_goes_on() {
    let c = Clock::new();
    let mut core = greedy();
    seek(&mut core, &c, (0.0, 0.0), (0.3, 0.0));
    core.handle(ended(RunOutcome::Completed), c.at(1.0));
    core.handle(Input::Tick, c.at(1.5));
    assert_eq!(core.mission().state(), MissionState::Paused);
    core.drain();
    core.handle(seen(0.01, 0.0, c.at(1.6)), c.at(1.6));
    core.handle(Input::Tick, c.at(1.6));
    let out = core.drain();
    assert!(core.mission().holds().is_empty());
    assert_eq!(launches(&out).len(), 1, "measured, then the next primitive");
}

#[test]
fn no_frames_at_all_is_camera_lost_not_a_stale_pose() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    core.handle(Input::Tick, c.at(1.5));
    assert_eq!(core.mission().holds(), vec![HoldReason::CameraLost]);
    assert_eq!(aborts(&core.drain()), 1);
}

#[test]
fn a_hold_longer_than_the_limit_aborts_the_goal_as_camera() {
    let c = Clock::new();
    let mut core = greedy();
    seek(&mut core, &c, (0.0, 0.0), (0.3, 0.0));
    core.handle(Input::Tick, c.at(1.5));
    core.handle(Input::Tick, c.at(11.6));
    let rec = last_outcome(&core);
    assert_eq!(rec.outcome, GoalOutcome::Aborted);
    assert_eq!(rec.reason, Some(AbortReason::Camera));
}

#[test]
fn the_link_down_holds_and_aborts_then_up_resumes() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    core.handle(Input::Link { up: false }, c.at(0.5));
    assert_eq!(aborts(&core.drain()), 1);
    assert_eq!(core.mission().holds(), vec![HoldReason::LinkDown]);
    core.handle(
        ended(RunOutcome::SinkFailed("the link is down".into())),
        c.at(0.6),
    );
    assert_eq!(
        core.view(c.at(0.6)).last_primitive.unwrap().outcome,
        PrimitiveOutcome::LinkFailed
    );
    let t = c.at(0.6 + settle_s());
    core.handle(seen(0.0, 0.0, t), t);
    core.handle(Input::Link { up: true }, t);
    assert_eq!(core.mission().state(), MissionState::Seeking);
    assert_eq!(launches(&core.drain()).len(), 1);
}

#[test]
fn link_lost_abandons_the_flight_and_manual_runs_need_the_link() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    core.run_primitive("lead0", c.at(0.0)).unwrap();
    core.drain();
    core.handle(Input::LinkLost, c.at(0.2));
    assert_eq!(aborts(&core.drain()), 1);
    core.handle(ended(RunOutcome::SinkFailed("link down".into())), c.at(0.3));
    assert!(matches!(
        core.run_primitive("lead0", c.at(1.0)),
        Err(ControlError::Unavailable(_))
    ));
}

#[test]
fn estop_aborts_the_flight_latches_and_resume_releases() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    core.stop(c.at(0.5));
    let out = core.drain();
    assert_eq!(
        (aborts(&out), all_offs(&out)),
        (1, 0),
        "one all-off: the executor's"
    );
    assert!(core.view(c.at(0.5)).estop);
    assert_eq!(core.mission().state(), MissionState::Estop);
    let rec = last_outcome(&core);
    assert_eq!(rec.reason, Some(AbortReason::Safety));
    assert_eq!(
        core.set_goal(point(0.3, 0.0), None, c.at(0.6)),
        Err(ControlError::EstopLatched)
    );
    core.handle(ended(RunOutcome::Faulted(TripReason::EStop)), c.at(0.6));
    core.resume(c.at(1.0)).unwrap();
    assert_eq!(core.mission().state(), MissionState::Idle);
    assert!(core.set_goal(point(0.3, 0.0), None, c.at(1.1)).is_ok());
}

#[test]
fn estop_with_nothing_in_flight_adds_no_all_off_and_resume_needs_a_stop() {
    let c = Clock::new();
    let mut core = greedy();
    assert_eq!(core.resume(c.at(0.0)), Err(ControlError::NotStopped));
    core.stop(c.at(0.1));
    let out = core.drain();
    assert_eq!(
        (aborts(&out), all_offs(&out)),
        (0, 0),
        "the direct path sent it"
    );
    assert!(matches!(
        core.run_primitive("lead0", c.at(0.2)),
        Err(ControlError::EstopLatched)
    ));
}

#[test]
fn the_planner_switches_only_idle_and_a_parked_one_comes_back() {
    let c = Clock::new();
    let mut core = greedy();
    seek(&mut core, &c, (0.0, 0.0), (0.3, 0.0));
    assert!(core.planner_switch_refused().is_some());
    assert!(matches!(
        core.switch_planner(PlannerKind::Learned, None),
        Err(ControlError::Unavailable(_))
    ));
    core.clear_goal(c.at(0.1)).unwrap();
    core.handle(ended(RunOutcome::Cancelled), c.at(0.2));
    assert_eq!(
        core.switch_planner(PlannerKind::Learned, None),
        Ok(PlannerKind::Learned)
    );
    assert_eq!(core.navigator().planner().name(), "learned");
    assert!(core.has_parked(PlannerKind::Greedy));
    assert_eq!(
        core.switch_planner(PlannerKind::Greedy, None),
        Ok(PlannerKind::Greedy)
    );
    assert!(!core.has_parked(PlannerKind::Greedy));
    assert!(
        core.switch_planner(PlannerKind::Oracle, None).is_err(),
        "no simulator truth in the daemon"
    );
}

#[test]
fn a_manual_primitive_runs_when_idle_is_measured_and_not_learned_from() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    core.run_primitive("lead1", c.at(0.0)).unwrap();
    let out = core.drain();
    let l = launches(&out);
    assert_eq!(l.len(), 1);
    assert_eq!(l[0].primitive.name, "lead1");
    assert_eq!(l[0].basis, None, "no decision, no latency basis");
    assert_eq!(core.mission().state(), MissionState::Manual);
    assert_eq!(
        core.run_primitive("lead1", c.at(0.1)),
        Err(ControlError::Busy)
    );
    core.handle(ended(RunOutcome::Completed), c.at(2.0));
    assert_eq!(core.mission().state(), MissionState::Idle);
    let t = c.at(2.0 + settle_s());
    core.handle(seen(0.0, 0.02, t), t);
    let out = core.drain();
    assert_eq!(measured(&out).len(), 1);
    assert!(out.iter().any(|o| matches!(
        o,
        Output::Record(RecordEvent::RunEnd { reason }) if reason == "manual primitive done"
    )));
    assert_eq!(core.navigator().executed(), 0, "not learned from");
}

#[test]
fn a_manual_primitive_is_refused_by_name_or_while_a_goal_is_set() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    match core.run_primitive("lead9", c.at(0.0)) {
        Err(ControlError::UnknownPrimitive { known, .. }) => {
            assert!(known.contains("lead0"), "{known}")
        }
        other => panic!("{other:?}"),
    }
    core.set_goal(point(0.3, 0.0), None, c.at(0.0)).unwrap();
    core.handle(ended(RunOutcome::Completed), c.at(2.0));
    assert!(matches!(
        core.run_primitive("lead0", c.at(2.1)),
        Err(ControlError::NotIdle(MissionState::Seeking))
    ));
}

#[test]
fn a_followed_marker_is_sought_held_when_unseen_and_sought_again_when_it_moves() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(marker((0.0, 0.0), Some((0.02, 0.0)), c.at(0.0)), c.at(0.0));
    core.set_goal(
        GoalSpec::Follow {
            follow: FollowTarget::GoalMarker,
        },
        None,
        c.at(0.0),
    )
    .unwrap();
    assert!(launches(&core.drain()).is_empty());
    assert_eq!(core.mission().state(), MissionState::Reached);
    // The marker moves away: seek again.
    core.handle(marker((0.0, 0.0), Some((0.2, 0.0)), c.at(0.5)), c.at(0.5));
    assert_eq!(core.mission().state(), MissionState::Seeking);
    core.handle(marker((0.0, 0.0), Some((0.2, 0.0)), c.at(0.6)), c.at(0.6));
    assert_eq!(launches(&core.drain()).len(), 1);
    // The marker unseen: held.
    core.handle(marker((0.0, 0.0), None, c.at(0.7)), c.at(0.7));
    core.handle(Input::Tick, c.at(0.7));
    assert_eq!(core.mission().holds(), vec![HoldReason::GoalUnseen]);
    assert_eq!(aborts(&core.drain()), 1);
}

#[test]
fn the_navigator_giving_up_aborts_with_its_reason() {
    let c = Clock::new();
    let mut core = greedy_with(PlannerConfig {
        max_primitives: 1,
        ..PlannerConfig::default()
    });
    seek(&mut core, &c, (0.0, 0.0), (0.3, 0.0));
    core.handle(ended(RunOutcome::Completed), c.at(2.0));
    core.drain();
    let t = c.at(3.0);
    core.handle(seen(0.01, 0.0, t), t);
    let out = core.drain();
    assert!(launches(&out).is_empty());
    assert_eq!(all_offs(&out), 1);
    assert_eq!(last_outcome(&core).reason, Some(AbortReason::MaxPrimitives));
}

#[test]
fn a_reload_is_refused_in_flight_and_restarts_the_leg_idle() {
    let c = Clock::new();
    let mut core = greedy();
    launched(&mut core, &c, 0.3);
    assert_eq!(
        core.install_library(library(), c.at(0.5)),
        Err(ControlError::Busy)
    );
    core.handle(ended(RunOutcome::Completed), c.at(2.0));
    let n = core.install_library(library(), c.at(2.1)).unwrap();
    assert_eq!(n, 5);
    assert!(
        !core.measuring(),
        "the old library's measurement is dropped"
    );
    assert_eq!(core.mission().state(), MissionState::Seeking);
    assert_eq!(launches(&core.drain()).len(), 1, "the leg starts afresh");
}

#[test]
fn shutdown_ends_the_goal() {
    let c = Clock::new();
    let mut core = greedy();
    seek(&mut core, &c, (0.0, 0.0), (0.3, 0.0));
    core.shutdown(c.at(1.0));
    assert_eq!(last_outcome(&core).reason, Some(AbortReason::Shutdown));
}

#[test]
fn the_learned_planner_asks_to_persist_after_each_measured_primitive() {
    let c = Clock::new();
    let lib = library();
    let config = PlannerConfig {
        kind: PlannerKind::Learned,
        ..PlannerConfig::default()
    };
    let start = LearnedModel::new(&lib.nominal_models(), &config.learned);
    let planner = planner::build(
        PlannerKind::Learned,
        &lib.nominal_models(),
        &config,
        Some(start),
        None,
    )
    .unwrap();
    let mut core = PilotCore::new(settings(config), lib.clone(), planner, true);
    core.handle(Input::Link { up: true }, c.at(0.0));
    launched(&mut core, &c, 0.3);
    core.handle(ended(RunOutcome::Completed), c.at(2.0));
    let t = c.at(3.0);
    core.handle(seen(0.02, 0.0, t), t);
    let out = core.drain();
    assert_eq!(count(&out, |o| matches!(o, Output::SaveLearned(_))), 1);
    // A library whose nominal models differ sets the estimate aside.
    let mut other = (*lib).clone();
    other.primitives[0].nominal.r_m = 0.07;
    core.handle(ended(RunOutcome::Cancelled), c.at(3.1));
    core.clear_goal(c.at(3.2)).unwrap();
    core.drain();
    core.install_library(Arc::new(other), c.at(3.3)).unwrap();
    assert_eq!(
        count(&core.drain(), |o| matches!(o, Output::SetAsideLearned)),
        1
    );
}

#[test]
fn eta_and_status_view_follow_the_goal() {
    let c = Clock::new();
    let mut core = greedy();
    assert_eq!(core.eta_s(), None);
    seek(&mut core, &c, (0.0, 0.0), (0.255, 0.0));
    let eta = core.eta_s().expect("an eta");
    // 0.225 m over the 5 cm nominal step: 5 primitives of 2 s.
    assert!((eta - 10.0).abs() < 1e-9, "{eta}");
    let v = core.view(c.at(1.0));
    assert_eq!(v.goal_point, Some(Vec2::new(0.255, 0.0)));
    assert!(v.feedback.is_some());
    assert_eq!(v.last_pose.map(|p| p.at), Some(c.at(0.0)));
}

#[test]
fn a_tick_alone_never_launches_and_drain_empties() {
    let c = Clock::new();
    let mut core = greedy();
    core.handle(Input::Tick, c.at(0.0));
    assert!(launches(&core.drain()).is_empty());
    assert!(core.drain().is_empty());
}

/// A trial plays primitives that are not the core's library, back to back as
/// manual primitives, each measured by the first pose after its settle tail;
/// the e-stop ends it with the flight aborted and nothing launched after.
#[test]
fn a_trial_plays_its_own_primitives_measured_and_the_estop_ends_it() {
    let c = Clock::new();
    let mut core = greedy();
    let lib = library();
    let plan = || TrialPlan {
        primitives: vec![lib.primitives[2].clone()],
        iterations: 3,
    };
    assert!(
        matches!(
            core.start_trial(plan(), c.at(0.0)),
            Err(ControlError::Trial(_))
        ),
        "no pose: refused"
    );
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    core.drain();
    let v = core
        .start_trial(plan(), c.at(0.1))
        .expect("the trial starts");
    assert_eq!((v.state, v.planned), (TrialState::Running, 3));
    let out = core.drain();
    let l = launches(&out);
    assert_eq!(l.len(), 1);
    assert_eq!(l[0].primitive.name, "lead2");
    assert_eq!(core.mission().state(), MissionState::Manual);
    assert!(core.start_trial(plan(), c.at(0.2)).is_err());
    assert_eq!(
        core.run_primitive("lead0", c.at(0.2)),
        Err(ControlError::Busy)
    );
    // Ended; the pose before the settle tail's end does not measure it.
    let settle = f64::from(lib.primitives[2].settle_ms) / 1000.0;
    core.handle(ended(RunOutcome::Completed), c.at(3.0));
    core.handle(seen(0.0, 0.01, c.at(3.0)), c.at(3.0));
    assert!(launches(&core.drain()).is_empty());
    let t1 = 3.0 + settle + 0.05;
    core.handle(seen(0.0, 0.02, c.at(t1)), c.at(t1));
    let out = core.drain();
    assert_eq!(launches(&out).len(), 1, "the next iteration at once");
    let v = core.trial_view(c.at(t1)).expect("a trial");
    assert_eq!(v.measured, 1);
    let it = &v.iterations[0];
    assert!((it.distance_cm - 2.0).abs() < 1e-9, "{it:?}");
    assert!((it.cycle_s - (t1 - 0.1)).abs() < 1e-9, "{it:?}");
    // Not learned from, the core's own library untouched.
    assert_eq!(core.library().primitives.len(), 5);
    core.stop(c.at(t1 + 0.5));
    let out = core.drain();
    assert_eq!(aborts(&out), 1);
    let v = core.trial_view(c.at(t1 + 0.5)).expect("a trial");
    assert_eq!(v.state, TrialState::Estop);
    core.handle(ended(RunOutcome::Cancelled), c.at(t1 + 0.6));
    let t2 = t1 + 0.6 + settle + 0.1;
    core.handle(seen(0.0, 0.03, c.at(t2)), c.at(t2));
    assert!(
        launches(&core.drain()).is_empty(),
        "nothing after the e-stop"
    );
    assert_eq!(core.trial_view(c.at(t2)).map(|v| v.measured), Some(1));
}

/// A trial is refused while a goal is set; a goal set during a trial ends it;
/// an iteration the executor did not complete fails it.
#[test]
fn a_trial_needs_idle_yields_to_a_goal_and_fails_on_an_incomplete_iteration() {
    let c = Clock::new();
    let mut core = greedy();
    let lib = library();
    let plan = || TrialPlan {
        primitives: vec![lib.primitives[0].clone()],
        iterations: 2,
    };
    core.handle(seen(0.0, 0.0, c.at(0.0)), c.at(0.0));
    core.set_goal(point(0.2, 0.0), None, c.at(0.0))
        .expect("goal");
    let e = core.start_trial(plan(), c.at(0.1)).unwrap_err();
    assert!(e.to_string().contains("idle"), "{e}");
    core.clear_goal(c.at(0.2)).expect("cleared");
    core.handle(ended(RunOutcome::Cancelled), c.at(0.3));
    core.handle(seen(0.0, 0.0, c.at(2.0)), c.at(2.0));
    core.drain();
    core.start_trial(plan(), c.at(2.0))
        .expect("idle again: starts");
    core.set_goal(point(0.2, 0.0), None, c.at(2.1))
        .expect("goal");
    let v = core.trial_view(c.at(2.1)).expect("a trial");
    assert_eq!(v.state, TrialState::Cancelled);
    core.drain();
    core.clear_goal(c.at(2.2)).expect("cleared");
    core.handle(ended(RunOutcome::Cancelled), c.at(2.3));
    core.handle(seen(0.0, 0.0, c.at(4.0)), c.at(4.0));
    core.drain();
    core.start_trial(plan(), c.at(4.0)).expect("starts");
    assert_eq!(launches(&core.drain()).len(), 1);
    core.handle(ended(RunOutcome::NotCooled), c.at(4.1));
    core.handle(seen(0.0, 0.0, c.at(6.0)), c.at(6.0));
    let v = core.trial_view(c.at(6.0)).expect("a trial");
    assert_eq!(v.state, TrialState::Failed);
    assert!(v.reason.unwrap().contains("not_cooled"));
    assert!(launches(&core.drain()).is_empty());
}
