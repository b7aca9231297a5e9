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
//! from the recorder's files. This module only reads recordings and writes images and
//! text into the output directory: it must never touch the daemon, the link or the
//! recording itself.

#[doc(hidden)]
pub mod fixture;
pub mod reader;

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
            {
                let root = BitMapBackend::new(&png, $size).into_drawing_area();
                $draw(data, other, &root)
                    .and_then(|()| root.present().map_err(|e| e.to_string()))
                    .map_err(|message| ReportError::Plot {
                        path: png.clone(),
                        message,
                    })?;
            }
            files.push(png);
            let svg = out_dir.join(concat!($name, ".svg"));
            {
                let root = SVGBackend::new(&svg, $size).into_drawing_area();
                $draw(data, other, &root)
                    .and_then(|()| root.present().map_err(|e| e.to_string()))
                    .map_err(|message| ReportError::Plot {
                        path: svg.clone(),
                        message,
                    })?;
            }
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

const ROBOT: RGBColor = RGBColor(11, 107, 203);
const GOAL: RGBColor = RGBColor(214, 162, 0);
const TANK: RGBColor = RGBColor(31, 41, 51);
/// The compared run's colour.
const OTHER: RGBColor = RGBColor(204, 85, 0);

/// Fig. 4A: the path of the robot in the tank, start and end marked, the goal (a
/// moving goal as its path).
fn draw_trajectory<DB: DrawingBackend>(
    run: &RunData,
    other: Option<&RunData>,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let area = root
        .titled(&format!("Trajectory: {}", run.name), (FAMILY, 22))
        .map_err(e)?;

    // The extent: the tank, grown to hold every pose and goal.
    let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut grow = |p: Vec2| {
        lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
    };
    if let Some(t) = run.tank {
        grow(t.min);
        grow(t.max);
    }
    run.trajectory.iter().for_each(|p| grow(p.robot_in_world));
    other
        .iter()
        .flat_map(|o| &o.trajectory)
        .for_each(|p| grow(p.robot_in_world));
    run.goals
        .iter()
        .filter_map(|g| g.goal_in_world)
        .for_each(&mut grow);
    if !lo.is_finite() || !hi.is_finite() {
        return Err("no positions to plot".into());
    }
    let pad = 0.02;
    let (x_label, y_label, margin) = (45u32, 60u32, 15u32);
    let (w, h) = area.dim_in_pixel();
    let plot_w = f64::from(w.saturating_sub(y_label + 2 * margin).max(1));
    let plot_h = f64::from(h.saturating_sub(x_label + 2 * margin).max(1));
    // Equal scale on both axes: widen the short side.
    let (mut x0, mut x1, mut y0, mut y1) = (lo.x - pad, hi.x + pad, lo.y - pad, hi.y + pad);
    let scale = ((x1 - x0) / plot_w).max((y1 - y0) / plot_h);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    x0 = cx - scale * plot_w / 2.0;
    x1 = cx + scale * plot_w / 2.0;
    y0 = cy - scale * plot_h / 2.0;
    y1 = cy + scale * plot_h / 2.0;

    let mut chart = ChartBuilder::on(&area)
        .margin(margin)
        .x_label_area_size(x_label)
        .y_label_area_size(y_label)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("x [cm]")
        .y_desc("y [cm]")
        .x_label_formatter(&|v| tick_cm(*v))
        .y_label_formatter(&|v| tick_cm(*v))
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(RGBColor(235, 238, 242))
        .draw()
        .map_err(e)?;

    if let Some(t) = run.tank {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![
                    (t.min.x, t.min.y),
                    (t.max.x, t.min.y),
                    (t.max.x, t.max.y),
                    (t.min.x, t.max.y),
                    (t.min.x, t.min.y),
                ],
                TANK.stroke_width(3),
            )))
            .map_err(e)?
            .label("tank floor")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TANK.stroke_width(3)));
    }

    let goals: Vec<(f64, f64)> = run
        .goals
        .iter()
        .filter_map(|g| g.goal_in_world)
        .map(|g| (g.x, g.y))
        .collect();
    let moving = goals
        .windows(2)
        .any(|w| (w[0].0 - w[1].0).hypot(w[0].1 - w[1].1) > 1e-6);
    if moving {
        chart
            .draw_series(LineSeries::new(goals.iter().copied(), GOAL.stroke_width(2)))
            .map_err(e)?
            .label("goal path")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GOAL.stroke_width(2)));
    }
    if let Some(&last) = goals.last() {
        if let Some(tol) = run.tolerance_m {
            let px = (tol / scale).round().max(1.0) as i32;
            chart
                .draw_series(std::iter::once(Circle::new(last, px, GOAL.stroke_width(1))))
                .map_err(e)?;
        }
        let distinct: Vec<(f64, f64)> = if moving { vec![last] } else { dedup(&goals) };
        chart
            .draw_series(
                distinct
                    .into_iter()
                    .map(|g| Circle::new(g, 8, GOAL.filled())),
            )
            .map_err(e)?
            .label(if moving { "goal (final)" } else { "goal" })
            .legend(|(x, y)| Circle::new((x + 10, y), 6, GOAL.filled()));
    }

    let path: Vec<(f64, f64)> = run
        .trajectory
        .iter()
        .map(|p| (p.robot_in_world.x, p.robot_in_world.y))
        .collect();
    chart
        .draw_series(LineSeries::new(path.iter().copied(), ROBOT.stroke_width(2)))
        .map_err(e)?
        .label(if other.is_some() {
            run.name.as_str()
        } else {
            "robot"
        })
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], ROBOT.stroke_width(2)));
    if let Some(o) = other {
        chart
            .draw_series(LineSeries::new(
                o.trajectory
                    .iter()
                    .map(|p| (p.robot_in_world.x, p.robot_in_world.y)),
                OTHER.stroke_width(2),
            ))
            .map_err(e)?
            .label(o.name.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], OTHER.stroke_width(2)));
        chart
            .draw_series(
                o.primitives
                    .iter()
                    .map(|p| Circle::new((p.end_in_world.x, p.end_in_world.y), 3, OTHER.filled())),
            )
            .map_err(e)?;
    }
    // Where each primitive ended: the planner's decision points.
    chart
        .draw_series(
            run.primitives
                .iter()
                .map(|p| Circle::new((p.end_in_world.x, p.end_in_world.y), 3, ROBOT.filled())),
        )
        .map_err(e)?;
    if let (Some(&first), Some(&last)) = (path.first(), path.last()) {
        chart
            .draw_series(std::iter::once(TriangleMarker::new(
                first,
                8,
                GREEN.filled(),
            )))
            .map_err(e)?
            .label("start")
            .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, GREEN.filled()));
        chart
            .draw_series(std::iter::once(Cross::new(last, 7, RED.stroke_width(3))))
            .map_err(e)?
            .label("end")
            .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

