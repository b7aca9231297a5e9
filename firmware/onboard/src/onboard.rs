//! `Onboard`: the robot's safety state machine, one per-SMA state each, driven by
//! decoded host messages and a monotonic millisecond clock passed in by the caller.
//!
//! This module owns every robot-side rule (session, lease, hard maximum on-time,
//! cooling, simultaneous limit, host watchdog, tighten-only limits); it must not
//! touch hardware, read a clock, allocate, or panic on any input.

use brittlestar_protocol::{
    Ack, AckResult, HostMsg, Limits, Mask, RobotCounters, RobotMsg, Status, Trip, TripReason,
    PROTOCOL_VERSION, ROBOT_HEARTBEAT_MS, SMA_COUNT,
};

/// One SMA's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SmaState {
    /// Off; `since` is when it last turned off (`None`: never on since boot).
    Off { since: Option<u64> },
    /// On since `since`; its lease runs out at `lease_until`.
    On { since: u64, lease_until: u64 },
}

#[derive(Clone, Copy, Debug)]
struct Sma {
    state: SmaState,
    /// Reason of the latest trip or refusal; cleared when it next turns on.
    last_trip: Option<TripReason>,
}

/// The latest `Actuate` handled and what it was answered, to recognise a
/// host's retry of it (same `seq`, same payload) and answer it the same way
/// without applying it twice (docs/protocol.md, "Retries and duplicates").
#[derive(Clone, Copy, Debug)]
struct LastActuate {
    seq: u16,
    mask: Mask,
    lease_ms: u32,
    /// When it was handled.
    at: u64,
    result: AckResult,
    refused: Mask,
}

/// The robot-side safety logic. See the crate docs for how to drive it.
#[derive(Clone, Debug)]
pub struct Onboard {
    ceiling: Limits,
    limits: Limits,
    smas: [Sma; SMA_COUNT],
    session: bool,
    /// When the last valid host frame was handled.
    last_host_ms: Option<u64>,
    /// The watchdog lapsed and was reported; cleared by the next host frame.
    host_silent: bool,
    /// Latest time seen (the clock is clamped to never run backwards).
    now_ms: u64,
    next_heartbeat_ms: u64,
    counters: RobotCounters,
    battery_mv: Option<u16>,
    last_actuate: Option<LastActuate>,
}

/// Saturating `a + b` for deadlines.
const fn after(a: u64, b: u32) -> u64 {
    a.saturating_add(b as u64)
}

impl Onboard {
    /// A robot with everything off, no session, and `ceiling` as both the
    /// effective limits and the bound `SetLimits` may not loosen (normally
    /// [`Limits::DEFAULT`]). `max_simultaneous` above 20 is treated as 20.
    pub fn new(ceiling: Limits) -> Onboard {
        let ceiling = ceiling.strictest(&ceiling);
        Onboard {
            ceiling,
            limits: ceiling,
            smas: [Sma {
                state: SmaState::Off { since: None },
                last_trip: None,
            }; SMA_COUNT],
            session: false,
            last_host_ms: None,
            host_silent: false,
            now_ms: 0,
            next_heartbeat_ms: 0,
            counters: RobotCounters::default(),
            battery_mv: None,
            last_actuate: None,
        }
    }

    /// The limits in force.
    pub const fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The firmware ceiling `SetLimits` may not loosen.
    pub const fn ceiling(&self) -> &Limits {
        &self.ceiling
    }

    /// Whether a session is open (a `Hello` with our version was accepted).
    pub const fn session(&self) -> bool {
        self.session
    }

    /// The counters since boot.
    pub const fn counters(&self) -> &RobotCounters {
        &self.counters
    }

    /// Records the battery voltage for status reports (`None`: not measured).
    pub fn set_battery_mv(&mut self, battery_mv: Option<u16>) {
        self.battery_mv = battery_mv.filter(|&mv| mv != 0);
    }

    /// Records the link's frame counters for status reports (the decoder lives
    /// in the caller, e.g. [`crate::OnboardLink`]).
    pub fn set_link_counters(&mut self, rx_frames: u32, rx_errors: u32) {
        self.counters.rx_frames = rx_frames;
        self.counters.rx_errors = rx_errors;
    }

    /// What the MOSFET gates must be now: the SMAs on after the last `handle`
    /// or `tick`. Call `tick` every millisecond (or every physics step) and
    /// then apply this.
    pub fn gates(&self) -> Mask {
        let mut m = Mask::EMPTY;
        for (i, s) in self.smas.iter().enumerate() {
            if matches!(s.state, SmaState::On { .. }) {
                m = m.with(i);
            }
        }
        m
    }

