//! The nRF52832 (Laird BL652) robot image: wires the onboard logic crate to the
//! MOSFET gates, a millisecond tick, BLE, the battery ADC and the watchdog.
//!
//! Start-up order (see docs/firmware.md, "Gate-low ordering"):
//! 1. `Reset` calls `__pre_init` = `gates::brittlestar_gates_all_off` before RAM is
//!    initialised: every gate is an output driven low.
//! 2. `main` drives them low again and starts the watchdog.
//! 3. Only then the BLE controller (MPSL + SoftDevice Controller) starts.
//!
//! This module owns peripheral assignment; logic lives in the `brittlestar_onboard`
//! library, which never touches hardware.

mod battery;
mod ble;
mod config;
mod control;
mod fault;
mod gates;

use brittlestar_firmware_common::chip::{self as common, SDC_MEM_FAL};
use embassy_executor::Spawner;
use embassy_futures::join::{join, join3};
use embassy_nrf::interrupt::{InterruptExt, Priority};
use embassy_nrf::{rng, saadc};
use nrf_sdc as sdc;
use trouble_host::Address;

// With the five MPSL interrupts (`bind_interrupts_with_mpsl!`).
brittlestar_firmware_common::bind_interrupts_with_mpsl!(pub struct Irqs {
    SAADC => saadc::InterruptHandler;
    WDT => fault::WatchdogTimeout;
});

/// SoftDevice Controller RAM for one peripheral link: the upper bounds from
/// Nordic's `sdc.h` memory macros (`SDC_MEM_PER_PERIPHERAL_LINK` +
/// `SDC_MEM_PERIPHERAL_LINKS_SHARED` + `SDC_MEM_PER_ADV_SET` + `SDC_MEM_FAL`),
/// plus headroom for controller revisions.
const SDC_MEM_BYTES: usize = {
    let adv = (5184 + 31 * 18) / 10;
    common::sdc_mem_with_headroom(common::sdc_link_bytes(923) + 17 + adv + SDC_MEM_FAL)
};

#[embassy_executor::main]
async fn main(_spawner: Spawner) {
    // Already done by __pre_init; repeated so main's own first act is gates-low.
    gates::all_off();

    let p = embassy_nrf::init(common::nrf_config());

    // Hardware watchdog before anything that could hang (BLE init included).
    let mut watchdog = common::start_watchdog(p.WDT, config::WATCHDOG_TIMEOUT_MS);
    embassy_nrf::interrupt::WDT.set_priority(Priority::P1);
    // SAFETY: the bound handler only drives the gates low.
    unsafe { embassy_nrf::interrupt::WDT.enable() };

    // BLE controller: MPSL, then the SoftDevice Controller.
    let (mpsl_p, sdc_p) = brittlestar_firmware_common::ble_peripherals!(p);
    let Ok(mpsl) = common::start_mpsl(mpsl_p, Irqs) else {
        fault::reboot()
    };
    watchdog.pet();
    let mut rng = rng::Rng::new_blocking(p.RNG);
    let mut sdc_mem = sdc::Mem::<SDC_MEM_BYTES>::new();
    let peripheral = |b: sdc::Builder| {
        b.support_adv()
            .support_peripheral()
            .support_dle_peripheral()
            .peripheral_count(1)
    };
    let Ok(controller) = common::build_sdc(sdc_p, &mut rng, &mpsl, &mut sdc_mem, peripheral) else {
        fault::reboot()
    };
    watchdog.pet();

    let address = Address::random(common::device_address());

    let battery = async {
        match config::BATTERY {
            Some(sense) => battery::run(p.SAADC, p.P0_02, Irqs, sense).await,
            None => core::future::pending::<()>().await,
        }
    };
    join3(
        mpsl.run(),
        join(ble::run(controller, address), battery),
        control::run(watchdog),
    )
    .await;
}
