//! The learner's two figures as SVG (plotters, the bundled font of
//! [`crate::report`]): the best objective against candidates for each search
//! method, and the learned masks of one primitive as a timing chart.
//!
//! It owns only the drawing; it must not run or score anything.

use std::path::Path;

use plotters::prelude::*;

use crate::primitives::Primitive;
use crate::report::FAMILY;

const COLOURS: [RGBColor; 3] = [
    RGBColor(11, 107, 203),
    RGBColor(204, 85, 0),
    RGBColor(60, 140, 60),
];

/// lift, press, ccw, cw.
const ROLE_COLOURS: [RGBColor; 4] = [
    RGBColor(11, 107, 203),
    RGBColor(204, 85, 0),
    RGBColor(60, 140, 60),
    RGBColor(150, 60, 170),
];

fn e<E: std::fmt::Display>(err: E) -> String {
    err.to_string()
}

/// Best speed so far (the negated objective, cm/s) against candidates, one
/// line per method; `start` is drawn as a dashed level.
pub fn objective_svg(
    file: &Path,
    runs: &[(String, Vec<Option<f64>>)],
    start: f64,
) -> Result<(), String> {
    crate::report::register_font().map_err(e)?;
    let root = SVGBackend::new(file, (800, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let n = runs.iter().map(|r| r.1.len()).max().unwrap_or(1).max(1);
    let best = runs
        .iter()
        .flat_map(|r| r.1.iter().flatten())
        .map(|v| -v)
        .fold(start.max(0.0), f64::max);
    let lo = runs
        .iter()
        .flat_map(|r| r.1.iter().flatten())
        .map(|v| -v)
        .fold(start, f64::min)
        .min(0.0);
    let mut chart = ChartBuilder::on(&root)
        .margin(15)
        .caption(
            "learn-primitives: best objective against candidates",
            (FAMILY, 18),
        )
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0usize..n, lo..best * 1.08 + 0.01)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("candidates evaluated")
        .y_desc("-objective [cm/s]")
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(RGBColor(235, 238, 242))
        .draw()
        .map_err(e)?;
    for (k, (name, curve)) in runs.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                curve
                    .iter()
                    .enumerate()
                    .filter_map(|(i, v)| v.map(|v| (i + 1, -v))),
                colour.stroke_width(2),
            ))
            .map_err(e)?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .draw_series(DashedLineSeries::new(
            [(0, start), (n, start)],
            6,
            4,
            BLACK.stroke_width(1),
        ))
        .map_err(e)?
        .label("start (the paper's gait)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(1)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)
}

/// One row per spring the primitive uses, its on intervals as bars (coloured
/// by role: lift blue, press orange, ccw green, cw purple), the settle tail
/// shaded: the timing chart of the masks.
pub fn masks_svg(file: &Path, before: &Primitive, after: &Primitive) -> Result<(), String> {
    crate::report::register_font().map_err(e)?;
    let root = SVGBackend::new(file, (900, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (top, bottom) = root.split_vertically(320);
    for (area, p, title) in [
        (&top, before, "before (the start point)"),
        (&bottom, after, "learned"),
    ] {
        let runs = p.on_runs();
        let actuators: Vec<_> = runs
            .iter()
            .map(|r| r.actuator)
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        let t_max = f64::from(before.duration_ms().max(after.duration_ms()));
        let n = actuators.len().max(1);
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .caption(
                format!(
                    "{title}: {} (leader {}), {} ms active + {} ms settle (shaded)",
                    p.name,
                    p.leader,
                    p.active_ms(),
                    p.settle_ms
                ),
                (FAMILY, 16),
            )
            .x_label_area_size(35)
            .y_label_area_size(100)
            .build_cartesian_2d(0.0..t_max, (0..n).into_segmented())
            .map_err(e)?;
        let names: Vec<String> = actuators.iter().map(|a| a.to_string()).collect();
        chart
            .configure_mesh()
            .x_desc("time from the primitive's start [ms]")
            .y_labels(n)
            .y_label_formatter(&|v| match v {
                SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
                _ => String::new(),
            })
            .label_style((FAMILY, 12))
            .axis_desc_style((FAMILY, 14))
            .light_line_style(RGBColor(240, 242, 245))
            .draw()
            .map_err(e)?;
        chart
            .draw_series([Rectangle::new(
                [
                    (f64::from(p.active_ms()), SegmentValue::Exact(0)),
                    (f64::from(p.duration_ms()), SegmentValue::Exact(n)),
                ],
                RGBColor(230, 233, 238).filled(),
            )])
            .map_err(e)?;
        for r in &runs {
            let i = actuators.iter().position(|a| *a == r.actuator).unwrap_or(0);
            chart
                .draw_series([Rectangle::new(
                    [
                        (f64::from(r.start_ms), SegmentValue::Exact(i)),
                        (f64::from(r.end_ms), SegmentValue::Exact(i + 1)),
                    ],
                    ROLE_COLOURS[r.actuator.role as usize % ROLE_COLOURS.len()].filled(),
                )])
                .map_err(e)?;
        }
    }
    root.present().map_err(e)
}
