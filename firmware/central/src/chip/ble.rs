//! The bridge's BLE central: find the robot (by name or address), connect,
//! exchange the ATT MTU, discover the Nordic-UART-style service, subscribe to its
//! notify characteristic, and shuttle bytes both ways; after any loss, scan again.
//!
//! Owns the BLE host and the connection; it must not parse frames (the central
//! logic crate and the protocol decoder do that on the byte streams).

use core::cell::Cell;
use core::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use bt_hci::cmd::le::LeSetScanParams;
use bt_hci::controller::ControllerCmdSync;
use embassy_futures::join::join;
use embassy_futures::select::{select, select3, Either, Either3};
use embassy_sync::blocking_mutex::raw::{CriticalSectionRawMutex, NoopRawMutex};
use embassy_sync::pipe::Pipe;
use embassy_sync::signal::Signal;
use embassy_time::{Duration, Timer};
use trouble_host::advertise::AdStructure;
use trouble_host::prelude::*;
use trouble_host::scan::LeAdvReportsIter;

use super::config::{
    HOST_TO_ROBOT_BYTES, NUS_CHUNK_MAX, RECONNECT_BACKOFF_MS, ROBOT_ADDRESS, ROBOT_NAME,
    ROBOT_TO_HOST_BYTES, SCAN_TIMEOUT_MS,
};
use super::fault;

/// Host bytes waiting for the robot.
pub static HOST_TO_ROBOT: Pipe<CriticalSectionRawMutex, HOST_TO_ROBOT_BYTES> = Pipe::new();
/// Robot bytes waiting for the host.
pub static ROBOT_TO_HOST: Pipe<CriticalSectionRawMutex, ROBOT_TO_HOST_BYTES> = Pipe::new();
/// True while the robot is connected and subscribed.
pub static LINK_UP: AtomicBool = AtomicBool::new(false);
/// Link-state changes, for the bridge logic (true = up).
pub static LINK_EVENTS: Signal<CriticalSectionRawMutex, bool> = Signal::new();
/// Robot bytes dropped because the host side could not keep up.
pub static TO_HOST_DROPPED: AtomicU32 = AtomicU32::new(0);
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
        loop {
            let _ = session(&stack, &mut central, &finder).await;
            set_link(false);
            Timer::after(Duration::from_millis(RECONNECT_BACKOFF_MS)).await;
        }
    })
    .await;
    fault::reboot()
}

fn set_link(up: bool) {
    if LINK_UP.swap(up, Ordering::AcqRel) != up {
        LINK_EVENTS.signal(up);
    }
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
    let conn = central.connect(&config).await?;
    CONNECTIONS.fetch_add(1, Ordering::Relaxed);
    // Creating the client performs the ATT MTU exchange.
    let client = GattClient::<C, DefaultPacketPool, MAX_SERVICES>::new(stack, &conn).await?;
    let served = select(client.task(), serve(&client, &conn)).await;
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
) -> Result<(), SessionEnd> {
    let services = client.services_by_uuid(&NUS_SERVICE).await?;
    let service = services.first().ok_or(SessionEnd::NoService)?;
    let rx: Characteristic<[u8]> = client.characteristic_by_uuid(service, &NUS_RX).await?;
    let tx: Characteristic<[u8]> = client.characteristic_by_uuid(service, &NUS_TX).await?;
    let mut notifications = client.subscribe(&tx, false).await?;
    let chunk = usize::from(conn.att_mtu())
        .saturating_sub(3)
        .clamp(1, NUS_CHUNK_MAX);
    // Host bytes queued while the link was down are stale commands: drop them.
    HOST_TO_ROBOT.clear();
    set_link(true);

    let mut out = [0u8; NUS_CHUNK_MAX];
    loop {
        match select3(
            notifications.next(),
            HOST_TO_ROBOT.read(&mut out[..chunk]),
            conn_closed(conn),
        )
        .await
        {
            Either3::First(notification) => {
                let data = notification.as_ref();
                let mut written = 0;
                while written < data.len() {
                    match ROBOT_TO_HOST.try_write(&data[written..]) {
                        Ok(n) => written += n,
                        Err(_) => break,
                    }
                }
                if written < data.len() {
                    TO_HOST_DROPPED.fetch_add((data.len() - written) as u32, Ordering::Relaxed);
                }
            }
            Either3::Second(n) => {
                client
                    .write_characteristic_without_response(&rx, &out[..n])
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
