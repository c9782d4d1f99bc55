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

/// What a row of an agent's observation holds, for labels and colours.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RowKind {
    /// Row 0: the observing agent.
    Me,
    /// A teammate reached by the communication graph.
    Teammate,
    /// Another sensed entity (an enemy, a landmark, an obstacle or prey).
    Entity,
}

/// One agent's view at one step, as the attention figures draw it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AttentionView {
    /// The episode step.
    pub step: usize,
    /// The observing agent.
    pub agent: usize,
    /// The kind of each valid row (row 0 first).
    pub kinds: Vec<RowKind>,
    /// Each valid row's position relative to the observer, in the environment's row
    /// units (row 0 at the origin).
    pub pos: Vec<[f32; 2]>,
    /// Row-major `[n, n]`: may query row j attend to key row k.
    pub allow: Vec<bool>,
    /// Per layer, row-major `[n, n]` weights averaged over heads.
    pub weights: Vec<Vec<f32>>,
}

impl AttentionView {
    /// Valid rows.
    pub fn rows(&self) -> usize {
        self.kinds.len()
    }

    /// Labels: `me`, `ally 1`, `ally 2`, …, `enemy 1`, … (`entity_name` names the
    /// entities: "enemy", "landmark", …).
    pub fn labels(&self, entity_name: &str) -> Vec<String> {
        let (mut t, mut e) = (0, 0);
        self.kinds
            .iter()
            .map(|k| match k {
                RowKind::Me => "me".to_string(),
                RowKind::Teammate => {
                    t += 1;
                    format!("ally {t}")
                }
                RowKind::Entity => {
                    e += 1;
                    format!("{entity_name} {e}")
                }
            })
            .collect()
    }
}

const KIND_COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];

fn kind_colour(k: RowKind) -> RGBColor {
    KIND_COLOURS[match k {
        RowKind::Me => 0,
        RowKind::Teammate => 1,
        RowKind::Entity => 2,
    }]
}

/// The paper's Fig. 7: layer `layer`'s head-averaged attention of one agent's rows as a
/// heatmap, query (source) rows down, key (target) columns across, blocked pairs hatched
/// grey, each allowed cell printed with its weight.
pub fn attention_heatmap(
    v: &AttentionView,
    layer: usize,
    entity_name: &str,
    title: &str,
    out: &Path,
) -> Result<(), String> {
    register_font()?;
    let w = v
        .weights
        .get(layer)
        .ok_or_else(|| format!("layer {layer} of {}", v.weights.len()))?;
    let n = v.rows();
    let labels = v.labels(entity_name);
    let cell = 56i32;
    let (left, top) = (90i32, 70i32);
    let size = (
        (left + cell * n as i32 + 20) as u32,
        (top + cell * n as i32 + 20) as u32,
    );
    let root = BitMapBackend::new(out, size).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let font = ("sans-serif", 14).into_font();
    root.draw_text(
        title,
        &("sans-serif", 18).into_font().color(&BLACK),
        (10, 8),
    )
    .map_err(e)?;
    root.draw_text(
        "rows: query (source), columns: key (target)",
        &font.color(&BLACK),
        (10, 32),
    )
    .map_err(e)?;
    for j in 0..n {
        let y = top + cell * j as i32;
        root.draw_text(
            &labels[j],
            &font.color(&kind_colour(v.kinds[j])),
            (8, y + cell / 2 - 7),
        )
        .map_err(e)?;
        for k in 0..n {
            let x = left + cell * k as i32;
            let rect = [(x, y), (x + cell - 2, y + cell - 2)];
            if !v.allow[j * n + k] {
                root.draw(&Rectangle::new(rect, RGBColor(225, 225, 225).filled()))
                    .map_err(e)?;
                continue;
            }
            let a = w[j * n + k].clamp(0.0, 1.0);
            // White → dark blue.
            let c = |lo: f32, hi: f32| (lo + (hi - lo) * a).round() as u8;
            let fill = RGBColor(c(255.0, 8.0), c(255.0, 48.0), c(255.0, 107.0));
            root.draw(&Rectangle::new(rect, fill.filled())).map_err(e)?;
            let ink = if a > 0.5 { WHITE } else { BLACK };
            root.draw_text(
                &format!("{a:.2}"),
                &("sans-serif", 13).into_font().color(&ink),
                (x + 12, y + cell / 2 - 7),
            )
            .map_err(e)?;
        }
    }
    for (k, (label, kind)) in labels.iter().zip(&v.kinds).enumerate() {
        let x = left + cell * k as i32;
        root.draw_text(
            label,
            &("sans-serif", 12).into_font().color(&kind_colour(*kind)),
            (x + 2, top - 16),
        )
        .map_err(e)?;
    }
    root.present().map_err(e)
}

