//! Synthetic recordings for tests: an MCAP file laid out as the recorder writes it
//! (one JSON channel per topic, a `{}` JSON schema, no compression) and the rows of
//! its `trajectory.csv`, so the reader's unit tests and the report integration tests
//! build their runs one way.
//!
//! This module owns only the writing of fixture files; it is `#[doc(hidden)]`, for
//! tests, and production code must not use it (the recorder writes real runs). It
//! never touches the file system: callers write the bytes where they want them.

use std::collections::BTreeMap;
use std::io::Cursor;

use serde_json::Value;

pub use super::reader::{TOPIC_GOAL, TOPIC_POSE, TOPIC_PRIMITIVE, TOPIC_RUN};

/// The four topics the report reads, in the recorder's order.
pub const REPORT_TOPICS: [&str; 4] = [TOPIC_RUN, TOPIC_POSE, TOPIC_GOAL, TOPIC_PRIMITIVE];

/// The header line of the recorder's `trajectory.csv` (with its newline).
pub const TRAJECTORY_CSV_HEADER: &str =
    "t_s,unix_time_s,x_m,y_m,theta_deg,quality,goal_x_m,goal_y_m,distance_m,state\n";

/// Why a fixture could not be written (only an mcap writer error or a topic that
/// was not declared).
#[derive(Debug, thiserror::Error)]
pub enum FixtureError {
    /// The mcap writer refused a record.
    #[error("mcap fixture: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message named a topic not passed to [`McapFixture::new`].
    #[error("mcap fixture: topic {0:?} was not declared; add it to McapFixture::new")]
    UnknownTopic(String),
    /// A message did not serialise to JSON.
    #[error("mcap fixture: {0}")]
    Json(#[from] serde_json::Error),
}

/// An in-memory MCAP recording with one JSON channel per topic. Message times are
/// seconds after `t0_ns` (log and publish time alike); sequence numbers count up
/// from 1 across all topics.
pub struct McapFixture {
    writer: mcap::Writer<Cursor<Vec<u8>>>,
    channels: BTreeMap<String, u16>,
    t0_ns: u64,
    seq: u32,
}

impl McapFixture {
    /// A recording with `topics`, starting at `t0_ns` (Unix nanoseconds), written in
    /// chunks of `chunk_size` bytes (`None`: the writer's default).
    pub fn new(topics: &[&str], t0_ns: u64, chunk_size: Option<u64>) -> Result<Self, FixtureError> {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(chunk_size)
            .create(Cursor::new(Vec::new()))?;
        let mut channels = BTreeMap::new();
        for &topic in topics {
            let sid = writer.add_schema(topic, "jsonschema", b"{}")?;
            let cid = writer.add_channel(sid, topic, "json", &BTreeMap::new())?;
            channels.insert(topic.to_owned(), cid);
        }
        Ok(McapFixture {
            writer,
            channels,
            t0_ns,
            seq: 0,
        })
    }

    /// Writes `msg` on `topic` at `t_s` seconds after the start.
    pub fn put(&mut self, topic: &str, t_s: f64, msg: &Value) -> Result<(), FixtureError> {
        self.put_bytes(topic, t_s, &serde_json::to_vec(msg)?)
    }

    /// Writes raw message bytes (e.g. a Foxglove protobuf) on `topic` at `t_s`.
    pub fn put_bytes(&mut self, topic: &str, t_s: f64, data: &[u8]) -> Result<(), FixtureError> {
        let channel_id = *self
            .channels
            .get(topic)
            .ok_or_else(|| FixtureError::UnknownTopic(topic.to_owned()))?;
        self.seq += 1;
        let t = self.t0_ns + (t_s * 1e9) as u64;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.seq,
            log_time: t,
            publish_time: t,
        };
        self.writer.write_to_known_channel(&header, data)?;
        Ok(())
    }

    /// Closes the recording (summary and footer) and returns its bytes.
    pub fn finish(mut self) -> Result<Vec<u8>, FixtureError> {
        self.writer.finish()?;
        Ok(self.writer.into_inner().into_inner())
    }
}

/// One `trajectory.csv` row as the recorder writes it (quality 1, state `seeking`,
/// the wall clock `unix0_s + t_s`), with its newline.
pub fn trajectory_csv_row(
    t_s: f64,
    unix0_s: f64,
    (x, y, theta_deg): (f64, f64, f64),
    goal: (f64, f64),
) -> String {
    let d = (goal.0 - x).hypot(goal.1 - y);
    format!(
        "{t_s:.4},{:.4},{x:.5},{y:.5},{theta_deg:.3},1.000,{:.5},{:.5},{d:.5},seeking\n",
        unix0_s + t_s,
        goal.0,
        goal.1
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_undeclared_topic_is_an_error_that_names_it() {
        let mut f = McapFixture::new(&[TOPIC_RUN], 0, None).expect("writer");
        let e = f
            .put("/nope", 0.0, &serde_json::json!({}))
            .expect_err("undeclared topic");
        assert!(e.to_string().contains("/nope"), "{e}");
    }

    #[test]
    fn a_csv_row_carries_the_distance_to_the_goal() {
        let row = trajectory_csv_row(1.0, 100.0, (0.0, 0.0, 90.0), (0.3, 0.4));
        assert_eq!(
            row,
            "1.0000,101.0000,0.00000,0.00000,90.000,1.000,0.30000,0.40000,0.50000,seeking\n"
        );
    }
}
