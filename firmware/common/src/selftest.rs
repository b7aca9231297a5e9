//! The self-test harness: each firmware crate lists its scenario tests as plain
//! `fn()`s in a `TESTS` table ([`selftests!`]); the host test suite runs a table with
//! [`run_on_host`] (feature `std`), and `firmware/qemu-tests` runs all of them on a
//! Cortex-M4, naming the failed test with [`name_at`].
//!
//! This module owns only the table's shape and the counting; the tests live in the
//! crates they test. It must not allocate or need `std` outside [`run_on_host`]:
//! the same tables run on the target, where a failed test is a panic that ends the
//! run (no unwinding).

/// One self-test: its name (`crate::function`) and the function, which panics on
/// failure.
pub type Test = (&'static str, fn());

/// A crate's self-tests, in the order they run.
pub type Suite = &'static [Test];

/// Declares `pub const TESTS: Suite`, each test named `PREFIX::function`:
///
/// ```
/// fn adds() { assert_eq!(1 + 1, 2); }
/// fn subtracts() { assert_eq!(2 - 1, 1); }
/// brittlestar_firmware_common::selftests!("maths": adds, subtracts);
/// assert_eq!(TESTS[1].0, "maths::subtracts");
/// ```
#[macro_export]
macro_rules! selftests {
    ($prefix:literal: $($test:ident),+ $(,)?) => {
        /// Every self-test, by name.
        pub const TESTS: $crate::selftest::Suite =
            &[$((concat!($prefix, "::", stringify!($test)), $test as fn())),+];
    };
}

/// How many tests `suites` hold together.
pub fn total(suites: &[Suite]) -> usize {
    suites.iter().map(|s| s.len()).sum()
}

/// The name of the test at `index` when `suites` run one after the other (the one
/// that failed after `index` passed), or `None` past the end.
pub fn name_at(suites: &[Suite], index: usize) -> Option<&'static str> {
    suites.iter().flat_map(|s| s.iter()).nth(index).map(|t| t.0)
}

/// Runs every test of `suite` on the host, each under `catch_unwind` so one
/// failure does not hide the others, prints the tally (`LABEL selftests: N passed,
/// M failed`) and panics with the failed names if any failed.
#[cfg(feature = "std")]
pub fn run_on_host(label: &str, suite: Suite) {
    let failed: std::vec::Vec<&str> = suite
        .iter()
        .filter(|(_, test)| std::panic::catch_unwind(test).is_err())
        .map(|(name, _)| *name)
        .collect();
    println!(
        "{label} selftests: {} passed, {} failed",
        suite.len() - failed.len(),
        failed.len()
    );
    assert!(failed.is_empty(), "failed: {failed:?}");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn passes() {}
    fn fails() {
        panic!("this self-test fails on purpose");
    }

    mod one {
        use super::passes;
        crate::selftests!("one": passes);
    }
    mod two {
        use super::{fails, passes};
        crate::selftests!("two": passes, fails);
    }

    #[test]
    fn the_macro_names_each_test_after_its_crate_and_function() {
        assert_eq!(one::TESTS.len(), 1);
        assert_eq!(one::TESTS[0].0, "one::passes");
        assert_eq!(two::TESTS[1].0, "two::fails");
    }

    #[test]
    fn counting_across_suites_finds_the_failed_test() {
        let suites = [one::TESTS, two::TESTS];
        assert_eq!(total(&suites), 3);
        assert_eq!(name_at(&suites, 0), Some("one::passes"));
        assert_eq!(name_at(&suites, 2), Some("two::fails"));
        assert_eq!(name_at(&suites, 3), None);
    }

    #[cfg(feature = "std")]
    #[test]
    fn the_host_runner_passes_a_good_suite_and_fails_a_bad_one() {
        run_on_host("one", one::TESTS);
        let bad = std::panic::catch_unwind(|| run_on_host("two", two::TESTS));
        assert!(bad.is_err(), "a failing self-test must fail the host run");
    }
}