/// The paper's Fig. 8: one agent's communication graph at several steps, side by side,
/// drawn over its rows' positions (relative to the agent): an edge for every allowed
/// query → key pair between different rows, its width and darkness the layer's
/// head-averaged weight.
pub fn comm_graph(
    views: &[AttentionView],
    layer: usize,
    title: &str,
    out: &Path,
) -> Result<(), String> {
    register_font()?;
    if views.is_empty() {
        return Err("no steps to draw".into());
    }
    let (root, panels) = titled_row(out, 420, views.len(), title)?;
    for (area, v) in panels.iter().zip(views) {
        let w = v
            .weights
            .get(layer)
            .ok_or_else(|| format!("layer {layer} of {}", v.weights.len()))?;
        let n = v.rows();
        let r = v
            .pos
            .iter()
            .flat_map(|p| [p[0].abs(), p[1].abs()])
            .fold(0.0f32, f32::max)
            .max(1e-3) as f64
            * 1.15;
        let mut chart = ChartBuilder::on(area)
            .caption(format!("step {}", v.step), ("sans-serif", 16))
            .margin(10)
            .build_cartesian_2d(-r..r, -r..r)
            .map_err(e)?;
        let p = |i: usize| (v.pos[i][0] as f64, v.pos[i][1] as f64);
        for j in 0..n {
            for k in 0..n {
                if j == k || !v.allow[j * n + k] {
                    continue;
                }
                let a = w[j * n + k].clamp(0.0, 1.0) as f64;
                if a < 0.01 {
                    continue;
                }
                let style = RGBColor(60, 60, 60)
                    .mix(0.25 + 0.75 * a)
                    .stroke_width((1.0 + 7.0 * a).round() as u32);
                chart
                    .draw_series([PathElement::new(vec![p(j), p(k)], style)])
                    .map_err(e)?;
            }
        }
        for i in 0..n {
            let size = if v.kinds[i] == RowKind::Me { 9 } else { 7 };
            chart
                .draw_series([Circle::new(p(i), size, kind_colour(v.kinds[i]).filled())])
                .map_err(e)?;
        }
    }
    root.present().map_err(e)
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// A white figure of `n` square panels of `side` pixels in a row under a one-line title:
/// the whole area (to `present`) and the panels.
fn titled_row<'a>(
    out: &'a Path,
    side: u32,
    n: usize,
    title: &str,
) -> Result<(Area<'a>, Vec<Area<'a>>), String> {
    let root = BitMapBackend::new(out, (side * n as u32, side + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    root.draw_text(
        title,
        &("sans-serif", 18).into_font().color(&BLACK),
        (10, 8),
    )
    .map_err(e)?;
    let panels = root.margin(36, 0, 0, 0).split_evenly((1, n));
    Ok((root, panels))
}

/// One panel of [`trajectories`]: one policy's episode.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryPanel {
    /// The panel's caption (method, return).
    pub title: String,
    /// Each controlled agent's positions, one per step (step 0 first).
    pub agents: Vec<Vec<[f32; 2]>>,
    /// Every other body's positions per step and its kind (`landmark`, `prey`, ...).
    pub others: Vec<(Vec<[f32; 2]>, String)>,
}

/// The paper's Fig. 9: each panel one policy's episode, every agent's path as a line in
/// its own colour from a hollow start marker to a filled end marker, the other bodies as
/// grey squares at their last position (moving ones, such as Tag's prey, with a dashed
/// path). Every panel has the same axes, so the episodes compare directly.
pub fn trajectories(panels: &[TrajectoryPanel], title: &str, out: &Path) -> Result<(), String> {
    register_font()?;
    if panels.is_empty() {
        return Err("no episode to draw".into());
    }
    let all = panels.iter().flat_map(|p| {
        p.agents
            .iter()
            .flatten()
            .chain(p.others.iter().flat_map(|(path, _)| path))
    });
    let r = all
        .flat_map(|p| [p[0].abs(), p[1].abs()])
        .fold(0.0f32, f32::max)
        .max(1e-3) as f64
        * 1.1;
    let (root, areas) = titled_row(out, 460, panels.len(), title)?;
    for (area, panel) in areas.iter().zip(panels) {
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(24)
            .y_label_area_size(32)
            .build_cartesian_2d(-r..r, -r..r)
            .map_err(e)?;
        chart.configure_mesh().disable_mesh().draw().map_err(e)?;
        let xy = |p: &[f32; 2]| (p[0] as f64, p[1] as f64);
        let grey = RGBColor(110, 110, 110);
        for (path, _) in &panel.others {
            let moved = path
                .windows(2)
                .any(|w| (w[0][0] - w[1][0]).abs() + (w[0][1] - w[1][1]).abs() > 1e-6);
            if moved {
                chart
                    .draw_series(DashedLineSeries::new(
                        path.iter().map(xy),
                        4,
                        3,
                        grey.mix(0.7).stroke_width(1),
                    ))
                    .map_err(e)?;
            }
            if let Some(last) = path.last() {
                let (x, y) = xy(last);
                let d = r * 0.025;
                chart
                    .draw_series([Rectangle::new(
                        [(x - d, y - d), (x + d, y + d)],
                        grey.filled(),
                    )])
                    .map_err(e)?;
            }
        }
        for (k, path) in panel.agents.iter().enumerate() {
            let c = PALETTE[k % PALETTE.len()];
            chart
                .draw_series([PathElement::new(
                    path.iter().map(xy).collect::<Vec<_>>(),
                    c.stroke_width(2),
                )])
                .map_err(e)?;
            if let (Some(a), Some(b)) = (path.first(), path.last()) {
                chart
                    .draw_series([
                        Circle::new(xy(a), 6, c.stroke_width(2)),
                        Circle::new(xy(b), 6, c.filled()),
                    ])
                    .map_err(e)?;
            }
        }
    }
    root.present().map_err(e)
}
