//! `Limits`: the robot-side safety limits and their documented defaults.
//!
//! This module owns the numbers and the "may tighten, never loosen" comparison;
//! it must not enforce them (the onboard crate does, against its own clock).

use crate::mask::SMA_COUNT;

/// The onboard safety limits. Every time is in milliseconds.
///
/// The firmware is built with a *ceiling* (normally [`Limits::DEFAULT`]); the host
/// may replace the effective limits with `SetLimits`, but only by values that are
/// at least as strict as the ceiling in every field ([`Limits::is_within`]):
/// `max_on_ms`, `max_lease_ms`, `host_watchdog_ms` and `max_simultaneous` may
/// only go down, `min_off_ms` may only go up. A robot reset restores the ceiling.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Limits {
    /// Hard maximum continuous on-time of one SMA, counted from the moment it
    /// turned on; renewing its lease does not extend this. Reached: the SMA is
    /// turned off and tripped with `MaxOnTime`.
    pub max_on_ms: u32,
    /// Minimum off-time (cooling) after an SMA was on, counted from the moment
    /// it turned off for any reason. An ON during cooling is refused for that SMA
    /// and reported (`CoolingRefused`).
    pub min_off_ms: u32,
    /// Longest lease one `Actuate` may give. A longer one is rejected whole.
    pub max_lease_ms: u32,
    /// With no valid host frame for this long, every SMA is turned off
    /// (`HostWatchdog`).
    pub host_watchdog_ms: u32,
    /// Maximum number of SMAs on at once (battery current budget).
    pub max_simultaneous: u8,
}

impl Limits {
    /// The defaults, and the ceiling of the stock firmware.
    ///
    /// * `max_on_ms = 3000`: longer than any single step of the paper's 2.52 s
    ///   primitives, so a correct host never trips it, yet short enough that a
    ///   spring stuck on at ~2 A in water stops before it overheats its silicone.
    /// * `min_off_ms = 500`: a 0.008-inch 90 °C Flexinol spring in water drops
    ///   below its transformation temperature within a few hundred ms; 500 ms keeps
    ///   a spring from being re-heated before it relaxed, and still lets a spring
    ///   work more than once within one 2.5 s primitive.
    /// * `max_lease_ms = 2000`: one command cannot keep a spring on for more than
    ///   2 s without the host renewing it.
    /// * `host_watchdog_ms = 1000`: five missed 200 ms host heartbeats.
    /// * `max_simultaneous = 8`: the MOSFETs switch each spring straight onto the
    ///   pack, so a spring draws what its ~5-6 Ω of 0.008-inch Flexinol lets
    ///   through: about 2 A from the 11.1 V pack (the simulator derives it from the
    ///   same parts, `src/sim/sma.rs`). Eight at once, as the paper's gait drives for
    ///   its whole 2.0 s, draw ~15.7 A: above the 300 mAh 45C pack's 13.5 A
    ///   continuous rating, inside its 75C burst rating (22.5 A) for strokes of at
    ///   most 2 s, ~10 A on average over the gait. docs/protocol.md, "Current
    ///   budget", has the derivation.
    pub const DEFAULT: Limits = Limits {
        max_on_ms: 3000,
        min_off_ms: 500,
        max_lease_ms: 2000,
        host_watchdog_ms: 1000,
        max_simultaneous: 8,
    };

    /// The strictest limits `SetLimits` may set: stricter than this leaves a
    /// robot that can do nothing useful (a zero lease, on-time or simultaneous
    /// limit refuses every ON; a watchdog shorter than the host's 200 ms
    /// heartbeat lapses between heartbeats; a cooling of minutes locks a
    /// spring out for the session), so it is refused like a looser one.
    ///
    /// * `max_on_ms >= 100`, `max_lease_ms >= 50`: the shortest useful pulse.
    /// * `min_off_ms <= 60000`: a minute of cooling.
    /// * `host_watchdog_ms >= 250`: above the 200 ms host heartbeat period.
    /// * `max_simultaneous >= 1`.
    pub const STRICTEST: Limits = Limits {
        max_on_ms: 100,
        min_off_ms: 60_000,
        max_lease_ms: 50,
        host_watchdog_ms: 250,
        max_simultaneous: 1,
    };

