//! The executor in simulated time (`tokio::time::pause`): it plays the stock
//! primitives' schedules at their times through the supervisor, waits for springs to
//! cool between primitives, and ends all-off on completion, cancellation, e-stop,
//! stale pose and sink failure.

use std::path::Path;
use std::time::Duration;

use brittlestar::primitives::executor::{
    Busy, ExecutionReport, Executor, ExecutorConfig, Player, RecordingSink, RunOutcome,
};
use brittlestar::primitives::PrimitiveLibrary;
use brittlestar::safety::{SafetyConfig, SafetyHandle, SafetySupervisor, TripReason};
use brittlestar_protocol::Mask;
use tokio_util::sync::CancellationToken;

fn library() -> PrimitiveLibrary {
    PrimitiveLibrary::load(Path::new("config/primitives.toml")).unwrap()
}

/// A supervisor fed by a simulated camera and link every 50 ms until `camera` is
/// cancelled.
fn live_safety(camera: &CancellationToken) -> SafetyHandle {
    let safety = SafetyHandle::new(SafetySupervisor::new(SafetyConfig::default()));
    safety.pose_seen();
    safety.link_heard();
    let s = safety.clone();
    let stop = camera.clone();
    tokio::spawn(async move {
        loop {
            tokio::select! {
                _ = stop.cancelled() => break,
                _ = tokio::time::sleep(Duration::from_millis(50)) => {
                    s.pose_seen();
                    s.link_heard();
                }
            }
        }
    });
    safety
}

/// The stock library, a live supervisor and the camera that keeps it fed.
struct Rig {
    lib: PrimitiveLibrary,
    camera: CancellationToken,
    safety: SafetyHandle,
}

impl Rig {
    fn new() -> Self {
        let camera = CancellationToken::new();
        let safety = live_safety(&camera);
        Rig {
            lib: library(),
            camera,
            safety,
        }
    }

    fn executor(&self, sink: RecordingSink) -> Executor<RecordingSink> {
        Executor::new(sink, self.safety.clone(), ExecutorConfig::default())
    }
}

/// Plays primitive `i` of `lib` to its end, uncancelled.
async fn run(
    exec: &mut Executor<RecordingSink>,
    lib: &PrimitiveLibrary,
    i: usize,
) -> ExecutionReport {
    exec.run(&lib.primitives[i], &CancellationToken::new())
        .await
}

/// Does `f` after `ms` of (paused) time.
fn after(ms: u64, f: impl FnOnce() + Send + 'static) {
    tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(ms)).await;
        f();
    });
}

/// When the last command went out; it must be the all-off.
fn last_all_off(exec: &Executor<RecordingSink>) -> Duration {
    let (at, mask, _) = *exec.sink().sent.last().expect("a command was sent");
    assert_eq!(mask, Mask::EMPTY, "the last command is not the all-off");
    at
}

#[tokio::test(start_paused = true)]
async fn plays_the_schedule_at_its_times_and_ends_all_off() {
    let rig = Rig::new();
    let mut exec = rig.executor(RecordingSink::new());
    let p = &rig.lib.primitives[0];
    let report = run(&mut exec, &rig.lib, 0).await;
    assert_eq!(report.outcome, RunOutcome::Completed);
    assert!(report.trips.is_empty(), "{:?}", report.trips);
    assert!(report.all_off_acked);
    let schedule = p.schedule();
    let sent = &exec.sink().sent;
    // Every command at its planned time (paused clock: exact), then the closing all-off.
    assert_eq!(sent.len(), schedule.len() + 1);
    for (cmd, (at, mask, lease)) in schedule.iter().zip(sent) {
        assert_eq!(at.as_millis() as u32, cmd.t_ms);
        assert_eq!(*mask, cmd.mask);
        assert!(*lease <= cmd.lease_ms);
    }
    assert_eq!(sent.last().unwrap().1, Mask::EMPTY);
    assert_eq!(report.ended_ms - report.started_ms, p.active_ms() as u64);
    assert_eq!(
        report.acked_masks(),
        schedule.iter().map(|c| c.mask).collect::<Vec<_>>()
    );
    assert_eq!(rig.safety.status().on_mask, Mask::EMPTY);
    rig.camera.cancel();
}

#[tokio::test(start_paused = true)]
async fn waits_for_springs_to_cool_between_primitives() {
    let rig = Rig::new();
    let mut exec = rig.executor(RecordingSink::new());
    // lead2 ends with limb1.ccw sweeping back; lead0 starts with it sweeping fore.
    let first = run(&mut exec, &rig.lib, 2).await;
    assert_eq!(first.outcome, RunOutcome::Completed);
    let second = run(&mut exec, &rig.lib, 0).await;
    assert_eq!(second.outcome, RunOutcome::Completed);
    assert!(second.cooling_wait_ms > 0, "{second:?}");
    assert!(second.trips.is_empty(), "clipped: {:?}", second.trips);
    rig.camera.cancel();
}

