//! Recordings into the fit's trials: each primitive's start and end pose as
//! measured, the masks as the robot received them (`/link/masks`: the safety
//! supervisor's output with the robot's `applied` bits) at their recorded times,
//! and when it ran in the session (so the replay carries the springs' heat from
//! one primitive to the next). Reads the daemon's `run.mcap` (goals, primitives
//! run by hand, `experiment` trials) and what `fit-sim --simulate` writes, which is
//! the same format.
//!
//! It only reads, and it is strict: a recording without masks, from another
//! geometry, truncated or corrupt is an error naming the file (the fit must not
//! run on half a session without saying so). It must not simulate or fit.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::geometry::{Pose2, Rect, Vec2};

/// The springs of PATRICK's geometry (five limbs of four): a mask bit beyond
/// them means another robot.
const SPRINGS: u32 = 20;

/// A recording the fit cannot use, with the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a recording: expected a run directory with run.mcap, or the .mcap file")]
    NotARecording { path: PathBuf },
    #[error("{path}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap { path: PathBuf },
    #[error(
        "{path}: truncated or corrupt after {messages} messages ({message}); the fit reads \
         whole recordings only (a daemon killed mid-run leaves one: re-record, or cut the \
         run with `brittlestar replay --out`)"
    )]
    Corrupt {
        path: PathBuf,
        messages: usize,
        message: String,
    },
    #[error(
        "{path}: {starts} primitives but no masks on /link/masks: the fit needs the masks \
         as the robot received them (recorded by the daemon since the link sink records \
         them; an older recording or a trajectory CSV has none)"
    )]
    NoMasks { path: PathBuf, starts: usize },
    #[error("{path}: no primitive was run (no /primitives/start message): nothing to fit")]
    NoPrimitives { path: PathBuf },
    #[error(
        "{path}: the mask {mask:#x} at {t_s:.3} s switches SMA {bit}: this recording is of \
         another geometry (PATRICK has {SPRINGS} SMAs, indices 0..{SPRINGS})"
    )]
    Geometry {
        path: PathBuf,
        mask: u32,
        bit: u32,
        t_s: f64,
    },
    #[error(
        "{path}: recorded in the tank {recorded:?}, the config's is {config:?}: another rig; \
         fit with that rig's config"
    )]
    Tank {
        path: PathBuf,
        recorded: Rect,
        config: Rect,
    },
    #[error("{path}: message {index} on {topic} is malformed: {message}")]
    Malformed {
        path: PathBuf,
        index: usize,
        topic: String,
        message: String,
    },
}

/// One mask as the robot received it, relative to the primitive's first mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaskEvent {
    pub t_ms: f64,
    /// The SMAs the robot switched on (its ack's `applied`; the sent mask when
    /// the ack did not say).
    pub applied: u32,
    pub lease_ms: u32,
}

/// One primitive as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub name: String,
    /// When its first mask was applied, seconds since the recording began.
    pub t_s: f64,
    /// From the first mask to the measurement after the settle tail (ms).
    pub span_ms: f64,
    pub start: Pose2,
    pub end: Pose2,
    pub masks: Vec<MaskEvent>,
}

impl Trial {
    /// The measured displacement in the start's body frame, and the heading change.
    pub fn measured(&self) -> (Vec2, f64) {
        body_delta(self.start, self.end)
    }
}

/// `end` relative to `start`: displacement in `start`'s body frame and the heading
/// change (rad, wrapped).
pub fn body_delta(start: Pose2, end: Pose2) -> (Vec2, f64) {
    (
        start.displacement_in_body(end),
        crate::geometry::wrap_angle(end.theta_rad - start.theta_rad),
    )
}

/// One recording's trials, in the order they ran.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub path: PathBuf,
    pub trials: Vec<Trial>,
    /// Primitives recorded without a usable end (stopped, faulted, pose lost,
    /// or the robot tripped a rule while it ran: `/link/events` `robot_trip`,
    /// `host_silent`).
    pub skipped: usize,
    /// Two pose measurements in a row with no primitive between (what pins the
    /// camera's own noise).
    pub still_pairs: usize,
}

