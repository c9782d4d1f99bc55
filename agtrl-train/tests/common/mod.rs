//! Helpers shared by the `agtrl` binary's end-to-end tests (`tests/cli.rs`, `tag_cli.rs`,
//! `smac_eval.rs`): run the binary, make a fresh per-process temp path.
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
