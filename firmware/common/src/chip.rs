//! The nRF52832 set-up both images (robot and central bridge) do the same way:
//! embassy's interrupt priorities below the radio's, the hardware watchdog, the
//! Multiprotocol Service Layer on the calibrated RC low-frequency clock, the
//! SoftDevice Controller's packet buffers and memory, and the BLE address from the
//! chip's factory-programmed FICR.
//!
//! This module owns only peripherals an image hands it, in the order the image
//! calls it; it must not touch a GPIO (the onboard image drives its gates low
//! before it calls anything here, see docs/firmware.md "Gate-low ordering"), and
//! it never resets the chip: errors go back to the image, whose fault path
//! decides. The functions that start MPSL and the controller are
//! `#[inline(always)]` so that, in the linked image, the image's main task itself
//! calls `mpsl_init` (the onboard gate-order check reads that from the
//! disassembly).

use embassy_nrf::interrupt::typelevel::{Binding, CLOCK_POWER, EGU0_SWI0, RADIO, RTC0, TIMER0};
use embassy_nrf::interrupt::Priority;
use embassy_nrf::wdt::{self, Watchdog, WatchdogHandle};
use embassy_nrf::{peripherals, rng, Peri};
use nrf_sdc::mpsl::MultiprotocolServiceLayer;
pub use nrf_sdc::{self as sdc, mpsl};

/// `embassy_nrf::bind_interrupts!` with the image's own interrupts plus the five
/// MPSL needs (`EGU0_SWI0` low priority; `RADIO`, `TIMER0`, `RTC0` high;
/// `CLOCK_POWER`), the set [`start_mpsl`] asks for.
#[macro_export]
macro_rules! bind_interrupts_with_mpsl {
    ($vis:vis struct $name:ident { $($irq:ident => $($handler:ty),+;)* }) => {
        ::embassy_nrf::bind_interrupts!($vis struct $name {
            $($irq => $($handler),+;)*
            EGU0_SWI0 => $crate::chip::mpsl::LowPrioInterruptHandler;
            CLOCK_POWER => $crate::chip::mpsl::ClockInterruptHandler;
            RADIO => $crate::chip::mpsl::HighPrioInterruptHandler;
            TIMER0 => $crate::chip::mpsl::HighPrioInterruptHandler;
            RTC0 => $crate::chip::mpsl::HighPrioInterruptHandler;
        });
    };
}

/// Moves the peripherals MPSL and the SoftDevice Controller own out of
/// `embassy_nrf::init`'s result `p`: `(mpsl::Peripherals, sdc::Peripherals)`, that
/// is RTC0, TIMER0, TEMP and PPI channels 17 to 31. The image must not use them
/// for anything else.
#[macro_export]
macro_rules! ble_peripherals {
    ($p:ident) => {
        (
            $crate::chip::mpsl::Peripherals::new(
                $p.RTC0,
                $p.TIMER0,
                $p.TEMP,
                $p.PPI_CH19,
                $p.PPI_CH30,
                $p.PPI_CH31,
            ),
            $crate::chip::sdc::Peripherals::new(
                $p.PPI_CH17,
                $p.PPI_CH18,
                $p.PPI_CH20,
                $p.PPI_CH21,
                $p.PPI_CH22,
                $p.PPI_CH23,
                $p.PPI_CH24,
                $p.PPI_CH25,
                $p.PPI_CH26,
                $p.PPI_CH27,
                $p.PPI_CH28,
                $p.PPI_CH29,
            ),
        )
    };
}

/// LL packet size both images configure (the BLE 4.2 data length extension
/// maximum), bytes.
pub const SDC_LL_PACKET: u16 = 251;
/// LL packet buffers each way.
pub const SDC_LL_PACKETS: u8 = 3;

/// Controller RAM for one link with [`SDC_LL_PACKETS`] buffers of
/// [`SDC_LL_PACKET`] bytes each way, given the role's per-link base from Nordic's
/// `sdc.h` memory macros (`SDC_MEM_PER_PERIPHERAL_LINK`: 923,
/// `SDC_MEM_PER_CENTRAL_LINK`: 803).
pub const fn sdc_link_bytes(per_link_base: usize) -> usize {
    let p = SDC_LL_PACKET as usize;
    let n = SDC_LL_PACKETS as usize;
    per_link_base + 2 * (n * (p + 15) - (27 + 15))
}

/// The filter accept list's RAM (`SDC_MEM_FAL` with 8 entries), bytes.
pub const SDC_MEM_FAL: usize = 4 + 8 * 8;

/// The controller memory to reserve for `total` bytes of `sdc.h` upper bounds:
/// 1 KiB of headroom for controller revisions, rounded up to 8 bytes.
/// `Builder::build` rejects a buffer that is too small.
pub const fn sdc_mem_with_headroom(total: usize) -> usize {
    (total + 1024 + 7) & !7
}

