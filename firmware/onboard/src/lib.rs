//! PATRICK's onboard logic: one state machine per SMA, driven by decoded protocol
//! messages and a monotonic millisecond time passed in by the caller.
//!
//! This crate owns the robot-side safety rules; it must not touch hardware or read
//! a clock of its own (the chip binary in `main.rs` and the simulator drive it).
//!
//! # Driving it
//!
//! The nRF52832 image calls it from a 1 ms tick, the simulator from every physics
//! step; both do the same three things:
//!
//! ```
//! use brittlestar_onboard::OnboardLink;
//! use brittlestar_protocol::Limits;
//! let mut robot = OnboardLink::new(Limits::DEFAULT);
//! let mut to_host = Vec::new();
//! # let (now_ms, bytes_from_host): (u64, &[u8]) = (0, &[]);
//! // 1. bytes that arrived (a serial/pty stream; `receive_chunk` for BLE chunks):
//! robot.receive(now_ms, bytes_from_host, &mut |frame| to_host.extend_from_slice(frame));
//! // 2. the clock, every tick / step (leases, max on-time, watchdog, heartbeat):
//! robot.tick(now_ms, &mut |frame| to_host.extend_from_slice(frame));
//! // 3. the MOSFETs follow the gates:
//! let gates = robot.gates(); // Mask, bit i = SMA i on
//! # assert!(gates.is_empty());
//! ```
//!
//! `now_ms` is milliseconds since boot, monotonic (an earlier value than the
//! last is treated as the last). Between calls the gates do not change, so an SMA
//! may stay on up to one tick past a deadline: tick at least every millisecond on
//! the robot. [`Onboard`] is the same logic on decoded messages, for callers that
//! do their own framing: `handle(now_ms, seq, &HostMsg, out)`, `tick(now_ms, out)`,
//! `gates()`, `status(now_ms)`.
//!
//! # The rules
//!
//! * **Session.** `Actuate` is refused (`NoSession`) until a `Hello` with
//!   [`brittlestar_protocol::PROTOCOL_VERSION`] was accepted; every `Hello`
//!   starts from all off. A wrong version closes the session (`VersionMismatch`).
//! * **Actuate** sets the complete desired mask with one lease for every ON bit
//!   (`1..=max_lease_ms`, else rejected whole: `LeaseOutOfRange`). Bits left out
//!   turn off; bits kept on get the new lease; new bits turn on unless cooling
//!   (refused, `CoolingRefused`) or unless kept + new would exceed
//!   `max_simultaneous` (all new bits refused, `TooManyOn`: a partial pattern
//!   would move the robot in a way nobody asked for).
//!   One lease per command rather than one per SMA: the host plays a primitive as
//!   a sequence of complete masks, each held for one step, so one duration per
//!   step is what it has; it keeps `Actuate` at 15 bytes of body, inside a single
//!   20-byte BLE packet at the smallest MTU, and it leaves no per-SMA lease the
//!   host could forget to renew or shorten. Different durations are different
//!   steps.
//! * **Duplicates**: an `Actuate` with the `seq`, mask and lease of the latest
//!   one, less than `max_lease_ms` after it, is a host's retry after a lost
//!   `Ack`: answered with the first's result and refused mask, not applied
//!   again (no second lease renewal, no second trip). A `Hello` forgets it.
//! * **Lease expiry**: an SMA whose lease ran out turns off (`LeaseExpired`).
//! * **Hard maximum on-time**: an SMA on for `max_on_ms` since it turned on
//!   turns off (`MaxOnTime`), however often its lease was renewed.
//! * **Cooling**: after an SMA turns off, for whatever reason, it may not turn
//!   on for `min_off_ms`.
//! * **Host watchdog**: no valid host frame for `host_watchdog_ms`, everything
//!   off (`HostWatchdog`), reported once per silence.
//! * **AllOff** is always accepted, idempotent, and wins over everything.
//! * **SetLimits** may tighten the limits, never loosen them beyond the ceiling
//!   given to `new`, nor below `Limits::STRICTEST` (both `LimitsLooser`). Lowering `max_simultaneous` below the number
//!   on turns all off (`LimitsChanged`); a shorter `max_on_ms` or `max_lease_ms`
//!   applies to SMAs already on.
//! * Every host command gets exactly one `Ack` with the applied mask; every trip
//!   or refusal is reported once, as one `Trip` per reason and event.
//!
//! # Default limits ([`brittlestar_protocol::Limits::DEFAULT`])
//!
//! | limit | default | why |
//! |---|---|---|
//! | `max_on_ms` | 3000 | longer than any step of the paper's 2.52 s primitives; a spring stuck on at ~1 A in water stops before overheating |
//! | `min_off_ms` | 500 | a 0.008-inch 90 °C Flexinol spring in water cools below its transformation temperature in a few hundred ms |
//! | `max_lease_ms` | 2000 | no single command holds a spring for more than 2 s |
//! | `host_watchdog_ms` | 1000 | five missed 200 ms host heartbeats |
//! | `max_simultaneous` | 8 | current budget, below |
//!
//! The current budget: the MOSFETs switch each spring straight onto the pack, so
//! a spring draws what its ~5-6 Ω of 0.008-inch Flexinol lets through, about 2 A
//! from the BETAFPV 11.1 V 300 mAh pack (in water a spring needs far more than
//! Dynalloy's 610 mA in still air; at 1.0 A it would never reach its transformation
//! temperature). Eight at once, as the paper's gait drives for its whole 2.0 s,
//! draw ~15.7 A: above the pack's 45C continuous rating (13.5 A), inside its 75C
//! burst rating (22.5 A) for strokes of at most 2 s, ~10 A on average over the gait.
//! So 8 is the burst budget, not a margin. A lab whose pack is weaker or whose
//! springs are shorter lowers it with `SetLimits`; raising it needs a firmware with
//! a higher ceiling, by design. docs/protocol.md, "Current budget", derives it.
#![cfg_attr(not(test), no_std)]
#![warn(missing_docs)]

mod link;
mod onboard;
#[cfg(any(feature = "selftest", test))]
pub mod selftest;

pub use link::{OnboardLink, MAX_REPLY_BYTES};
pub use onboard::Onboard;
