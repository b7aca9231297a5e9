//! Runs the protocol `selftest::TESTS` (the same functions QEMU runs on a
//! Cortex-M4) on the host, each under `catch_unwind`.

#[test]
fn every_selftest_passes() {
    brittlestar_firmware_common::selftest::run_on_host(
        "protocol",
        brittlestar_protocol::selftest::TESTS,
    );
}
