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

use brittlestar_firmware_common::chip::{self as common, SDC_MEM_FAL};
use embassy_executor::Spawner;
use embassy_futures::join::{join, join4};
use embassy_nrf::buffered_uarte::{self, BufferedUarte};
use embassy_nrf::{peripherals, rng, uarte};
use nrf_sdc as sdc;
use trouble_host::Address;

// With the five MPSL interrupts (`bind_interrupts_with_mpsl!`).
brittlestar_firmware_common::bind_interrupts_with_mpsl!(struct Irqs {
    UARTE0 => buffered_uarte::InterruptHandler<peripherals::UARTE0>;
});

/// SoftDevice Controller RAM for one central link, one scanner with three report
/// buffers, the initiator and the filter accept list: upper bounds from Nordic's
/// `sdc.h` memory macros (`SDC_MEM_PER_CENTRAL_LINK`,
/// `SDC_MEM_CENTRAL_LINKS_SHARED`, `SDC_MEM_SCAN`, `SDC_MEM_INITIATOR`,
/// `SDC_MEM_FAL`) plus headroom.
const SDC_MEM_BYTES: usize = {
    let scan = 408 + 3 * 104;
    let initiator = 384;
    common::sdc_mem_with_headroom(common::sdc_link_bytes(803) + 21 + scan + initiator + SDC_MEM_FAL)
};

#[embassy_executor::main]
async fn main(_spawner: Spawner) {
    let p = embassy_nrf::init(common::nrf_config());
    let mut watchdog = common::start_watchdog(p.WDT, config::WATCHDOG_TIMEOUT_MS);

    let (mpsl_p, sdc_p) = brittlestar_firmware_common::ble_peripherals!(p);
    let Ok(mpsl) = common::start_mpsl(mpsl_p, Irqs) else {
        fault::reboot()
    };
    let mut rng = rng::Rng::new_blocking(p.RNG);
    let mut sdc_mem = sdc::Mem::<SDC_MEM_BYTES>::new();
    let central = |b: sdc::Builder| {
        b.support_scan()
            .support_central()
            .support_dle_central()
            .central_count(1)
    };
    let Ok(controller) = common::build_sdc(sdc_p, &mut rng, &mpsl, &mut sdc_mem, central) else {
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

    let address = Address::random(common::device_address());
    join4(
        mpsl.run(),
        ble::run(controller, address),
        join(uart::read_host(uart_rx), uart::write_host(uart_tx)),
        bridge::run(watchdog),
    )
    .await;
}
