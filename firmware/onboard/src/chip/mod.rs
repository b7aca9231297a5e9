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

use embassy_executor::Spawner;
use embassy_futures::join::{join, join3};
use embassy_nrf::interrupt::{InterruptExt, Priority};
use embassy_nrf::wdt::{self, Watchdog};
use embassy_nrf::{bind_interrupts, peripherals, rng, saadc};
use nrf_sdc::mpsl::MultiprotocolServiceLayer;
use nrf_sdc::{self as sdc, mpsl};
use trouble_host::Address;

bind_interrupts!(pub struct Irqs {
    SAADC => saadc::InterruptHandler;
    WDT => fault::WatchdogTimeout;
    EGU0_SWI0 => mpsl::LowPrioInterruptHandler;
    CLOCK_POWER => mpsl::ClockInterruptHandler;
    RADIO => mpsl::HighPrioInterruptHandler;
    TIMER0 => mpsl::HighPrioInterruptHandler;
    RTC0 => mpsl::HighPrioInterruptHandler;
});

/// SoftDevice Controller RAM for one peripheral link with 251-byte LL packets,
/// three each way: the upper bounds from Nordic's `sdc.h` memory macros
/// (`SDC_MEM_PER_PERIPHERAL_LINK` + `SDC_MEM_PERIPHERAL_LINKS_SHARED` +
/// `SDC_MEM_PER_ADV_SET` + `SDC_MEM_FAL`), plus headroom for controller
/// revisions. `Builder::build` rejects a buffer that is too small.
const SDC_LL_PACKET: u16 = 251;
const SDC_LL_PACKETS: u8 = 3;
const SDC_MEM_BYTES: usize = {
    let p = SDC_LL_PACKET as usize;
    let n = SDC_LL_PACKETS as usize;
    let link = 923 + 2 * (n * (p + 15) - (27 + 15));
    let adv = (5184 + 31 * 18) / 10;
    let fal = 4 + 8 * 8;
    let total = link + 17 + adv + fal;
    // Headroom, rounded up to 8 bytes.
    (total + 1024 + 7) & !7
};

#[embassy_executor::main]
async fn main(_spawner: Spawner) {
    // Already done by __pre_init; repeated so main's own first act is gates-low.
    gates::all_off();

    let mut nrf_config = embassy_nrf::config::Config::default();
    // MPSL owns priority 0 (radio timing); keep ours below it.
    nrf_config.time_interrupt_priority = Priority::P2;
    nrf_config.gpiote_interrupt_priority = Priority::P2;
    let p = embassy_nrf::init(nrf_config);

    // Hardware watchdog before anything that could hang (BLE init included).
    let mut wdt_config = wdt::Config::default();
    wdt_config.timeout_ticks = config::WATCHDOG_TIMEOUT_MS * 32_768 / 1000;
    wdt_config.action_during_debug_halt = wdt::HaltConfig::Pause;
    let mut watchdog = match Watchdog::try_new::<_, 1>(p.WDT, wdt_config) {
        Ok((_wdt, [handle])) => handle,
        // Already running with another configuration (only after a debugger
        // changed it): we cannot reconfigure it, so feed the running one.
        // SAFETY: register 0 is the only one this image enables.
        Err(_) => unsafe { wdt::WatchdogHandle::steal::<peripherals::WDT>(0) },
    };
    watchdog.pet();
    embassy_nrf::interrupt::WDT.set_priority(Priority::P1);
    // SAFETY: the bound handler only drives the gates low.
    unsafe { embassy_nrf::interrupt::WDT.enable() };

    // BLE controller: MPSL, then the SoftDevice Controller.
    let mpsl_p =
        mpsl::Peripherals::new(p.RTC0, p.TIMER0, p.TEMP, p.PPI_CH19, p.PPI_CH30, p.PPI_CH31);
    let lfclk_cfg = mpsl::raw::mpsl_clock_lfclk_cfg_t {
        // The BL652 has no 32.768 kHz crystal fitted: calibrated RC oscillator.
        source: mpsl::raw::MPSL_CLOCK_LF_SRC_RC as u8,
        rc_ctiv: mpsl::raw::MPSL_RECOMMENDED_RC_CTIV as u8,
        rc_temp_ctiv: mpsl::raw::MPSL_RECOMMENDED_RC_TEMP_CTIV as u8,
        accuracy_ppm: mpsl::raw::MPSL_DEFAULT_CLOCK_ACCURACY_PPM as u16,
        skip_wait_lfclk_started: mpsl::raw::MPSL_DEFAULT_SKIP_WAIT_LFCLK_STARTED != 0,
    };
    let Ok(mpsl) = MultiprotocolServiceLayer::new(mpsl_p, Irqs, lfclk_cfg) else {
        fault::reboot()
    };
    watchdog.pet();
    let sdc_p = sdc::Peripherals::new(
        p.PPI_CH17, p.PPI_CH18, p.PPI_CH20, p.PPI_CH21, p.PPI_CH22, p.PPI_CH23, p.PPI_CH24,
        p.PPI_CH25, p.PPI_CH26, p.PPI_CH27, p.PPI_CH28, p.PPI_CH29,
    );
    let mut rng = rng::Rng::new_blocking(p.RNG);
    let mut sdc_mem = sdc::Mem::<SDC_MEM_BYTES>::new();
    let controller = match build_sdc(sdc_p, &mut rng, &mpsl, &mut sdc_mem) {
        Ok(c) => c,
        Err(_) => fault::reboot(),
    };
    watchdog.pet();

    let address = Address::random(device_address());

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

fn build_sdc<'d, const N: usize>(
    p: sdc::Peripherals<'d>,
    rng: &'d mut rng::Rng<'static, embassy_nrf::mode::Blocking>,
    mpsl: &'d MultiprotocolServiceLayer,
    mem: &'d mut sdc::Mem<N>,
) -> Result<sdc::SoftdeviceController<'d>, nrf_sdc::Error> {
    sdc::Builder::new()?
        .support_adv()
        .support_peripheral()
        .support_dle_peripheral()
        .peripheral_count(1)?
        .buffer_cfg(SDC_LL_PACKET, SDC_LL_PACKET, SDC_LL_PACKETS, SDC_LL_PACKETS)?
        .build(p, rng, mpsl, mem)
}

/// A static random BLE address from the chip's factory-programmed FICR.DEVICEADDR,
/// so each robot keeps its own address across resets.
fn device_address() -> [u8; 6] {
    let ficr = embassy_nrf::pac::FICR;
    let lo = ficr.deviceaddr(0).read().to_le_bytes();
    let hi = ficr.deviceaddr(1).read().to_le_bytes();
    // Static random addresses have the two most significant bits set.
    [lo[0], lo[1], lo[2], lo[3], hi[0], hi[1] | 0xC0]
}
