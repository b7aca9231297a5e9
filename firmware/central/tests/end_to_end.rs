//! End-to-end property test: a host, the central bridge and the onboard robot
//! logic joined by a lossy "BLE" link that drops chunks and goes down and up,
//! with damaged host frames, stepped every millisecond. For any such run:
//!
//! 1. both central queues stay within their bounds;
//! 2. never more SMAs on than the robot allows;
//! 3. host silent for the robot's watchdog time: robot all off, whatever the link;
//! 4. host silent for the central's 750 ms with a stable, loss-free link: the
//!    central's ALL-OFF reached the robot, all off;
//! 5. the host hears every link change, and its Acks only ever answer frames it
//!    sent (or the central's ALL-OFF), in order.
//!
//! The number of cases is printed (`-- --nocapture`).

use brittlestar_central::{
    Central, CentralConfig, DEFAULT_HOST_SILENCE_MS, TO_HOST_QUEUE, TO_ROBOT_QUEUE,
};
use brittlestar_onboard::OnboardLink;
use brittlestar_protocol::{
    encode_vec, CentralMsg, ChunkTx, Decoder, Frame, HostMsg, Limits, Mask, Message, RobotMsg,
    CENTRAL_SEQ, MAX_ATT_PAYLOAD, MAX_FRAME_LEN, PROTOCOL_VERSION, SMA_COUNT,
};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

#[derive(Clone, Debug)]
enum Op {
    Send(HostMsg, bool),
    Wait(u16),
    LinkDown,
    LinkUp(u16),
    LoseChunks(u8),
}

fn host_msg() -> impl Strategy<Value = HostMsg> {
    prop_oneof![
        1 => Just(HostMsg::Hello { protocol_version: PROTOCOL_VERSION }),
        4 => Just(HostMsg::Heartbeat),
        6 => ((0usize..SMA_COUNT), (0usize..SMA_COUNT), 1u32..2000).prop_map(|(a, b, lease_ms)| {
            HostMsg::Actuate { mask: Mask::EMPTY.with(a).with(b), lease_ms }
        }),
        1 => Just(HostMsg::AllOff),
        1 => Just(HostMsg::GetStatus),
    ]
}

fn ops() -> impl Strategy<Value = Vec<Op>> {
    prop::collection::vec(
        prop_oneof![
            8 => (host_msg(), prop::bool::weighted(0.9)).prop_map(|(m, ok)| Op::Send(m, ok)),
            5 => prop_oneof![1u16..100, 100u16..1300].prop_map(Op::Wait),
            1 => Just(Op::LinkDown),
            1 => (20u16..=244).prop_map(Op::LinkUp),
            1 => (1u8..4).prop_map(Op::LoseChunks),
        ],
        1..50,
    )
}

struct World {
    t: u64,
    central: Central,
    robot: OnboardLink,
    robot_tx: ChunkTx,
    link: Option<u16>,
    lose: u8,
    host_rx: Decoder,
    /// Last time a host frame reached the central intact.
    last_host: Option<u64>,
    /// ... and the robot (one step later, if the link carried it).
    last_host_at_robot: Option<u64>,
    /// Since when the link is up with no chunk lost.
    clean_since: Option<u64>,
    sent_seqs: Vec<u16>,
    last_ack: Option<u16>,
    links_seen: (u32, u32),
    links_made: (u32, u32),
}

