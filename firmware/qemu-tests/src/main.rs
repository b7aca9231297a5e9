//! Runs the protocol, onboard and central self-tests (`selftest::TESTS` of each
//! crate, the same functions the host test suite runs) on a Cortex-M4 under QEMU
//! (`mps2-an386`), printing each test name and the tally line
//! `qemu: N passed, M failed` through semihosting, and exiting 0 or 1.
//!
//! This binary owns only the runner; the tests live in the libraries and the
//! table's shape and counting in `brittlestar_firmware_common::selftest`. On the host
//! it is an empty `main`; `scripts/qemu-test.sh` builds it for
//! `thumbv7em-none-eabihf` and runs it. Without unwinding a failed assertion
//! cannot be caught, so the panic handler prints the failure and the tally and
//! exits: the first failure ends the run (the tests after it are counted as not
//! run).
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
mod target {
    use brittlestar_firmware_common::selftest::{name_at, total, Suite};
    use core::panic::PanicInfo;
    use core::sync::atomic::{AtomicUsize, Ordering};
    use cortex_m_rt::entry;
    use cortex_m_semihosting::{debug, hprintln};

    const SUITES: [Suite; 3] = [
        brittlestar_protocol::selftest::TESTS,
        brittlestar_onboard::selftest::TESTS,
        brittlestar_central::selftest::TESTS,
    ];

    static PASSED: AtomicUsize = AtomicUsize::new(0);

    #[entry]
    fn main() -> ! {
        hprintln!("qemu: running {} self-tests on a Cortex-M4", total(&SUITES));
        for suite in SUITES {
            for (name, test) in suite {
                test();
                PASSED.fetch_add(1, Ordering::SeqCst);
                hprintln!("test {} ... ok", name);
            }
        }
        hprintln!("qemu: {} passed, 0 failed", PASSED.load(Ordering::SeqCst));
        debug::exit(debug::EXIT_SUCCESS);
        loop {
            cortex_m::asm::wfi();
        }
    }

    #[panic_handler]
    fn panic(info: &PanicInfo) -> ! {
        let passed = PASSED.load(Ordering::SeqCst);
        if let Some(name) = name_at(&SUITES, passed) {
            hprintln!("test {} ... FAILED", name);
        }
        hprintln!("{}", info);
        hprintln!("qemu: {} passed, 1 failed", passed);
        hprintln!(
            "qemu: {} not run after the failure",
            total(&SUITES).saturating_sub(passed + 1)
        );
        debug::exit(debug::EXIT_FAILURE);
        loop {
            cortex_m::asm::wfi();
        }
    }
}

#[cfg(not(target_os = "none"))]
fn main() {}
