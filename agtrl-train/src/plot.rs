//! Learning curves (plotters PNG): mean per-agent return and the success metric against
//! environment steps, from a run folder's `metrics.csv`. Text is drawn with the font
//! bundled in agtrl-study ([`agtrl_study::figures::FONT`]).

use std::path::Path;

use plotters::prelude::*;

use crate::metrics::MetricsRow;

/// Moving average over `w` points (NaNs skipped).
fn smooth(ys: &[f64], w: usize) -> Vec<f64> {
    (0..ys.len())
        .map(|i| {
            let lo = i.saturating_sub(w.saturating_sub(1));
            let v: Vec<f64> = ys[lo..=i]
                .iter()
                .copied()
                .filter(|y| y.is_finite())
                .collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        })
        .collect()
}

/// Draws the curves of `rows` into `out`.
pub fn curves_to(rows: &[MetricsRow], out: &Path, title: &str) -> Result<(), String> {
    // Text uses the font bundled in agtrl-study, never a system font.
    agtrl_study::figures::register_font()?;
    let root = BitMapBackend::new(out, (1000, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((1, 2));
    let xs: Vec<f64> = rows.iter().map(|r| r.env_steps as f64).collect();
    let x_max = xs.last().copied().unwrap_or(1.0).max(1.0);
    let series = [
        (
            "mean per-agent return",
            rows.iter().map(|r| r.mean_return).collect::<Vec<_>>(),
        ),
        (
            "success (POL / capture / win)",
            rows.iter().map(|r| r.success).collect::<Vec<_>>(),
        ),
    ];
    for (panel, (name, ys)) in panels.iter().zip(series.iter()) {
        let sm = smooth(ys, 5);
        let finite: Vec<f64> = ys.iter().copied().filter(|y| y.is_finite()).collect();
        let (mut lo, mut hi) = finite
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
                (a.min(y), b.max(y))
            });
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-6 {
            hi = lo + 1.0;
        }
        let pad = (hi - lo) * 0.05;
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{title}: {name}"), ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc(*name)
            .draw()
            .map_err(|e| e.to_string())?;
        let raw: Vec<(f64, f64)> = xs
            .iter()
            .zip(ys)
            .filter(|(_, y)| y.is_finite())
            .map(|(x, y)| (*x, *y))
            .collect();
        chart
            .draw_series(LineSeries::new(raw, BLUE.mix(0.3)))
            .map_err(|e| e.to_string())?;
        let s: Vec<(f64, f64)> = xs
            .iter()
            .zip(&sm)
            .filter(|(_, y)| y.is_finite())
            .map(|(x, y)| (*x, *y))
            .collect();
        chart
            .draw_series(LineSeries::new(s, &BLUE))
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())?;
    Ok(())
}
