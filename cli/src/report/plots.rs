//! The PNG plots of a run (plotters): cost, clearance and tracking, latency histograms, the TCP path.

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::analysis::Series;

/// A PNG's drawing area (whole or a panel of it).
pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// A plotters error as an `anyhow` error (plotters' own errors are not `Send + Sync` for every backend).
pub(crate) fn plotting(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// Draws one PNG of `size` pixels at `path`: a white canvas, `draw`, then the file written. An error writing the
/// file names it.
pub(crate) fn png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(plotting)?;
    draw(&root)?;
    root.present()
        .map_err(plotting)
        .with_context(|| format!("drawing {}", path.display()))
}

/// The legend of `chart`'s labelled series at `at`: a translucent white box with a black border.
pub(crate) fn legend<'a, 'b: 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
    at: SeriesLabelPosition,
) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .position(at)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plotting)
}

/// Axis range of the finite values with 5 % padding ((0, 1) when there are none); shared by the plots.
pub(crate) fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The frame every plot shares: the caption, the axes over `x` and `y` with their labels, the mesh drawn.
fn chart<'a, 'b>(
    area: &'a Area<'b>,
    title: &str,
    (x, y): (Range<f64>, Range<f64>),
    xl: &str,
    yl: &str,
) -> anyhow::Result<Chart<'a, 'b>> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(x, y)
        .map_err(plotting)?;
    chart
        .configure_mesh()
        .x_desc(xl)
        .y_desc(yl)
        .draw()
        .map_err(plotting)?;
    Ok(chart)
}

/// One line plot of `data` on `area` with the shared frame; points with a non-finite value are left out, and a
/// plot without points says "no data".
pub(crate) fn line_chart(
    area: &Area<'_>,
    title: &str,
    xl: &str,
    yl: &str,
    data: &[(f64, f64)],
    color: RGBColor,
) -> anyhow::Result<()> {
    let (x0, x1) = range(data.iter().map(|p| p.0));
    let (y0, y1) = range(data.iter().map(|p| p.1));
    let mut chart = chart(area, title, (x0..x1, y0..y1), xl, yl)?;
    if data.is_empty() {
        area.draw_text("no data", &("sans-serif", 18).into(), (80, 60))
            .map_err(plotting)?;
        return Ok(());
    }
    chart
        .draw_series(LineSeries::new(
            data.iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite()),
            &color,
        ))
        .map_err(plotting)?;
    Ok(())
}

fn histogram(area: &Area<'_>, title: &str, xl: &str, values: &[f64]) -> anyhow::Result<()> {
    let (lo, hi) = range(values.iter().copied());
    let bins = 40usize;
    let w = (hi - lo) / bins as f64;
    let mut counts = vec![0u64; bins];
    for v in values.iter().filter(|v| v.is_finite()) {
        let i = (((v - lo) / w) as usize).min(bins - 1);
        counts[i] += 1;
    }
    let ymax = counts.iter().copied().max().unwrap_or(0).max(1) as f64 * 1.05;
    let mut chart = chart(area, title, (lo..hi, 0.0..ymax), xl, "count")?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &c)| {
            let x = lo + i as f64 * w;
            Rectangle::new([(x, 0.0), (x + w, c as f64)], BLUE.mix(0.6).filled())
        }))
        .map_err(plotting)?;
    Ok(())
}

/// Writes `cost.png`, `clearance_tracking.png`, `latency.png` and `tcp_path.png` into `dir`; returns their paths.
pub fn write_plots(series: &Series, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut out = Vec::new();
    let err = |p: &Path| format!("drawing {}", p.display());

    let p = dir.join("cost.png");
    png(&p, (900, 500), |root| {
        line_chart(
            root,
            "planner best cost",
            "t (s)",
            "cost",
            &series.cost,
            RED,
        )
        .with_context(|| err(&p))
    })?;
    out.push(p);

    let p = dir.join("clearance_tracking.png");
    png(&p, (900, 800), |root| {
        let (a, b) = root.split_vertically(400);
        if series.truth_clearance.is_empty() {
            line_chart(
                &a,
                "planned: minimum clearance of the best plan (no truth recorded)",
                "t (s)",
                "m",
                &series.clearance,
                GREEN,
            )
        } else {
            line_chart(
                &a,
                "mesh clearance to obstacles (truth)",
                "t (s)",
                "m",
                &series.truth_clearance,
                GREEN,
            )
        }
        .with_context(|| err(&p))?;
        line_chart(
            &b,
            "tracking error |q - planned q| (largest joint)",
            "t (s)",
            "rad",
            &series.tracking,
            BLUE,
        )
        .with_context(|| err(&p))
    })?;
    out.push(p);

    let p = dir.join("latency.png");
    png(&p, (900, 1050), |root| {
        let areas = root.split_evenly((3, 1));
        histogram(&areas[0], "servo period error", "µs", &series.period_err_us)
            .with_context(|| err(&p))?;
        histogram(&areas[1], "planner tick", "ms", &series.tick_ms).with_context(|| err(&p))?;
        histogram(
            &areas[2],
            "mocap latency (packet to frame)",
            "µs",
            &series.mocap_latency_us,
        )
        .with_context(|| err(&p))
    })?;
    out.push(p);

    if !series.tcp_xy.is_empty() {
        let p = dir.join("tcp_path.png");
        png(&p, (800, 800), |root| {
            let all = series.tcp_xy.iter().chain(series.goals_xy.iter());
            let (x0, x1) = range(all.clone().map(|p| p.0));
            let (y0, y1) = range(all.map(|p| p.1));
            // Equal axis scales.
            let half = ((x1 - x0).max(y1 - y0)) / 2.0;
            let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            let mut chart = chart(
                root,
                "TCP path (x-y, robot base frame)",
                (cx - half..cx + half, cy - half..cy + half),
                "x (m)",
                "y (m)",
            )?;
            chart
                .draw_series(LineSeries::new(series.tcp_xy.iter().copied(), &BLUE))
                .map_err(plotting)?;
            chart
                .draw_series(
                    series
                        .goals_xy
                        .iter()
                        .map(|&g| Circle::new(g, 6, GREEN.filled())),
                )
                .map_err(plotting)?;
            Ok(())
        })?;
        out.push(p);
    }
    Ok(out)
}
