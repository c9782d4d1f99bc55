//! The `metrics.csv` schema of a run folder: one row per update ([`csv_row`] writes it,
//! [`parse`] reads the columns plots and summaries use). A leaf: it knows no file names.

use serde::Serialize;

use crate::training::UpdateStats;

/// The CSV header of `metrics.csv`.
pub const CSV_HEADER: &str = "update,env_steps,agent_steps,wall_s,episodes,mean_return,success,policy_loss,value_loss,entropy,approx_kl,clip_frac,lr,t_env,t_rollout_fwd,t_train_fwd,t_backward,explained_var,ent_coef";

/// One CSV row.
pub fn csv_row(s: &UpdateStats, wall: f64) -> String {
    format!(
        "{},{},{},{:.3},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.3e},{:.4},{:.4},{:.4},{:.4},{:.4},{:.3e}",
        s.update,
        s.env_steps,
        s.agent_steps,
        wall,
        s.episodes,
        s.mean_return,
        s.success,
        s.policy_loss,
        s.value_loss,
        s.entropy,
        s.approx_kl,
        s.clip_frac,
        s.lr,
        s.t_env,
        s.t_rollout_fwd,
        s.t_train_fwd,
        s.t_backward,
        s.explained_var,
        s.ent_coef
    )
}

/// A parsed metrics row (the columns the plots and summaries use).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MetricsRow {
    /// Update index.
    pub update: u64,
    /// Environment steps.
    pub env_steps: u64,
    /// Wall seconds.
    pub wall_s: f64,
    /// Mean per-agent return.
    pub mean_return: f64,
    /// Success.
    pub success: f64,
    /// Entropy.
    pub entropy: f64,
}

/// Parses `metrics.csv` text: the header line is skipped, rows with fewer than 10 columns
/// are passed over, unparsable numbers read as NaN (0 for the counters).
pub fn parse(text: &str) -> Vec<MetricsRow> {
    let mut rows = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 10 {
            continue;
        }
        let num = |i: usize| f[i].parse::<f64>().unwrap_or(f64::NAN);
        rows.push(MetricsRow {
            update: f[0].parse().unwrap_or(0),
            env_steps: f[1].parse().unwrap_or(0),
            wall_s: num(3),
            mean_return: num(5),
            success: num(6),
            entropy: num(9),
        });
    }
    rows
}
