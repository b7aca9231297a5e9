//! Build-time configuration of the central bridge image: every link- and
//! board-specific constant in one place.
//!
//! Owns constants only; it must not contain behaviour.

use embassy_nrf::uarte::Baudrate;

/// Host serial baud rate: 115200 baud. The host daemon's serial config must use
/// the same value (8 data bits, no parity, 1 stop bit, no flow control).
/// The UARTE pins (P0.06 TXD, P0.08 RXD: the nRF52-DK's on-board USB-UART) are
/// assigned in `mod.rs`, where the peripheral types make them checked.
pub const UART_BAUD: Baudrate = Baudrate::Baud115200;

/// Robot to connect to: by advertised name ...
pub const ROBOT_NAME: &str = "PATRICK";
/// ... or, when several robots share a tank, by static random address, least
/// significant byte first (nRF Connect shows `C5:44:33:22:11:00` for
/// `Some([0x00, 0x11, 0x22, 0x33, 0x44, 0xC5])`). `None` = by name.
pub const ROBOT_ADDRESS: Option<[u8; 6]> = None;

/// How long one scan runs before the bridge restarts it.
pub const SCAN_TIMEOUT_MS: u64 = 10_000;
/// Pause between a lost/failed connection and the next scan.
pub const RECONNECT_BACKOFF_MS: u64 = 500;

/// Largest ATT write / notification payload (one protocol chunk; ATT MTU 247 - 3),
/// the robot's characteristic capacity too.
pub const NUS_CHUNK_MAX: usize = brittlestar_protocol::MAX_ATT_PAYLOAD;

/// Hardware watchdog timeout; the bridge loop feeds it every tick.
pub const WATCHDOG_TIMEOUT_MS: u32 = 1000;

/// Host serial bytes buffered for the bridge loop (about 170 ms at 115200 baud).
pub const FROM_HOST_BYTES: usize = 2048;
/// Encoded frames buffered for the UART (whole frames only).
pub const TO_HOST_BYTES: usize = 2048;
/// BLE events (link changes, notifications) buffered for the bridge loop.
pub const BLE_EVENT_QUEUE: usize = 16;
/// Chunks buffered for BLE writes.
pub const TO_ROBOT_CHUNK_QUEUE: usize = 4;
/// Bridge loop period: `Central::tick`, queue draining and the watchdog.
pub const TICK_MS: u64 = 1;
/// UARTE DMA ring buffers.
pub const UART_RX_BUF: usize = 512;
pub const UART_TX_BUF: usize = 512;
