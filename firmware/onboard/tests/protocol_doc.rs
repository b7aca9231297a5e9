//! Every behaviour docs/protocol.md states about the robot that a client would
//! otherwise have to learn from the code (issue 15, item 7), checked through
//! `OnboardLink` with bytes in and decoded frames out, as a client sees it.
//! Each test names the doc's claim.

use brittlestar_onboard::OnboardLink;
use brittlestar_protocol::{
    encode_vec, Ack, AckResult, CentralCmd, Decoder, Frame, HostMsg, Limits, Mask, Message,
    RobotMsg, TripReason, PROTOCOL_VERSION,
};

struct Client {
    link: OnboardLink,
    dec: Decoder,
    now: u64,
    seq: u16,
}

impl Client {
    fn new() -> Client {
        Client {
            link: OnboardLink::new(Limits::DEFAULT),
            dec: Decoder::new(),
            now: 0,
            seq: 0,
        }
    }
    fn bytes(&mut self, bytes: &[u8]) -> Vec<RobotMsg> {
        let mut out = Vec::new();
        self.link
            .receive(self.now, bytes, &mut |f| out.extend_from_slice(f));
        self.dec
            .push_vec(&out)
            .into_iter()
            .filter_map(|f| match f.msg {
                Message::Robot(m) => Some(m),
                _ => None,
            })
            .collect()
    }
    fn send(&mut self, msg: HostMsg) -> Vec<RobotMsg> {
        self.seq += 1;
        let bytes = encode_vec(&Frame::host(self.seq, msg));
        self.bytes(&bytes)
    }
    fn ack(&mut self, msg: HostMsg) -> Ack {
        let replies = self.send(msg);
        let acks: Vec<Ack> = replies
            .iter()
            .filter_map(|m| match m {
                RobotMsg::Ack(a) => Some(*a),
                _ => None,
            })
            .collect();
        assert_eq!(acks.len(), 1, "{replies:?}");
        acks[0]
    }
    fn hello(&mut self) -> Vec<RobotMsg> {
        self.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        })
    }
    fn at(&mut self, t: u64) {
        self.now = t;
    }
}

const ONE: Mask = Mask::from_bits_truncate(1);

fn acks(replies: &[RobotMsg]) -> usize {
    replies
        .iter()
        .filter(|m| matches!(m, RobotMsg::Ack(_)))
        .count()
}

#[test]
fn only_valid_host_frames_are_acked_or_feed_the_watchdog() {
    let mut c = Client::new();
    c.hello();
    // A corrupt frame (one bit flipped), an unknown kind and a host-to-central
    // frame: none is answered.
    let mut bad = encode_vec(&Frame::host(9, HostMsg::Heartbeat));
    bad[2] ^= 0x10;
    assert_eq!(acks(&c.bytes(&bad)), 0);
    let central = encode_vec(&Frame::to_central(10, CentralCmd::GetStatus));
    assert_eq!(acks(&c.bytes(&central)), 0);
    // Nor does the ignored frame feed the watchdog: 1000 ms after the last
    // valid host frame the robot turns off, whatever else arrived.
    assert_eq!(
        c.ack(HostMsg::Actuate {
            mask: ONE,
            lease_ms: 2000
        })
        .applied,
        ONE
    );
    c.at(900);
    c.bytes(&central);
    c.at(1000);
    let r = c.bytes(&[]);
    assert!(
        r.iter()
            .any(|m| matches!(m, RobotMsg::Trip(t) if t.reason == TripReason::HostWatchdog)),
        "{r:?}"
    );
}

#[test]
fn heartbeat_status_alloff_and_setlimits_work_before_hello() {
    let mut c = Client::new();
    assert_eq!(c.ack(HostMsg::Heartbeat).result, AckResult::Ok);
    assert_eq!(c.ack(HostMsg::AllOff).result, AckResult::Ok);
    let r = c.send(HostMsg::GetStatus);
    assert!(r.iter().any(|m| matches!(m, RobotMsg::Status(_))));
    let tight = Limits {
        max_simultaneous: 2,
        ..Limits::DEFAULT
    };
    assert_eq!(c.ack(HostMsg::SetLimits(tight)).result, AckResult::Ok);
    assert_eq!(*c.link.onboard().limits(), tight, "really changed");
    assert_eq!(
        c.ack(HostMsg::Actuate {
            mask: ONE,
            lease_ms: 100
        })
        .result,
        AckResult::NoSession
    );
    // Limits survive a new Hello.
    c.hello();
    assert_eq!(*c.link.onboard().limits(), tight);
}

