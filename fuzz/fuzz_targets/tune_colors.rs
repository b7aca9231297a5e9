//! cargo-fuzz target: [`brittlestar_fuzz::checks::tune`] on every input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| brittlestar_fuzz::checks::tune(data));