    /// The gates as they must be at `now_ms` without mutating anything: `gates()`
    /// minus every SMA a rule would turn off at `now_ms`. A caller that cannot
    /// tick before applying the gates uses this; `tick` still reports the trips.
    pub fn gates_at(&self, now_ms: u64) -> Mask {
        let now = now_ms.max(self.now_ms);
        if self.watchdog_lapsed(now) {
            return Mask::EMPTY;
        }
        let mut m = Mask::EMPTY;
        for (i, s) in self.smas.iter().enumerate() {
            if let SmaState::On { since, lease_until } = s.state {
                if now < lease_until && now < after(since, self.limits.max_on_ms) {
                    m = m.with(i);
                }
            }
        }
        m
    }

    /// SMAs whose latest event was a trip or refusal.
    pub fn tripped(&self) -> Mask {
        let mut m = Mask::EMPTY;
        for (i, s) in self.smas.iter().enumerate() {
            if s.last_trip.is_some() {
                m = m.with(i);
            }
        }
        m
    }

    /// Whether SMA `index` is cooling at `now_ms` (an ON would be refused).
    pub fn cooling(&self, index: usize, now_ms: u64) -> bool {
        match self.smas.get(index).map(|s| s.state) {
            Some(SmaState::Off { since: Some(t) }) => now_ms < after(t, self.limits.min_off_ms),
            _ => false,
        }
    }

    /// The full status report at `now_ms` (wrap it in `RobotMsg::Status`).
    pub fn status(&self, now_ms: u64) -> Status {
        let mut trip_reasons = [None; SMA_COUNT];
        for (r, s) in trip_reasons.iter_mut().zip(self.smas.iter()) {
            *r = s.last_trip;
        }
        Status {
            uptime_ms: now_ms.max(self.now_ms) as u32,
            on: self.gates(),
            tripped: self.tripped(),
            session: self.session,
            host_silent: self.host_silent,
            battery_mv: self.battery_mv,
            trip_reasons,
            counters: self.counters,
        }
    }

    fn watchdog_lapsed(&self, now: u64) -> bool {
        self.last_host_ms
            .is_some_and(|t| now >= after(t, self.limits.host_watchdog_ms))
    }

    fn clock(&mut self, now_ms: u64) -> u64 {
        self.now_ms = self.now_ms.max(now_ms);
        self.now_ms
    }

    fn uptime(&self) -> u32 {
        self.now_ms as u32
    }

    /// Turns off every SMA in `mask` that is on; `reason`: a rule did it (it is
    /// recorded and counted). Returns the SMAs actually turned off.
    fn turn_off(&mut self, mask: Mask, reason: Option<TripReason>) -> Mask {
        let now = self.now_ms;
        let mut off = Mask::EMPTY;
        for i in mask.iter() {
            let s = &mut self.smas[i];
            if matches!(s.state, SmaState::On { .. }) {
                s.state = SmaState::Off { since: Some(now) };
                if reason.is_some() {
                    s.last_trip = reason;
                }
                off = off.with(i);
            }
        }
        if reason.is_some() {
            self.counters.trips = self.counters.trips.wrapping_add(off.count());
        }
        off
    }

    fn report(&self, mask: Mask, reason: TripReason, out: &mut impl FnMut(RobotMsg)) {
        out(RobotMsg::Trip(Trip {
            mask,
            reason,
            uptime_ms: self.uptime(),
        }));
    }

    /// Applies every time rule at the current clock, reporting each trip once.
    fn expire(&mut self, out: &mut impl FnMut(RobotMsg)) {
        let now = self.now_ms;
        let mut max_on = Mask::EMPTY;
        let mut lease = Mask::EMPTY;
        for (i, s) in self.smas.iter().enumerate() {
            if let SmaState::On { since, lease_until } = s.state {
                if now >= after(since, self.limits.max_on_ms) {
                    max_on = max_on.with(i);
                } else if now >= lease_until {
                    lease = lease.with(i);
                }
            }
        }
        if !max_on.is_empty() {
            let m = self.turn_off(max_on, Some(TripReason::MaxOnTime));
            self.report(m, TripReason::MaxOnTime, out);
        }
        if !lease.is_empty() {
            let m = self.turn_off(lease, Some(TripReason::LeaseExpired));
            self.report(m, TripReason::LeaseExpired, out);
        }
        if !self.host_silent && self.watchdog_lapsed(now) {
            self.host_silent = true;
            let m = self.turn_off(Mask::ALL, Some(TripReason::HostWatchdog));
            if self.session || !m.is_empty() {
                self.counters.watchdog_trips = self.counters.watchdog_trips.wrapping_add(1);
                self.report(m, TripReason::HostWatchdog, out);
            }
        }
    }