#[test]
fn hello_turns_off_first_and_a_mismatch_closes_the_session() {
    let mut c = Client::new();
    c.hello();
    c.ack(HostMsg::Actuate {
        mask: ONE,
        lease_ms: 1000,
    });
    let r = c.hello();
    let order: Vec<&str> = r
        .iter()
        .map(|m| match m {
            RobotMsg::Ack(_) => "ack",
            RobotMsg::Trip(t) if t.reason == TripReason::AllOff => "trip-alloff",
            RobotMsg::Hello { .. } => "hello",
            RobotMsg::Limits { .. } => "limits",
            _ => "other",
        })
        .collect();
    assert_eq!(order, ["ack", "trip-alloff", "hello", "limits"]);
    let r = c.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION + 1,
    });
    assert!(r
        .iter()
        .any(|m| matches!(m, RobotMsg::Ack(a) if a.result == AckResult::VersionMismatch)));
    assert!(!c.link.onboard().session(), "the open session is closed");
    c.at(1000);
    assert_eq!(
        c.ack(HostMsg::Actuate {
            mask: ONE,
            lease_ms: 100
        })
        .result,
        AckResult::NoSession
    );
}

#[test]
fn host_silent_is_never_seen_by_the_asker_and_the_session_survives_a_lapse() {
    let mut c = Client::new();
    c.hello();
    c.at(5000); // watchdog lapsed long ago
    c.bytes(&[]);
    assert!(c.link.onboard().status(5000).host_silent);
    let r = c.send(HostMsg::GetStatus);
    let st = r
        .iter()
        .find_map(|m| match m {
            RobotMsg::Status(s) => Some(*s),
            _ => None,
        })
        .expect("status");
    assert!(!st.host_silent, "asking is a host frame: cleared first");
    assert!(st.session, "the session survives the lapse");
    assert_eq!(
        c.ack(HostMsg::Actuate {
            mask: ONE,
            lease_ms: 100
        })
        .applied,
        ONE,
        "no new Hello needed"
    );
}

#[test]
fn a_shorter_max_lease_counts_from_the_setlimits() {
    let mut c = Client::new();
    c.hello();
    c.ack(HostMsg::Actuate {
        mask: ONE,
        lease_ms: 2000,
    });
    c.at(500);
    c.ack(HostMsg::SetLimits(Limits {
        max_lease_ms: 300,
        ..Limits::DEFAULT
    }));
    c.at(799);
    assert_eq!(c.ack(HostMsg::Heartbeat).applied, ONE);
    c.at(800);
    assert_eq!(
        c.ack(HostMsg::Heartbeat).applied,
        Mask::EMPTY,
        "500 + 300 ms"
    );
}

#[test]
fn partial_can_mean_all_refused_and_ok_can_mean_nothing_on() {
    let mut c = Client::new();
    c.hello();
    c.ack(HostMsg::Actuate {
        mask: ONE,
        lease_ms: 100,
    });
    c.at(100); // lease over: cooling until 600
    c.bytes(&[]);
    let a = c.ack(HostMsg::Actuate {
        mask: ONE,
        lease_ms: 100,
    });
    assert_eq!(a.result, AckResult::Partial);
    assert_eq!((a.applied, a.refused), (Mask::EMPTY, ONE));
    let a = c.ack(HostMsg::Actuate {
        mask: Mask::EMPTY,
        lease_ms: 0,
    });
    assert_eq!((a.result, a.applied), (AckResult::Ok, Mask::EMPTY));
    // min_off_ms is inclusive of the wait: at exactly t_off + 500 the ON is taken.
    c.at(599);
    assert_eq!(
        c.ack(HostMsg::Actuate {
            mask: ONE,
            lease_ms: 100
        })
        .result,
        AckResult::Partial
    );
    c.at(600);
    assert_eq!(
        c.ack(HostMsg::Actuate {
            mask: ONE,
            lease_ms: 100
        })
        .applied,
        ONE
    );
}

#[test]
fn any_host_may_set_the_limits_back_to_the_ceiling() {
    let mut c = Client::new();
    let tight = Limits {
        max_on_ms: 1000,
        ..Limits::DEFAULT
    };
    assert_eq!(c.ack(HostMsg::SetLimits(tight)).result, AckResult::Ok);
    assert_eq!(
        c.ack(HostMsg::SetLimits(Limits::DEFAULT)).result,
        AckResult::Ok
    );
    assert_eq!(*c.link.onboard().limits(), Limits::DEFAULT);
    // Zero limits are refused (the robot stays usable).
    let zero = Limits {
        max_lease_ms: 0,
        ..Limits::DEFAULT
    };
    assert_eq!(
        c.ack(HostMsg::SetLimits(zero)).result,
        AckResult::LimitsLooser
    );
}
