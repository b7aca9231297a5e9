//! The pilot core's outputs carried out by its shell, one at a time (a launch
//! that finds nothing in flight is `Pilot::perform`'s, which starts it): an
//! abort cancels the flight (it ends with its closing all-off at its next
//! poll), an all-off with nothing in flight goes to the link on a task of its
//! own, records go to the recorder (a goal's end to
//! the log as well), the learned estimate to its store. At shutdown it drops
//! the primitive in flight, commands an acknowledged all-off and performs the
//! core's last records.
//!
//! It decides nothing: what to do and when is the core's.

use std::time::{Duration, Instant};

use tracing::{info, warn};

use super::Pilot;
use crate::link::LinkError;
use crate::pilot::{FlightEnd, Input, Output};
use crate::primitives::executor::RunOutcome;
use crate::recorder::RecordEvent;

impl Pilot {
    pub(super) fn perform_one(&mut self, out: Output, now: Instant) {
        match out {
            // Started by `perform` when nothing flies; the core never
            // launches while one does: refused, as its report.
            Output::Launch(_) => {
                tracing::error!("a launch while a primitive flies: refused");
                let outcome = RunOutcome::SinkFailed("the executor is busy".into());
                self.core
                    .handle(Input::FlightEnded(FlightEnd { outcome }), now);
            }
            // The flight ends with its closing all-off at its next poll.
            Output::Abort => {
                if let Some(f) = self.flight.as_mut() {
                    f.cancel();
                }
            }
            Output::AllOff => {
                // Queued now, in order with the flight's commands; its ack
                // is watched on a task.
                let off = self.parts.link.all_off();
                tokio::spawn(async move {
                    match off.await {
                        // A newer state command (the next launch's first
                        // mask) replaced it before its ack: the robot's
                        // state is that one's, as it should be.
                        Ok(_) | Err(LinkError::Superseded) => {}
                        Err(e) => warn!("all-off: {e}"),
                    }
                });
            }
            Output::Record(ev) => {
                // The daemon's log (the headless loops of the bench and the
                // learner run the same core without it).
                if let RecordEvent::Lifecycle {
                    goal_id,
                    event: "ended",
                    detail,
                } = &ev
                {
                    info!(goal_id, outcome = %detail["outcome"], reason = %detail["reason"], "goal ended");
                }
                self.parts.recorder.record(ev)
            }
            Output::SaveLearned(model) => {
                if let Some(s) = &self.learned {
                    s.save_in_background(model);
                }
            }
            Output::SetAsideLearned => {
                if let Some(s) = &self.learned {
                    s.set_aside();
                }
            }
        }
    }

    /// The shell's last turn: everything off, acknowledged within 600 ms,
    /// then the core's last records, the learned estimate and the recording
    /// closed.
    pub(super) async fn shutdown(&mut self) {
        info!("pilot: turning everything off");
        // The all-off below is the flight's closing one.
        self.flight = None;
        self.safety.shutdown(self.books(Instant::now()));
        match tokio::time::timeout(Duration::from_millis(600), self.parts.link.all_off()).await {
            Ok(Ok(ack)) => info!(applied = ack.applied.bits(), "all off acknowledged"),
            Ok(Err(e)) => warn!("shutdown all-off: {e}"),
            Err(_) => warn!("shutdown all-off: no answer in time"),
        }
        self.core.shutdown(Instant::now());
        // The closing all-off went out above; only the records are left.
        for out in self.core.drain() {
            if let Output::Record(ev) = out {
                self.parts.recorder.record(ev);
            }
        }
        if let (Some(store), Some(model)) = (&self.learned, self.core.learned_model()) {
            store.save_pending(model);
        }
        self.parts.recorder.close().await;
        self.publish();
    }
}
