//! The PATRICK wire protocol: every message exchanged between the host daemon,
//! the central USB-to-BLE bridge and the onboard robot firmware, and its framing.
//!
//! This crate owns the byte-level contract (see `docs/protocol.md`); it must not
//! know about clocks, hardware, or what the messages mean to either side.
#![cfg_attr(not(feature = "std"), no_std)]
