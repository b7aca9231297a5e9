//! Runs the central `selftest::TESTS` (the same functions QEMU runs on a
//! Cortex-M4) on the host.

use brittlestar_central::selftest::TESTS;

#[test]
fn every_selftest_passes() {
    let mut failed = Vec::new();
    for (name, test) in TESTS {
        if std::panic::catch_unwind(test).is_err() {
            failed.push(*name);
        }
    }
    println!(
        "central selftests: {} passed, {} failed",
        TESTS.len() - failed.len(),
        failed.len()
    );
    assert!(failed.is_empty(), "failed: {failed:?}");
}
