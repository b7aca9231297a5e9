//! Reads one recorded run into [`RunData`]: the recorder's trajectory CSV (poses and
//! goals by column name). It only reads; it never changes a recording.

use std::path::{Path, PathBuf};

use super::{GoalSample, PoseSample, RunData};
use crate::geometry::Vec2;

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
    #[error("{path}:{line}: {message}")]
    Csv {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// Reads the run at `path`: a run directory or its trajectory CSV.
pub fn read_run(path: &Path) -> Result<RunData, ReadError> {
    let csv = if path.is_dir() {
        path.join("trajectory.csv")
    } else {
        path.to_path_buf()
    };
    if !csv.is_file() {
        return Err(ReadError::NotARecording {
            path: path.to_path_buf(),
        });
    }
    let text = std::fs::read_to_string(&csv).map_err(|source| ReadError::Io {
        path: csv.clone(),
        source,
    })?;
    let mut run = parse_trajectory_csv(&csv, &text)?;
    run.name = run_name(path);
    Ok(run)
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
