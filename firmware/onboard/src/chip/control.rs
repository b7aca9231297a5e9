//! PROVISIONAL control loop (replaced once the onboard logic API lands).
use embassy_nrf::wdt::WatchdogHandle;
use embassy_time::{Duration, Ticker};

use super::{config, fault::ResetCause, gates};

pub async fn run(mut watchdog: WatchdogHandle, _reset_cause: ResetCause) -> ! {
    let mut ticker = Ticker::every(Duration::from_millis(config::TICK_MS));
    loop {
        let _ = gates::apply(0);
        watchdog.pet();
        ticker.next().await;
    }
}
