//! SVG figures: the analogues of the paper's Fig. 3 (trajectories) and Fig. 4 (tracking error),
//! and the delay sweep.

use plotters::prelude::*;
use std::path::Path;
use thiserror::Error;

/// A figure could not be drawn or written.
#[derive(Debug, Error)]
#[error("cannot draw {path}: {reason}")]
pub struct PlotError {
    /// The file.
    pub path: String,
    /// Why.
    pub reason: String,
}

fn err(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

const COLORS: [RGBColor; 8] = [
    RGBColor(214, 39, 40),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(31, 119, 180),
    RGBColor(127, 127, 127),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];

/// Colour of the i-th series.
fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

fn bounds<'a>(points: impl Iterator<Item = &'a [f64; 2]>) -> ([f64; 2], [f64; 2]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in points.filter(|p| p[0].is_finite() && p[1].is_finite()) {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    if !(lo[0] <= hi[0]) {
        return ([0.0, 0.0], [1.0, 1.0]);
    }
    (lo, hi)
}

/// Target path and each method's robot path on the plane (the paper's Fig. 3).
pub fn trajectory_svg(
    path: &Path,
    title: &str,
    target: &[[f64; 2]],
    robots: &[(String, Vec<[f64; 2]>)],
) -> Result<(), PlotError> {
    let root = SVGBackend::new(path, (720, 720)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let all = target
        .iter()
        .chain(robots.iter().flat_map(|(_, r)| r.iter()));
    let (lo, hi) = bounds(all);
    // Keep the aspect ratio 1:1 and clamp runaway (diverged) paths to the scene.
    let (tlo, thi) = bounds(target.iter());
    let span = (thi[0] - tlo[0]).max(thi[1] - tlo[1]).max(1.0);
    let lo = [lo[0].max(tlo[0] - span), lo[1].max(tlo[1] - span)];
    let hi = [hi[0].min(thi[0] + span), hi[1].min(thi[1] + span)];
    let side = (hi[0] - lo[0]).max(hi[1] - lo[1]) * 1.05 + 1.0;
    let cx = 0.5 * (lo[0] + hi[0]);
    let cy = 0.5 * (lo[1] + hi[1]);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(
            (cx - side / 2.0)..(cx + side / 2.0),
            (cy - side / 2.0)..(cy + side / 2.0),
        )
        .map_err(|e| err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("x (mm)")
        .y_desc("y (mm)")
        .draw()
        .map_err(|e| err(path, e))?;
    chart
        .draw_series(LineSeries::new(
            target.iter().map(|p| (p[0], p[1])),
            BLACK.stroke_width(2),
        ))
        .map_err(|e| err(path, e))?
        .label("target")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    for (i, (name, pts)) in robots.iter().enumerate() {
        let c = color(i);
        let clamp = |p: &[f64; 2]| {
            (
                p[0].clamp(cx - side, cx + side),
                p[1].clamp(cy - side, cy + side),
            )
        };
        chart
            .draw_series(LineSeries::new(
                pts.iter()
                    .filter(|p| p[0].is_finite() && p[1].is_finite())
                    .map(clamp),
                c.stroke_width(1),
            ))
            .map_err(|e| err(path, e))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart
            .draw_series(
                pts.iter()
                    .filter(|p| p[0].is_finite() && p[1].is_finite())
                    .map(|p| Circle::new(clamp(p), 2, c.filled())),
            )
            .map_err(|e| err(path, e))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(path, e))?;
    root.present().map_err(|e| err(path, e))
}

/// Series of positive values against an integer abscissa, on a log scale (Fig. 4, the sweep).
pub fn series_svg(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    xs: &[f64],
    series: &[(String, Vec<Option<f64>>)],
) -> Result<(), PlotError> {
    let root = SVGBackend::new(path, (860, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let values = series
        .iter()
        .flat_map(|(_, v)| v.iter().flatten())
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0);
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let (lo, hi) = if lo <= hi {
        (lo * 0.8, hi * 1.25)
    } else {
        (0.1, 10.0)
    };
    let lo = lo.max(hi * 1e-5);
    let x0 = xs.first().copied().unwrap_or(0.0);
    let x1 = xs.last().copied().unwrap_or(1.0).max(x0 + 1.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (lo..hi).log_scale())
        .map_err(|e| err(path, e))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .draw()
        .map_err(|e| err(path, e))?;
    for (i, (name, ys)) in series.iter().enumerate() {
        let c = color(i);
        let pts: Vec<(f64, f64)> = xs
            .iter()
            .zip(ys)
            .filter_map(|(&x, y)| {
                y.filter(|v| v.is_finite() && *v > 0.0)
                    .map(|v| (x, v.clamp(lo, hi)))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(|e| err(path, e))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        if xs.len() <= 20 {
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                .map_err(|e| err(path, e))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(path, e))?;
    root.present().map_err(|e| err(path, e))
}
