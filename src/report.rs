//! `brittlestar report RUN [--out DIR] [--compare OTHER]`: turns one recorded run into
//! the paper's Fig. 4 plots (trajectory in the tank with the goal, distance to goal
//! against time, per-primitive measured displacement as box plots), as PNG and SVG, plus
//! a short markdown summary. With `--compare`, a second run (e.g. the same run replayed
//! with another config, or another planner's trial) is overlaid on the trajectory and
//! distance plots and set beside the first in the summary.
//!
//! The trajectory is drawn at equal scale on both axes, with the tank floor's outline,
//! and its ticks are in centimetres (at most two decimals, trailing zeros dropped), so
//! a 2 cm step of the robot reads off the axes.
//!
//! The plots are drawn from [`RunData`], an in-memory view of a run; [`reader`] fills it
//! from the recorder's files, [`plots`] draws them, [`summary`] writes the markdown. This module only reads recordings and writes images and
//! text into the output directory: it must never touch the daemon, the link or the
//! recording itself.

#[doc(hidden)]
pub mod fixture;
mod plots;
pub mod reader;
mod summary;
use plots::*;
pub use summary::{comparison_markdown, summary_markdown};

use crate::stats::{mean, std_dev};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::geometry::{Rect, Vec2};

/// Trajectory plot size in pixels (width, height).
pub const TRAJECTORY_SIZE: (u32, u32) = (900, 640);
/// Distance-against-time plot size in pixels.
pub const DISTANCE_SIZE: (u32, u32) = (900, 420);
/// Displacement box-plot size in pixels.
pub const DISPLACEMENT_SIZE: (u32, u32) = (760, 460);

/// Fonts: plotters' bitmap backend rasterises text itself, so a font ships inside the
/// binary (DejaVu Sans, Bitstream Vera licence: assets/fonts/) and nothing depends on
/// the fonts installed on the machine. The SVG backend writes `<text>` elements.
const FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
pub(crate) const FAMILY: &str = "sans-serif";

/// A report problem a person can act on.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Read(#[from] reader::ReadError),
    #[error("{0}: the run has no pose samples, so there is nothing to plot")]
    NoPoses(PathBuf),
    #[error("cannot create the output directory {path}: {source}")]
    OutDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot draw {path}: {message}")]
    Plot { path: PathBuf, message: String },
    #[error("the embedded plot font failed to load")]
    Font,
}

/// One robot pose of the run, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    /// Seconds since the start of the run.
    pub t_s: f64,
    pub robot_in_world: Vec2,
    pub theta_rad: f64,
}

/// The goal from `t_s` on: a point, or none (cleared). A moving (floating) goal is a
/// sequence of samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalSample {
    pub t_s: f64,
    pub goal_in_world: Option<Vec2>,
}

/// One executed primitive with the planner's prediction and the camera's measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct PrimitiveRecord {
    pub name: String,
    pub t_start_s: f64,
    pub t_end_s: f64,
    /// Robot position when the primitive started and after it ended.
    pub start_in_world: Vec2,
    pub end_in_world: Vec2,
    /// Predicted displacement (world frame) from the transition model.
    pub predicted_m: Vec2,
    /// Measured displacement (world frame), end minus start.
    pub measured_m: Vec2,
}

impl PrimitiveRecord {
    /// Measured displacement along the predicted direction: the paper's Fig. 4B
    /// quantity ("net displacement in the direction of that leading limb"). Falls back
    /// to the magnitude when there is no prediction.
    pub fn displacement_along_m(&self) -> f64 {
        let n = self.predicted_m.norm();
        if n > 1e-9 {
            self.measured_m.dot(self.predicted_m) / n
        } else {
            self.measured_m.norm()
        }
    }
}

/// Everything the plots need from one run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunData {
    /// A name for titles (the recording's file or directory name).
    pub name: String,
    /// The tank floor, when the recording says.
    pub tank: Option<Rect>,
    /// Goal tolerance, when the recording says.
    pub tolerance_m: Option<f64>,
    /// Sorted by time.
    pub trajectory: Vec<PoseSample>,
    /// Sorted by time.
    pub goals: Vec<GoalSample>,
    pub primitives: Vec<PrimitiveRecord>,
    /// Primitives recorded without a measurement (pose lost, stopped midway).
    pub unmeasured_primitives: usize,
}

