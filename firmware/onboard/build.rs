//! Linker setup for the nRF52832 image; does nothing for host builds.
//!
//! Copies `memory.x` next to the build output and adds `-Tlink.x` (cortex-m-rt's
//! script, which includes memory.x) only when building for the chip, so host
//! `cargo build`/`cargo test` of the logic library never sees a linker script.
use std::{env, fs, path::PathBuf};

fn main() {
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    if env::var("CARGO_CFG_TARGET_OS").as_deref() != Ok("none")
        || env::var_os("CARGO_FEATURE_CHIP").is_none()
    {
        return;
    }
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x to OUT_DIR");
    println!("cargo:rustc-link-search={}", out.display());
    // Only the binary links; the library is plain Rust.
    println!("cargo:rustc-link-arg-bins=-Tlink.x");
    println!(
        "cargo:rustc-link-arg-bins=-Map={}",
        out.join("brittlestar-onboard.map").display()
    );
}
