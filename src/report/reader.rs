//! Reads one recorded run into [`RunData`]. A run directory (see `recorder`) holds
//! `run.mcap` (JSON messages on `/run`, `/robot/pose`, `/goal`, `/primitives`, ...)
//! and `trajectory.csv`. Poses, goals and primitives come from the MCAP file; when it
//! is missing or holds no pose, the trajectory comes from the CSV. A recording cut
//! short by a crash (no MCAP footer, a torn last record) is read up to the damage.
//! It only reads; it never changes a recording.

use std::path::{Path, PathBuf};

use serde_json::Value;

use super::{GoalSample, PoseSample, PrimitiveRecord, RunData};
use crate::geometry::{Rect, Vec2};

/// MCAP topics the report reads (written by the recorder).
pub const TOPIC_RUN: &str = "/run";
pub const TOPIC_POSE: &str = "/robot/pose";
pub const TOPIC_GOAL: &str = "/goal";
pub const TOPIC_PRIMITIVE: &str = "/primitives";
/// Foxglove channels read as fallbacks: the tank outline of the 3D scene (when the
/// run's start message does not carry the tank) and `foxglove.PoseInFrame` (when a
/// recording has no `/robot/pose`).
pub const TOPIC_SCENE: &str = "/scene";
pub const TOPIC_POSE_IN_FRAME: &str = "/robot/pose_in_frame";

/// A recording that cannot be read, with the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "{path}: not a recording (expected a run directory with trajectory.csv, or the CSV itself)"
    )]
    NotARecording { path: PathBuf },
    #[error("{path}: not an MCAP file: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("{path}:{line}: {message}")]
    Csv {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// Reads the run at `path`: a run directory, its `run.mcap`, or its trajectory CSV.
pub fn read_run(path: &Path) -> Result<RunData, ReadError> {
    let (mcap, csv) = if path.is_dir() {
        (
            Some(path.join("run.mcap")).filter(|p| p.is_file()),
            Some(path.join("trajectory.csv")).filter(|p| p.is_file()),
        )
    } else if path.extension().is_some_and(|e| e == "mcap") && path.is_file() {
        (Some(path.to_path_buf()), None)
    } else if path.is_file() {
        (None, Some(path.to_path_buf()))
    } else {
        (None, None)
    };
    if mcap.is_none() && csv.is_none() {
        return Err(ReadError::NotARecording {
            path: path.to_path_buf(),
        });
    }
    let mut run = match &mcap {
        Some(m) => {
            let bytes = std::fs::read(m).map_err(|source| ReadError::Io {
                path: m.clone(),
                source,
            })?;
            parse_mcap(m, &bytes)?
        }
        None => RunData::default(),
    };
    if run.trajectory.is_empty() {
        if let Some(c) = &csv {
            let text = std::fs::read_to_string(c).map_err(|source| ReadError::Io {
                path: c.clone(),
                source,
            })?;
            let from_csv = parse_trajectory_csv(c, &text)?;
            run.trajectory = from_csv.trajectory;
            if run.goals.is_empty() {
                run.goals = from_csv.goals;
            }
        }
    }
    run.name = run_name(path);
    Ok(run)
}

/// Reads the recorder's MCAP messages (JSON encoded). Messages on other topics are
/// skipped; a malformed message on a known topic is skipped and counted in the log.
pub fn parse_mcap(path: &Path, bytes: &[u8]) -> Result<RunData, ReadError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(ReadError::Mcap {
            path: path.to_path_buf(),
            message: "it does not start with the MCAP magic bytes".into(),
        });
    }
    let stream =
        mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
            .map_err(|e| ReadError::Mcap {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
    let mut run = RunData::default();
    let mut t0: Option<u64> = None;
    let mut skipped = 0usize;
    let mut scene_tank: Option<Rect> = None;
    let mut foxglove_poses: Vec<PoseSample> = Vec::new();
    for msg in stream {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                // A crash leaves a torn tail: keep everything before it.
                tracing::warn!(path = %path.display(), "recording ends early: {e}");
                break;
            }
        };
        let t0 = *t0.get_or_insert(msg.log_time);
        let t_s = msg.log_time.saturating_sub(t0) as f64 / 1e9;
        let topic = msg.channel.topic.as_str();
        if topic == TOPIC_SCENE {
            if let Some(t) = scene_tank_of(&msg.data) {
                scene_tank = Some(t);
            }
            continue;
        }
        if topic == TOPIC_POSE_IN_FRAME {
            match pose_in_frame_of(t_s, &msg.data) {
                Some(p) => foxglove_poses.push(p),
                None => skipped += 1,
            }
            continue;
        }
        if ![TOPIC_RUN, TOPIC_POSE, TOPIC_GOAL, TOPIC_PRIMITIVE].contains(&topic) {
            continue;
        }
        let Ok(v) = serde_json::from_slice::<Value>(&msg.data) else {
            skipped += 1;
            continue;
        };
        let ok = match topic {
            TOPIC_RUN => {
                read_run_event(&mut run, t_s, &v);
                true
            }
            TOPIC_POSE => match (num(&v, "x_m"), num(&v, "y_m")) {
                (Some(x), Some(y)) => {
                    run.trajectory.push(PoseSample {
                        t_s,
                        robot_in_world: Vec2::new(x, y),
                        theta_rad: num(&v, "theta_deg").unwrap_or(0.0).to_radians(),
                    });
                    true
                }
                _ => false,
            },
            TOPIC_GOAL => match (num(&v, "x_m"), num(&v, "y_m")) {
                (Some(x), Some(y)) => {
                    run.goals.push(GoalSample {
                        t_s,
                        goal_in_world: Some(Vec2::new(x, y)),
                    });
                    true
                }
                _ => false,
            },
            TOPIC_PRIMITIVE => {
                if let Some(p) = read_primitive(t_s, &v) {
                    run.primitives.push(p);
                } else {
                    run.unmeasured_primitives += 1;
                }
                true
            }
            _ => true,
        };
        if !ok {
            skipped += 1;
        }
    }
    if skipped > 0 {
        tracing::warn!(path = %path.display(), skipped, "messages without the expected fields were skipped");
    }
    if run.tank.is_none() {
        run.tank = scene_tank;
    }
    if run.trajectory.is_empty() {
        run.trajectory = foxglove_poses;
    }
    run.trajectory.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    run.goals.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    Ok(run)
}