impl RunData {
    /// The goal in force at `t_s` (the latest goal sample at or before it).
    pub fn goal_at(&self, t_s: f64) -> Option<Vec2> {
        let i = self.goals.partition_point(|g| g.t_s <= t_s);
        i.checked_sub(1).and_then(|i| self.goals[i].goal_in_world)
    }

    /// `(t_s, distance_m)` for every pose sample that has a goal in force.
    pub fn distance_series(&self) -> Vec<(f64, f64)> {
        self.trajectory
            .iter()
            .filter_map(|p| {
                self.goal_at(p.t_s)
                    .map(|g| (p.t_s, p.robot_in_world.distance(g)))
            })
            .collect()
    }

    /// Seconds from the first to the last pose.
    pub fn duration_s(&self) -> f64 {
        match (self.trajectory.first(), self.trajectory.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        }
    }

    /// Primitive name -> displacements along the predicted direction (metres), in
    /// name order.
    pub fn displacement_by_primitive(&self) -> BTreeMap<String, Vec<f64>> {
        let mut m: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for p in &self.primitives {
            m.entry(p.name.clone())
                .or_default()
                .push(p.displacement_along_m());
        }
        m
    }
}

/// What `report` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    pub out_dir: PathBuf,
    pub files: Vec<PathBuf>,
}

/// Reads the recording at `run` and writes the report into `out` (default: a
/// `report/` directory inside the run directory, or `<file>-report/` next to a file).
/// `tank` (from the daemon's config) is drawn when the recording does not say.
pub fn report(
    run: &Path,
    out: Option<&Path>,
    tank: Option<Rect>,
) -> Result<ReportFiles, ReportError> {
    report_compare(run, None, out, tank)
}

/// [`report`], with a second recording `compare` overlaid (its own tank outline is not
/// drawn: the first run's is).
pub fn report_compare(
    run: &Path,
    compare: Option<&Path>,
    out: Option<&Path>,
    tank: Option<Rect>,
) -> Result<ReportFiles, ReportError> {
    let mut data = reader::read_run(run)?;
    if data.tank.is_none() {
        data.tank = tank;
    }
    let other = compare.map(reader::read_run).transpose()?;
    if let (Some(o), Some(path)) = (&other, compare) {
        if o.trajectory.is_empty() {
            return Err(ReportError::NoPoses(path.to_path_buf()));
        }
    }
    let out_dir = match out {
        Some(o) => o.to_path_buf(),
        None if run.is_dir() => run.join("report"),
        None => {
            let stem = run
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "run".into());
            run.with_file_name(format!("{stem}-report"))
        }
    };
    if data.trajectory.is_empty() {
        return Err(ReportError::NoPoses(run.to_path_buf()));
    }
    write_report_compare(&data, other.as_ref(), &out_dir)
}

/// A drawn plot written out (`present`), or the error naming its file.
fn presented<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    drawn: Result<(), String>,
    path: &Path,
) -> Result<(), ReportError> {
    drawn
        .and_then(|()| root.present().map_err(|e| e.to_string()))
        .map_err(|message| ReportError::Plot {
            path: path.to_path_buf(),
            message,
        })
}

/// Writes the plots and the summary of `data` into `out_dir` (created if needed).
pub fn write_report(data: &RunData, out_dir: &Path) -> Result<ReportFiles, ReportError> {
    write_report_compare(data, None, out_dir)
}

