//! PNG figures (plotters, bitmap backend) with a bundled font.
//!
//! Text is drawn with Liberation Sans Regular (SIL Open Font License 1.1,
//! `fonts/LICENSE-LiberationSans.txt`), compiled into the binary and registered with
//! plotters' `ab_glyph` text renderer as `sans-serif`: no system font is looked up, so a
//! figure's bytes depend only on its data.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::report::{CurveMean, Summaries, mean_curve, per_seed};
use crate::stats::percentile;

/// The bundled font (Liberation Sans Regular, OFL 1.1).
pub const FONT: &[u8] = include_bytes!("../fonts/LiberationSans-Regular.ttf");

/// Registers the bundled font as plotters' `sans-serif` (once per process). Every plotters
/// drawing with text in agtrl calls this first.
pub fn register_font() -> Result<(), String> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .map_err(|_| "the bundled font is not a valid TrueType file".to_string())
    })
    .clone()
}

/// Line colours, in experiment order (cycled).
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn e(x: impl std::fmt::Display) -> String {
    x.to_string()
}

fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let (lo, hi) = if hi - lo < 1e-9 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    };
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// `curves-<env>.png`: every experiment of `env`, mean ± std over seeds of the logged
/// mean per-agent return against environment steps.
pub fn learning_curves(s: &Summaries, env: &str, out: &Path) -> Result<(), String> {
    register_font()?;
    let curves: Vec<(usize, &str, Vec<CurveMean>)> = s
        .experiments
        .iter()
        .enumerate()
        .filter(|(_, x)| x.env == env)
        .map(|(i, x)| (i, x.name.as_str(), mean_curve(s, &x.name)))
        .filter(|(_, _, c)| !c.is_empty())
        .collect();
    let x_max = curves
        .iter()
        .flat_map(|(_, _, c)| c.iter().map(|p| p.0))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let (lo, hi) = curves
        .iter()
        .flat_map(|(_, _, c)| c.iter().flat_map(|p| [p.1 - p.2, p.1 + p.2]))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
    let (lo, hi) = padded(lo, hi);
    let root = BitMapBackend::new(out, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: {env}, mean ± std over seeds", s.study),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, lo..hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc("mean per-agent return (training episodes)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(e)?;
    for (i, name, c) in &curves {
        let col = PALETTE[i % PALETTE.len()];
        let mut band: Vec<(f64, f64)> = c.iter().map(|p| (p.0 as f64, p.1 + p.2)).collect();
        band.extend(c.iter().rev().map(|p| (p.0 as f64, p.1 - p.2)));
        chart
            .draw_series(std::iter::once(Polygon::new(band, col.mix(0.2).filled())))
            .map_err(e)?;
        chart
            .draw_series(LineSeries::new(
                c.iter().map(|p| (p.0 as f64, p.1)),
                col.stroke_width(2),
            ))
            .map_err(e)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)
}

/// `box-<condition>.png`: per experiment, the per-seed mean returns under `condition`
/// (box 25–75 % with linear interpolation, line at the median, whiskers at the extremes,
/// one dot per seed). Experiments without this evaluation are left out.
pub fn box_plot(s: &Summaries, condition: &str, out: &Path) -> Result<(), String> {
    register_font()?;
    let groups: Vec<(usize, &str, Vec<f64>)> = s
        .experiments
        .iter()
        .enumerate()
        .map(|(i, x)| (i, x.name.as_str(), per_seed(s, &x.name, condition)))
        .filter(|(_, _, v)| !v.is_empty())
        .collect();
    let (lo, hi) = groups
        .iter()
        .flat_map(|(_, _, v)| v.iter().copied())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
    let (lo, hi) = padded(lo, hi);
    // Room below the data for the experiment names.
    let label_y = lo - 0.08 * (hi - lo);
    let y_lo = lo - 0.14 * (hi - lo);
    let k = groups.len().max(1) as f64;
    let root = BitMapBackend::new(out, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: {condition}, per-seed mean return", s.study),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(10)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..(k - 0.5), y_lo..hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_desc("mean per-agent return (evaluation)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(e)?;
    for (pos, (i, name, v)) in groups.iter().enumerate() {
        let col = PALETTE[i % PALETTE.len()];
        let x = pos as f64;
        let mut sorted = v.clone();
        sorted.sort_by(f64::total_cmp);
        let q = |p| percentile(&sorted, p);
        let (q1, med, q3) = (q(0.25), q(0.5), q(0.75));
        let (min, max) = (sorted[0], sorted[sorted.len() - 1]);
        let w = 0.3;
        chart
            .draw_series([
                Rectangle::new([(x - w, q1), (x + w, q3)], col.mix(0.3).filled()),
                Rectangle::new([(x - w, q1), (x + w, q3)], col.stroke_width(2)),
            ])
            .map_err(e)?;
        chart
            .draw_series([
                PathElement::new(vec![(x - w, med), (x + w, med)], BLACK.stroke_width(2)),
                PathElement::new(vec![(x, q3), (x, max)], col.stroke_width(1)),
                PathElement::new(vec![(x, q1), (x, min)], col.stroke_width(1)),
                PathElement::new(
                    vec![(x - w / 2.0, max), (x + w / 2.0, max)],
                    col.stroke_width(1),
                ),
                PathElement::new(
                    vec![(x - w / 2.0, min), (x + w / 2.0, min)],
                    col.stroke_width(1),
                ),
            ])
            .map_err(e)?;
        chart
            .draw_series(v.iter().map(|y| Circle::new((x, *y), 3, BLACK.filled())))
            .map_err(e)?;
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{name} (n={})", v.len()),
                (x - w, label_y),
                ("sans-serif", 14).into_font(),
            )))
            .map_err(e)?;
    }
    root.present().map_err(e)
}
