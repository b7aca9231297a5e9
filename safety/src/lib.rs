//! PATRICK's host-side safety rules: every mask on its way to the link passes through
//! [`SafetySupervisor::filter`], which enforces the project's safety invariants (ARCHITECTURE.md, "The daemon's actors") on the host,
//! independently of the robot's own timers:
//!
//! - per SMA: maximum continuous on-time, minimum off-time between on periods, and a
//!   rolling duty cycle; at most `max_simultaneous` SMAs on at once;
//! - stale pose (no fresh measurement) and lost link: nothing may turn on;
//! - e-stop: latched until an explicit [`SafetySupervisor::resume`];
//! - shutdown: all off, for good.
//!
//! A request that would break a rule is *clipped*: the offending bits are forced off
//! and the event is counted as a trip with its reason. The lease sent with a mask is
//! also bounded so that, even if the host never speaks again, no SMA can stay on past
//! its on-time or duty budget on the host's own accounting (the robot's lease then
//! turns it off). The supervisor keeps its books from what it let out: an SMA is on
//! from the command that turned it on until a command turned it off or its lease ran
//! out; that over-estimates on-time (the robot may have switched off earlier), which
//! is the safe side.
//!
//! This crate owns those rules and nothing else: a plain synchronous type with an
//! explicit clock (`now` is time since any fixed epoch, passed in by the caller). It
//! must not do I/O, read a clock or know about tokio: the caller sends what
//! [`Decision`] says. The daemon's pilot shell owns its one supervisor by value
//! (`src/daemon/pilot.rs`), and `src/safety.rs` re-exports these types. Only [`SafetySupervisor::filter`] makes a [`SupervisedMask`], so "only
//! supervised masks reach the link" holds by type.
//!
//! It is a crate of its own, `no_std` with `alloc` (a `VecDeque` of past on
//! intervals per SMA for the duty window), so that its tests build in seconds:
//! mutation testing (`make mutants`, docs/testing.md) rebuilds it per mutant without
//! the daemon. Features: `serde` (the `[safety]` TOML section, `/status`, the
//! recorder) and `tracing` (the daemon's log).
//!
//! The robot's firmware (`firmware/onboard`) does not use it: its rules are the
//! robot's own (per-SMA lease, max on-time, cooling, host watchdog, on the chip's
//! millisecond tick, without a heap), deliberately independent of the host's, so a
//! bug in one is caught by the other. The host's limits are checked at load to be
//! no looser than the robot's stock [`Limits::DEFAULT`].
#![cfg_attr(not(test), no_std)]

extern crate alloc;

use alloc::collections::{BTreeMap, VecDeque};
use alloc::string::{String, ToString};
use alloc::vec::Vec;
use alloc::{format, vec};
use core::time::Duration;

use brittlestar_protocol::{Limits, Mask, SMA_COUNT};
#[cfg(feature = "serde")]
use serde::{Deserialize, Serialize};

/// A `tracing` event when the `tracing` feature is on; nothing otherwise.
macro_rules! log {
    ($level:ident, $($arg:tt)*) => {
        #[cfg(feature = "tracing")]
        tracing::$level!($($arg)*);
    };
}

/// The `[safety]` section: host-side limits. They must never be looser than the
/// robot's stock [`Limits::DEFAULT`] (checked at load).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields, default)
)]
pub struct SafetyConfig {
    /// Longest continuous on-time of one SMA.
    pub max_on_ms: u32,
    /// Shortest off-time (cooling) between two on periods of one SMA.
    pub min_off_ms: u32,
    /// Most SMAs on at once.
    pub max_simultaneous: u8,
    /// Longest lease given with one command.
    pub max_lease_ms: u32,
    /// Rolling window of the duty-cycle rule.
    pub duty_window_ms: u32,
    /// Most on-time of one SMA within any `duty_window_ms`, in percent.
    pub max_duty_percent: f64,
    /// A pose older than this is stale: nothing may turn on.
    pub pose_timeout_ms: u32,
    /// With nothing heard from the link for this long it counts as lost.
    pub link_timeout_ms: u32,
    /// A bit whose remaining budget is shorter than this is not turned on (a lease
    /// that short would only flicker it).
    pub min_lease_ms: u32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            // Tighter than the robot's 3000 / 500: link latency (the robot's lease
            // starts when the frame arrives) cannot make the host's accounting wrong
            // by more than the difference.
            max_on_ms: 2500,
            min_off_ms: 600,
            max_simultaneous: 8,
            // Renewals every second plus a 200 ms margin fit; a dead host's last
            // lease runs out within 1.5 s (the robot's own ceiling is 2 s).
            max_lease_ms: 1500,
            duty_window_ms: 10_000,
            max_duty_percent: 70.0,
            pose_timeout_ms: 1000,
            link_timeout_ms: 1000,
            min_lease_ms: 20,
        }
    }
}

