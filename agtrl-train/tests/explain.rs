//! `agtrl explain`: the attention weights it reports are a graph-masked softmax (rows sum
//! to 1 over the allowed keys, blocked keys get exactly 0), the fixed-weight ablations
//! report their hand-computable weights, and the figures are written; a run without rows
//! is refused.

use std::path::Path;

use agtrl_study::figures::{AttentionView, RowKind};

mod common;
use common::agtrl;

fn train(out: &Path, ablation: Option<&str>) {
    let o = out.to_str().unwrap();
    let mut args = vec![
        "train",
        "--env",
        "spread",
        "--steps",
        "100",
        "--seed",
        "3",
        "--out",
        o,
        "--n-envs",
        "2",
        "--rollout-len",
        "25",
        "--eval-episodes",
        "2",
        "--quiet",
    ];
    if let Some(a) = ablation {
        args.extend_from_slice(&["--ablation", a]);
    }
    let r = agtrl(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
}

fn explain(run: &Path, out: &Path) -> Vec<AttentionView> {
    let r = agtrl(&[
        "explain",
        "--run",
        run.to_str().unwrap(),
        "--steps",
        "0,4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let json = std::fs::read(out.join("attention.json")).unwrap();
    serde_json::from_slice(&json).unwrap()
}

/// Per view and layer, calls `check(row weights, allowed)` for every query row.
fn rows_of(views: &[AttentionView], mut check: impl FnMut(&[f32], &[bool], usize)) {
    for v in views {
        let n = v.rows();
        assert_eq!(v.allow.len(), n * n);
        for w in &v.weights {
            assert_eq!(w.len(), n * n);
            for j in 0..n {
                check(&w[j * n..(j + 1) * n], &v.allow[j * n..(j + 1) * n], j);
            }
        }
    }
}

#[test]
fn softmax_weights_are_masked_and_normalised_and_figures_are_written() {
    let run = common::tmp("explain", "full");
    let out = common::tmp("explain", "full-out");
    train(&run, None);
    let views = explain(&run, &out);
    // Spread N = 3: two steps × three agents, two layers each.
    assert_eq!(views.len(), 6);
    for v in &views {
        assert_eq!(v.weights.len(), 2);
        assert_eq!(v.kinds[0], RowKind::Me);
        assert_eq!(v.pos[0], [0.0, 0.0]);
        // Spread: every agent senses all three landmarks.
        let landmarks = v.kinds.iter().filter(|k| **k == RowKind::Entity).count();
        assert_eq!(landmarks, 3, "{v:?}");
        // Row 0 attends to every valid row.
        assert!(v.allow[..v.rows()].iter().all(|&a| a));
    }
    rows_of(&views, |w, allow, _| {
        let sum: f32 = w
            .iter()
            .zip(allow)
            .filter(|(_, a)| **a)
            .map(|(x, _)| x)
            .sum();
        assert!((sum - 1.0).abs() < 1e-5, "row sum {sum}");
        for (x, a) in w.iter().zip(allow) {
            if !a {
                assert_eq!(*x, 0.0, "blocked key got weight {x}");
            }
        }
    });
    for f in [
        "attention-agent0-step0.png",
        "attention-agent0-step4.png",
        "comm-graph-agent0.png",
    ] {
        let bytes = std::fs::read(out.join(f)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{f}");
    }
}

#[test]
fn uniform_attention_reports_one_over_the_allowed_count() {
    let run = common::tmp("explain", "uniform");
    let out = common::tmp("explain", "uniform-out");
    train(&run, Some("no-adaptive"));
    rows_of(&explain(&run, &out), |w, allow, _| {
        let count = allow.iter().filter(|&&a| a).count() as f32;
        for (x, a) in w.iter().zip(allow) {
            let want = if *a { 1.0 / count } else { 0.0 };
            assert!((x - want).abs() < 1e-6, "{x} vs {want}");
        }
    });
}

#[test]
fn mean_aggregation_reports_the_mean_over_the_other_allowed_rows() {
    let run = common::tmp("explain", "mean");
    let out = common::tmp("explain", "mean-out");
    train(&run, Some("no-transformer"));
    rows_of(&explain(&run, &out), |w, allow, j| {
        let others = allow
            .iter()
            .enumerate()
            .filter(|(k, a)| **a && *k != j)
            .count();
        for (k, (x, a)) in w.iter().zip(allow).enumerate() {
            let want = if *a && k != j && others > 0 {
                1.0 / others as f32
            } else {
                0.0
            };
            assert!((x - want).abs() < 1e-6, "row {j} key {k}: {x} vs {want}");
        }
    });
}

#[test]
fn a_run_without_rows_is_refused() {
    let run = common::tmp("explain", "mlp");
    train(&run, Some("no-graph"));
    let r = agtrl(&["explain", "--run", run.to_str().unwrap()]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("no rows to attend over"), "{err}");
}