/// Reads the recording at `path` (a run directory or its `run.mcap`); `tank`, when
/// given, must match the recording's.
pub fn read_recording(path: &Path, tank: Option<Rect>) -> Result<Recording, InputError> {
    let file = if path.is_dir() {
        path.join("run.mcap")
    } else {
        path.to_path_buf()
    };
    if !file.is_file() {
        return Err(InputError::NotARecording {
            path: path.to_path_buf(),
        });
    }
    let bytes = std::fs::read(&file).map_err(|source| InputError::Io {
        path: file.clone(),
        source,
    })?;
    parse(&file, &bytes, tank)
}

fn pose3(v: &Value) -> Option<Pose2> {
    let a = v.as_array()?;
    let n = |i: usize| a.get(i).and_then(Value::as_f64).filter(|x| x.is_finite());
    Some(Pose2::new(n(0)?, n(1)?, n(2)?.to_radians()))
}

fn rect(v: &Value) -> Option<Rect> {
    let p = |k: &str| {
        let a = v.get(k)?.as_array()?;
        Some(Vec2::new(a.first()?.as_f64()?, a.get(1)?.as_f64()?))
    };
    Some(Rect {
        min: p("min_m")?,
        max: p("max_m")?,
    })
}

/// Parses one MCAP recording (see [`read_recording`]).
pub fn parse(path: &Path, bytes: &[u8], tank: Option<Rect>) -> Result<Recording, InputError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(InputError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    let corrupt = |messages: usize, message: String| InputError::Corrupt {
        path: path.to_path_buf(),
        messages,
        message,
    };
    let stream = mcap::MessageStream::new(bytes).map_err(|e| corrupt(0, e.to_string()))?;
    struct Open {
        name: String,
        start: Pose2,
        masks: Vec<(u64, u32, u32)>,
        /// The robot turned springs off by a rule (or the central did, for a
        /// silent host) while it ran: its displacement is not the gait's.
        tripped: bool,
    }
    let mut t0: Option<u64> = None;
    let mut open: Option<Open> = None;
    let mut trials = Vec::new();
    let (mut starts, mut mask_msgs, mut skipped, mut still_pairs) = (0usize, 0usize, 0, 0);
    let mut poses_since_primitive = 0usize;
    for (index, msg) in stream.enumerate() {
        let msg = msg.map_err(|e| corrupt(index, e.to_string()))?;
        let t0 = *t0.get_or_insert(msg.log_time);
        let topic = msg.channel.topic.as_str();
        if ![
            "/run",
            "/primitives/start",
            "/link/masks",
            "/primitives",
            "/robot/pose",
            "/link/events",
        ]
        .contains(&topic)
        {
            continue;
        }
        let malformed = |message: &str| InputError::Malformed {
            path: path.to_path_buf(),
            index,
            topic: topic.to_string(),
            message: message.to_string(),
        };
        let v: Value =
            serde_json::from_slice(&msg.data).map_err(|e| malformed(&format!("not JSON: {e}")))?;
        match topic {
            "/run" => {
                let recorded = v.get("tank").or_else(|| v.pointer("/goal/tank"));
                if let (Some(r), Some(c)) = (recorded.and_then(rect), tank) {
                    let off = (r.min - c.min).norm() + (r.max - c.max).norm();
                    if off > 0.01 {
                        return Err(InputError::Tank {
                            path: path.to_path_buf(),
                            recorded: r,
                            config: c,
                        });
                    }
                }
            }
            "/robot/pose" => {
                poses_since_primitive += 1;
                if poses_since_primitive >= 2 {
                    still_pairs += 1;
                }
            }
            "/primitives/start" => {
                starts += 1;
                poses_since_primitive = 0;
                let name = v["name"]
                    .as_str()
                    .ok_or_else(|| malformed("no name"))?
                    .to_string();
                let start = pose3(&v["start"]).ok_or_else(|| malformed("no start pose"))?;
                if open.is_some() {
                    skipped += 1;
                }
                open = Some(Open {
                    name,
                    start,
                    masks: Vec::new(),
                    tripped: false,
                });
            }
            "/link/masks" => {
                mask_msgs += 1;
                let sent = v["mask"].as_u64().ok_or_else(|| malformed("no mask"))?;
                let applied = v["applied"].as_u64().unwrap_or(sent);
                let lease = v["lease_ms"]
                    .as_u64()
                    .ok_or_else(|| malformed("no lease_ms"))?;
                let (Ok(applied), Ok(lease)) = (u32::try_from(applied), u32::try_from(lease))
                else {
                    return Err(malformed("mask or lease out of range"));
                };
                if let Some(bit) = (SPRINGS..32).find(|b| applied & (1 << b) != 0) {
                    return Err(InputError::Geometry {
                        path: path.to_path_buf(),
                        mask: applied,
                        bit,
                        t_s: msg.log_time.saturating_sub(t0) as f64 / 1e9,
                    });
                }
                if let Some(o) = open.as_mut() {
                    o.masks.push((msg.log_time, applied, lease));
                }
            }
            "/link/events" => {
                let kind = v["kind"].as_str();
                if matches!(kind, Some("robot_trip" | "host_silent")) {
                    if let Some(o) = open.as_mut() {
                        o.tripped = true;
                    }
                }
            }
            "/primitives" => {
                poses_since_primitive = 0;
                let Some(o) = open.take() else {
                    skipped += 1;
                    continue;
                };
                let end = pose3(&v["end"]);
                let completed = v["outcome"].as_str() == Some("completed");
                match (end, o.masks.first()) {
                    (Some(end), Some(&(first, _, _))) if completed && !o.tripped => {
                        let rel = |t: u64| t.saturating_sub(first) as f64 / 1e6;
                        trials.push(Trial {
                            name: o.name,
                            t_s: first.saturating_sub(t0) as f64 / 1e9,
                            span_ms: rel(msg.log_time),
                            start: o.start,
                            end,
                            masks: o
                                .masks
                                .iter()
                                .map(|&(t, applied, lease_ms)| MaskEvent {
                                    t_ms: rel(t),
                                    applied,
                                    lease_ms,
                                })
                                .collect(),
                        });
                    }
                    _ => skipped += 1,
                }
            }
            _ => {}
        }
    }
    if starts == 0 {
        return Err(InputError::NoPrimitives {
            path: path.to_path_buf(),
        });
    }
    if mask_msgs == 0 {
        return Err(InputError::NoMasks {
            path: path.to_path_buf(),
            starts,
        });
    }
    Ok(Recording {
        path: path.to_path_buf(),
        trials,
        skipped,
        still_pairs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recorder::{RecordEvent, RunFile, RunScene};

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "brittlestar-fit-read-{}-{name}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// A recording of one primitive, written by the recorder's writer: its
    /// start, `masks` and its end.
    fn write(d: &Path, masks: &[u32], tank: [[f64; 2]; 2]) -> PathBuf {
        write_with(d, masks, tank, false)
    }

    /// [`write`], with the robot tripping a rule between the masks when `trip`.
    fn write_with(d: &Path, masks: &[u32], tank: [[f64; 2]; 2], trip: bool) -> PathBuf {
        let t0 = std::time::Instant::now();
        let at = |ms: u64| t0 + std::time::Duration::from_millis(ms);
        let scene = RunScene {
            tank: Some(Rect {
                min: Vec2::new(tank[0][0], tank[0][1]),
                max: Vec2::new(tank[1][0], tank[1][1]),
            }),
            ..RunScene::default()
        };
        let mut w = RunFile::create(d, "test", serde_json::Value::Null, &scene, at(0)).unwrap();
        w.record(
            RecordEvent::PrimitiveStart {
                name: "lead0".into(),
                start: [0.0, 0.0, 0.0],
                predicted_end: [0.0, 0.0, 0.0],
            },
            at(10),
        );
        for (i, m) in masks.iter().enumerate() {
            w.record(
                RecordEvent::Mask {
                    seq: i as u16,
                    mask: *m,
                    lease_ms: 300,
                    applied: Some(*m),
                    refused: Some(0),
                    result: brittlestar_protocol::AckResult::Ok,
                },
                at(20 + 100 * i as u64),
            );
        }
        if trip {
            let t = brittlestar_protocol::Trip {
                reason: brittlestar_protocol::TripReason::MaxOnTime,
                mask: brittlestar_protocol::Mask::from_bits_truncate(0b11),
                uptime_ms: 1234,
            };
            w.record(
                RecordEvent::Link(crate::recorder::channels::LinkRecord::trip(&t)),
                at(150),
            );
        }
        w.record(
            RecordEvent::Primitive {
                name: "lead0".into(),
                predicted_m: [0.0, 0.0],
                measured_m: Some([0.0, 0.02]),
                start: [0.0, 0.0, 0.0],
                end: Some([0.0, 0.02, 1.0]),
                duration_s: 2.5,
                outcome: "completed".into(),
            },
            at(2600),
        );
        w.finish("done", at(2700)).unwrap();
        d.join("run.mcap")
    }

    const TANK: [[f64; 2]; 2] = [[-0.5, -0.3], [0.5, 0.3]];

    fn tank() -> Rect {
        Rect {
            min: Vec2::new(-0.5, -0.3),
            max: Vec2::new(0.5, 0.3),
        }
    }

    #[test]
    fn a_recording_gives_its_primitives_masks_and_times() {
        let d = dir("ok");
        write(&d, &[0b11, 0b1100, 0], TANK);
        let r = read_recording(&d, Some(tank())).unwrap();
        assert_eq!(r.trials.len(), 1);
        let t = &r.trials[0];
        assert_eq!(t.name, "lead0");
        assert_eq!(t.masks.len(), 3);
        assert_eq!((t.masks[1].t_ms, t.masks[1].applied), (100.0, 0b1100));
        assert_eq!(t.span_ms, 2580.0);
        assert!((t.t_s - 0.02).abs() < 1e-9);
        let (dv, rot) = t.measured();
        assert!((dv.y - 0.02).abs() < 1e-12 && (rot.to_degrees() - 1.0).abs() < 1e-9);
        let _ = std::fs::remove_dir_all(&d);
    }

    /// A primitive during which the robot tripped a rule is not a trial of
    /// the gait: skipped, as a faulted one is.
    #[test]
    fn a_primitive_the_robot_tripped_in_is_skipped() {
        let d = dir("trip");
        write_with(&d, &[0b11, 0b1100, 0], TANK, true);
        let r = read_recording(&d, Some(tank())).unwrap();
        assert!(r.trials.is_empty(), "{:?}", r.trials);
        assert_eq!(r.skipped, 1);
        let _ = std::fs::remove_dir_all(&d);
    }

    /// Every bad input is an error that names the file (item 7).
    #[test]
    fn bad_recordings_are_refused_naming_the_file() {
        let d = dir("bad");
        // No masks.
        let f = write(&d.join("nomask"), &[], TANK);
        let e = read_recording(&f, None).unwrap_err();
        assert!(matches!(e, InputError::NoMasks { .. }), "{e}");
        assert!(e.to_string().contains("nomask/run.mcap"), "{e}");
        // Another geometry: SMA 24.
        let f = write(&d.join("geom"), &[1 << 24], TANK);
        let e = read_recording(&f, None).unwrap_err();
        assert!(matches!(e, InputError::Geometry { bit: 24, .. }), "{e}");
        // Another tank.
        let f = write(&d.join("tank"), &[1], [[-1.0, -1.0], [1.0, 1.0]]);
        let e = read_recording(&f, Some(tank())).unwrap_err();
        assert!(matches!(e, InputError::Tank { .. }), "{e}");
        // Truncated: the same bytes cut short.
        let f = write(&d.join("cut"), &[1, 2, 0], TANK);
        let bytes = std::fs::read(&f).unwrap();
        std::fs::write(&f, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let e = read_recording(&f, None).unwrap_err();
        assert!(matches!(e, InputError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains("cut/run.mcap"), "{e}");
        // Not MCAP, and not a recording at all.
        std::fs::write(&f, b"trajectory,x\n1,2\n").unwrap();
        let e = read_recording(&f, None).unwrap_err();
        assert!(matches!(e, InputError::NotMcap { .. }), "{e}");
        let e = read_recording(&d.join("absent"), None).unwrap_err();
        assert!(matches!(e, InputError::NotARecording { .. }), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
