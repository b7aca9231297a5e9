//! The executor's sink in the daemon: each supervised mask goes to the link
//! handle (a planned primitive's first one with its decision basis, so the link
//! times frame-to-mask latency at its write), and every acknowledged command to
//! the recorder's `/masks` channel.
//!
//! It must not decide or alter what is sent: only the safety supervisor makes a
//! [`SupervisedMask`], and the executor decides when.

use std::time::Instant;

use brittlestar_protocol::AckResult;

use crate::link::{FrameBasis, LinkError, LinkHandle};
use crate::primitives::executor::{DecisionBasis, MaskSink, SinkAck, SinkError};
use crate::recorder::{RecordEvent, RecorderHandle};
use crate::safety::SupervisedMask;

/// The executor's sink: the link handle. A planned primitive's first mask carries
/// its decision basis, so the link times frame-to-mask latency at its write.
pub struct LinkSink {
    link: LinkHandle,
    recorder: RecorderHandle,
}

impl LinkSink {
    pub fn new(link: LinkHandle, recorder: RecorderHandle) -> Self {
        Self { link, recorder }
    }

    fn record(&self, r: &Result<brittlestar_protocol::Ack, LinkError>, mask: u32, lease_ms: u32) {
        if let Ok(ack) = r {
            self.recorder.record(RecordEvent::Mask {
                seq: ack.seq,
                mask,
                lease_ms,
                applied: Some(ack.applied.bits()),
                refused: Some(ack.refused.bits()),
                result: ack.result,
            });
        }
    }
}

impl MaskSink for LinkSink {
    async fn actuate(
        &mut self,
        supervised: SupervisedMask,
        basis: Option<DecisionBasis>,
    ) -> Result<SinkAck, SinkError> {
        let (mask, lease_ms) = (supervised.mask().bits(), supervised.lease_ms());
        let r = match basis {
            Some(b) => {
                let basis = FrameBasis {
                    captured: b.captured,
                    decided: b.decided,
                    handed: Instant::now(),
                };
                self.link.actuate_timed(supervised, basis).await
            }
            None => self.link.actuate(supervised).await,
        };
        self.record(&r, mask, lease_ms);
        map_ack(r)
    }

    async fn all_off(&mut self) -> Result<SinkAck, SinkError> {
        let r = self.link.all_off().await;
        self.record(&r, 0, 0);
        map_ack(r)
    }
}

fn map_ack(r: Result<brittlestar_protocol::Ack, LinkError>) -> Result<SinkAck, SinkError> {
    match r {
        Ok(ack) => match ack.result {
            AckResult::Ok | AckResult::Partial => Ok(SinkAck {
                applied: ack.applied,
                refused: ack.refused,
            }),
            other => Err(SinkError::Rejected(format!("{other:?}"))),
        },
        Err(LinkError::Timeout { .. }) => Err(SinkError::Timeout(0)),
        Err(LinkError::Superseded) => Err(SinkError::Rejected("superseded".into())),
        Err(_) => Err(SinkError::LinkDown),
    }
}
