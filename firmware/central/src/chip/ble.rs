//! The bridge's BLE central: find the robot (by name or address), connect,
//! exchange the ATT MTU, discover the Nordic-UART-style service, subscribe to its
//! notify characteristic, and shuttle bytes both ways; after any loss, scan again.
//!
//! Owns the BLE host and the connection. Everything it learns goes, in order, into
//! [`EVENTS`] (link up with its ATT payload, each notification = one protocol
//! chunk, link down) for the bridge loop; chunks the bridge built go out from
//! [`TO_ROBOT`] as writes without response. It must not parse frames or decide
//! what to forward: that is `brittlestar_central::Central`'s job.

use core::cell::Cell;
use core::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use bt_hci::cmd::le::LeSetScanParams;
use bt_hci::controller::ControllerCmdSync;
use embassy_futures::join::join;
use embassy_futures::select::{select, select3, Either, Either3};
use embassy_sync::blocking_mutex::raw::{CriticalSectionRawMutex, NoopRawMutex};
use embassy_sync::channel::Channel;
use embassy_sync::signal::Signal;
use embassy_time::{with_timeout, Duration, Timer};
use trouble_host::advertise::AdStructure;
use trouble_host::prelude::*;
use trouble_host::scan::LeAdvReportsIter;

use super::config::{
    BLE_EVENT_QUEUE, NUS_CHUNK_MAX, RECONNECT_BACKOFF_MS, ROBOT_ADDRESS, ROBOT_NAME,
    SCAN_TIMEOUT_MS, TO_ROBOT_CHUNK_QUEUE,
};
use super::fault;

/// One protocol chunk (header byte + stream bytes), as written or notified.
pub type Chunk = heapless::Vec<u8, NUS_CHUNK_MAX>;

/// What the BLE side tells the bridge loop, in the order it happened.
pub enum BleEvent {
    /// Connected, MTU exchanged, service found, notifications on. `generation`
    /// numbers the connection; chunks for another generation are discarded.
    Up { generation: u32, att_payload: u16 },
    /// One notification from the robot.
    Chunk(Chunk),
    /// The connection of that generation is gone.
    Down,
}

/// A chunk the bridge built for connection `generation`.
pub struct Outbound {
    pub generation: u32,
    pub chunk: Chunk,
}

/// BLE -> bridge, in order.
pub static EVENTS: Channel<CriticalSectionRawMutex, BleEvent, BLE_EVENT_QUEUE> = Channel::new();
/// Bridge -> BLE.
pub static TO_ROBOT: Channel<CriticalSectionRawMutex, Outbound, TO_ROBOT_CHUNK_QUEUE> =
    Channel::new();
/// True while the robot is connected and subscribed.
pub static LINK_UP: AtomicBool = AtomicBool::new(false);
/// Notifications dropped because the bridge loop had not drained [`EVENTS`].
pub static RX_CHUNKS_DROPPED: AtomicU32 = AtomicU32::new(0);
/// Connections made since boot.
pub static CONNECTIONS: AtomicU32 = AtomicU32::new(0);

const NUS_SERVICE: Uuid = Uuid::new_long(uuid_le(0x6E400001_B5A3_F393_E0A9_E50E24DCCA9E));
const NUS_RX: Uuid = Uuid::new_long(uuid_le(0x6E400002_B5A3_F393_E0A9_E50E24DCCA9E));
const NUS_TX: Uuid = Uuid::new_long(uuid_le(0x6E400003_B5A3_F393_E0A9_E50E24DCCA9E));

/// A 128-bit UUID in the little-endian byte order BLE uses on air.
const fn uuid_le(uuid: u128) -> [u8; 16] {
    uuid.to_le_bytes()
}

const CONNECTIONS_MAX: usize = 1;
const L2CAP_CHANNELS_MAX: usize = 2;
const MAX_SERVICES: usize = 4;

/// Watches advertising reports for the robot's name.
struct RobotFinder {
    found: Signal<NoopRawMutex, Address>,
    armed: Cell<bool>,
}

impl EventHandler for RobotFinder {
    fn on_adv_reports(&self, reports: LeAdvReportsIter) {
        if !self.armed.get() {
            return;
        }
        for report in reports.flatten() {
            let named = AdStructure::decode(report.data).flatten().any(|ad| {
                matches!(ad, AdStructure::CompleteLocalName(n) | AdStructure::ShortenedLocalName(n)
                    if n == ROBOT_NAME.as_bytes())
            });
            if named {
                self.armed.set(false);
                self.found.signal(Address {
                    kind: report.addr_kind,
                    addr: report.addr,
                });
                return;
            }
        }
    }
}

/// Run the BLE central forever; reboots only if the host stack itself fails.
pub async fn run<C: Controller + ControllerCmdSync<LeSetScanParams>>(
    controller: C,
    address: Address,
) -> ! {
    let mut resources: HostResources<DefaultPacketPool, CONNECTIONS_MAX, L2CAP_CHANNELS_MAX> =
        HostResources::new();
    let stack = trouble_host::new(controller, &mut resources)
        .set_random_address(address)
        .build();
    let mut runner = stack.runner();
    let mut central = stack.central();
    let finder = RobotFinder {
        found: Signal::new(),
        armed: Cell::new(false),
    };
    let _ = join(runner.run_with_handler(&finder), async {
        let mut generation = 0u32;
        loop {
            generation = generation.wrapping_add(1);
            let _ = session(&stack, &mut central, &finder, generation).await;
            if LINK_UP.swap(false, Ordering::AcqRel) {
                // Never dropped: the bridge must see every loss.
                EVENTS.send(BleEvent::Down).await;
            }
            Timer::after(Duration::from_millis(RECONNECT_BACKOFF_MS)).await;
        }
    })
    .await;
    fault::reboot()
}

