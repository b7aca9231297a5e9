//! Battery voltage through the SAADC (only when `config::BATTERY` says the board
//! wires a divider to P0.02/AIN0).
//!
//! Owns the SAADC and publishes the latest reading in millivolts; it must not act
//! on the value (the onboard logic decides what a low battery means).

use core::sync::atomic::{AtomicU32, Ordering};

use embassy_nrf::saadc::{self, ChannelConfig, Oversample, Resistor, Saadc, Time};
use embassy_nrf::{peripherals, Peri};
use embassy_time::{Duration, Ticker};

use super::config::BatterySense;

/// Latest battery voltage in mV; 0 until the first sample (or when not wired).
pub static BATTERY_MV: AtomicU32 = AtomicU32::new(0);

/// Full-scale input of the SAADC with gain 1/6 and the 0.6 V reference, in mV.
const FULL_SCALE_MV: u32 = 3600;
/// 12-bit conversion.
const COUNTS: u32 = 4096;

/// Millivolts at the battery for a raw single-ended 12-bit sample.
pub const fn battery_mv(raw: i16, sense: &BatterySense) -> u32 {
    // Single-ended readings can dip slightly below zero from offset: clamp.
    let raw = if raw < 0 { 0 } else { raw as u32 };
    let pin_mv = raw * FULL_SCALE_MV / COUNTS;
    // Divider ratios of a few up to ~100 keep this well inside u32.
    pin_mv * (sense.top_ohm + sense.bottom_ohm) / sense.bottom_ohm
}

// The conversion, checked at compile time with the example 3S divider (x4):
// full-scale code 4095 -> 3599 mV at the pin -> 14396 mV; 12.6 V (full pack) is
// 3.15 V at the pin = code 3584 -> 12600 mV; negative offset codes read 0.
const _: () = {
    let d = &super::config::EXAMPLE_3S_DIVIDER;
    assert!(battery_mv(4095, d) == 14_396);
    assert!(battery_mv(3584, d) == 12_600);
    assert!(battery_mv(-3, d) == 0);
    assert!(battery_mv(0, d) == 0);
};

/// Sample forever at `sense.period_ms`, publishing into [`BATTERY_MV`].
pub async fn run(
    saadc_p: Peri<'static, peripherals::SAADC>,
    ain0: Peri<'static, peripherals::P0_02>,
    irqs: super::Irqs,
    sense: BatterySense,
) -> ! {
    let mut channel = ChannelConfig::single_ended(ain0);
    // A high-impedance divider needs the long acquisition time.
    channel.time = Time::_40US;
    channel.resistor = Resistor::Bypass;
    let mut config = saadc::Config::default();
    config.oversample = Oversample::Over8x;
    let mut adc = Saadc::new(saadc_p, irqs, config, [channel]);
    adc.calibrate().await;
    let mut ticker = Ticker::every(Duration::from_millis(sense.period_ms));
    loop {
        let mut buf = [0i16; 1];
        adc.sample(&mut buf).await;
        BATTERY_MV.store(battery_mv(buf[0], &sense), Ordering::Relaxed);
        ticker.next().await;
    }
}
