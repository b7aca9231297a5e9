//! The robot's BLE peripheral: a Nordic-UART-style GATT service (one write
//! characteristic in, one notify characteristic out) carrying protocol frames as a
//! byte stream, advertised under `config::ROBOT_NAME`.
//!
//! Owns the BLE host and the connection. Every write from the central is one chunk
//! of the protocol's chunked byte stream (`brittlestar_protocol::chunk`: a header
//! byte, then COBS frame bytes); it goes whole into [`RX_EVENTS`] for the control
//! loop's `ChunkRx` + `Decoder`. Frame bytes the control loop puts in [`TX`] go out
//! as notifications cut by `ChunkTx` to the negotiated ATT payload (MTU - 3).
//! It must not parse frames or touch the gates.

use core::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use brittlestar_protocol::chunk::{clamp_att_payload, ChunkTx, CHUNK_HEADER_LEN};
use embassy_futures::join::join;
use embassy_futures::select::{select, Either};
use embassy_sync::blocking_mutex::raw::CriticalSectionRawMutex;
use embassy_sync::channel::Channel;
use embassy_sync::pipe::Pipe;
use embassy_time::Duration;
use trouble_host::prelude::*;

use super::config::{NUS_CHUNK_MAX, ROBOT_NAME, RX_CHUNK_QUEUE, TX_PIPE_BYTES};
use super::fault;

/// One BLE write as received: chunk header + stream bytes.
pub type Chunk = heapless::Vec<u8, NUS_CHUNK_MAX>;

/// What the BLE side tells the control loop, in the order it happened.
pub enum RxEvent {
    /// A central connected: a new chunk sequence starts.
    Connected,
    /// One write from the central.
    Chunk(Chunk),
    /// The central is gone.
    Disconnected,
}

/// BLE -> control loop, in order (so no chunk is ever attributed to the wrong link).
pub static RX_EVENTS: Channel<CriticalSectionRawMutex, RxEvent, RX_CHUNK_QUEUE> = Channel::new();
/// Encoded robot frames for the central; the control loop writes whole frames only.
pub static TX: Pipe<CriticalSectionRawMutex, TX_PIPE_BYTES> = Pipe::new();
/// True while a central is connected.
pub static CONNECTED: AtomicBool = AtomicBool::new(false);
/// Chunks dropped because [`RX_EVENTS`] was full or the write was oversized.
pub static RX_DROPPED: AtomicU32 = AtomicU32::new(0);
/// Connections accepted since boot.
pub static CONNECTIONS: AtomicU32 = AtomicU32::new(0);

// Nordic UART Service UUIDs (the de-facto standard, so phone apps recognise it).
#[gatt_server]
struct Server {
    nus: NusService,
}

#[gatt_service(uuid = "6E400001-B5A3-F393-E0A9-E50E24DCCA9E")]
struct NusService {
    /// Central -> robot: protocol bytes (write with or without response).
    #[characteristic(
        uuid = "6E400002-B5A3-F393-E0A9-E50E24DCCA9E",
        write,
        write_without_response
    )]
    rx: heapless::Vec<u8, NUS_CHUNK_MAX>,
    /// Robot -> central: protocol bytes (notify).
    #[characteristic(uuid = "6E400003-B5A3-F393-E0A9-E50E24DCCA9E", notify)]
    tx: heapless::Vec<u8, NUS_CHUNK_MAX>,
}

/// The NUS service UUID in advertising (little-endian) byte order.
const NUS_SERVICE_LE: [u8; 16] = 0x6E400001_B5A3_F393_E0A9_E50E24DCCA9E_u128.to_le_bytes();

/// One connection + the signalling and ATT channels.
const CONNECTIONS_MAX: usize = 1;
const L2CAP_CHANNELS_MAX: usize = 2;

/// Run the BLE host forever. Only returns by rebooting (gates low) if the host
/// stack itself fails; a lost connection just goes back to advertising.
pub async fn run<C: Controller>(controller: C, address: Address) -> ! {
    let mut resources: HostResources<DefaultPacketPool, CONNECTIONS_MAX, L2CAP_CHANNELS_MAX> =
        HostResources::new();
    let stack = trouble_host::new(controller, &mut resources)
        .set_random_address(address)
        .build();
    let mut runner = stack.runner();
    let mut peripheral = stack.peripheral();
    let Ok(server) = Server::new_with_config(GapConfig::Peripheral(PeripheralConfig {
        name: ROBOT_NAME,
        appearance: &appearance::UNKNOWN,
    })) else {
        fault::reboot()
    };

    let _ = join(runner.run(), advertise_forever(&mut peripheral, &server)).await;
    // The host runner only returns on a controller error.
    fault::reboot()
}

