//! The paper's Fig. 4 plots drawn with plotters on any backend (PNG or SVG): the
//! trajectory in the tank at equal scale with centimetre ticks, distance to goal
//! against time, and each primitive's measured displacement as box plots whose
//! whiskers end at the data. It draws a [`RunData`]; it must not read files.

use plotters::coord::types::RangedCoordf64;

use super::*;

pub(super) const ROBOT: RGBColor = RGBColor(11, 107, 203);

pub(super) const GOAL: RGBColor = RGBColor(214, 162, 0);

pub(super) const TANK: RGBColor = RGBColor(31, 41, 51);

/// The compared run's colour.
pub(super) const OTHER: RGBColor = RGBColor(204, 85, 0);

/// `root` cleared to white under `title`: the area a figure draws in.
fn titled<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
) -> Result<DrawingArea<DB, Shift>, String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    root.titled(title, (FAMILY, 22)).map_err(|e| e.to_string())
}

/// The figures' grid and axes: light lines, the report's fonts.
fn draw_mesh<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    (x_desc, y_desc): (&str, &str),
    x_label: &dyn Fn(&f64) -> String,
    y_label: &dyn Fn(&f64) -> String,
) -> Result<(), String> {
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(x_label)
        .y_label_formatter(y_label)
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(RGBColor(235, 238, 242))
        .draw()
        .map_err(|e| e.to_string())
}

/// A legend's key for a line series: a short stroke of its colour and width.
fn line_key(color: RGBColor, width: u32) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(width))
}

/// Fig. 4A: the path of the robot in the tank, start and end marked, the goal (a
/// moving goal as its path).
pub(super) fn draw_trajectory<DB: DrawingBackend>(
    run: &RunData,
    other: Option<&RunData>,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let area = titled(root, &format!("Trajectory: {}", run.name))?;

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
    draw_mesh(&mut chart, ("x [cm]", "y [cm]"), &|v| tick_cm(*v), &|v| {
        tick_cm(*v)
    })?;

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
            .legend(line_key(TANK, 3));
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
            .legend(line_key(GOAL, 2));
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
        .legend(line_key(ROBOT, 2));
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
            .legend(line_key(OTHER, 2));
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
pub(super) fn tick_cm(v_m: f64) -> String {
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
pub(super) fn tick(v: f64, digits: usize) -> String {
    let s = format!("{v:.digits$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

pub(super) fn dedup(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for &p in points {
        if !out.iter().any(|q| (q.0 - p.0).hypot(q.1 - p.1) < 1e-6) {
            out.push(p);
        }
    }
    out
}

/// Fig. 4A, right: the cost (distance to goal) against time, primitive ends marked.
pub(super) fn draw_distance<DB: DrawingBackend>(
    run: &RunData,
    other: Option<&RunData>,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let area = titled(root, &format!("Distance to goal: {}", run.name))?;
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
    let t = |v: &f64| tick(*v, 0);
    draw_mesh(&mut chart, ("time [s]", "distance to goal [cm]"), &t, &t)?;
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
        .legend(line_key(ROBOT, 2));
    if let Some(o) = other.filter(|_| !other_series.is_empty()) {
        chart
            .draw_series(LineSeries::new(
                other_series.iter().map(|&(t, d)| (t, d * 100.0)),
                OTHER.stroke_width(2),
            ))
            .map_err(e)?
            .label(o.name.as_str())
            .legend(line_key(OTHER, 2));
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
            .legend(line_key(GOAL, 2));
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

pub(super) fn w_center<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>) -> i32 {
    i32::try_from(area.dim_in_pixel().0 / 2).unwrap_or(0)
}

/// A box plot's five numbers: the quartiles (linear interpolation, as plotters'
/// `Quartiles`) and the whiskers at the data: the most extreme values within
/// 1.5 IQR of the box (Tukey), never the fences themselves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct BoxStats {
    pub(super) low: f32,
    pub(super) q1: f32,
    pub(super) median: f32,
    pub(super) q3: f32,
    pub(super) high: f32,
}

impl BoxStats {
    /// `None` for no values (or only NaNs).
    pub(super) fn of(values: &[f32]) -> Option<Self> {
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
pub(super) fn draw_displacement<DB: DrawingBackend>(
    run: &RunData,
    _other: Option<&RunData>,
    root: &DrawingArea<DB, Shift>,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let area = titled(root, &format!("Displacement per primitive: {}", run.name))?;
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