    /// Whether `self` is no stricter than [`Limits::STRICTEST`] in any field.
    pub const fn is_usable(&self) -> bool {
        Limits::STRICTEST.is_within(self)
    }

    /// Whether `self` is at least as strict as `ceiling` in every field (and
    /// `max_simultaneous <= 20`): with [`Limits::is_usable`], the test
    /// `SetLimits` must pass.
    pub const fn is_within(&self, ceiling: &Limits) -> bool {
        self.max_on_ms <= ceiling.max_on_ms
            && self.min_off_ms >= ceiling.min_off_ms
            && self.max_lease_ms <= ceiling.max_lease_ms
            && self.host_watchdog_ms <= ceiling.host_watchdog_ms
            && self.max_simultaneous <= ceiling.max_simultaneous
            && self.max_simultaneous as usize <= SMA_COUNT
    }

    /// The strictest combination of both, field by field.
    #[must_use]
    pub fn strictest(&self, other: &Limits) -> Limits {
        Limits {
            max_on_ms: self.max_on_ms.min(other.max_on_ms),
            min_off_ms: self.min_off_ms.max(other.min_off_ms),
            max_lease_ms: self.max_lease_ms.min(other.max_lease_ms),
            host_watchdog_ms: self.host_watchdog_ms.min(other.host_watchdog_ms),
            max_simultaneous: self
                .max_simultaneous
                .min(other.max_simultaneous)
                .min(SMA_COUNT as u8),
        }
    }
}

impl Default for Limits {
    fn default() -> Self {
        Limits::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tightening_is_within_loosening_is_not() {
        let d = Limits::DEFAULT;
        assert!(d.is_within(&d));
        let tighter = Limits {
            max_on_ms: 1000,
            min_off_ms: 900,
            max_simultaneous: 2,
            ..d
        };
        assert!(tighter.is_within(&d));
        assert!(!d.is_within(&tighter));
        assert!(!Limits {
            min_off_ms: 100,
            ..d
        }
        .is_within(&d));
        assert!(!Limits {
            max_on_ms: 3001,
            ..d
        }
        .is_within(&d));
        assert!(!Limits {
            host_watchdog_ms: 5000,
            ..d
        }
        .is_within(&d));
        assert!(!Limits {
            max_lease_ms: 5000,
            ..d
        }
        .is_within(&d));
        assert!(!Limits {
            max_simultaneous: 9,
            ..d
        }
        .is_within(&d));
        let loose = Limits {
            max_simultaneous: 200,
            ..d
        };
        assert!(!loose.is_within(&loose), "more than 20 SMAs is never valid");
        assert_eq!(d.strictest(&tighter), tighter);
    }

    #[test]
    fn zero_and_absurd_limits_are_not_usable() {
        let d = Limits::DEFAULT;
        assert!(d.is_usable());
        assert!(Limits::STRICTEST.is_usable());
        assert!(Limits::STRICTEST.is_within(&d));
        for bad in [
            Limits { max_on_ms: 0, ..d },
            Limits { max_on_ms: 99, ..d },
            Limits {
                max_lease_ms: 0,
                ..d
            },
            Limits {
                host_watchdog_ms: 0,
                ..d
            },
            Limits {
                host_watchdog_ms: 200,
                ..d
            },
            Limits {
                max_simultaneous: 0,
                ..d
            },
            Limits {
                min_off_ms: 60_001,
                ..d
            },
            Limits {
                min_off_ms: u32::MAX,
                ..d
            },
        ] {
            assert!(bad.is_within(&d), "{bad:?} is stricter than the ceiling");
            assert!(!bad.is_usable(), "{bad:?} leaves a useless robot");
        }
    }
}