    /// Advances the clock to `now_ms`: applies lease expiry, hard maximum
    /// on-time and the host watchdog (each trip reported once through `out`),
    /// and sends the robot's own `Heartbeat` every [`ROBOT_HEARTBEAT_MS`].
    /// `now_ms` is milliseconds since boot; an earlier value than the last one
    /// is treated as the last one.
    pub fn tick(&mut self, now_ms: u64, out: &mut impl FnMut(RobotMsg)) {
        let now = self.clock(now_ms);
        self.expire(out);
        if now >= self.next_heartbeat_ms {
            self.next_heartbeat_ms = after(now, ROBOT_HEARTBEAT_MS);
            out(RobotMsg::Heartbeat {
                uptime_ms: self.uptime(),
                on: self.gates(),
                tripped: self.tripped(),
            });
        }
    }

    /// Handles one host command that arrived at `now_ms` in a frame with
    /// sequence number `seq`. First applies the time rules at `now_ms` (like
    /// `tick`), then the command; always emits exactly one `Ack` carrying the
    /// applied mask, followed by any `Trip`, `Hello`, `Limits` or `Status` the
    /// command produces.
    pub fn handle(&mut self, now_ms: u64, seq: u16, msg: &HostMsg, out: &mut impl FnMut(RobotMsg)) {
        self.clock(now_ms);
        self.expire(out);
        // Any valid host frame proves the host alive.
        self.last_host_ms = Some(self.now_ms);
        self.host_silent = false;
        self.counters.commands = self.counters.commands.wrapping_add(1);

        let mut result = AckResult::Ok;
        let mut refused = Mask::EMPTY;
        // Reports that follow the Ack, at most three trips per command.
        let mut trips: [Option<(Mask, TripReason)>; 3] = [None; 3];
        let mut then = Then::Nothing;
        match *msg {
            HostMsg::Hello { protocol_version } => {
                // A new session starts from everything off.
                let off = self.turn_off(Mask::ALL, Some(TripReason::AllOff));
                if !off.is_empty() {
                    trips[0] = Some((off, TripReason::AllOff));
                }
                self.session = protocol_version == PROTOCOL_VERSION;
                // A new session (or none): no earlier Actuate is retried in it.
                self.last_actuate = None;
                if !self.session {
                    result = AckResult::VersionMismatch;
                }
                then = Then::HelloAndLimits;
            }
            HostMsg::Heartbeat => {}
            HostMsg::Actuate { mask, lease_ms } => {
                if let Some(first) = self.duplicate_of(seq, mask, lease_ms) {
                    // A retry of the Actuate just handled (its Ack was lost):
                    // answered as the first time, applied once. Its lease is
                    // not renewed, its trips are not reported again, and the
                    // duplicate window still counts from the first copy.
                    result = first.result;
                    refused = first.refused;
                } else {
                    if !self.session {
                        result = AckResult::NoSession;
                    } else if !mask.is_empty()
                        && (lease_ms == 0 || lease_ms > self.limits.max_lease_ms)
                    {
                        result = AckResult::LeaseOutOfRange;
                    } else {
                        let (cooling, too_many) = self.actuate(mask, lease_ms);
                        refused = cooling | too_many;
                        if !refused.is_empty() {
                            result = AckResult::Partial;
                        }
                        if !cooling.is_empty() {
                            trips[0] = Some((cooling, TripReason::CoolingRefused));
                        }
                        if !too_many.is_empty() {
                            trips[1] = Some((too_many, TripReason::TooManyOn));
                        }
                    }
                    self.last_actuate = Some(LastActuate {
                        seq,
                        mask,
                        lease_ms,
                        at: self.now_ms,
                        result,
                        refused,
                    });
                }
            }
            HostMsg::AllOff => {
                let off = self.turn_off(Mask::ALL, Some(TripReason::AllOff));
                if !off.is_empty() {
                    trips[0] = Some((off, TripReason::AllOff));
                }
            }
            HostMsg::SetLimits(new) => {
                // Looser than the ceiling, or so strict the robot could do
                // nothing (a zero lease, say): refused, nothing changes.
                if new.is_within(&self.ceiling) && new.is_usable() {
                    self.limits = new;
                    let on = self.gates();
                    if on.count() > new.max_simultaneous as u32 {
                        let off = self.turn_off(on, Some(TripReason::LimitsChanged));
                        trips[0] = Some((off, TripReason::LimitsChanged));
                    }
                    // A shorter maximum lease shortens the leases running now.
                    let cap = after(self.now_ms, new.max_lease_ms);
                    for s in &mut self.smas {
                        if let SmaState::On { lease_until, .. } = &mut s.state {
                            *lease_until = (*lease_until).min(cap);
                        }
                    }
                } else {
                    result = AckResult::LimitsLooser;
                }
                then = Then::Limits;
            }
            HostMsg::GetStatus => then = Then::Status,
        }
        // Tightened limits (a shorter max_on_ms, say) take effect at once; their
        // trips are reported after the Ack like the command's own.
        let mut late = [None; 3];
        {
            let mut n = 0;
            self.expire(&mut |m| {
                if let (RobotMsg::Trip(t), Some(slot)) = (m, late.get_mut(n)) {
                    *slot = Some(t);
                    n += 1;
                }
            });
        }
        out(RobotMsg::Ack(Ack {
            seq,
            result,
            applied: self.gates(),
            refused,
        }));
        for (mask, reason) in trips.into_iter().flatten() {
            self.report(mask, reason, out);
        }
        for t in late.into_iter().flatten() {
            out(RobotMsg::Trip(t));
        }
        match then {
            Then::Nothing => {}
            Then::HelloAndLimits => {
                out(RobotMsg::Hello {
                    protocol_version: PROTOCOL_VERSION,
                    uptime_ms: self.uptime(),
                });
                self.send_limits(out);
            }
            Then::Limits => self.send_limits(out),
            Then::Status => out(RobotMsg::Status(self.status(self.now_ms))),
        }
    }

