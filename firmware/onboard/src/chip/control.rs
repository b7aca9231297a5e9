//! The robot's control loop: the only place that drives the onboard logic
//! (`brittlestar_onboard::OnboardLink`) and the only caller of `gates::apply`.
//!
//! Every `config::TICK_MS` (1 ms) it drains the BLE chunks that arrived, feeds
//! them to the link (which decodes frames and runs the per-SMA state machines),
//! advances the logic's clock, applies `gates()` to the MOSFETs, queues the replies
//! for BLE, and feeds the hardware watchdog. It must not decide anything about SMAs
//! itself: every rule lives in the tested library.

use core::sync::atomic::{AtomicU32, Ordering};

use brittlestar_onboard::OnboardLink;
use brittlestar_protocol::Limits;
use embassy_nrf::wdt::WatchdogHandle;
use embassy_time::{Duration, Instant, Ticker};

use super::{battery, ble, config, fault, gates};

/// Robot frames dropped because the BLE transmit queue was full or no central
/// was connected (the host sees them as missing and relies on heartbeats/acks).
pub static TX_DROPPED: AtomicU32 = AtomicU32::new(0);

/// Run forever. Reboots (gates low) only if the gate port does not read back as
/// commanded, which means the hardware is not doing what the logic asked.
pub async fn run(mut watchdog: WatchdogHandle) -> ! {
    // The ceiling is the compiled-in default; the host may only tighten it.
    let mut link = OnboardLink::new(Limits::DEFAULT);
    let mut ticker = Ticker::every(Duration::from_millis(config::TICK_MS));
    loop {
        let now_ms = Instant::now().as_millis();

        if config::BATTERY.is_some() {
            let mv = battery::BATTERY_MV.load(Ordering::Relaxed);
            link.onboard_mut()
                .set_battery_mv(u16::try_from(mv).ok().filter(|&mv| mv != 0));
        }

        while let Ok(event) = ble::RX_EVENTS.try_receive() {
            match event {
                ble::RxEvent::Chunk(chunk) => {
                    link.receive_chunk(now_ms, &chunk, &mut send);
                    enforce(&link);
                }
                // A new or lost link starts a new chunk sequence; a half-received
                // frame from the old link must never complete with new bytes.
                ble::RxEvent::Connected | ble::RxEvent::Disconnected => link.link_reset(),
            }
        }
        link.tick(now_ms, &mut send);
        enforce(&link);

        watchdog.pet();
        ticker.next().await;
    }
}

/// Make the MOSFETs follow the logic, now.
fn enforce(link: &OnboardLink) {
    if gates::apply(link.gates().bits()).is_err() {
        fault::reboot();
    }
}

/// Queue one encoded robot frame for BLE, whole or not at all (the BLE side may
/// then cut the stream anywhere; a frame is never half-queued).
fn send(frame: &[u8]) {
    let queued = ble::CONNECTED.load(Ordering::Acquire)
        && ble::TX.free_capacity() >= frame.len()
        && ble::TX.try_write(frame) == Ok(frame.len());
    if !queued {
        TX_DROPPED.fetch_add(1, Ordering::Relaxed);
    }
}
