//! The primitive in flight on the pilot's shell: the executor's sans-IO core
//! ([`ExecutorCore`]) played through the pilot's own supervisor on the pilot's
//! own task. A launch from the core makes one ([`Flight::new`], in
//! `Pilot::perform_one`); the shell polls it ([`Flight::fly`]) in
//! `Pilot::perform` after every turn. What it waits for between polls (the
//! robot's answer to the one command out, or the time it asked to be woken)
//! is [`Flight::next`], one arm of the shell's `select!`; the answer goes back
//! to the executor's core in `Pilot::on_flight`, the report of an ended run to
//! the pilot core in `Pilot::flight_ended`. A planned primitive's first mask
//! leaves with its decision basis and the time it was handed to the link
//! ([`FrameBasis`]).
//!
//! It decides nothing (the executor's core and the supervisor do) and holds no
//! lock: the supervisor is the shell's, by value, and the only way to the port
//! is the [`LinkHandle`].

use std::future::Future;
use std::pin::Pin;
use std::time::{Duration, Instant};

use brittlestar_protocol::AckResult;

use super::Pilot;
use crate::link::{FrameBasis, LinkError, LinkHandle, LinkRequest};
use crate::pilot::{FlightEnd, Input};
use crate::primitives::executor::{
    DecisionBasis, ExecutionReport, ExecutorConfig, ExecutorCore, Next, Outgoing, RunOutcome,
    SinkAck, SinkError,
};
use crate::primitives::validate::RunGuard;
use crate::primitives::Primitive;
use crate::safety::SafetySupervisor;

/// The command out, until the robot answers it.
type Answer = Pin<Box<dyn Future<Output = Result<SinkAck, SinkError>> + Send>>;

/// One primitive's run on the shell.
pub(super) struct Flight {
    exec: ExecutorCore,
    /// When the core asked to be polled again (no command out).
    wake: Option<Instant>,
    /// The command out, waiting for its answer.
    out: Option<Answer>,
    /// Keeps library reloads out while it flies.
    _guard: Option<RunGuard>,
}

/// What a flight waited for.
pub(super) enum Awaited {
    /// The robot's answer to the command out.
    Answer(Result<SinkAck, SinkError>),
    /// The time it asked to be woken came.
    Wake,
}

impl Flight {
    /// A run of `primitive` asked for at `books` (the supervisor's time line).
    pub fn new(
        primitive: &Primitive,
        basis: Option<DecisionBasis>,
        guard: Option<RunGuard>,
        books: Duration,
    ) -> Self {
        Self {
            exec: ExecutorCore::new(primitive, ExecutorConfig::default(), books, basis),
            wake: None,
            out: None,
            _guard: guard,
        }
    }

    /// Asks the run to stop: it ends with its closing all-off at its next poll
    /// (after the answer, when a command is out).
    pub fn cancel(&mut self) {
        self.exec.cancel();
    }

    /// Polls the flight in `slot` at `now` (`epoch` is the origin of the
    /// supervisor's time line) unless a command is out: a command goes to the
    /// link (a planned primitive's first mask with its basis and the time it
    /// was handed over), a wait sets the wake; the report once the run ended
    /// (the slot is empty then).
    pub fn fly(
        slot: &mut Option<Flight>,
        safety: &mut SafetySupervisor,
        link: &LinkHandle,
        epoch: Instant,
        now: Instant,
    ) -> Option<ExecutionReport> {
        let f = slot.as_mut()?;
        if f.out.is_some() {
            return None;
        }
        let out = match f.exec.poll(safety, now.saturating_duration_since(epoch)) {
            Next::Send(out) => out,
            Next::WaitUntil(at) => {
                f.wake = Some(epoch + at);
                return None;
            }
            Next::Done => return slot.take().map(|f| f.exec.into_report()),
        };
        // Handed to the link now; the answer comes from `Flight::next`.
        f.wake = None;
        let request = match out {
            Outgoing::Actuate { mask, basis } => LinkRequest::Actuate {
                mask,
                basis: basis.map(|b| FrameBasis {
                    captured: b.captured,
                    decided: b.decided,
                    handed: Instant::now(),
                }),
            },
            Outgoing::AllOff => LinkRequest::AllOff,
        };
        let ack = link.send(request);
        f.out = Some(Box::pin(async move { sink_ack(ack.await) }));
        None
    }

    /// What the flight in `slot` waits for; pending while nothing flies or it
    /// needs a poll. Cancel-safe: a command out stays out when another arm of
    /// the shell's `select!` wins.
    pub async fn next(slot: &mut Option<Flight>) -> Awaited {
        let Some(f) = slot.as_mut() else {
            return std::future::pending().await;
        };
        if let Some(answer) = f.out.as_mut() {
            let r = answer.await;
            f.out = None;
            return Awaited::Answer(r);
        }
        match f.wake {
            Some(at) => {
                tokio::time::sleep_until(tokio::time::Instant::from_std(at)).await;
                f.wake = None;
                Awaited::Wake
            }
            None => std::future::pending().await,
        }
    }
}

impl Pilot {
    /// The flight's answer goes to its core; a wake needs only the poll that
    /// `perform` makes.
    pub(super) fn on_flight(&mut self, a: Awaited) {
        let books = self.books(Instant::now());
        if let (Some(f), Awaited::Answer(r)) = (self.flight.as_mut(), a) {
            f.exec.on_sent(&mut self.safety, books, r);
        }
    }

    /// An ended run: counted, and reported to the core.
    pub(super) fn flight_ended(&mut self, report: ExecutionReport, now: Instant) {
        self.parts.metrics.primitives_run.inc();
        if report.outcome != RunOutcome::Completed {
            self.parts.metrics.primitives_aborted.inc();
        }
        let end = FlightEnd {
            outcome: report.outcome,
        };
        self.core.handle(Input::FlightEnded(end), now);
    }
}

/// The link's answer as the executor's core takes it.
fn sink_ack(r: Result<brittlestar_protocol::Ack, LinkError>) -> Result<SinkAck, SinkError> {
    match r {
        Ok(ack) => match ack.result {
            AckResult::Ok | AckResult::Partial => Ok(SinkAck {
                applied: ack.applied,
                refused: ack.refused,
            }),
            other => Err(SinkError::Rejected(format!("{other:?}"))),
        },
        Err(LinkError::Timeout { .. }) => Err(SinkError::Timeout(0)),
        Err(LinkError::Superseded) => Err(SinkError::Rejected("superseded".into())),
        Err(LinkError::Estopped) => Err(SinkError::Estop),
        Err(_) => Err(SinkError::LinkDown),
    }
}