    /// The latest `Actuate`, if `(seq, mask, lease_ms)` repeats it within the
    /// duplicate window: less than `max_lease_ms` after it was handled (by
    /// then any lease it gave has run out, so a later copy is a new command).
    fn duplicate_of(&self, seq: u16, mask: Mask, lease_ms: u32) -> Option<LastActuate> {
        self.last_actuate.filter(|d| {
            d.seq == seq
                && d.mask == mask
                && d.lease_ms == lease_ms
                && self.now_ms < after(d.at, self.limits.max_lease_ms)
        })
    }

    fn send_limits(&self, out: &mut impl FnMut(RobotMsg)) {
        out(RobotMsg::Limits {
            effective: self.limits,
            ceiling: self.ceiling,
        });
    }

    /// Applies a valid `Actuate`; returns the SMAs refused for cooling and for
    /// the simultaneous limit.
    fn actuate(&mut self, mask: Mask, lease_ms: u32) -> (Mask, Mask) {
        let now = self.now_ms;
        let on = self.gates();
        // Off what the command leaves out: commanded, not a trip.
        self.turn_off(on.difference(mask), None);
        let kept = on.intersection(mask);
        let lease_until = after(now, lease_ms);
        for i in kept.iter() {
            if let SmaState::On {
                lease_until: until, ..
            } = &mut self.smas[i].state
            {
                *until = lease_until;
            }
        }
        let wanted = mask.difference(on);
        let mut cooling = Mask::EMPTY;
        for i in wanted.iter() {
            if self.cooling(i, now) {
                cooling = cooling.with(i);
            }
        }
        let mut fresh = wanted.difference(cooling);
        let mut too_many = Mask::EMPTY;
        if kept.count() + fresh.count() > self.limits.max_simultaneous as u32 {
            // All or nothing for the newly requested SMAs: a partial limb pattern
            // would move the robot in a way nobody asked for.
            too_many = fresh;
            fresh = Mask::EMPTY;
        }
        for i in fresh.iter() {
            let s = &mut self.smas[i];
            s.state = SmaState::On {
                since: now,
                lease_until,
            };
            s.last_trip = None;
        }
        for i in cooling.union(too_many).iter() {
            self.smas[i].last_trip = Some(if cooling.contains(i) {
                TripReason::CoolingRefused
            } else {
                TripReason::TooManyOn
            });
        }
        self.counters.refused = self
            .counters
            .refused
            .wrapping_add(cooling.count() + too_many.count());
        (cooling, too_many)
    }
}

/// What follows the Ack.
#[derive(Clone, Copy)]
enum Then {
    Nothing,
    HelloAndLimits,
    Limits,
    Status,
}