/// A tick label in centimetres for a value in metres: at most two decimals, trailing
/// zeros dropped ("15", "2.5"), and no "-0". Readable whatever step plotters picks.
fn tick_cm(v_m: f64) -> String {
    let s = tick(v_m * 100.0, 2);
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s.as_str()
    };
    if s == "-0" {
        "0".into()
    } else {
        s.into()
    }
}

/// A tick label with `digits` decimals and no "-0".
fn tick(v: f64, digits: usize) -> String {
    let s = format!("{v:.digits$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

fn dedup(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for &p in points {
        if !out.iter().any(|q| (q.0 - p.0).hypot(q.1 - p.1) < 1e-6) {
            out.push(p);
        }
    }
    out
}

/// Fig. 4A, right: the cost (distance to goal) against time, primitive ends marked.
fn draw_distance<DB: DrawingBackend>(
    run: &RunData,
    other: Option<&RunData>,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let area = root
        .titled(&format!("Distance to goal: {}", run.name), (FAMILY, 22))
        .map_err(e)?;
    let series = run.distance_series();
    let other_series = other.map(RunData::distance_series).unwrap_or_default();
    let runs = || std::iter::once(run).chain(other);
    let t_end = runs()
        .filter_map(|r| r.trajectory.last().map(|p| p.t_s))
        .fold(1e-3, f64::max);
    let t_start = runs()
        .filter_map(|r| r.trajectory.first().map(|p| p.t_s))
        .fold(f64::INFINITY, f64::min)
        .min(t_end - 1e-3);
    let d_max = series
        .iter()
        .chain(&other_series)
        .map(|s| s.1)
        .fold(0.0_f64, f64::max)
        .max(run.tolerance_m.unwrap_or(0.0))
        .max(0.01)
        * 1.08
        * 100.0;
    let mut chart = ChartBuilder::on(&area)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(t_start..t_end, 0.0..d_max)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("time [s]")
        .y_desc("distance to goal [cm]")
        .x_label_formatter(&|v| tick(*v, 0))
        .y_label_formatter(&|v| tick(*v, 0))
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(RGBColor(235, 238, 242))
        .draw()
        .map_err(e)?;
    if series.is_empty() {
        area.draw(&Text::new(
            "no goal was set in this run",
            (w_center(&area) - 110, 80),
            (FAMILY, 18),
        ))
        .map_err(e)?;
        return Ok(());
    }
    chart
        .draw_series(LineSeries::new(
            series.iter().map(|&(t, d)| (t, d * 100.0)),
            ROBOT.stroke_width(2),
        ))
        .map_err(e)?
        .label(match other {
            Some(_) => run.name.as_str(),
            None => "distance",
        })
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], ROBOT.stroke_width(2)));
    if let Some(o) = other.filter(|_| !other_series.is_empty()) {
        chart
            .draw_series(LineSeries::new(
                other_series.iter().map(|&(t, d)| (t, d * 100.0)),
                OTHER.stroke_width(2),
            ))
            .map_err(e)?
            .label(o.name.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], OTHER.stroke_width(2)));
    }
    let ends: Vec<(f64, f64)> = run
        .primitives
        .iter()
        .filter_map(|p| {
            run.goal_at(p.t_end_s)
                .map(|g| (p.t_end_s, p.end_in_world.distance(g) * 100.0))
        })
        .collect();
    if !ends.is_empty() {
        chart
            .draw_series(
                ends.into_iter()
                    .map(|pt| Circle::new(pt, 3, ROBOT.filled())),
            )
            .map_err(e)?
            .label("primitive ends")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, ROBOT.filled()));
    }
    if let Some(tol) = run.tolerance_m {
        chart
            .draw_series(DashedLineSeries::new(
                [(t_start, tol * 100.0), (t_end, tol * 100.0)],
                6,
                4,
                GOAL.stroke_width(2),
            ))
            .map_err(e)?
            .label("tolerance")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GOAL.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

fn w_center<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>) -> i32 {
    i32::try_from(area.dim_in_pixel().0 / 2).unwrap_or(0)
}