impl SafetyConfig {
    /// Checks ranges and that no limit is looser than the robot's: returns the key
    /// and a message a person can act on.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let robot = Limits::DEFAULT;
        if self.max_on_ms == 0 || self.max_on_ms > robot.max_on_ms {
            return Err((
                "max_on_ms",
                format!(
                    "must be 1..={} (the robot's own limit; the host may only be stricter)",
                    robot.max_on_ms
                ),
            ));
        }
        if self.min_off_ms < robot.min_off_ms {
            return Err((
                "min_off_ms",
                format!(
                    "must be at least {} (the robot's own limit)",
                    robot.min_off_ms
                ),
            ));
        }
        if self.max_simultaneous == 0 || self.max_simultaneous > robot.max_simultaneous {
            return Err((
                "max_simultaneous",
                format!("must be 1..={}", robot.max_simultaneous),
            ));
        }
        if self.max_lease_ms == 0 || self.max_lease_ms > robot.max_lease_ms {
            return Err((
                "max_lease_ms",
                format!("must be 1..={}", robot.max_lease_ms),
            ));
        }
        if self.duty_window_ms < self.max_on_ms {
            return Err((
                "duty_window_ms",
                "must be at least max_on_ms (a shorter window is not a duty cycle)".into(),
            ));
        }
        if !(self.max_duty_percent.is_finite()
            && self.max_duty_percent > 0.0
            && self.max_duty_percent <= 100.0)
        {
            return Err(("max_duty_percent", "must be in (0, 100]".into()));
        }
        if self.pose_timeout_ms == 0 {
            return Err(("pose_timeout_ms", "must be positive".into()));
        }
        if self.link_timeout_ms == 0 {
            return Err(("link_timeout_ms", "must be positive".into()));
        }
        if self.min_lease_ms == 0 || self.min_lease_ms > self.max_lease_ms {
            return Err(("min_lease_ms", "must be 1..=max_lease_ms".into()));
        }
        if self.duty_budget() < Duration::from_millis(u64::from(self.min_lease_ms)) {
            return Err((
                "max_duty_percent",
                format!(
                    "leaves {} ms of on-time per {} ms window, less than min_lease_ms ({}): \
                     no SMA could ever be switched on",
                    self.duty_budget().as_millis(),
                    self.duty_window_ms,
                    self.min_lease_ms
                ),
            ));
        }
        Ok(())
    }

    /// The most on-time of one SMA in a duty window.
    pub fn duty_budget(&self) -> Duration {
        Duration::from_secs_f64(self.duty_window_ms as f64 * self.max_duty_percent / 100_000.0)
    }
}

/// Why bits were kept off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum TripReason {
    MaxOnTime,
    MinOffTime,
    DutyCycle,
    TooManyOn,
    StalePose,
    LinkLost,
    EStop,
    Shutdown,
}

impl TripReason {
    pub const ALL: [TripReason; 8] = [
        TripReason::MaxOnTime,
        TripReason::MinOffTime,
        TripReason::DutyCycle,
        TripReason::TooManyOn,
        TripReason::StalePose,
        TripReason::LinkLost,
        TripReason::EStop,
        TripReason::Shutdown,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            TripReason::MaxOnTime => "max_on_time",
            TripReason::MinOffTime => "min_off_time",
            TripReason::DutyCycle => "duty_cycle",
            TripReason::TooManyOn => "too_many_on",
            TripReason::StalePose => "stale_pose",
            TripReason::LinkLost => "link_lost",
            TripReason::EStop => "estop",
            TripReason::Shutdown => "shutdown",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// One clipping event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
pub struct Trip {
    /// The bits it kept off.
    pub mask: Mask,
    pub reason: TripReason,
    /// Supervisor time, ms.
    pub at_ms: u64,
}

/// A mask with its lease that passed [`SafetySupervisor::filter`]: the only
/// thing the link's requests to actuate and the executor's outgoing commands hold. Its fields are
/// private and only this crate makes one, so "only supervised masks reach the
/// link" holds by type, not by convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisedMask {
    mask: Mask,
    lease_ms: u32,
}

impl SupervisedMask {
    /// Only the supervisor calls this (private to the crate).
    fn new(mask: Mask, lease_ms: u32) -> Self {
        Self { mask, lease_ms }
    }

    /// The SMAs to have on (all others off). Empty: all off.
    pub fn mask(&self) -> Mask {
        self.mask
    }

    /// The lease of every on bit, ms (0 when the mask is empty).
    pub fn lease_ms(&self) -> u32 {
        self.lease_ms
    }
}

/// What to send to the link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Decision {
    /// The SMAs to have on and their lease.
    out: SupervisedMask,
    /// Requested bits forced off.
    pub clipped: Mask,
    /// Why, per reason.
    pub trips: Vec<Trip>,
}

impl Decision {
    /// The SMAs to have on (all others off). Empty: send all-off.
    pub fn mask(&self) -> Mask {
        self.out.mask
    }

    /// The lease of every on bit (0 when the mask is empty).
    pub fn lease_ms(&self) -> u32 {
        self.out.lease_ms
    }

    /// What to hand the link.
    pub fn supervised(&self) -> SupervisedMask {
        self.out
    }

    pub fn is_all_off(&self) -> bool {
        self.out.mask.is_empty()
    }
}

/// The state an HTTP status shows.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(Serialize, Deserialize))]
pub struct SafetyStatus {
    /// SMAs on by the supervisor's books.
    pub on_mask: Mask,
    pub estop: bool,
    pub shutdown: bool,
    pub pose_stale: bool,
    pub link_up: bool,
    /// Trip counts by reason (`max_on_time`, ...).
    pub trips: BTreeMap<String, u64>,
    /// The most recent trips, newest last.
    pub recent_trips: Vec<Trip>,
}

#[derive(Debug, Clone, Default)]
struct Sma {
    /// When it turned on (it is on).
    on_since: Option<Duration>,
    /// When the robot will turn it off by itself.
    lease_until: Duration,
    /// When it last turned off (`None`: never was on).
    off_since: Option<Duration>,
    /// Past on intervals still inside the duty window.
    history: VecDeque<(Duration, Duration)>,
}

