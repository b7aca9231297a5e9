//! The nRF52832 central bridge image: the PC's USB-UART on one side, the robot's
//! BLE link on the other.
//!
//! This module owns peripheral assignment and start-up; the bridge rules live in
//! the `brittlestar_central` library, which never touches hardware.

mod ble;
mod bridge;
mod config;
mod fault;
mod uart;

use embassy_executor::Spawner;
use embassy_futures::join::{join, join4};
use embassy_nrf::buffered_uarte::{self, BufferedUarte};
use embassy_nrf::interrupt::Priority;
use embassy_nrf::wdt::{self, Watchdog, WatchdogHandle};
use embassy_nrf::{bind_interrupts, peripherals, rng, uarte};
use nrf_sdc::mpsl::MultiprotocolServiceLayer;
use nrf_sdc::{self as sdc, mpsl};
use trouble_host::Address;

bind_interrupts!(struct Irqs {
    UARTE0 => buffered_uarte::InterruptHandler<peripherals::UARTE0>;
    EGU0_SWI0 => mpsl::LowPrioInterruptHandler;
    CLOCK_POWER => mpsl::ClockInterruptHandler;
    RADIO => mpsl::HighPrioInterruptHandler;
    TIMER0 => mpsl::HighPrioInterruptHandler;
    RTC0 => mpsl::HighPrioInterruptHandler;
});

/// SoftDevice Controller RAM for one central link with 251-byte LL packets, three
/// each way, one scanner with three report buffers, the initiator and the filter
/// accept list: upper bounds from Nordic's `sdc.h` memory macros
/// (`SDC_MEM_PER_CENTRAL_LINK`, `SDC_MEM_CENTRAL_LINKS_SHARED`, `SDC_MEM_SCAN`,
/// `SDC_MEM_INITIATOR`, `SDC_MEM_FAL`) plus headroom.
const SDC_LL_PACKET: u16 = 251;
const SDC_LL_PACKETS: u8 = 3;
const SDC_MEM_BYTES: usize = {
    let p = SDC_LL_PACKET as usize;
    let n = SDC_LL_PACKETS as usize;
    let link = 803 + 2 * (n * (p + 15) - (27 + 15));
    let scan = 408 + 3 * 104;
    let initiator = 384;
    let fal = 4 + 8 * 8;
    let total = link + 21 + scan + initiator + fal;
    (total + 1024 + 7) & !7
};

#[embassy_executor::main]
async fn main(_spawner: Spawner) {
    let mut nrf_config = embassy_nrf::config::Config::default();
    // MPSL owns priority 0 (radio timing); keep ours below it.
    nrf_config.time_interrupt_priority = Priority::P2;
    nrf_config.gpiote_interrupt_priority = Priority::P2;
    let p = embassy_nrf::init(nrf_config);

    let mut wdt_config = wdt::Config::default();
    wdt_config.timeout_ticks = config::WATCHDOG_TIMEOUT_MS * 32_768 / 1000;
    wdt_config.action_during_debug_halt = wdt::HaltConfig::Pause;
    let mut watchdog = match Watchdog::try_new::<_, 1>(p.WDT, wdt_config) {
        Ok((_wdt, [handle])) => handle,
        // SAFETY: register 0 is the only one this image enables.
        Err(_) => unsafe { WatchdogHandle::steal::<peripherals::WDT>(0) },
    };
    watchdog.pet();

    let mpsl_p =
        mpsl::Peripherals::new(p.RTC0, p.TIMER0, p.TEMP, p.PPI_CH19, p.PPI_CH30, p.PPI_CH31);
    let lfclk_cfg = mpsl::raw::mpsl_clock_lfclk_cfg_t {
        // Calibrated RC: works on boards without a 32.768 kHz crystal.
        source: mpsl::raw::MPSL_CLOCK_LF_SRC_RC as u8,
        rc_ctiv: mpsl::raw::MPSL_RECOMMENDED_RC_CTIV as u8,
        rc_temp_ctiv: mpsl::raw::MPSL_RECOMMENDED_RC_TEMP_CTIV as u8,
        accuracy_ppm: mpsl::raw::MPSL_DEFAULT_CLOCK_ACCURACY_PPM as u16,
        skip_wait_lfclk_started: mpsl::raw::MPSL_DEFAULT_SKIP_WAIT_LFCLK_STARTED != 0,
    };
    let Ok(mpsl) = MultiprotocolServiceLayer::new(mpsl_p, Irqs, lfclk_cfg) else {
        fault::reboot()
    };
    let sdc_p = sdc::Peripherals::new(
        p.PPI_CH17, p.PPI_CH18, p.PPI_CH20, p.PPI_CH21, p.PPI_CH22, p.PPI_CH23, p.PPI_CH24,
        p.PPI_CH25, p.PPI_CH26, p.PPI_CH27, p.PPI_CH28, p.PPI_CH29,
    );
    let mut rng = rng::Rng::new_blocking(p.RNG);
    let mut sdc_mem = sdc::Mem::<SDC_MEM_BYTES>::new();
    let Ok(controller) = build_sdc(sdc_p, &mut rng, &mpsl, &mut sdc_mem) else {
        fault::reboot()
    };
    watchdog.pet();

    let mut uart_config = uarte::Config::default();
    uart_config.baudrate = config::UART_BAUD;
    let mut uart_rx_buf = [0u8; config::UART_RX_BUF];
    let mut uart_tx_buf = [0u8; config::UART_TX_BUF];
    let uart = BufferedUarte::new(
        p.UARTE0,
        p.TIMER1,
        p.PPI_CH0,
        p.PPI_CH1,
        p.PPI_GROUP0,
        // RXD P0.08 / TXD P0.06: the nRF52-DK's USB-UART (docs/firmware.md).
        p.P0_08,
        p.P0_06,
        Irqs,
        uart_config,
        &mut uart_rx_buf,
        &mut uart_tx_buf,
    );
    let (uart_rx, uart_tx) = uart.split();

    let address = Address::random(device_address());
    join4(
        mpsl.run(),
        ble::run(controller, address),
        join(uart::read_host(uart_rx), uart::write_host(uart_tx)),
        bridge::run(watchdog),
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
        .support_scan()
        .support_central()
        .support_dle_central()
        .central_count(1)?
        .buffer_cfg(SDC_LL_PACKET, SDC_LL_PACKET, SDC_LL_PACKETS, SDC_LL_PACKETS)?
        .build(p, rng, mpsl, mem)
}

/// Static random address from FICR.DEVICEADDR (two top bits set).
fn device_address() -> [u8; 6] {
    let ficr = embassy_nrf::pac::FICR;
    let lo = ficr.deviceaddr(0).read().to_le_bytes();
    let hi = ficr.deviceaddr(1).read().to_le_bytes();
    [lo[0], lo[1], lo[2], lo[3], hi[0], hi[1] | 0xC0]
}
