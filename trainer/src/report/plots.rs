//! The report's SVG plots (plotters): a day of every solver, and learning curves.

use anyhow::Result;
use bess_core::solver::DayTrace;
use plotters::prelude::*;
use std::path::Path;

const COLORS: [RGBColor; 7] = [
    RGBColor(27, 158, 119),
    RGBColor(117, 112, 179),
    RGBColor(217, 95, 2),
    RGBColor(107, 107, 107),
    RGBColor(31, 120, 180),
    RGBColor(231, 41, 138),
    RGBColor(166, 118, 29),
];

type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// One coloured line per named curve, with a legend.
fn draw_lines<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    curves: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    for (k, (name, points)) in curves.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        chart
            .draw_series(LineSeries::new(points.clone(), color.stroke_width(2)))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// One panel of the day plot: its title, the series it draws from a trace, its y range.
type Panel = (&'static str, fn(&DayTrace) -> Vec<f64>, (f64, f64));

pub fn plot_day(path: &Path, title: &str, traces: &[DayTrace]) -> Result<()> {
    let root = SVGBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((3, 1));
    let hours = |n: usize| (0..=n).map(move |t| t as f64 * 24.0 / n as f64);
    let series: [Panel; 3] = [
        (
            "grid power p_g (kW)",
            |t| t.intervals.iter().map(|i| i.safety.grid_kw).collect(),
            (0.0, 5200.0),
        ),
        (
            "battery power p_b (kW, discharge > 0)",
            |t| t.intervals.iter().map(|i| i.safety.battery_kw).collect(),
            (-1100.0, 1100.0),
        ),
        (
            "state of charge",
            |t| t.soc_path()[1..].to_vec(),
            (0.0, 1.0),
        ),
    ];
    for (panel, (label, values, range)) in panels.iter().zip(series) {
        let caption = if label.starts_with("grid") {
            format!("{title}: {label}")
        } else {
            label.to_string()
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..24.0, range.0..range.1)?;
        chart.configure_mesh().x_desc("hour (NEM time)").draw()?;
        // Step lines: each value holds over its interval.
        let curves: Vec<(String, Vec<(f64, f64)>)> = traces
            .iter()
            .map(|trace| {
                let v = values(trace);
                let points: Vec<(f64, f64)> = hours(v.len())
                    .zip(v.iter().chain(v.last()).copied())
                    .collect();
                let stepped = points
                    .windows(2)
                    .flat_map(|w| [w[0], (w[1].0, w[0].1)])
                    .collect();
                (trace.solver.to_string(), stepped)
            })
            .collect();
        draw_lines(&mut chart, &curves)?;
    }
    root.present()?;
    Ok(())
}

pub fn plot_learning(
    path: &Path,
    title: &str,
    curves: &[(String, Vec<(f64, f64)>)],
    y_label: &str,
) -> Result<()> {
    plot_lines(path, title, curves, "environment steps", y_label)
}

/// One line per named curve against `x_label`, with a legend.
pub fn plot_lines(
    path: &Path,
    title: &str,
    curves: &[(String, Vec<(f64, f64)>)],
    x_label: &str,
    y_label: &str,
) -> Result<()> {
    plot_bands(path, title, curves, &[], x_label, y_label)
}

/// `x, lo, hi`: a shaded range around a curve (the seeds' best and worst).
pub type Band = Vec<(f64, f64, f64)>;

/// As `plot_lines`, each curve `k` over the shaded range `bands[k]` in its colour, when given.
pub fn plot_bands(
    path: &Path,
    title: &str,
    curves: &[(String, Vec<(f64, f64)>)],
    bands: &[Band],
    x_label: &str,
    y_label: &str,
) -> Result<()> {
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let points = curves.iter().flat_map(|(_, c)| c.iter().copied());
    let band_points = bands
        .iter()
        .flatten()
        .flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)]);
    let all: Vec<(f64, f64)> = points.chain(band_points).collect();
    let x_max = all.iter().map(|p| p.0).fold(1.0, f64::max);
    let (y_lo, y_hi) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let pad = (y_hi - y_lo).abs().max(1e-6) * 0.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, (y_lo - pad)..(y_hi + pad))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()?;
    for (k, band) in bands.iter().enumerate() {
        let outline: Vec<(f64, f64)> = band
            .iter()
            .map(|&(x, _, hi)| (x, hi))
            .chain(band.iter().rev().map(|&(x, lo, _)| (x, lo)))
            .collect();
        let fill = COLORS[k % COLORS.len()].mix(0.15).filled();
        chart.draw_series(std::iter::once(Polygon::new(outline, fill)))?;
    }
    draw_lines(&mut chart, curves)?;
    root.present()?;
    Ok(())
}
