//! What the soak reads from the simulator's stdout: its JSON lines with their
//! read time, the robot's events and its clock samples.
//!
//! It parses only; it must not judge what it read (that is [`super::check`]).

use std::io::{BufRead, BufReader, Read};
use std::sync::mpsc;
use std::time::Instant;

use serde_json::Value;

use super::check::{ClockSample, RobotEvent};

/// What the soak gathers from the simulator's lines.
#[derive(Default)]
pub(super) struct Record {
    pub(super) events: Vec<RobotEvent>,
    pub(super) clock: Vec<ClockSample>,
}

/// The host's wall clock (ms since the UNIX epoch), as `brittlestar sim`'s
/// `clock` lines read it.
pub(super) fn unix_ms() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

/// Reads the simulator's JSON lines into `tx` with their read time.
pub(super) fn sim_reader(
    stdout: impl Read + Send + 'static,
    t0: Instant,
    tx: mpsc::Sender<(f64, Value)>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let at = t0.elapsed().as_secs_f64() * 1e3;
            let v = serde_json::from_str(&line).unwrap_or(Value::Null);
            if tx.send((at, v)).is_err() {
                break;
            }
        }
    })
}

pub(super) fn robot_event(host_ms: f64, v: &Value) -> Option<RobotEvent> {
    (v["event"] == "robot").then(|| RobotEvent {
        host_ms,
        t_ms: v["t_ms"].as_u64().unwrap_or(0),
        on_mask: v["on_mask"].as_u64().unwrap_or(0) as u32,
        host_silent: v["host_silent"].as_bool().unwrap_or(false),
        trip_reasons: v["trip_reasons"]
            .as_object()
            .map(|o| {
                o.values()
                    .filter_map(|r| r.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default(),
    })
}