async fn advertise_forever<C: Controller>(
    peripheral: &mut Peripheral<'_, C, DefaultPacketPool>,
    server: &Server<'_>,
) {
    let mut adv_data = [0u8; 31];
    let Ok(adv_len) = AdStructure::encode_slice(
        &[
            AdStructure::Flags(LE_GENERAL_DISCOVERABLE | BR_EDR_NOT_SUPPORTED),
            AdStructure::CompleteServiceUuids128(&[NUS_SERVICE_LE]),
            AdStructure::CompleteLocalName(ROBOT_NAME.as_bytes()),
        ],
        &mut adv_data[..],
    ) else {
        fault::reboot()
    };
    let mut scan_data = [0u8; 31];
    let Ok(scan_len) = AdStructure::encode_slice(
        &[AdStructure::CompleteLocalName(ROBOT_NAME.as_bytes())],
        &mut scan_data[..],
    ) else {
        fault::reboot()
    };
    let params = AdvertisementParameters {
        interval_min: Duration::from_millis(50),
        interval_max: Duration::from_millis(100),
        ..Default::default()
    };
    loop {
        let advertiser = match peripheral
            .advertise(
                &params,
                Advertisement::ConnectableScannableUndirected {
                    adv_data: &adv_data[..adv_len],
                    scan_data: &scan_data[..scan_len],
                },
            )
            .await
        {
            Ok(a) => a,
            Err(_) => continue,
        };
        let Ok(conn) = advertiser.accept().await else {
            continue;
        };
        let Ok(conn) = conn.with_attribute_server(server) else {
            continue;
        };
        CONNECTIONS.fetch_add(1, Ordering::Relaxed);
        // Stale outbound bytes belong to the previous link: drop them.
        TX.clear();
        CONNECTED.store(true, Ordering::Release);
        // Link events are never dropped (the control loop drains every tick).
        RX_EVENTS.send(RxEvent::Connected).await;
        serve(server, &conn).await;
        CONNECTED.store(false, Ordering::Release);
        RX_EVENTS.send(RxEvent::Disconnected).await;
    }
}

/// Shuttle chunks until the central disconnects.
async fn serve(server: &Server<'_>, conn: &GattConnection<'_, '_, DefaultPacketPool>) {
    // Every connection starts a fresh chunk stream (SYNC) at a frame boundary.
    let mut chunk_tx = ChunkTx::new();
    let mut data = [0u8; NUS_CHUNK_MAX];
    let mut out = [0u8; NUS_CHUNK_MAX];
    loop {
        let att_payload = clamp_att_payload(usize::from(conn.raw().att_mtu()).saturating_sub(3));
        let room = att_payload - CHUNK_HEADER_LEN;
        match select(conn.next(), TX.read(&mut data[..room])).await {
            Either::First(GattConnectionEvent::Disconnected { .. }) => return,
            Either::First(GattConnectionEvent::Gatt { event }) => match event {
                GattEvent::Write(write) if write.handle() == server.nus.rx.handle => {
                    write.with_data(|offset, bytes| {
                        // Offsets only come from queued (long) writes, which the
                        // central never uses: a chunk is one write.
                        let queued = offset == 0
                            && Chunk::from_slice(bytes)
                                .ok()
                                .is_some_and(|c| RX_EVENTS.try_send(RxEvent::Chunk(c)).is_ok());
                        if !queued {
                            RX_DROPPED.fetch_add(1, Ordering::Relaxed);
                        }
                    });
                    if let Ok(reply) = write.accept() {
                        reply.send().await;
                    }
                }
                other => {
                    if let Ok(reply) = other.accept() {
                        reply.send().await;
                    }
                }
            },
            Either::First(_) => {}
            Either::Second(n) => {
                let (_, len) = chunk_tx.write_chunk(&data[..n], att_payload, &mut out);
                // Before the central subscribes (CCCD off) nothing is sent; the
                // next chunk then shows the central a gap and it resynchronises.
                let _ = server.nus.tx.notify_raw(conn, &out[..len], false).await;
            }
        }
    }
}
