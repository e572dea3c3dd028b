//! PNG plots with plotters: training curves (mean episode return, mean episode
//! length and success rate against environment steps). Text is drawn with the
//! system's DejaVu Sans, registered once.

use anyhow::{anyhow, Context};
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// Where Debian's fonts-dejavu-core puts its sans-serif face.
const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

fn register_font() -> anyhow::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let bytes =
            std::fs::read(FONT).map_err(|e| format!("unable to read the font {FONT} since {e}"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("unable to use the font {FONT}"))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// One line plot of `points` (x, y) to `path`; NaN points are skipped.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    points: &[(f64, f64)],
) -> anyhow::Result<()> {
    register_font()?;
    let pts: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let (x0, x1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.0), b.max(p.0))
        });
    let (y0, y1) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let (x0, x1) = if pts.is_empty() {
        (0.0, 1.0)
    } else {
        (x0, x1.max(x0 + 1.0))
    };
    let (y0, y1) = if pts.is_empty() {
        (0.0, 1.0)
    } else {
        (y0, y1.max(y0 + 1e-6))
    };
    let pad = (y1 - y0) * 0.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(LineSeries::new(pts, &BLUE))
        .map_err(|e| anyhow!("{e}"))?;
    root.present()
        .with_context(|| format!("unable to write {}", path.display()))?;
    Ok(())
}

/// The three training curves from the metrics of a run into `dir`.
pub fn training_curves(dir: &Path, history: &[crate::train::UpdateRecord]) -> anyhow::Result<()> {
    let series = |f: fn(&crate::train::UpdateRecord) -> f64| -> Vec<(f64, f64)> {
        history.iter().map(|r| (r.env_steps as f64, f(r))).collect()
    };
    line_plot(
        &dir.join("mean_return.png"),
        "Mean episode return (last 100)",
        "env steps",
        "return",
        &series(|r| r.mean_return),
    )?;
    line_plot(
        &dir.join("mean_length.png"),
        "Mean episode length (last 100)",
        "env steps",
        "steps",
        &series(|r| r.mean_length),
    )?;
    line_plot(
        &dir.join("success_rate.png"),
        "Success rate (last 100)",
        "env steps",
        "success",
        &series(|r| r.success_rate),
    )?;
    Ok(())
}