impl World {
    fn step(&mut self) -> Result<(), TestCaseError> {
        self.t += 1;
        let t = self.t;
        self.central.tick(t);
        let mut robot_out = Vec::new();
        let mut chunk = [0u8; MAX_ATT_PAYLOAD];
        while let Some(n) = self.central.poll_ble(&mut chunk) {
            if self.lose > 0 {
                self.lose -= 1;
                self.clean_since = None;
                continue;
            }
            self.robot
                .receive_chunk(t, &chunk[..n], &mut |f| robot_out.extend_from_slice(f));
        }
        self.robot.tick(t, &mut |f| robot_out.extend_from_slice(f));
        if let Some(att) = self.link {
            let mut at = 0;
            while at < robot_out.len() {
                let (n, len) =
                    self.robot_tx
                        .write_chunk(&robot_out[at..], usize::from(att), &mut chunk);
                at += n;
                if self.lose > 0 {
                    self.lose -= 1;
                    self.clean_since = None;
                    continue;
                }
                self.central.ble_rx(t, &chunk[..len]);
            }
        }
        prop_assert!(self.central.to_robot_len() <= TO_ROBOT_QUEUE);
        prop_assert!(self.central.to_host_len() <= TO_HOST_QUEUE);
        let mut buf = [0u8; MAX_FRAME_LEN];
        while let Some(n) = self.central.poll_serial(&mut buf) {
            for f in self.host_rx.push(&buf[..n]).flatten() {
                match f.msg {
                    // The central's own ALL-OFF (CENTRAL_SEQ) is acked too.
                    Message::Robot(RobotMsg::Ack(a)) if a.seq != CENTRAL_SEQ => {
                        prop_assert!(self.sent_seqs.contains(&a.seq), "Ack for unsent {}", a.seq);
                        if let Some(l) = self.last_ack {
                            prop_assert!(a.seq > l, "Ack {} after {}", a.seq, l);
                        }
                        self.last_ack = Some(a.seq);
                    }
                    Message::Central(CentralMsg::Link { up, .. }) => {
                        if up {
                            self.links_seen.0 += 1;
                        } else {
                            self.links_seen.1 += 1;
                        }
                    }
                    _ => {}
                }
            }
        }
        let gates = self.robot.gates();
        prop_assert!(gates.count() <= u32::from(Limits::DEFAULT.max_simultaneous));
        let silent_at_robot = self.last_host_at_robot.map_or(t, |h| t.saturating_sub(h));
        if silent_at_robot >= u64::from(Limits::DEFAULT.host_watchdog_ms) {
            prop_assert!(
                gates.is_empty(),
                "host silent {silent_at_robot} ms, robot has {gates:?} on at {t}"
            );
        }
        let silent = self.last_host.map_or(t, |h| t - h);
        if let (Some(clean), Some(h)) = (self.clean_since, self.last_host) {
            if clean <= h && silent >= u64::from(DEFAULT_HOST_SILENCE_MS) {
                prop_assert!(
                    gates.is_empty(),
                    "central silence rule: {gates:?} on after {silent} ms"
                );
            }
        }
        Ok(())
    }
}

fn run(ops: &[Op]) -> Result<(), TestCaseError> {
    let mut w = World {
        t: 0,
        central: Central::new(CentralConfig::default()),
        robot: OnboardLink::new(Limits::DEFAULT),
        robot_tx: ChunkTx::new(),
        link: None,
        lose: 0,
        host_rx: Decoder::new(),
        last_host: None,
        last_host_at_robot: None,
        clean_since: None,
        sent_seqs: Vec::new(),
        last_ack: None,
        links_seen: (0, 0),
        links_made: (0, 0),
    };
    let mut seq = 0u16;
    // Start connected, with a session.
    let mut all = vec![
        Op::LinkUp(20),
        Op::Send(
            HostMsg::Hello {
                protocol_version: PROTOCOL_VERSION,
            },
            true,
        ),
    ];
    all.extend_from_slice(ops);
    all.push(Op::Wait(1500));
    for op in &all {
        match op {
            Op::Send(msg, intact) => {
                seq += 1;
                let mut bytes = encode_vec(&Frame::host(seq, *msg));
                if *intact {
                    w.sent_seqs.push(seq);
                    w.last_host = Some(w.t);
                    // The central forwards it in the next step; the robot's
                    // watchdog counts from when it arrives there.
                    w.last_host_at_robot = Some(w.t + 1);
                } else {
                    let i = usize::from(seq) % bytes.len().saturating_sub(1).max(1);
                    bytes[i] ^= 0x04;
                }
                w.central.serial_rx(w.t, &bytes);
                w.step()?;
            }
            Op::Wait(dt) => {
                for _ in 0..*dt {
                    w.step()?;
                }
            }
            Op::LinkDown => {
                if w.link.take().is_some() {
                    w.links_made.1 += 1;
                }
                w.central.ble_disconnected(w.t);
                w.robot.link_reset();
                w.clean_since = None;
                w.step()?;
            }
            Op::LinkUp(att) => {
                if w.link.is_some() {
                    w.central.ble_disconnected(w.t);
                    w.links_made.1 += 1;
                }
                w.link = Some(*att);
                w.links_made.0 += 1;
                w.central.ble_connected(w.t, *att);
                w.robot.link_reset();
                w.robot_tx.reset();
                w.clean_since = Some(w.t);
                w.step()?;
            }
            Op::LoseChunks(n) => w.lose = w.lose.saturating_add(*n),
        }
    }
    prop_assert_eq!(
        w.links_seen,
        w.links_made,
        "every link change reported to the host"
    );
    Ok(())
}

const CASES: u32 = 500;

#[test]
fn bridge_and_robot_stay_safe_over_a_lossy_link() {
    let mut runner = TestRunner::new(Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    });
    let result = runner.run(&ops(), |ops| run(&ops));
    println!("end-to-end bridge property: {CASES} cases");
    if let Err(e) = result {
        panic!("{e}");
    }
}
