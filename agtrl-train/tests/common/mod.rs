//! Helpers shared by the `agtrl` binary's end-to-end tests (`tests/cli.rs`, `tag_cli.rs`,
//! `smac_eval.rs`, `vd_learner.rs`, `vd_algos.rs`): run the binary, make a fresh per-process
//! temp path, read a run's metrics without its timings.
#![allow(dead_code)] // each test crate uses its own subset

use std::path::PathBuf;
use std::process::{Command, Output};

/// Runs the `agtrl` binary with `args`.
pub fn agtrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_agtrl"))
        .args(args)
        .output()
        .expect("runs")
}

/// A path `agtrl-<suite>-<pid>-<name>` in the temp dir, removed first if a previous run left it.
pub fn tmp(suite: &str, name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("agtrl-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    p
}

/// A run's `metrics.csv` rows without the wall-clock columns (`wall_s`, `t_*`): what must
/// repeat exactly between two runs of the same seed.
pub fn metrics_without_time(dir: &std::path::Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| header[i] != "wall_s" && !header[i].starts_with("t_"))
        .collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| f[i]).collect::<Vec<_>>().join(",")
        })
        .collect()
}
