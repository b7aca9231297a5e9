//! Build-time configuration of the robot image: every board- and link-specific
//! constant in one place (pins live in `gates.rs`).
//!
//! Owns constants only; it must not contain behaviour.

/// BLE advertised name. `brittlestar-central` (`ROBOT_NAME` there) scans for it.
pub const ROBOT_NAME: &str = "PATRICK";

/// Control-loop period: the onboard logic's `tick` runs this often, and the gate
/// outputs are re-applied from `gates()` after every tick and every message.
pub const TICK_MS: u64 = 1;

/// Hardware watchdog timeout. The control loop feeds it every tick; if the loop
/// stalls for this long the chip resets and `__pre_init` drives every gate low.
/// The WDT timeout interrupt also drives them low ~61 us before the reset lands.
pub const WATCHDOG_TIMEOUT_MS: u32 = 250;

/// Largest BLE write/notify payload (one protocol chunk): ATT MTU 247 - 3, the
/// value that fits one 251-byte LL packet with data length extension. The
/// central never writes more than `negotiated ATT MTU - 3`, capped at this.
pub const NUS_CHUNK_MAX: usize = brittlestar_protocol::MAX_ATT_PAYLOAD;

/// Chunks (and link events) queued from BLE to the control loop (drained every tick).
/// Overflow drops a chunk; the next one shows a counter gap and the decoder
/// drops the damaged frame rather than acting on it.
pub const RX_CHUNK_QUEUE: usize = 8;
/// Encoded frames queued from the control loop to BLE (whole frames only; a
/// frame that does not fit is dropped and counted).
pub const TX_PIPE_BYTES: usize = 1024;

/// Battery sense wiring.
///
/// PATRICK's control PCB, as published, has no battery sense divider, so this is
/// `None` and status reports the voltage as not measured. A board that wires the
/// 3S pack through a divider to P0.02/AIN0 sets `Some(BatterySense { .. })`.
pub const BATTERY: Option<BatterySense> = None;

/// How the battery reaches AIN0 (P0.02): `V_batt = V_pin * (top + bottom) / bottom`.
#[derive(Clone, Copy)]
pub struct BatterySense {
    /// Divider resistor from the battery to the pin, ohms.
    pub top_ohm: u32,
    /// Divider resistor from the pin to ground, ohms.
    pub bottom_ohm: u32,
    /// How often to sample, ms.
    pub period_ms: u64,
}

/// An example divider for an 11.1 V (12.6 V full) 3S pack: 12.6 V -> 3.15 V at the
/// pin, inside the SAADC's 3.6 V range (gain 1/6, 0.6 V internal reference).
pub const EXAMPLE_3S_DIVIDER: BatterySense = BatterySense {
    top_ohm: 300_000,
    bottom_ohm: 100_000,
    period_ms: 1000,
};
