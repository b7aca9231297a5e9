//! What the PATRICK firmware crates share, so that it is written once:
//!
//! - [`selftest`]: the self-test harness: a crate's `TESTS` table of plain `fn()`s
//!   ([`selftests!`]), the host runner (feature `std`) and the counting the QEMU
//!   runner does on a Cortex-M4;
//! - `build` (feature `build`): the images' build-script logic (copy `memory.x`,
//!   link with cortex-m-rt's `link.x`, only for the chip);
//! - `chip` (feature `chip`, bare-metal targets only): the nRF52832 set-up both
//!   images do the same way (embassy config, hardware watchdog, MPSL with the RC
//!   clock, the SoftDevice Controller's buffers, the BLE address).
//!
//! This crate owns no rule of the robot or the bridge and knows no protocol
//! message: the protocol, onboard and central crates depend on it, never the other
//! way round. It must not drive a pin: what is safe to do with the SMA gates, and
//! when, is the onboard image's (`chip::gates`); the shared set-up only starts
//! peripherals the image hands it. Without features it is a `no_std` library with
//! no dependencies.
#![cfg_attr(not(any(feature = "std", test)), no_std)]
#![warn(missing_docs)]

#[cfg(feature = "build")]
pub mod build;
#[cfg(all(feature = "chip", target_os = "none"))]
pub mod chip;
pub mod selftest;