/// A box plot's five numbers: the quartiles (linear interpolation, as plotters'
/// `Quartiles`) and the whiskers at the data: the most extreme values within
/// 1.5 IQR of the box (Tukey), never the fences themselves.
#[derive(Debug, Clone, Copy, PartialEq)]
struct BoxStats {
    low: f32,
    q1: f32,
    median: f32,
    q3: f32,
    high: f32,
}

impl BoxStats {
    /// `None` for no values (or only NaNs).
    fn of(values: &[f32]) -> Option<Self> {
        let mut v: Vec<f32> = values.iter().copied().filter(|x| !x.is_nan()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f32::total_cmp);
        let pct = |p: f32| {
            let rank = p * (v.len() - 1) as f32;
            let (i, d) = (rank.floor() as usize, rank - rank.floor());
            let lo = v[i];
            let hi = v.get(i + 1).copied().unwrap_or(lo);
            lo + (hi - lo) * d
        };
        let (q1, median, q3) = (pct(0.25), pct(0.5), pct(0.75));
        let iqr = q3 - q1;
        let (fence_lo, fence_hi) = (q1 - 1.5 * iqr, q3 + 1.5 * iqr);
        let low = v.iter().copied().find(|&x| x >= fence_lo).unwrap_or(q1);
        let high = v
            .iter()
            .rev()
            .copied()
            .find(|&x| x <= fence_hi)
            .unwrap_or(q3);
        Some(Self {
            low: low.min(q1),
            q1,
            median,
            q3,
            high: high.max(q3),
        })
    }
}