#[tokio::test(start_paused = true)]
async fn cancellation_stops_at_once_with_all_off() {
    let rig = Rig::new();
    let mut exec = rig.executor(RecordingSink::new());
    let cancel = CancellationToken::new();
    let c = cancel.clone();
    after(1000, move || c.cancel());
    let report = exec.run(&rig.lib.primitives[0], &cancel).await;
    assert_eq!(report.outcome, RunOutcome::Cancelled);
    assert_eq!(last_all_off(&exec), Duration::from_millis(1000));
    assert_eq!(rig.safety.status().on_mask, Mask::EMPTY);
    rig.camera.cancel();
}

#[tokio::test(start_paused = true)]
async fn estop_ends_the_run_within_one_tick() {
    let rig = Rig::new();
    let s = rig.safety.clone();
    after(1234, move || {
        s.estop();
    });
    let mut exec = rig.executor(RecordingSink::new());
    let report = run(&mut exec, &rig.lib, 1).await;
    assert_eq!(report.outcome, RunOutcome::Faulted(TripReason::EStop));
    let at = last_all_off(&exec);
    assert!(at <= Duration::from_millis(1234 + 50), "{at:?}");
    // Latched: the next run does not turn anything on until resume.
    let again = run(&mut exec, &rig.lib, 1).await;
    assert_eq!(again.outcome, RunOutcome::Faulted(TripReason::EStop));
    assert!(rig.safety.resume());
    rig.camera.cancel();
}

#[tokio::test(start_paused = true)]
async fn a_stale_pose_cuts_off_within_timeout_plus_a_tick() {
    let rig = Rig::new();
    let c = rig.camera.clone();
    // The camera stops (and with it the link keep-alive).
    after(300, move || c.cancel());
    let mut exec = rig.executor(RecordingSink::new());
    let report = run(&mut exec, &rig.lib, 3).await;
    assert!(
        matches!(report.outcome, RunOutcome::Faulted(_)),
        "{:?}",
        report.outcome
    );
    // Last pose at 300 ms, timeout 1000 ms, one 50 ms tick.
    let at = last_all_off(&exec);
    assert!(at <= Duration::from_millis(300 + 1000 + 50), "{at:?}");
}

#[tokio::test(start_paused = true)]
async fn a_failing_sink_ends_the_run() {
    let rig = Rig::new();
    let mut sink = RecordingSink::new();
    sink.fail_after = Some(2);
    let mut exec = rig.executor(sink);
    let report = run(&mut exec, &rig.lib, 4).await;
    assert!(
        matches!(report.outcome, RunOutcome::SinkFailed(_)),
        "{:?}",
        report.outcome
    );
    assert!(!report.all_off_acked);
    rig.camera.cancel();
}

/// The daemon's `Player`: one primitive at a time on a task of its own; a
/// second launch while one flies is refused (`Busy`), the report comes back
/// when it ends and the executor is idle again; an abort ends it at once with
/// the all-off; with nothing in flight `ended` never resolves.
#[tokio::test(start_paused = true)]
async fn the_player_flies_one_primitive_at_a_time_and_an_abort_ends_it_all_off() {
    let rig = Rig::new();
    let mut player = Player::new(rig.executor(RecordingSink::new()));
    let p = rig.lib.primitives[0].clone();
    player
        .launch(p.clone(), None, CancellationToken::new(), None)
        .expect("idle: it launches");
    assert_eq!(
        player.launch(p.clone(), None, CancellationToken::new(), None),
        Err(Busy)
    );
    let report = player.ended().await.expect("the task ends");
    assert_eq!(report.outcome, RunOutcome::Completed);
    assert_eq!(report.ended_ms - report.started_ms, p.active_ms() as u64);
    // Idle again: the next launch is taken, and an abort 300 ms in ends it.
    player
        .launch(p.clone(), None, CancellationToken::new(), None)
        .expect("idle again after the report");
    tokio::time::sleep(Duration::from_millis(300)).await;
    player.abort();
    let report = player.ended().await.expect("the task ends");
    assert_eq!(report.outcome, RunOutcome::Cancelled);
    assert!(report.all_off_acked);
    assert_eq!(rig.safety.status().on_mask, Mask::EMPTY);
    // Nothing in flight: `ended` stays pending.
    let pending = tokio::time::timeout(Duration::from_secs(5), player.ended()).await;
    assert!(pending.is_err(), "ended resolved with nothing in flight");
    rig.camera.cancel();
}