/// [`write_report`] with `other` overlaid on the trajectory and distance plots and
/// compared in the summary.
pub fn write_report_compare(
    data: &RunData,
    other: Option<&RunData>,
    out_dir: &Path,
) -> Result<ReportFiles, ReportError> {
    register_font()?;
    std::fs::create_dir_all(out_dir).map_err(|source| ReportError::OutDir {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let mut files = Vec::new();
    // Each plot is drawn twice from the same code: PNG (bitmap) and SVG.
    macro_rules! plot {
        ($name:literal, $size:expr, $draw:ident) => {{
            let png = out_dir.join(concat!($name, ".png"));
            let root = BitMapBackend::new(&png, $size).into_drawing_area();
            presented(&root, $draw(data, other, &root), &png)?;
            drop(root);
            files.push(png);
            let svg = out_dir.join(concat!($name, ".svg"));
            let root = SVGBackend::new(&svg, $size).into_drawing_area();
            presented(&root, $draw(data, other, &root), &svg)?;
            drop(root);
            files.push(svg);
        }};
    }
    plot!("trajectory", TRAJECTORY_SIZE, draw_trajectory);
    plot!("distance", DISTANCE_SIZE, draw_distance);
    plot!("displacement", DISPLACEMENT_SIZE, draw_displacement);
    let md = out_dir.join("summary.md");
    let mut summary = summary_markdown(data);
    if let Some(o) = other {
        summary.push_str(&comparison_markdown(data, o));
    }
    std::fs::write(&md, summary).map_err(|source| ReportError::Write {
        path: md.clone(),
        source,
    })?;
    files.push(md);
    Ok(ReportFiles {
        out_dir: out_dir.to_path_buf(),
        files,
    })
}

/// Registers the bundled font under [`FAMILY`] (plots of other modules use it too).
pub(crate) fn register_font() -> Result<(), ReportError> {
    static ONCE: Once = Once::new();
    let mut ok = true;
    ONCE.call_once(|| {
        for style in [
            FontStyle::Normal,
            FontStyle::Bold,
            FontStyle::Italic,
            FontStyle::Oblique,
        ] {
            ok &= plotters::style::register_font(FAMILY, style, FONT).is_ok();
        }
    });
    if ok {
        Ok(())
    } else {
        Err(ReportError::Font)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run() -> RunData {
        let mut r = RunData {
            name: "unit".into(),
            tank: Some(Rect {
                min: Vec2::new(-0.5, -0.3),
                max: Vec2::new(0.5, 0.3),
            }),
            tolerance_m: Some(0.02),
            ..Default::default()
        };
        r.goals.push(GoalSample {
            t_s: 0.0,
            goal_in_world: Some(Vec2::new(0.2, 0.1)),
        });
        for i in 0..=10 {
            let t = f64::from(i);
            r.trajectory.push(PoseSample {
                t_s: t,
                robot_in_world: Vec2::new(0.02 * t, 0.01 * t),
                theta_rad: 0.0,
            });
        }
        for i in 0..10 {
            let t = f64::from(i);
            r.primitives.push(PrimitiveRecord {
                name: format!("lead{}", i % 3),
                t_start_s: t,
                t_end_s: t + 1.0,
                start_in_world: Vec2::new(0.02 * t, 0.01 * t),
                end_in_world: Vec2::new(0.02 * (t + 1.0), 0.01 * (t + 1.0)),
                predicted_m: Vec2::new(0.05, 0.0),
                measured_m: Vec2::new(0.02, 0.01),
            });
        }
        r
    }

    #[test]
    fn whiskers_end_at_the_data_within_the_fences_not_at_the_fences() {
        // Quartiles 2.0 and 2.225: the fences are at 1.66 and 2.56, the data
        // within them end at 1.9 and 2.3; 5.0 is an outlier past the upper fence.
        let b = BoxStats::of(&[2.3, 1.9, 2.0, 2.1, 2.2, 2.0, 2.2, 5.0]).unwrap();
        assert!(
            (b.q1 - 2.0).abs() < 1e-6 && (b.q3 - 2.225).abs() < 1e-6,
            "{b:?}"
        );
        assert_eq!((b.low, b.high), (1.9, 2.3));
        // All within the fences: the whiskers are the minimum and maximum.
        let b = BoxStats::of(&[1.62, 1.7, 1.8, 1.9]).unwrap();
        assert_eq!((b.low, b.high), (1.62, 1.9));
        assert_eq!(BoxStats::of(&[]), None);
        let one = BoxStats::of(&[3.0]).unwrap();
        assert_eq!((one.low, one.median, one.high), (3.0, 3.0, 3.0));
    }

    #[test]
    fn the_drawn_whisker_caps_sit_on_the_extreme_runs() {
        // One primitive, runs at 1.93 ... 2.27 cm (fences at 1.7 and 2.5 cm).
        let mut r = run();
        r.primitives.clear();
        for d in [1.93, 2.0, 2.0, 2.1, 2.2, 2.2, 2.27] {
            r.primitives.push(PrimitiveRecord {
                name: "lead0".into(),
                t_start_s: 0.0,
                t_end_s: 1.0,
                start_in_world: Vec2::new(0.0, 0.0),
                end_in_world: Vec2::new(d / 100.0, 0.0),
                predicted_m: Vec2::new(0.05, 0.0),
                measured_m: Vec2::new(d / 100.0, 0.0),
            });
        }
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, DISPLACEMENT_SIZE).into_drawing_area();
            draw_displacement(&r, None, &root).unwrap();
            root.present().unwrap();
        }
        let attr = |el: &str, name: &str| -> Option<String> {
            let i = el.find(&format!(" {name}=\""))? + name.len() + 3;
            Some(el[i..].split('"').next()?.to_string())
        };
        let dots: Vec<i32> = svg
            .split("<circle")
            .skip(1)
            .filter_map(|el| attr(el, "cy")?.parse().ok())
            .collect();
        assert_eq!(dots.len(), 7, "{svg:.400}");
        // Short horizontal two-point polylines (not the mesh lines across the
        // chart): the median line and the two caps.
        let flat: Vec<i32> = svg
            .split("<polyline")
            .skip(1)
            .filter_map(|el| {
                let pts: Vec<(i32, i32)> = attr(el, "points")?
                    .split_whitespace()
                    .filter_map(|p| {
                        let (x, y) = p.split_once(',')?;
                        Some((x.parse().ok()?, y.parse().ok()?))
                    })
                    .collect();
                let short = (pts.first()?.0 - pts.last()?.0).abs() < 60;
                (pts.len() == 2 && pts[0].1 == pts[1].1 && pts[0].0 != pts[1].0 && short)
                    .then_some(pts[0].1)
            })
            .collect();
        let (top, bottom) = (dots.iter().min().unwrap(), dots.iter().max().unwrap());
        assert!(
            flat.contains(top),
            "no cap at the largest run ({top}): {flat:?}"
        );
        assert!(
            flat.contains(bottom),
            "no cap at the smallest run ({bottom}): {flat:?}"
        );
    }

    #[test]
    fn displacement_along_is_the_projection_on_the_prediction() {
        let p = &run().primitives[0];
        assert!((p.displacement_along_m() - 0.02).abs() < 1e-12);
    }

    #[test]
    fn goal_at_takes_the_latest_sample_and_honours_clearing() {
        let mut r = run();
        r.goals.push(GoalSample {
            t_s: 5.0,
            goal_in_world: None,
        });
        assert_eq!(r.goal_at(-1.0), None);
        assert_eq!(r.goal_at(4.9), Some(Vec2::new(0.2, 0.1)));
        assert_eq!(r.goal_at(5.0), None);
        assert_eq!(r.distance_series().len(), 5);
    }

    #[test]
    fn cm_ticks_are_readable_whatever_the_step() {
        assert_eq!(tick_cm(0.15), "15");
        assert_eq!(tick_cm(0.025), "2.5");
        assert_eq!(tick_cm(0.1225), "12.25");
        assert_eq!(tick_cm(-0.0), "0");
        assert_eq!(tick_cm(-0.000_01), "0");
        assert_eq!(tick_cm(-0.05), "-5");
        // The labels of a typical axis (0.1 m steps of a 1 m tank) are all distinct.
        let labels: Vec<String> = (-5..=5).map(|i| tick_cm(f64::from(i) * 0.1)).collect();
        let mut unique = labels.clone();
        unique.dedup();
        assert_eq!(labels, unique);
    }

    #[test]
    fn comparison_sets_both_runs_side_by_side() {
        let a = run();
        let mut b = run();
        b.name = "other".into();
        b.primitives.truncate(4);
        let md = comparison_markdown(&a, &b);
        assert!(md.contains("| quantity | unit | other |"), "{md}");
        assert!(md.contains("| primitives run | 10 | 4 |"), "{md}");
    }

    #[test]
    fn a_compared_report_writes_every_plot() {
        let dir = std::env::temp_dir().join(format!("bs-report-cmp-{}", std::process::id()));
        let mut b = run();
        b.name = "other".into();
        for p in &mut b.trajectory {
            p.robot_in_world.y += 0.05;
        }
        let files = write_report_compare(&run(), Some(&b), &dir).unwrap();
        assert_eq!(files.files.len(), 7);
        let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
        assert!(md.contains("## Compared with other"), "{md}");
        let svg = std::fs::read_to_string(dir.join("trajectory.svg")).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        assert!(
            svg.contains("other") && svg.contains("x [cm]"),
            "legend and axis"
        );
    }

    #[test]
    fn summary_names_the_numbers() {
        let md = summary_markdown(&run());
        assert!(md.contains("| primitives run | 10 |"), "{md}");
        assert!(md.contains("| lead0 | 4 | 2.00 cm"), "{md}");
        assert!(
            md.contains("final distance to goal | 0.0 cm (within tolerance)"),
            "{md}"
        );
    }
}