/// Fig. 4B: per primitive, the measured displacement along its direction, as box plots
/// (median, quartiles, whiskers at the most extreme runs within 1.5 IQR; every run a
/// dot) over the individual runs.
fn draw_displacement<DB: DrawingBackend>(
    run: &RunData,
    _other: Option<&RunData>,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let area = root
        .titled(
            &format!("Displacement per primitive: {}", run.name),
            (FAMILY, 22),
        )
        .map_err(e)?;
    let by = run.displacement_by_primitive();
    if by.is_empty() {
        area.draw(&Text::new(
            "no primitives were run",
            (w_center(&area) - 90, 80),
            (FAMILY, 18),
        ))
        .map_err(e)?;
        return Ok(());
    }
    let names: Vec<String> = by.keys().cloned().collect();
    let cm: Vec<Vec<f32>> = by
        .values()
        .map(|v| v.iter().map(|d| (d * 100.0) as f32).collect())
        .collect();
    let all = cm.iter().flatten().copied();
    let (mut lo, mut hi) = all.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    lo = lo.min(0.0);
    hi = hi.max(1.0);
    let pad = (hi - lo) * 0.1;
    let n = u32::try_from(names.len()).unwrap_or(u32::MAX);
    let mut chart = ChartBuilder::on(&area)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        // Integer ranges are inclusive in plotters: 0..n-1 gives n slots.
        .build_cartesian_2d(
            (0..n.saturating_sub(1).max(1)).into_segmented(),
            (lo - pad)..(hi + pad),
        )
        .map_err(e)?;
    let label_names = names.clone();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_desc("primitive (leading limb)")
        .y_desc("displacement [cm]")
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(RGBColor(235, 238, 242))
        .x_label_formatter(&move |v| match v {
            SegmentValue::CenterOf(i) | SegmentValue::Exact(i) => {
                label_names.get(*i as usize).cloned().unwrap_or_default()
            }
            SegmentValue::Last => String::new(),
        })
        .draw()
        .map_err(e)?;
    let box_w = (DISPLACEMENT_SIZE.0 / (n + 1) / 2).clamp(12, 60);
    // Drawn here rather than with plotters' `Boxplot`, which puts the whiskers
    // at the 1.5 IQR fences instead of at the data.
    let half = i32::try_from(box_w / 2).unwrap_or(6);
    let cap = (half / 2).max(1);
    let style = ROBOT.stroke_width(2);
    let mut boxes = Vec::new();
    for (i, v) in cm.iter().enumerate() {
        let Some(b) = BoxStats::of(v) else {
            continue;
        };
        let at = |y: f32| {
            chart
                .backend_coord(&(SegmentValue::CenterOf(i as u32), y))
                .1
        };
        let mid = at(b.median);
        let dy = |y: f32| at(y) - mid;
        let (q1, q3, lo, hi) = (dy(b.q1), dy(b.q3), dy(b.low), dy(b.high));
        boxes.push(
            EmptyElement::at((SegmentValue::CenterOf(i as u32), b.median))
                + Rectangle::new([(-half, q3), (half, q1)], style)
                + PathElement::new(vec![(-half, 0), (half, 0)], style)
                + PathElement::new(vec![(0, q3), (0, hi)], style)
                + PathElement::new(vec![(-cap, hi), (cap, hi)], style)
                + PathElement::new(vec![(0, q1), (0, lo)], style)
                + PathElement::new(vec![(-cap, lo), (cap, lo)], style),
        );
    }
    chart.draw_series(boxes).map_err(e)?;
    chart
        .draw_series(cm.iter().enumerate().flat_map(|(i, v)| {
            v.iter().map(move |&d| {
                Circle::new(
                    (SegmentValue::CenterOf(i as u32), d),
                    3,
                    RGBColor(232, 111, 154).mix(0.6).filled(),
                )
            })
        }))
        .map_err(e)?;
    Ok(())
}

