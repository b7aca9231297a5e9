//! The session's opening: a fresh decoder, the leading delimiter, `Hello` with
//! its retries until the robot's `Ack` and `Hello` (its protocol version and
//! uptime) or the handshake timeout; a version other than ours ends the session
//! ([`SessionEnd::VersionMismatch`]); a matching one opens it with a clean
//! `AllOff`.
//!
//! It must not do I/O or read a clock: like the rest of [`Session`], it is
//! told `now` and leaves what to send in the outputs.

use std::time::Instant;

use brittlestar_protocol::{
    encode_vec, AckResult, Decoder, Frame, HostMsg, Message, RobotMsg, PROTOCOL_VERSION,
};
use tracing::{info, trace};

use super::{ms, Handshake, LinkEvent, LinkState, Open, Output, Phase, Session, SessionEnd};

impl Session {
    /// A stream was opened at `now`: starts the handshake.
    pub fn open(&mut self, now: Instant) {
        self.decoder = Decoder::new();
        self.pending.clear();
        self.status_waiters.clear();
        self.set_state(LinkState::Handshaking, None);
        // A leading delimiter flushes any partial frame in the robot's decoder.
        self.out.push_back(Output::Write(vec![0]));
        let hello_seq = self.send_hello();
        self.phase = Phase::Handshake(Handshake {
            hello_seq,
            deadline: now + ms(self.config.handshake_timeout_ms),
            retry_at: now,
            acked: false,
            robot_version: None,
            robot_uptime: None,
        });
        self.set_hello_retry(now);
    }

    pub(super) fn send_hello(&mut self) -> u16 {
        let seq = self.next_seq();
        self.write(encode_vec(&Frame::host(
            seq,
            HostMsg::Hello {
                protocol_version: PROTOCOL_VERSION,
            },
        )));
        seq
    }

    pub(super) fn set_hello_retry(&mut self, now: Instant) {
        let resend = ms(self.config.ack_timeout_ms.max(50) * 2);
        if let Phase::Handshake(h) = &mut self.phase {
            h.retry_at = (now + resend).min(h.deadline);
        }
    }

    /// A write the actor performed succeeded.
    pub fn on_written(&mut self) {
        self.status.counters.frames_tx += 1;
    }

    /// A write or read failed (`why` says how): the session is lost.
    pub fn on_io_error(&mut self, why: String) {
        // Nothing queued to write or count belongs to a session that is over.
        self.out.retain(|o| {
            !matches!(
                o,
                Output::Write(_) | Output::TimedWrite { .. } | Output::Metric(_)
            )
        });
        match self.phase {
            Phase::Idle => {}
            Phase::ShuttingDown(_) => self.finish_shutdown(),
            Phase::Handshake(_) => self.end(SessionEnd::Lost(why)),
            Phase::Open(_) => {
                self.fail_all(&why);
                self.end(SessionEnd::Lost(why));
            }
        }
    }

    /// The stream reached its end (the port was closed or unplugged).
    pub fn on_eof(&mut self) {
        match self.phase {
            Phase::Idle => {}
            Phase::ShuttingDown(_) => self.finish_shutdown(),
            Phase::Handshake(_) => {
                self.end(SessionEnd::Lost("end of file during handshake".into()))
            }
            Phase::Open(_) => {
                self.fail_all("end of file");
                self.end(SessionEnd::Lost(
                    "end of file: the port was closed or unplugged".into(),
                ));
            }
        }
    }

    /// Bytes arrived at `now`.
    pub fn on_bytes(&mut self, now: Instant, bytes: &[u8]) {
        if !self.is_active() {
            return;
        }
        let mut frames = Vec::new();
        for r in self.decoder.push(bytes) {
            match r {
                Ok(f) => frames.push(f),
                Err(e) => trace!("link: dropped a frame: {e}"),
            }
        }
        self.status.counters.decode = self.totals.plus(self.decoder.stats());
        match &mut self.phase {
            Phase::Idle => {}
            Phase::Handshake(_) => self.handshake_frames(now, frames),
            Phase::Open(o) => {
                if !frames.is_empty() {
                    o.last_rx = now;
                }
                for frame in frames {
                    if let Some(reason) = self.on_frame(now, frame) {
                        self.fail_all(&reason);
                        self.end(SessionEnd::Lost(reason));
                        return;
                    }
                }
            }
            Phase::ShuttingDown(s) => {
                let seq = s.seq;
                for f in frames {
                    if let Message::Robot(RobotMsg::Ack(ack)) = f.msg {
                        if ack.seq == seq {
                            info!(
                                applied = ack.applied.bits(),
                                "link: all off acknowledged at shutdown"
                            );
                            self.status.on = ack.applied;
                            self.finish_shutdown();
                            return;
                        }
                    }
                }
            }
        }
    }

    pub(super) fn handshake_frames(&mut self, now: Instant, frames: Vec<Frame>) {
        for frame in frames {
            self.status.counters.frames_rx += 1;
            let Phase::Handshake(h) = &mut self.phase else {
                return;
            };
            match frame.msg {
                Message::Robot(RobotMsg::Ack(ack)) if ack.seq == h.hello_seq => {
                    h.acked = true;
                    if ack.result == AckResult::VersionMismatch {
                        // The robot's Hello that follows names its version.
                        h.robot_version.get_or_insert(0);
                    }
                }
                Message::Robot(RobotMsg::Hello {
                    protocol_version,
                    uptime_ms,
                }) => {
                    h.robot_version = Some(protocol_version);
                    h.robot_uptime = Some(uptime_ms);
                }
                Message::Robot(RobotMsg::Limits { effective, .. }) => {
                    self.status.limits = Some(effective);
                }
                Message::Central(c) => self.on_central(c),
                _ => {}
            }
        }
        let Phase::Handshake(h) = &self.phase else {
            return;
        };
        match (h.acked, h.robot_version) {
            (true, Some(v)) if v == PROTOCOL_VERSION => {
                let uptime = h.robot_uptime;
                self.go_up(now, v, uptime);
            }
            // Mismatch acked; wait a little for the robot's Hello.
            (true, Some(0)) => {}
            (true, Some(v)) => self.end(SessionEnd::VersionMismatch(v)),
            _ => {}
        }
    }

    pub(super) fn go_up(&mut self, now: Instant, version: u16, uptime: Option<u32>) {
        let reconnect = self.status.counters.sessions > 0;
        self.status.robot_version = Some(version);
        self.status.robot_uptime_ms = uptime;
        self.status.counters.sessions += 1;
        if reconnect {
            self.status.counters.reconnects += 1;
        }
        self.phase = Phase::Open(Open {
            last_rx: now,
            last_tx: now,
            last_uptime: uptime,
        });
        // A clean start: whatever the robot had on from before, off.
        self.send_new(now, HostMsg::AllOff, None, 1, None);
        self.set_state(LinkState::Up, None);
        info!(robot_version = version, "link up");
        self.emit(LinkEvent::Up {
            robot_version: version,
        });
    }
}