/// Why a session ended (kept for diagnostics; every outcome leads to a rescan).
#[derive(Debug)]
enum SessionEnd {
    NotFound,
    Ble,
    NoService,
    Disconnected,
}

impl<E> From<BleHostError<E>> for SessionEnd {
    fn from(_: BleHostError<E>) -> Self {
        SessionEnd::Ble
    }
}

/// One find-connect-serve cycle.
async fn session<C: Controller + ControllerCmdSync<LeSetScanParams>>(
    stack: &Stack<'_, C, DefaultPacketPool>,
    central: &mut Central<'_, C, DefaultPacketPool>,
    finder: &RobotFinder,
    generation: u32,
) -> Result<(), SessionEnd> {
    let target = match ROBOT_ADDRESS {
        Some(addr) => Address::random(addr),
        None => find_by_name(central, finder).await?,
    };
    let targets = [target];
    let config = ConnectConfig {
        connect_params: RequestedConnParams {
            min_connection_interval: Duration::from_micros(7_500),
            max_connection_interval: Duration::from_millis(15),
            supervision_timeout: Duration::from_millis(1000),
            ..Default::default()
        },
        scan_config: ScanConfig {
            active: true,
            filter_accept_list: &targets,
            timeout: Duration::from_millis(SCAN_TIMEOUT_MS),
            ..Default::default()
        },
    };
    // Bounded: a robot that vanished between its advertisement and our connect
    // request must not park the bridge; dropping the future cancels the request.
    let conn = with_timeout(
        Duration::from_millis(SCAN_TIMEOUT_MS),
        central.connect(&config),
    )
    .await
    .map_err(|_| SessionEnd::NotFound)??;
    CONNECTIONS.fetch_add(1, Ordering::Relaxed);
    // Creating the client performs the ATT MTU exchange.
    let client = GattClient::<C, DefaultPacketPool, MAX_SERVICES>::new(stack, &conn).await?;
    let served = select(client.task(), serve(&client, &conn, generation)).await;
    conn.disconnect();
    match served {
        Either::First(_) => Err(SessionEnd::Disconnected),
        Either::Second(r) => r,
    }
}

async fn find_by_name<C: Controller + ControllerCmdSync<LeSetScanParams>>(
    central: &mut Central<'_, C, DefaultPacketPool>,
    finder: &RobotFinder,
) -> Result<Address, SessionEnd> {
    let config = ScanConfig {
        active: true,
        interval: Duration::from_millis(100),
        window: Duration::from_millis(50),
        timeout: Duration::from_millis(SCAN_TIMEOUT_MS),
        ..Default::default()
    };
    let mut scanner = Scanner::new(central);
    finder.found.reset();
    finder.armed.set(true);
    let scan = scanner.scan(&config).await?;
    let found = select(
        finder.found.wait(),
        Timer::after(Duration::from_millis(SCAN_TIMEOUT_MS)),
    )
    .await;
    finder.armed.set(false);
    drop(scan);
    match found {
        Either::First(addr) => Ok(addr),
        Either::Second(()) => Err(SessionEnd::NotFound),
    }
}

/// Discover the service, subscribe, and forward until the link drops.
async fn serve<C: Controller>(
    client: &GattClient<'_, C, DefaultPacketPool, MAX_SERVICES>,
    conn: &Connection<'_, DefaultPacketPool>,
    generation: u32,
) -> Result<(), SessionEnd> {
    let services = client.services_by_uuid(&NUS_SERVICE).await?;
    let service = services.first().ok_or(SessionEnd::NoService)?;
    let rx: Characteristic<[u8]> = client.characteristic_by_uuid(service, &NUS_RX).await?;
    let tx: Characteristic<[u8]> = client.characteristic_by_uuid(service, &NUS_TX).await?;
    let mut notifications = client.subscribe(&tx, false).await?;
    let att_payload = conn.att_mtu().saturating_sub(3);
    LINK_UP.store(true, Ordering::Release);
    EVENTS
        .send(BleEvent::Up {
            generation,
            att_payload,
        })
        .await;

    loop {
        match select3(notifications.next(), TO_ROBOT.receive(), conn_closed(conn)).await {
            Either3::First(notification) => {
                let queued = Chunk::from_slice(notification.as_ref())
                    .ok()
                    .is_some_and(|c| EVENTS.try_send(BleEvent::Chunk(c)).is_ok());
                if !queued {
                    // The bridge's chunk counter check turns this into a gap.
                    RX_CHUNKS_DROPPED.fetch_add(1, Ordering::Relaxed);
                }
            }
            // Built for an earlier connection: its chunk counter is not ours.
            Either3::Second(out) if out.generation != generation => {}
            Either3::Second(out) => {
                client
                    .write_characteristic_without_response(&rx, &out.chunk)
                    .await?;
            }
            Either3::Third(()) => return Err(SessionEnd::Disconnected),
        }
    }
}

/// Completes when the connection is gone.
async fn conn_closed(conn: &Connection<'_, DefaultPacketPool>) {
    while conn.is_connected() {
        Timer::after(Duration::from_millis(50)).await;
    }
}