/// The markdown summary: primitives run, time, distances, per-primitive means.
pub fn summary_markdown(run: &RunData) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Run report: {}\n", run.name);
    let dist = run.distance_series();
    let dur = run.duration_s();
    let n = run.primitives.len();
    let _ = writeln!(s, "| quantity | value |\n| --- | --- |");
    let _ = writeln!(
        s,
        "| duration | {dur:.1} s ({} pose samples) |",
        run.trajectory.len()
    );
    if run.unmeasured_primitives > 0 {
        let _ = writeln!(
            s,
            "| primitives run | {} ({n} measured) |",
            n + run.unmeasured_primitives
        );
    } else {
        let _ = writeln!(s, "| primitives run | {n} |");
    }
    if n > 0 {
        let per: Vec<f64> = run
            .primitives
            .iter()
            .map(|p| p.t_end_s - p.t_start_s)
            .collect();
        let _ = writeln!(s, "| time per primitive | {:.2} s mean |", mean(&per));
        let along: Vec<f64> = run
            .primitives
            .iter()
            .map(PrimitiveRecord::displacement_along_m)
            .collect();
        let _ = writeln!(
            s,
            "| displacement per primitive | {:.2} cm mean (sd {:.2}) |",
            mean(&along) * 100.0,
            std_dev(&along) * 100.0
        );
    }
    if let (Some(first), Some(last)) = (dist.first(), dist.last()) {
        let _ = writeln!(
            s,
            "| initial distance to goal | {:.1} cm |",
            first.1 * 100.0
        );
        let reached = run.tolerance_m.map(|t| {
            if last.1 <= t {
                " (within tolerance)"
            } else {
                " (outside tolerance)"
            }
        });
        let _ = writeln!(
            s,
            "| final distance to goal | {:.1} cm{} |",
            last.1 * 100.0,
            reached.unwrap_or("")
        );
        if let Some(t) = run.tolerance_m {
            let _ = writeln!(s, "| tolerance | {:.1} cm |", t * 100.0);
        }
    } else {
        let _ = writeln!(s, "| distance to goal | no goal was set |");
    }
    if let (Some(a), Some(b)) = (run.trajectory.first(), run.trajectory.last()) {
        let path: f64 = run
            .trajectory
            .windows(2)
            .map(|w| w[0].robot_in_world.distance(w[1].robot_in_world))
            .sum();
        let net = a.robot_in_world.distance(b.robot_in_world);
        let speed = if dur > 0.0 { net / dur * 100.0 } else { 0.0 };
        let _ = writeln!(
            s,
            "| path length / net travel | {:.1} cm / {:.1} cm ({speed:.2} cm/s net) |",
            path * 100.0,
            net * 100.0
        );
    }
    let by = run.displacement_by_primitive();
    if !by.is_empty() {
        let _ = writeln!(s, "\n## Per primitive\n");
        let _ = writeln!(s, "Displacement is measured along the primitive's predicted direction (Fig. 4B of the paper); |d| is its magnitude.\n");
        let _ = writeln!(
            s,
            "| primitive | runs | mean displacement | sd | mean \\|d\\| | mean predicted |"
        );
        let _ = writeln!(s, "| --- | ---: | ---: | ---: | ---: | ---: |");
        for (name, along) in &by {
            let recs: Vec<&PrimitiveRecord> =
                run.primitives.iter().filter(|p| &p.name == name).collect();
            let mag: Vec<f64> = recs.iter().map(|p| p.measured_m.norm()).collect();
            let pred: Vec<f64> = recs.iter().map(|p| p.predicted_m.norm()).collect();
            let _ = writeln!(
                s,
                "| {name} | {} | {:.2} cm | {:.2} cm | {:.2} cm | {:.2} cm |",
                along.len(),
                mean(along) * 100.0,
                std_dev(along) * 100.0,
                mean(&mag) * 100.0,
                mean(&pred) * 100.0
            );
        }
    }
    let _ = writeln!(s, "\n## Plots\n");
    for f in ["trajectory", "distance", "displacement"] {
        let _ = writeln!(s, "![{f}]({f}.png) ([svg]({f}.svg))\n");
    }
    s
}

/// The summary's comparison section: the headline figures of both runs side by side.
pub fn comparison_markdown(a: &RunData, b: &RunData) -> String {
    fn figures(r: &RunData) -> [String; 5] {
        let along: Vec<f64> = r
            .primitives
            .iter()
            .map(PrimitiveRecord::displacement_along_m)
            .collect();
        let net = match (r.trajectory.first(), r.trajectory.last()) {
            (Some(a), Some(b)) => a.robot_in_world.distance(b.robot_in_world),
            _ => 0.0,
        };
        let dur = r.duration_s();
        [
            format!("{dur:.1} s"),
            format!("{}", r.primitives.len() + r.unmeasured_primitives),
            if along.is_empty() {
                "-".into()
            } else {
                format!("{:.2} cm", mean(&along) * 100.0)
            },
            r.distance_series()
                .last()
                .map_or("-".into(), |d| format!("{:.1} cm", d.1 * 100.0)),
            if dur > 0.0 {
                format!("{:.2} cm/s", net / dur * 100.0)
            } else {
                "-".into()
            },
        ]
    }
    let (fa, fb) = (figures(a), figures(b));
    let mut s = String::new();
    let _ = writeln!(s, "\n## Compared with {}\n", b.name);
    let _ = writeln!(
        s,
        "| quantity | {} | {} |\n| --- | ---: | ---: |",
        a.name, b.name
    );
    for (i, q) in [
        "duration",
        "primitives run",
        "displacement per primitive (mean)",
        "final distance to goal",
        "net speed",
    ]
    .iter()
    .enumerate()
    {
        let _ = writeln!(s, "| {q} | {} | {} |", fa[i], fb[i]);
    }
    s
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
