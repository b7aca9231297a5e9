//! Runs the protocol's `selftest::TESTS` (the same functions QEMU runs on a
//! Cortex-M4) as one host test each.

use brittlestar_protocol::selftest::TESTS;

#[test]
fn every_selftest_passes() {
    let mut failed = Vec::new();
    for (name, test) in TESTS {
        if std::panic::catch_unwind(test).is_err() {
            failed.push(*name);
        }
    }
    println!(
        "protocol selftests: {} passed, {} failed",
        TESTS.len() - failed.len(),
        failed.len()
    );
    assert!(failed.is_empty(), "failed: {failed:?}");
}
