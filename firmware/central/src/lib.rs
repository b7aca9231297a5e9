//! The central bridge's logic: the USB-serial byte stream on one side, BLE packets
//! on the other; chunking to the MTU, bounded queues, and link-loss behaviour.
//!
//! This crate owns the bridge's rules; it must not touch hardware or read a clock.
#![no_std]