/// The tank's floor from a `foxglove.SceneUpdate`: the bounding box of the
/// outline of its `tank` entity (world frame).
fn scene_tank_of(data: &[u8]) -> Option<Rect> {
    use foxglove::Decode;
    let s = foxglove::messages::SceneUpdate::decode(data).ok()?;
    let e = s.entities.iter().find(|e| e.id == "tank")?;
    let pts = &e.lines.first()?.points;
    let xs = pts.iter().map(|p| p.x);
    let ys = pts.iter().map(|p| p.y);
    let (x0, x1) = (
        xs.clone().fold(f64::INFINITY, f64::min),
        xs.fold(f64::NEG_INFINITY, f64::max),
    );
    let (y0, y1) = (
        ys.clone().fold(f64::INFINITY, f64::min),
        ys.fold(f64::NEG_INFINITY, f64::max),
    );
    (x0 < x1 && y0 < y1 && x1.is_finite() && y1.is_finite()).then(|| Rect {
        min: Vec2::new(x0, y0),
        max: Vec2::new(x1, y1),
    })
}

/// A pose from a `foxglove.PoseInFrame` in the world frame (yaw from its
/// quaternion about Z).
fn pose_in_frame_of(t_s: f64, data: &[u8]) -> Option<PoseSample> {
    use foxglove::Decode;
    let p = foxglove::messages::PoseInFrame::decode(data).ok()?;
    if p.frame_id != crate::recorder::channels::WORLD_FRAME {
        return None;
    }
    let pose = p.pose?;
    let (pos, q) = (pose.position?, pose.orientation?);
    let theta = 2.0 * q.z.atan2(q.w);
    (pos.x.is_finite() && pos.y.is_finite()).then(|| PoseSample {
        t_s,
        robot_in_world: Vec2::new(pos.x, pos.y),
        theta_rad: theta,
    })
}

