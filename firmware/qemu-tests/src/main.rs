//! Runs the protocol and onboard self-tests on a Cortex-M4 under QEMU. On the host
//! this is an empty binary; `make qemu-test` builds it for thumbv7em-none-eabihf.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(not(target_os = "none"))]
fn main() {}
