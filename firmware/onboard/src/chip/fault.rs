//! What happens when something goes wrong on the chip: panic, HardFault, watchdog
//! timeout, or an unrecoverable BLE stack error. Every path drives every gate low
//! first, then resets the chip (which runs `__pre_init`, gates low again).
//!
//! Owns the panic handler and fault vectors; it must not allocate, format, or wait.

use cortex_m::peripheral::SCB;
use cortex_m_rt::{exception, ExceptionFrame};

use super::gates;

/// Gates low, then a clean system reset. Used for errors the firmware cannot
/// recover from in place (BLE controller init or host failure).
pub fn reboot() -> ! {
    gates::all_off();
    SCB::sys_reset()
}

#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    // First statement: nothing runs between the panic and the gates going low.
    gates::all_off();
    SCB::sys_reset()
}

#[exception]
unsafe fn HardFault(_frame: &ExceptionFrame) -> ! {
    gates::all_off();
    SCB::sys_reset()
}

/// The WDT TIMEOUT interrupt: the chip resets two 32 kHz cycles later whatever we
/// do; use them to drive the gates low before the reset itself.
pub struct WatchdogTimeout;

impl embassy_nrf::interrupt::typelevel::Handler<embassy_nrf::interrupt::typelevel::WDT>
    for WatchdogTimeout
{
    unsafe fn on_interrupt() {
        gates::all_off();
    }
}