fn num(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64).filter(|x| x.is_finite())
}

fn pair(v: &Value, key: &str) -> Option<Vec2> {
    let a = v.get(key)?.as_array()?;
    let x = a.first()?.as_f64()?;
    let y = a.get(1)?.as_f64()?;
    (x.is_finite() && y.is_finite()).then(|| Vec2::new(x, y))
}

/// `/run` start messages may carry the goal, the tank and the tolerance.
fn read_run_event(run: &mut RunData, t_s: f64, v: &Value) {
    let carriers = [Some(v), v.get("goal")];
    for c in carriers.into_iter().flatten() {
        if let Some(t) = c.get("tank") {
            if let (Some(lo), Some(hi)) = (pair(t, "min_m"), pair(t, "max_m")) {
                run.tank = Some(Rect { min: lo, max: hi });
            }
        }
        if let Some(tol) = num(c, "tolerance_m") {
            run.tolerance_m = Some(tol);
        }
    }
    if let Some(g) = v.get("goal") {
        if let (Some(x), Some(y)) = (num(g, "x_m"), num(g, "y_m")) {
            run.goals.push(GoalSample {
                t_s,
                goal_in_world: Some(Vec2::new(x, y)),
            });
        }
    }
}

/// A `/primitives` message; `None` when it has no measurement (pose lost, stopped).
fn read_primitive(t_s: f64, v: &Value) -> Option<PrimitiveRecord> {
    let name = v.get("name")?.as_str()?.to_string();
    let measured = pair(v, "measured_m")?;
    let start = pair(v, "start")?;
    let end = pair(v, "end").unwrap_or(start + measured);
    let duration = num(v, "duration_s").unwrap_or(0.0).max(0.0);
    Some(PrimitiveRecord {
        name,
        t_start_s: (t_s - duration).max(0.0),
        t_end_s: t_s,
        start_in_world: start,
        end_in_world: end,
        predicted_m: pair(v, "predicted_m").unwrap_or_default(),
        measured_m: measured,
    })
}

