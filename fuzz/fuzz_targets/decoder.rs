//! cargo-fuzz target: [`brittlestar_fuzz::checks::decoder`] on every input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| brittlestar_fuzz::checks::decoder(data));
