//! Runs the onboard `selftest::TESTS` (the same functions QEMU runs on a
//! Cortex-M4) on the host, each under `catch_unwind`.

#[test]
fn every_selftest_passes() {
    brittlestar_firmware_common::selftest::run_on_host(
        "onboard",
        brittlestar_onboard::selftest::TESTS,
    );
}
