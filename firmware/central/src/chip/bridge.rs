//! The bridge loop: the only place that drives `brittlestar_central::Central`.
//!
//! Every `config::TICK_MS` it hands the bridge logic the BLE events (in order)
//! and the host bytes that arrived, advances its clock (host-silence rule), moves
//! the chunks and frames it produced to the BLE and UART queues, and feeds the
//! watchdog. It must not make forwarding decisions itself.

use brittlestar_central::{Central, CentralConfig};
use brittlestar_protocol::MAX_FRAME_LEN;
use embassy_nrf::wdt::WatchdogHandle;
use embassy_time::{Duration, Instant, Ticker};

use super::ble::{BleEvent, Chunk, Outbound, EVENTS, TO_ROBOT};
use super::config::{NUS_CHUNK_MAX, TICK_MS};
use super::uart::{FROM_HOST, TO_HOST};

pub async fn run(mut watchdog: WatchdogHandle) -> ! {
    let mut central = Central::new(CentralConfig::default());
    let mut generation: Option<u32> = None;
    let mut ticker = Ticker::every(Duration::from_millis(TICK_MS));
    let mut bytes = [0u8; 256];
    let mut chunk = [0u8; NUS_CHUNK_MAX];
    let mut frame = [0u8; MAX_FRAME_LEN];
    loop {
        let now_ms = Instant::now().as_millis();

        while let Ok(event) = EVENTS.try_receive() {
            match event {
                BleEvent::Up {
                    generation: g,
                    att_payload,
                } => {
                    generation = Some(g);
                    central.ble_connected(now_ms, att_payload);
                }
                BleEvent::Chunk(c) => central.ble_rx(now_ms, &c),
                BleEvent::Down => {
                    generation = None;
                    central.ble_disconnected(now_ms);
                }
            }
        }
        while let Ok(n) = FROM_HOST.try_read(&mut bytes) {
            central.serial_rx(now_ms, &bytes[..n]);
        }
        central.tick(now_ms);

        if let Some(g) = generation {
            while TO_ROBOT.free_capacity() > 0 {
                let Some(n) = central.poll_ble(&mut chunk) else {
                    break;
                };
                if let Ok(c) = Chunk::from_slice(&chunk[..n]) {
                    // Cannot fail: we checked for room and are the only sender.
                    let _ = TO_ROBOT.try_send(Outbound {
                        generation: g,
                        chunk: c,
                    });
                }
            }
        }
        // Whole frames only; what does not fit stays queued in `Central`.
        while TO_HOST.free_capacity() >= MAX_FRAME_LEN {
            let Some(n) = central.poll_serial(&mut frame) else {
                break;
            };
            let _ = TO_HOST.try_write(&frame[..n]);
        }

        watchdog.pet();
        ticker.next().await;
    }
}