fn run_name(path: &Path) -> String {
    let p = if path.is_dir() {
        path
    } else {
        path.parent().unwrap_or(path)
    };
    p.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// Parses a trajectory CSV with a header row. Recognised columns (by name): time
/// `t_s`/`time_s`/`t`, position `x_m`, `y_m`, heading `theta_deg` or `theta_rad`, and
/// the goal `goal_x_m`, `goal_y_m` (empty cells: no goal).
pub fn parse_trajectory_csv(path: &Path, text: &str) -> Result<RunData, ReadError> {
    let err = |line: usize, message: String| ReadError::Csv {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (_, header) = lines
        .next()
        .ok_or_else(|| err(1, "empty file: no header row".into()))?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |names: &[&str]| cols.iter().position(|c| names.contains(c));
    let t = find(&["t_s", "time_s", "t"])
        .ok_or_else(|| err(1, format!("no time column (t_s) in header `{header}`")))?;
    let x = find(&["x_m"]).ok_or_else(|| err(1, format!("no x_m column in header `{header}`")))?;
    let y = find(&["y_m"]).ok_or_else(|| err(1, format!("no y_m column in header `{header}`")))?;
    let th_deg = find(&["theta_deg"]);
    let th_rad = find(&["theta_rad"]);
    let gx = find(&["goal_x_m"]);
    let gy = find(&["goal_y_m"]);

    let mut run = RunData::default();
    let mut last_goal: Option<Option<Vec2>> = None;
    for (i, line) in lines {
        let n = i + 1;
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |c: usize, name: &str| -> Result<Option<f64>, ReadError> {
            match cells.get(c).copied() {
                None | Some("") => Ok(None),
                Some(s) => s
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .map(Some)
                    .ok_or_else(|| err(n, format!("column {name}: `{s}` is not a finite number"))),
            }
        };
        let (Some(ts), Some(xm), Some(ym)) = (num(t, "t_s")?, num(x, "x_m")?, num(y, "y_m")?)
        else {
            // A row without a pose (markers unseen) still may carry a goal change.
            continue;
        };
        let theta = match (th_rad, th_deg) {
            (Some(c), _) => num(c, "theta_rad")?.unwrap_or(0.0),
            (None, Some(c)) => num(c, "theta_deg")?.unwrap_or(0.0).to_radians(),
            (None, None) => 0.0,
        };
        run.trajectory.push(PoseSample {
            t_s: ts,
            robot_in_world: Vec2::new(xm, ym),
            theta_rad: theta,
        });
        if let (Some(gx), Some(gy)) = (gx, gy) {
            let goal = match (num(gx, "goal_x_m")?, num(gy, "goal_y_m")?) {
                (Some(a), Some(b)) => Some(Vec2::new(a, b)),
                _ => None,
            };
            if last_goal != Some(goal) {
                run.goals.push(GoalSample {
                    t_s: ts,
                    goal_in_world: goal,
                });
                last_goal = Some(goal);
            }
        }
    }
    run.trajectory.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    run.goals.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::fixture::{McapFixture, REPORT_TOPICS};

    /// An MCAP file laid out as the recorder writes it (JSON channels, no compression).
    fn mcap_fixture() -> Vec<u8> {
        let mut topics = REPORT_TOPICS.to_vec();
        topics.push("/link/masks");
        let mut w =
            McapFixture::new(&topics, 1_700_000_000_000_000_000, Some(1024)).expect("writer");
        let mut put = |topic: &str, t_s: f64, v: Value| w.put(topic, t_s, &v).expect("write");
        put(
            TOPIC_RUN,
            0.0,
            serde_json::json!({"event": "start", "label": "goal", "goal": {"x_m": 0.1, "y_m": 0.0}, "tank": {"min_m": [-0.5, -0.3], "max_m": [0.5, 0.3]}, "tolerance_m": 0.02}),
        );
        for i in 0..5 {
            let t = f64::from(i);
            put(
                TOPIC_POSE,
                t,
                serde_json::json!({"x_m": 0.02 * t, "y_m": 0.0, "theta_deg": 90.0, "quality": 1.0, "state": "seeking"}),
            );
            put("/link/masks", t, serde_json::json!({"seq": i, "mask": 3}));
        }
        put(
            TOPIC_PRIMITIVE,
            2.0,
            serde_json::json!({"name": "lead1", "predicted_m": [0.05, 0.0], "measured_m": [0.04, 0.0], "start": [0.0, 0.0, 90.0], "end": [0.04, 0.0, 90.0], "duration_s": 2.0, "outcome": "done"}),
        );
        put(
            TOPIC_PRIMITIVE,
            4.0,
            serde_json::json!({"name": "lead1", "predicted_m": [0.05, 0.0], "measured_m": null, "start": [0.04, 0.0, 90.0], "end": null, "duration_s": 1.0, "outcome": "stopped"}),
        );
        put(
            TOPIC_GOAL,
            4.5,
            serde_json::json!({"x_m": 0.12, "y_m": 0.0, "follow": true}),
        );
        w.finish().expect("finish")
    }

    #[test]
    fn foxglove_channels_give_the_tank_and_poses_when_the_json_ones_do_not() {
        let mut w = McapFixture::new(
            &[TOPIC_RUN, TOPIC_SCENE, TOPIC_POSE_IN_FRAME],
            1_700_000_000_000_000_000,
            None,
        )
        .expect("writer");
        w.put(TOPIC_RUN, 0.0, &serde_json::json!({"event": "start"}))
            .expect("write");
        let tank = Rect {
            min: Vec2::new(-0.4, -0.25),
            max: Vec2::new(0.4, 0.25),
        };
        let scene = crate::recorder::channels::scene_fixed(0, tank, &[]);
        w.put_bytes(TOPIC_SCENE, 0.0, &scene).expect("write");
        for i in 0..3 {
            let (pif, _) =
                crate::recorder::channels::robot_pose(0, 0.01 * f64::from(i), 0.02, 30.0);
            w.put_bytes(TOPIC_POSE_IN_FRAME, f64::from(i), &pif)
                .expect("write");
        }
        let run = parse_mcap(Path::new("fox.mcap"), &w.finish().expect("finish")).expect("reads");
        let t = run.tank.expect("tank from /scene");
        assert!(
            (t.min.x + 0.4).abs() < 1e-12 && (t.max.y - 0.25).abs() < 1e-12,
            "{t:?}"
        );
        assert_eq!(run.trajectory.len(), 3);
        let p = &run.trajectory[2];
        assert!(
            (p.robot_in_world.x - 0.02).abs() < 1e-12 && (p.robot_in_world.y - 0.02).abs() < 1e-12
        );
        assert!(
            (p.theta_rad.to_degrees() - 30.0).abs() < 1e-9,
            "{}",
            p.theta_rad.to_degrees()
        );
    }

    #[test]
    fn mcap_gives_poses_goals_primitives_tank_and_tolerance() {
        let r = parse_mcap(Path::new("run.mcap"), &mcap_fixture()).expect("reads");
        assert_eq!(r.trajectory.len(), 5);
        assert!((r.trajectory[4].t_s - 4.0).abs() < 1e-6);
        assert_eq!(r.goals.len(), 2, "the start goal and the moved goal");
        assert_eq!(r.goal_at(4.6), Some(Vec2::new(0.12, 0.0)));
        assert_eq!(r.primitives.len(), 1);
        assert_eq!(r.unmeasured_primitives, 1);
        let p = &r.primitives[0];
        assert!((p.t_start_s - 0.0).abs() < 1e-6 && (p.t_end_s - 2.0).abs() < 1e-6);
        assert!((p.displacement_along_m() - 0.04).abs() < 1e-12);
        assert_eq!(r.tolerance_m, Some(0.02));
        assert_eq!(r.tank.map(|t| t.max), Some(Vec2::new(0.5, 0.3)));
    }

    #[test]
    fn a_torn_mcap_reads_up_to_the_damage() {
        let full = mcap_fixture();
        // Cut in the middle: no footer, no summary, a partial record at the end.
        let cut = &full[..full.len() * 2 / 3];
        let r = parse_mcap(Path::new("run.mcap"), cut).expect("reads what is there");
        assert!(!r.trajectory.is_empty(), "poses before the cut survive");
        let e = parse_mcap(Path::new("x.mcap"), b"not an mcap at all").expect_err("bad magic");
        assert!(e.to_string().contains("x.mcap"), "{e}");
    }

    #[test]
    fn csv_with_goal_changes() {
        let text = "t_s,x_m,y_m,theta_deg,goal_x_m,goal_y_m\n0,0,0,90,,\n1,0.01,0,90,0.2,0.1\n2,0.02,0,90,0.2,0.1\n3,0.03,0,90,0.25,0.1\n";
        let r = parse_trajectory_csv(Path::new("t.csv"), text).expect("parses");
        assert_eq!(r.trajectory.len(), 4);
        assert!((r.trajectory[0].theta_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(r.goals.len(), 3);
        assert_eq!(r.goals[0].goal_in_world, None);
        assert_eq!(r.goal_at(2.5), Some(Vec2::new(0.2, 0.1)));
    }

    #[test]
    fn bad_cells_name_line_and_column() {
        let text = "t_s,x_m,y_m\n0,0,0\n1,NaN,0\n";
        let e = parse_trajectory_csv(Path::new("t.csv"), text).expect_err("NaN rejected");
        let msg = e.to_string();
        assert!(msg.contains("t.csv:3") && msg.contains("x_m"), "{msg}");
        let e = parse_trajectory_csv(Path::new("t.csv"), "a,b\n").expect_err("no t_s");
        assert!(e.to_string().contains("no time column"), "{e}");
    }
}