/// embassy-nrf's configuration: MPSL owns priority 0 (radio timing), so the time
/// driver and GPIOTE run below it.
pub fn nrf_config() -> embassy_nrf::config::Config {
    let mut config = embassy_nrf::config::Config::default();
    config.time_interrupt_priority = Priority::P2;
    config.gpiote_interrupt_priority = Priority::P2;
    config
}

/// Starts the hardware watchdog (paused while a debugger halts the core) with one
/// reload register, fed once; returns its handle. If it already runs with another
/// configuration (only after a debugger changed it) it cannot be reconfigured, so
/// the running one is fed instead.
pub fn start_watchdog(wdt: Peri<'static, peripherals::WDT>, timeout_ms: u32) -> WatchdogHandle {
    let mut config = wdt::Config::default();
    config.timeout_ticks = timeout_ms * 32_768 / 1000;
    config.action_during_debug_halt = wdt::HaltConfig::Pause;
    let mut handle = match Watchdog::try_new::<_, 1>(wdt, config) {
        Ok((_wdt, [handle])) => handle,
        // SAFETY: register 0 is the only one these images enable.
        Err(_) => unsafe { WatchdogHandle::steal::<peripherals::WDT>(0) },
    };
    handle.pet();
    handle
}

/// The low-frequency clock both boards use: the calibrated RC oscillator (the
/// BL652 has no 32.768 kHz crystal fitted; it works on boards without one).
pub fn lfclk_rc() -> mpsl::raw::mpsl_clock_lfclk_cfg_t {
    mpsl::raw::mpsl_clock_lfclk_cfg_t {
        source: mpsl::raw::MPSL_CLOCK_LF_SRC_RC as u8,
        rc_ctiv: mpsl::raw::MPSL_RECOMMENDED_RC_CTIV as u8,
        rc_temp_ctiv: mpsl::raw::MPSL_RECOMMENDED_RC_TEMP_CTIV as u8,
        accuracy_ppm: mpsl::raw::MPSL_DEFAULT_CLOCK_ACCURACY_PPM as u16,
        skip_wait_lfclk_started: mpsl::raw::MPSL_DEFAULT_SKIP_WAIT_LFCLK_STARTED != 0,
    }
}

/// Starts MPSL on [`lfclk_rc`] with the image's bound interrupts (`EGU0_SWI0`
/// low priority; `RADIO`, `TIMER0`, `RTC0` high; `CLOCK_POWER`).
#[inline(always)]
pub fn start_mpsl<I>(
    p: mpsl::Peripherals<'static>,
    irqs: I,
) -> Result<MultiprotocolServiceLayer<'static>, mpsl::Error>
where
    I: Binding<EGU0_SWI0, mpsl::LowPrioInterruptHandler>
        + Binding<RADIO, mpsl::HighPrioInterruptHandler>
        + Binding<TIMER0, mpsl::HighPrioInterruptHandler>
        + Binding<RTC0, mpsl::HighPrioInterruptHandler>
        + Binding<CLOCK_POWER, mpsl::ClockInterruptHandler>,
{
    MultiprotocolServiceLayer::new(p, irqs, lfclk_rc())
}

/// Builds the SoftDevice Controller: `roles` adds the image's roles and link
/// counts to the builder, then both images' packet buffers are set.
#[inline(always)]
pub fn build_sdc<'d, const N: usize>(
    p: sdc::Peripherals<'d>,
    rng: &'d mut rng::Rng<'static, embassy_nrf::mode::Blocking>,
    mpsl: &'d MultiprotocolServiceLayer,
    mem: &'d mut sdc::Mem<N>,
    roles: impl FnOnce(sdc::Builder) -> Result<sdc::Builder, sdc::Error>,
) -> Result<sdc::SoftdeviceController<'d>, sdc::Error> {
    roles(sdc::Builder::new()?)?
        .buffer_cfg(SDC_LL_PACKET, SDC_LL_PACKET, SDC_LL_PACKETS, SDC_LL_PACKETS)?
        .build(p, rng, mpsl, mem)
}

/// A static random BLE address from the chip's factory-programmed
/// FICR.DEVICEADDR, so each board keeps its own address across resets.
pub fn device_address() -> [u8; 6] {
    let ficr = embassy_nrf::pac::FICR;
    let lo = ficr.deviceaddr(0).read().to_le_bytes();
    let hi = ficr.deviceaddr(1).read().to_le_bytes();
    // Static random addresses have the two most significant bits set.
    [lo[0], lo[1], lo[2], lo[3], hi[0], hi[1] | 0xC0]
}
