//! Experiment grids for agtrl and the statistics to read them.
//!
//! [`study`] reads a study file (experiments × seeds × evaluation conditions) and plans its
//! runs with their states and shards; [`runner`] trains and evaluates what a shard misses
//! through a command callback (the `agtrl` binary's `train` / `eval`); [`report`] turns
//! finished run folders into tables and [`figures`]. [`stats`] holds the paired tests behind
//! `agtrl stats` (t-test, exact Wilcoxon, Friedman, Nemenyi, t-intervals, IQM with a
//! bootstrap interval, probability of improvement), checked against scipy and
//! scikit-posthocs on committed fixtures. The crate has no burn dependency: the trainer
//! (`agtrl-train`) calls into it.
//!
//! ```
//! use agtrl_study::stats::{iqm, wilcoxon};
//!
//! // scipy.stats.trim_mean([1, 2, 3, 4, 100], 0.25): one value cut from each end.
//! assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0, 100.0]), 3.0);
//! // Differences 1..=5, all positive: R+ = 15, R− = 0, exact p = 2/32.
//! let w = wilcoxon(&[1.0, 2.0, 3.0, 4.0, 5.0]);
//! assert_eq!((w.w, w.p), (0.0, Some(0.0625)));
//! ```
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod figures;
pub mod report;
pub mod runner;
pub mod stats;
pub mod study;
