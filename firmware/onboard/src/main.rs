//! The nRF52832 image for the robot (issue 7). On the host this is an empty binary,
//! so the workspace builds and tests without compiling any hardware crates.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
mod chip;

#[cfg(not(target_os = "none"))]
fn main() {}
