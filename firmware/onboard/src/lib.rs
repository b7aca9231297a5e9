//! PATRICK's onboard logic: one state machine per SMA, driven by decoded protocol
//! messages and a monotonic millisecond time passed in by the caller.
//!
//! This crate owns the robot-side safety rules; it must not touch hardware or read
//! a clock of its own (the chip binary in `main.rs` and the simulator drive it).
#![no_std]