const RECENT_TRIPS: usize = 32;

/// The host-side safety supervisor. See the module documentation.
#[derive(Debug, Clone)]
pub struct SafetySupervisor {
    config: SafetyConfig,
    smas: Vec<Sma>,
    last_now: Duration,
    last_pose: Option<Duration>,
    last_link: Option<Duration>,
    link_down: bool,
    estop: bool,
    shutdown: bool,
    counts: [u64; TripReason::ALL.len()],
    recent: VecDeque<Trip>,
}

fn ms(d: Duration) -> u64 {
    d.as_millis() as u64
}

fn dur_ms(v: u32) -> Duration {
    Duration::from_millis(v as u64)
}

impl SafetySupervisor {
    /// A supervisor with every SMA off, no pose yet (stale) and the link not yet heard.
    pub fn new(config: SafetyConfig) -> Self {
        Self {
            config,
            smas: vec![Sma::default(); SMA_COUNT],
            last_now: Duration::ZERO,
            last_pose: None,
            last_link: None,
            link_down: false,
            estop: false,
            shutdown: false,
            counts: [0; TripReason::ALL.len()],
            recent: VecDeque::new(),
        }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    fn clock(&mut self, now: Duration) -> Duration {
        // The clock never runs backwards in our books.
        if now > self.last_now {
            self.last_now = now;
        }
        self.last_now
    }

    /// Moves SMAs whose lease ran out to off, and forgets history older than the
    /// duty window.
    fn advance(&mut self, now: Duration) {
        let window = dur_ms(self.config.duty_window_ms);
        for s in &mut self.smas {
            if let Some(since) = s.on_since {
                if s.lease_until <= now {
                    s.history.push_back((since, s.lease_until));
                    s.off_since = Some(s.lease_until);
                    s.on_since = None;
                }
            }
            while s
                .history
                .front()
                .is_some_and(|&(_, end)| end + window <= now)
            {
                s.history.pop_front();
            }
        }
    }

    /// On-time of SMA `i` within `[now - window, now]`.
    fn duty_used(&self, i: usize, now: Duration) -> Duration {
        let window = dur_ms(self.config.duty_window_ms);
        let start = now.saturating_sub(window);
        let s = &self.smas[i];
        let mut used = Duration::ZERO;
        let mut add = |a: Duration, b: Duration| {
            let a = a.max(start);
            let b = b.min(now);
            if b > a {
                used += b - a;
            }
        };
        for &(a, b) in &s.history {
            add(a, b);
        }
        if let Some(since) = s.on_since {
            add(since, now);
        }
        used
    }

    /// SMAs on by the books at `now`.
    pub fn on_mask(&self) -> Mask {
        self.smas
            .iter()
            .enumerate()
            .filter(|(_, s)| s.on_since.is_some_and(|_| s.lease_until > self.last_now))
            .map(|(i, _)| i)
            .collect()
    }

    fn fault(&self, now: Duration) -> Option<TripReason> {
        if self.shutdown {
            return Some(TripReason::Shutdown);
        }
        if self.estop {
            return Some(TripReason::EStop);
        }
        let link_fresh = self
            .last_link
            .is_some_and(|t| now.saturating_sub(t) <= dur_ms(self.config.link_timeout_ms));
        if self.link_down || !link_fresh {
            return Some(TripReason::LinkLost);
        }
        let pose_fresh = self
            .last_pose
            .is_some_and(|t| now.saturating_sub(t) <= dur_ms(self.config.pose_timeout_ms));
        if !pose_fresh {
            return Some(TripReason::StalePose);
        }
        None
    }

    fn record(&mut self, trips: &mut Vec<Trip>, mask: Mask, reason: TripReason, now: Duration) {
        if mask.is_empty() {
            return;
        }
        let trip = Trip {
            mask,
            reason,
            at_ms: ms(now),
        };
        self.counts[reason.index()] += 1;
        if self.recent.len() == RECENT_TRIPS {
            self.recent.pop_front();
        }
        self.recent.push_back(trip);
        log!(debug, reason = reason.as_str(), mask = %mask, "safety: bits kept off");
        trips.push(trip);
    }

    /// Filters a request to have exactly `requested` on for `lease_ms`. The result
    /// is what may be sent; the supervisor's books assume it is sent.
    pub fn filter(&mut self, now: Duration, requested: Mask, lease_ms: u32) -> Decision {
        let now = self.clock(now);
        self.advance(now);
        let mut trips = Vec::new();
        let mut allowed = Mask::EMPTY;
        let mut lease = dur_ms(lease_ms.min(self.config.max_lease_ms));
        if let Some(reason) = self.fault(now) {
            self.record(&mut trips, requested, reason, now);
        } else if lease.is_zero() {
            // A zero lease is an off request.
        } else {
            let max_on = dur_ms(self.config.max_on_ms);
            let min_off = dur_ms(self.config.min_off_ms);
            let duty_budget = self.config.duty_budget();
            let min_lease = dur_ms(self.config.min_lease_ms);
            let mut by_reason: [Mask; TripReason::ALL.len()] = [Mask::EMPTY; 8];
            let mut budgets: Vec<(usize, Duration)> = Vec::new();
            for i in requested.iter() {
                let s = &self.smas[i];
                let (on_left, reason_on) = match s.on_since {
                    Some(since) => ((since + max_on).saturating_sub(now), TripReason::MaxOnTime),
                    None => {
                        if s.off_since.is_some_and(|off| now < off + min_off) {
                            by_reason[TripReason::MinOffTime.index()].set(i, true);
                            continue;
                        }
                        (max_on, TripReason::MaxOnTime)
                    }
                };
                let duty_left = duty_budget.saturating_sub(self.duty_used(i, now));
                let budget = on_left.min(duty_left);
                if budget < min_lease {
                    let reason = if duty_left < on_left {
                        TripReason::DutyCycle
                    } else {
                        reason_on
                    };
                    by_reason[reason.index()].set(i, true);
                    continue;
                }
                budgets.push((i, budget));
            }
            // Simultaneous: bits already on keep their place, then new ones by index.
            budgets.sort_by_key(|&(i, _)| (self.smas[i].on_since.is_none(), i));
            for (k, &(i, budget)) in budgets.iter().enumerate() {
                if k < self.config.max_simultaneous as usize {
                    allowed.set(i, true);
                    lease = lease.min(budget);
                } else {
                    by_reason[TripReason::TooManyOn.index()].set(i, true);
                }
            }
            for reason in TripReason::ALL {
                self.record(&mut trips, by_reason[reason.index()], reason, now);
            }
        }
        if allowed.is_empty() {
            lease = Duration::ZERO;
        }
        // The robot gets whole milliseconds: keep the books on exactly what it gets.
        lease = Duration::from_millis(lease.as_millis() as u64);
        if lease.is_zero() {
            allowed = Mask::EMPTY;
        }
        // Apply to the books.
        let lease_until = now + lease;
        for (i, s) in self.smas.iter_mut().enumerate() {
            let on = allowed.contains(i);
            match (s.on_since, on) {
                (None, true) => {
                    s.on_since = Some(now);
                    s.lease_until = lease_until;
                }
                (Some(_), true) => s.lease_until = lease_until,
                (Some(since), false) => {
                    s.history.push_back((since, now));
                    s.off_since = Some(now);
                    s.on_since = None;
                }
                (None, false) => {}
            }
        }
        Decision {
            out: SupervisedMask::new(allowed, lease.as_millis() as u32),
            clipped: requested.difference(allowed),
            trips,
        }
    }

    /// How long to wait from `now` before starting a primitive that turns on SMA
    /// `bit` at `offset` after its start, for each `(bit, offset)` in `needs`, so
    /// that every one has cooled for `min_off_ms` by then (zero: start now).
    pub fn cooling_wait(&mut self, now: Duration, needs: &[(usize, Duration)]) -> Duration {
        let now = self.clock(now);
        self.advance(now);
        let min_off = dur_ms(self.config.min_off_ms);
        let mut wait = Duration::ZERO;
        for &(bit, offset) in needs {
            let Some(s) = self.smas.get(bit) else {
                continue;
            };
            // Still on (should not be between primitives): counts from its lease end.
            let off = if s.on_since.is_some() {
                Some(s.lease_until)
            } else {
                s.off_since
            };
            if let Some(off) = off {
                wait = wait.max((off + min_off).saturating_sub(now + offset));
            }
        }
        // Whole milliseconds, rounded up.
        let ms = wait.as_micros().div_ceil(1000) as u64;
        Duration::from_millis(ms)
    }

    /// Periodic check (call it at least every 100 ms while anything may be on):
    /// when a fault (stale pose, lost link, e-stop, shutdown) is present and the
    /// books say something is on, returns the all-off to send.
    pub fn tick(&mut self, now: Duration) -> Option<Decision> {
        let now = self.clock(now);
        self.advance(now);
        let reason = self.fault(now)?;
        let on = self.on_mask();
        if on.is_empty() {
            return None;
        }
        let mut trips = Vec::new();
        self.record(&mut trips, on, reason, now);
        let d = self.filter(now, Mask::EMPTY, 0);
        Some(Decision { trips, ..d })
    }

    /// The fault that keeps everything off at `now`, if any (e-stop, shutdown,
    /// lost link, stale pose).
    pub fn active_fault(&self, now: Duration) -> Option<TripReason> {
        self.fault(now.max(self.last_now))
    }

    /// A fresh pose measurement arrived.
    pub fn pose_seen(&mut self, now: Duration) {
        let now = self.clock(now);
        self.last_pose = Some(now);
    }

    /// Something valid was heard from the robot (ack, heartbeat): the link is up.
    pub fn link_heard(&mut self, now: Duration) {
        let now = self.clock(now);
        self.last_link = Some(now);
        self.link_down = false;
    }

    /// The link reported itself lost (port closed, robot disconnected).
    pub fn link_lost(&mut self, now: Duration) -> Decision {
        self.link_down = true;
        self.filter(now, Mask::EMPTY, 0)
    }

    /// E-stop: latched until [`SafetySupervisor::resume`]. Returns the all-off.
    pub fn estop(&mut self, now: Duration) -> Decision {
        let now = self.clock(now);
        if !self.estop {
            log!(warn, "safety: e-stop latched");
        }
        self.estop = true;
        let on = self.on_mask();
        let mut trips = Vec::new();
        self.record(&mut trips, on, TripReason::EStop, now);
        let d = self.filter(now, Mask::EMPTY, 0);
        Decision { trips, ..d }
    }

    /// Clears a latched e-stop (an explicit operator action). Refused after
    /// shutdown. Returns whether the supervisor is now running.
    pub fn resume(&mut self) -> bool {
        if self.shutdown {
            return false;
        }
        if self.estop {
            log!(info, "safety: e-stop cleared by resume");
        }
        self.estop = false;
        true
    }

    /// Shutdown: everything off from now on. Returns the all-off to send.
    pub fn shutdown(&mut self, now: Duration) -> Decision {
        self.shutdown = true;
        self.filter(now, Mask::EMPTY, 0)
    }

    pub fn is_estopped(&self) -> bool {
        self.estop
    }

    pub fn is_shut_down(&self) -> bool {
        self.shutdown
    }

    /// Trips of `reason` so far.
    pub fn trip_count(&self, reason: TripReason) -> u64 {
        self.counts[reason.index()]
    }

    /// The state an HTTP status shows, at `now`.
    pub fn status(&self, now: Duration) -> SafetyStatus {
        let now = now.max(self.last_now);
        let fault = self.fault(now);
        SafetyStatus {
            on_mask: self.on_mask(),
            estop: self.estop,
            shutdown: self.shutdown,
            pose_stale: self
                .last_pose
                .is_none_or(|t| now.saturating_sub(t) > dur_ms(self.config.pose_timeout_ms)),
            link_up: !matches!(fault, Some(TripReason::LinkLost)) && self.last_link.is_some(),
            trips: TripReason::ALL
                .iter()
                .map(|r| (r.as_str().to_string(), self.counts[r.index()]))
                .collect(),
            recent_trips: self.recent.iter().copied().collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(ms: u64) -> Duration {
        Duration::from_millis(ms)
    }

    fn m(bits: u32) -> Mask {
        Mask::from_bits_truncate(bits)
    }

    fn live(config: SafetyConfig) -> SafetySupervisor {
        let mut s = SafetySupervisor::new(config);
        s.pose_seen(t(0));
        s.link_heard(t(0));
        s
    }

    fn keep_alive(s: &mut SafetySupervisor, now: u64) {
        s.pose_seen(t(now));
        s.link_heard(t(now));
    }

    #[test]
    fn default_config_is_within_the_robot_limits() {
        assert_eq!(SafetyConfig::default().check(), Ok(()));
        let loose = SafetyConfig {
            max_on_ms: 5000,
            ..SafetyConfig::default()
        };
        assert_eq!(loose.check().unwrap_err().0, "max_on_ms");
        let loose = SafetyConfig {
            min_off_ms: 100,
            ..SafetyConfig::default()
        };
        assert_eq!(loose.check().unwrap_err().0, "min_off_ms");
    }

    #[test]
    fn passes_a_normal_request() {
        let mut s = live(SafetyConfig::default());
        let d = s.filter(t(10), m(0b1010), 500);
        assert_eq!(d.mask(), m(0b1010));
        assert_eq!(d.lease_ms(), 500);
        assert!(d.trips.is_empty());
        assert_eq!(s.on_mask(), m(0b1010));
    }

    #[test]
    fn clips_at_max_on_time_and_bounds_the_lease() {
        let cfg = SafetyConfig::default(); // 2500 ms
        let mut s = live(cfg);
        let mut now = 0;
        while now < 2400 {
            keep_alive(&mut s, now);
            let d = s.filter(t(now), m(1), 1000);
            assert_eq!(d.mask(), m(1));
            // Never a lease past the on-time limit.
            assert!(now + d.lease_ms() as u64 <= 2500, "{now} {}", d.lease_ms());
            now += 400;
        }
        keep_alive(&mut s, 2490);
        let d = s.filter(t(2490), m(1), 1000);
        assert!(d.mask().is_empty());
        assert_eq!(d.trips[0].reason, TripReason::MaxOnTime);
        assert_eq!(s.trip_count(TripReason::MaxOnTime), 1);
    }

    #[test]
    fn enforces_min_off_time() {
        let mut s = live(SafetyConfig::default()); // 600 ms
        s.filter(t(0), m(1), 300);
        s.filter(t(300), Mask::EMPTY, 0);
        keep_alive(&mut s, 500);
        let d = s.filter(t(500), m(1), 300);
        assert_eq!(d.trips[0].reason, TripReason::MinOffTime);
        keep_alive(&mut s, 900);
        assert_eq!(s.filter(t(900), m(1), 300).mask(), m(1));
    }

    #[test]
    fn lease_expiry_counts_as_off() {
        let mut s = live(SafetyConfig::default());
        s.filter(t(0), m(1), 200);
        // No command at 200: the robot turned it off then; 600 ms later it may go on.
        keep_alive(&mut s, 700);
        assert_eq!(s.filter(t(700), m(1), 100).mask(), Mask::EMPTY);
        keep_alive(&mut s, 800);
        assert_eq!(s.filter(t(800), m(1), 100).mask(), m(1));
    }

    #[test]
    fn enforces_the_duty_cycle() {
        let cfg = SafetyConfig {
            duty_window_ms: 10_000,
            max_duty_percent: 30.0,
            ..SafetyConfig::default()
        };
        let mut s = live(cfg);
        // 1 s on, 1 s off: 50 % wanted, 30 % allowed (3 s per 10 s).
        let mut on_total = 0;
        for k in 0..5u64 {
            keep_alive(&mut s, k * 2000);
            let d = s.filter(t(k * 2000), m(1), 1000);
            on_total += d.lease_ms() as u64;
            s.filter(t(k * 2000 + 1000), Mask::EMPTY, 0);
        }
        assert!(on_total <= 3000, "{on_total}");
        assert!(s.trip_count(TripReason::DutyCycle) >= 1);
    }

    #[test]
    fn limits_simultaneous_keeping_those_already_on() {
        let cfg = SafetyConfig {
            max_simultaneous: 2,
            ..SafetyConfig::default()
        };
        let mut s = live(cfg);
        s.filter(t(0), m(0b1000), 500);
        let d = s.filter(t(100), m(0b1111), 500);
        assert_eq!(d.mask(), m(0b1001));
        assert_eq!(d.clipped, m(0b0110));
        assert_eq!(d.trips[0].reason, TripReason::TooManyOn);
    }

    #[test]
    fn stale_pose_and_lost_link_cut_off() {
        let mut s = live(SafetyConfig::default());
        assert_eq!(s.filter(t(100), m(1), 500).mask(), m(1));
        s.link_heard(t(500));
        assert_eq!(s.filter(t(500), m(1), 900).mask(), m(1));
        // No pose since 0: at 1001 it is stale; tick turns everything off.
        assert!(s.tick(t(1000)).is_none());
        s.link_heard(t(1100));
        let d = s.tick(t(1101)).expect("all-off");
        assert!(d.is_all_off());
        assert_eq!(d.trips[0].reason, TripReason::StalePose);
        assert!(s.filter(t(1200), m(2), 500).mask().is_empty());
        s.pose_seen(t(1300));
        assert_eq!(s.filter(t(1300), m(2), 500).mask(), m(2));
        let d = s.link_lost(t(1400));
        assert!(d.is_all_off());
        assert_eq!(
            s.filter(t(1500), m(2), 500).trips[0].reason,
            TripReason::LinkLost
        );
        s.link_heard(t(1600));
        s.pose_seen(t(1600));
        assert_eq!(s.filter(t(2200), m(2), 500).mask(), m(2));
    }

    #[test]
    fn estop_latches_until_resume_and_shutdown_is_final() {
        let mut s = live(SafetyConfig::default());
        s.filter(t(0), m(1), 500);
        let d = s.estop(t(10));
        assert!(d.is_all_off());
        assert_eq!(s.on_mask(), Mask::EMPTY);
        keep_alive(&mut s, 1000);
        assert!(s.filter(t(1000), m(2), 500).mask().is_empty());
        assert!(s.status(t(1000)).estop);
        assert!(s.resume());
        assert_eq!(s.filter(t(1000), m(2), 500).mask(), m(2));
        let d = s.shutdown(t(1100));
        assert!(d.is_all_off());
        assert!(!s.resume());
        keep_alive(&mut s, 5000);
        assert!(s.filter(t(5000), m(2), 500).mask().is_empty());
        let st = s.status(t(5000));
        assert!(st.shutdown);
        assert!(st.trips["estop"] >= 1 && st.trips["shutdown"] >= 1);
    }

    #[test]
    fn cooling_wait_covers_min_off() {
        let mut s = live(SafetyConfig::default()); // 600 ms
        s.filter(t(0), m(0b11), 500);
        s.filter(t(400), Mask::EMPTY, 0);
        // Bit 0 needed at once, bit 1 after 100 ms: off at 400, cool at 1000.
        let w = s.cooling_wait(t(500), &[(0, t(0)), (1, t(100))]);
        assert_eq!(w, t(500));
        assert_eq!(s.cooling_wait(t(1000), &[(0, t(0))]), t(0));
        assert_eq!(s.cooling_wait(t(500), &[(5, t(0))]), t(0));
    }

    #[test]
    fn no_pose_yet_is_stale() {
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        s.link_heard(t(0));
        assert_eq!(
            s.filter(t(0), m(1), 500).trips[0].reason,
            TripReason::StalePose
        );
    }

    /// The key `check` names for `c`, or `None` when it passes.
    fn refused(c: SafetyConfig) -> Option<&'static str> {
        c.check().err().map(|(key, _)| key)
    }

    #[test]
    fn check_accepts_each_limit_at_its_bound_and_refuses_one_past_it() {
        let d = SafetyConfig::default;
        let robot = Limits::DEFAULT;
        // Exactly the robot's own limit is allowed; one looser is not.
        let at = |c: SafetyConfig| assert_eq!(refused(c.clone()), None, "{c:?}");
        at(SafetyConfig {
            max_on_ms: robot.max_on_ms,
            duty_window_ms: robot.max_on_ms,
            max_duty_percent: 100.0,
            ..d()
        });
        at(SafetyConfig {
            min_off_ms: robot.min_off_ms,
            ..d()
        });
        at(SafetyConfig {
            max_simultaneous: robot.max_simultaneous,
            ..d()
        });
        at(SafetyConfig {
            max_simultaneous: 1,
            ..d()
        });
        at(SafetyConfig {
            max_lease_ms: robot.max_lease_ms,
            ..d()
        });
        at(SafetyConfig {
            max_on_ms: 1,
            duty_window_ms: 1,
            max_duty_percent: 100.0,
            min_lease_ms: 1,
            max_lease_ms: 1,
            ..d()
        });
        at(SafetyConfig {
            duty_window_ms: d().max_on_ms,
            max_duty_percent: 100.0,
            ..d()
        });
        at(SafetyConfig {
            pose_timeout_ms: 1,
            link_timeout_ms: 1,
            ..d()
        });
        at(SafetyConfig {
            min_lease_ms: d().max_lease_ms,
            ..d()
        });
        let cases: [(SafetyConfig, &str); 16] = [
            (
                SafetyConfig {
                    max_on_ms: 0,
                    ..d()
                },
                "max_on_ms",
            ),
            (
                SafetyConfig {
                    max_on_ms: robot.max_on_ms + 1,
                    duty_window_ms: 10_000,
                    ..d()
                },
                "max_on_ms",
            ),
            (
                SafetyConfig {
                    min_off_ms: robot.min_off_ms - 1,
                    ..d()
                },
                "min_off_ms",
            ),
            (
                SafetyConfig {
                    max_simultaneous: 0,
                    ..d()
                },
                "max_simultaneous",
            ),
            (
                SafetyConfig {
                    max_simultaneous: robot.max_simultaneous + 1,
                    ..d()
                },
                "max_simultaneous",
            ),
            (
                SafetyConfig {
                    max_lease_ms: 0,
                    ..d()
                },
                "max_lease_ms",
            ),
            (
                SafetyConfig {
                    max_lease_ms: robot.max_lease_ms + 1,
                    ..d()
                },
                "max_lease_ms",
            ),
            (
                SafetyConfig {
                    duty_window_ms: d().max_on_ms - 1,
                    max_duty_percent: 100.0,
                    ..d()
                },
                "duty_window_ms",
            ),
            (
                SafetyConfig {
                    max_duty_percent: 0.0,
                    ..d()
                },
                "max_duty_percent",
            ),
            (
                SafetyConfig {
                    max_duty_percent: 100.5,
                    ..d()
                },
                "max_duty_percent",
            ),
            (
                SafetyConfig {
                    max_duty_percent: f64::NAN,
                    ..d()
                },
                "max_duty_percent",
            ),
            (
                SafetyConfig {
                    max_duty_percent: f64::INFINITY,
                    ..d()
                },
                "max_duty_percent",
            ),
            (
                SafetyConfig {
                    pose_timeout_ms: 0,
                    ..d()
                },
                "pose_timeout_ms",
            ),
            (
                SafetyConfig {
                    link_timeout_ms: 0,
                    ..d()
                },
                "link_timeout_ms",
            ),
            (
                SafetyConfig {
                    min_lease_ms: 0,
                    ..d()
                },
                "min_lease_ms",
            ),
            (
                SafetyConfig {
                    min_lease_ms: d().max_lease_ms + 1,
                    ..d()
                },
                "min_lease_ms",
            ),
        ];
        for (c, key) in cases {
            assert_eq!(refused(c.clone()), Some(key), "{c:?}");
        }
    }

    #[test]
    fn check_refuses_a_duty_budget_below_the_shortest_lease() {
        // 1 % of 2500 ms is 25 ms: just enough for a 25 ms lease, not for 26.
        let c = SafetyConfig {
            duty_window_ms: 2500,
            max_duty_percent: 1.0,
            min_lease_ms: 25,
            ..SafetyConfig::default()
        };
        assert_eq!(c.duty_budget(), t(25));
        assert_eq!(refused(c.clone()), None);
        let c = SafetyConfig {
            min_lease_ms: 26,
            ..c
        };
        let (key, msg) = c.check().unwrap_err();
        assert_eq!(key, "max_duty_percent");
        assert!(msg.contains("25 ms of on-time per 2500 ms"), "{msg}");
        assert_eq!(SafetyConfig::default().duty_budget(), t(7000));
    }

    #[test]
    fn check_names_the_percent_range_for_a_zero_duty() {
        let c = SafetyConfig {
            max_duty_percent: 0.0,
            ..SafetyConfig::default()
        };
        // Refused by its range, not only later because its budget is empty.
        assert_eq!(
            c.check(),
            Err(("max_duty_percent", "must be in (0, 100]".to_string()))
        );
    }

    #[test]
    fn the_supervised_mask_carries_the_decision() {
        let mut s = live(SafetyConfig::default());
        let d = s.filter(t(0), m(0b110), 300);
        assert!(!d.is_all_off());
        let out = d.supervised();
        assert_eq!(out.mask(), m(0b110));
        assert_eq!(out.lease_ms(), 300);
        let off = s.filter(t(100), Mask::EMPTY, 0);
        assert!(off.is_all_off());
        assert_eq!(off.supervised().mask(), Mask::EMPTY);
        assert_eq!(off.supervised().lease_ms(), 0);
    }

    #[test]
    fn a_trip_carries_its_time_and_the_recent_list_keeps_the_newest() {
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        // No pose, no link: every request trips.
        for k in 0..(RECENT_TRIPS as u64 + 8) {
            let d = s.filter(t(1000 + k), m(1), 100);
            assert_eq!(d.trips.len(), 1);
            assert_eq!(d.trips[0].at_ms, 1000 + k);
            assert_eq!(d.trips[0].mask, m(1));
            let recent = s.status(t(1000 + k)).recent_trips;
            assert_eq!(recent.len(), (k as usize + 1).min(RECENT_TRIPS));
            assert_eq!(recent.last(), Some(&d.trips[0]));
        }
        let recent = s.status(t(2000)).recent_trips;
        assert_eq!(recent[0].at_ms, 1008, "the oldest 8 were dropped");
        assert_eq!(s.trip_count(TripReason::LinkLost), RECENT_TRIPS as u64 + 8);
        assert_eq!(s.trip_count(TripReason::StalePose), 0);
    }

    #[test]
    fn an_sma_whose_lease_ran_out_is_off_in_the_books_at_that_instant() {
        let mut s = live(SafetyConfig::default());
        s.filter(t(0), m(1), 200);
        s.pose_seen(t(199));
        assert_eq!(s.on_mask(), m(1));
        // Only the clock moves (no filter or tick): the lease ends at 200.
        s.pose_seen(t(200));
        assert_eq!(s.on_mask(), Mask::EMPTY);
        assert_eq!(s.status(t(200)).on_mask, Mask::EMPTY);
    }

    #[test]
    fn the_duty_cycle_counts_exactly_the_on_time_in_the_window() {
        let cfg = SafetyConfig {
            duty_window_ms: 10_000,
            max_duty_percent: 30.0, // 3000 ms per window
            ..SafetyConfig::default()
        };
        let mut s = live(cfg);
        s.filter(t(0), m(1), 1000); // on 0..1000 (its lease)
        keep_alive(&mut s, 2000);
        s.filter(t(2000), m(1), 1000);
        s.filter(t(3000), Mask::EMPTY, 0); // on 2000..3000
        keep_alive(&mut s, 4000);
        // 2000 ms used: 1000 left, whatever was asked.
        let d = s.filter(t(4000), m(1), 1500);
        assert_eq!((d.mask(), d.lease_ms()), (m(1), 1000));
        // At 10_500 the window starts at 500: half of the first interval is in it,
        // 500 + 1000 + 1000 used (the last ran out with its lease at 5000).
        keep_alive(&mut s, 10_500);
        let d = s.filter(t(10_500), m(1), 1500);
        assert_eq!((d.mask(), d.lease_ms()), (m(1), 500));
        // At 11_700 the first interval has left: 1000 + 1000 + 500 (10_500..11_000).
        keep_alive(&mut s, 11_700);
        let d = s.filter(t(11_700), m(1), 1500);
        assert_eq!((d.mask(), d.lease_ms()), (m(1), 500));
    }

    #[test]
    fn a_budget_of_exactly_min_lease_is_granted() {
        let mut s = live(SafetyConfig::default()); // max on 2500, min lease 20
        for now in [0, 900, 1800] {
            keep_alive(&mut s, now);
            assert_eq!(s.filter(t(now), m(1), 1000).mask(), m(1));
        }
        keep_alive(&mut s, 2480);
        let d = s.filter(t(2480), m(1), 1000);
        assert_eq!((d.mask(), d.lease_ms()), (m(1), 20));
        let d = s.filter(t(2481), m(1), 1000);
        assert!(d.is_all_off());
        assert_eq!(d.trips[0].reason, TripReason::MaxOnTime);
    }

    #[test]
    fn when_on_time_and_duty_run_out_together_the_trip_is_max_on_time() {
        let cfg = SafetyConfig {
            duty_window_ms: 10_000,
            max_duty_percent: 25.0, // 2500 ms: the same as max_on_ms
            ..SafetyConfig::default()
        };
        let mut s = live(cfg);
        for now in [0, 900, 1800] {
            keep_alive(&mut s, now);
            s.filter(t(now), m(1), 1000);
        }
        keep_alive(&mut s, 2490);
        // 10 ms left of both.
        let d = s.filter(t(2490), m(1), 1000);
        assert_eq!(d.trips[0].reason, TripReason::MaxOnTime);
        assert_eq!(s.trip_count(TripReason::DutyCycle), 0);
    }

    #[test]
    fn active_fault_names_what_keeps_everything_off() {
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        assert_eq!(s.active_fault(t(0)), Some(TripReason::LinkLost));
        s.link_heard(t(0));
        assert_eq!(s.active_fault(t(0)), Some(TripReason::StalePose));
        s.pose_seen(t(0));
        assert_eq!(s.active_fault(t(0)), None);
        // An earlier `now` than the books' is the books' (the clock never runs back).
        assert_eq!(s.active_fault(t(1001)), Some(TripReason::LinkLost));
        s.link_heard(t(2000));
        assert_eq!(s.active_fault(t(0)), Some(TripReason::StalePose));
        s.pose_seen(t(2000));
        s.estop(t(2000));
        assert_eq!(s.active_fault(t(2000)), Some(TripReason::EStop));
        s.shutdown(t(2000));
        assert_eq!(s.active_fault(t(2000)), Some(TripReason::Shutdown));
    }

    #[test]
    fn estop_reports_what_it_switched_off() {
        let mut s = live(SafetyConfig::default());
        assert!(!s.is_estopped());
        s.filter(t(0), m(0b101), 500);
        let d = s.estop(t(10));
        assert_eq!(d.trips.len(), 1);
        assert_eq!(d.trips[0].mask, m(0b101));
        assert_eq!(d.trips[0].reason, TripReason::EStop);
        assert!(s.is_estopped());
        // Latched again with nothing on: no trip.
        assert!(s.estop(t(20)).trips.is_empty());
        assert_eq!(s.trip_count(TripReason::EStop), 1);
        assert!(s.resume());
        assert!(!s.is_estopped());
        assert!(!s.is_shut_down());
        s.shutdown(t(30));
        assert!(s.is_shut_down());
    }

    #[test]
    fn status_shows_pose_and_link_at_their_timeouts() {
        let mut s = SafetySupervisor::new(SafetyConfig::default()); // 1000 / 1000
        let st = s.status(t(0));
        assert!(st.pose_stale && !st.link_up, "{st:?}");
        s.pose_seen(t(0));
        s.link_heard(t(0));
        let st = s.status(t(1000));
        assert!(!st.pose_stale && st.link_up, "{st:?}");
        let st = s.status(t(1001));
        assert!(st.pose_stale && !st.link_up, "{st:?}");
        s.link_heard(t(1001));
        assert!(s.status(t(1001)).link_up);
        s.link_lost(t(1002));
        assert!(!s.status(t(1002)).link_up);
        assert!(!s.status(t(1002)).estop);
    }
}
