//! Panic and fault handling for the central bridge: reset and start over. The
//! bridge drives no actuators; the robot's own heartbeat timeout turns its SMAs off
//! while the bridge is down.
//!
//! Owns the panic handler and the HardFault vector; it must not allocate or wait.

use cortex_m::peripheral::SCB;
use cortex_m_rt::{exception, ExceptionFrame};

/// Reset the chip (unrecoverable BLE controller/host error).
pub fn reboot() -> ! {
    SCB::sys_reset()
}

#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    SCB::sys_reset()
}

#[exception]
unsafe fn HardFault(_frame: &ExceptionFrame) -> ! {
    SCB::sys_reset()
}
