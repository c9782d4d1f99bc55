//! `agtrl_study::stats` against scipy / scikit-posthocs: the expected values in
//! `tests/fixtures/stats/expected/` come from `tests/fixtures/stats/gen_stats.py`.
//! Tolerances: 1e-9 for statistics (means, t, W, d, χ², intervals, IQM, mean ranks,
//! probability of improvement, critical difference), 1e-6 for p values.

use std::path::{Path, PathBuf};

use agtrl_study::stats::{
    BOOTSTRAP_RESAMPLES, Input, Report, SplitMix64, StatsError, analyse, analyse_json, iqm_interval,
};
use serde_json::Value;

const STAT: f64 = 1e-9;
const P: f64 = 1e-6;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/stats")
}

fn cases() -> Vec<(String, Input, Value)> {
    let mut names: Vec<_> = std::fs::read_dir(fixtures().join("inputs"))
        .expect("inputs")
        .map(|e| e.expect("entry").file_name().into_string().expect("utf-8"))
        .collect();
    names.sort();
    assert!(names.len() >= 6, "{names:?}");
    names
        .into_iter()
        .map(|n| {
            let input = std::fs::read_to_string(fixtures().join("inputs").join(&n)).expect("read");
            let exp = std::fs::read_to_string(fixtures().join("expected").join(&n)).expect("read");
            (
                n,
                serde_json::from_str(&input).expect("input"),
                serde_json::from_str(&exp).expect("expected"),
            )
        })
        .collect()
}

fn close(case: &str, what: &str, ours: Option<f64>, theirs: &Value, tol: f64) {
    match (ours, theirs.as_f64()) {
        (None, None) => assert!(theirs.is_null(), "{case} {what}: {theirs}"),
        (Some(a), Some(b)) => assert!(
            (a - b).abs() <= tol * b.abs().max(1.0),
            "{case} {what}: ours {a:e}, scipy {b:e}"
        ),
        (a, _) => panic!("{case} {what}: ours {a:?}, scipy {theirs}"),
    }
}

fn report(input: &Input) -> Report {
    analyse(input).expect("valid input")
}

#[test]
fn pairwise_tests_match_scipy() {
    for (case, input, exp) in cases() {
        let r = report(&input);
        let exp_pw = exp["pairwise"].as_array().expect("pairwise");
        assert_eq!(r.pairwise.len(), exp_pw.len(), "{case}");
        for (ours, theirs) in r.pairwise.iter().zip(exp_pw) {
            let w = format!("{} vs {}", ours.a, ours.b);
            assert_eq!(ours.a, theirs["a"].as_str().expect("a"), "{case}");
            assert_eq!(ours.b, theirs["b"].as_str().expect("b"), "{case}");
            close(&case, &w, Some(ours.mean_a), &theirs["mean_a"], STAT);
            close(&case, &w, Some(ours.mean_b), &theirs["mean_b"], STAT);
            close(&case, &format!("{w} t"), ours.t, &theirs["t"], STAT);
            close(&case, &format!("{w} p_t"), ours.p_t, &theirs["p_t"], P);
            close(&case, &format!("{w} W"), Some(ours.w), &theirs["w"], STAT);
            close(
                &case,
                &format!("{w} p_w"),
                ours.p_wilcoxon,
                &theirs["p_wilcoxon"],
                P,
            );
            assert_eq!(
                ours.n_nonzero as u64,
                theirs["n_nonzero"].as_u64().expect("n"),
                "{case}"
            );
            close(
                &case,
                &format!("{w} d"),
                ours.cohens_d,
                &theirs["cohens_d"],
                STAT,
            );
        }
    }
}

#[test]
fn friedman_nemenyi_and_intervals_match_scipy() {
    for (case, input, exp) in cases() {
        let r = report(&input);
        match &r.friedman {
            None => assert!(exp["friedman"].is_null(), "{case}"),
            Some(f) => {
                close(&case, "chi2", Some(f.chi2), &exp["friedman"]["chi2"], STAT);
                assert_eq!(f.df as u64, exp["friedman"]["df"].as_u64().expect("df"));
                close(&case, "friedman p", Some(f.p), &exp["friedman"]["p"], P);
            }
        }
        close(&case, "cd", Some(r.nemenyi.cd), &exp["nemenyi"]["cd"], STAT);
        for (a, row) in &r.nemenyi.p {
            for (b, p) in row {
                close(
                    &case,
                    &format!("nemenyi {a}/{b}"),
                    Some(*p),
                    &exp["nemenyi"]["p"][a][b],
                    P,
                );
            }
            let mr = r.nemenyi.mean_ranks[a];
            close(
                &case,
                &format!("rank {a}"),
                Some(mr),
                &exp["nemenyi"]["mean_ranks"][a],
                STAT,
            );
        }
        for (m, ci) in &r.ci95 {
            let e = &exp["ci95"][m];
            close(&case, &format!("{m} mean"), Some(ci.mean), &e["mean"], STAT);
            close(&case, &format!("{m} lo"), Some(ci.lo), &e["lo"], STAT);
            close(&case, &format!("{m} hi"), Some(ci.hi), &e["hi"], STAT);
        }
        for (m, q) in &r.iqm {
            close(
                &case,
                &format!("{m} iqm"),
                Some(q.iqm),
                &exp["iqm"][m],
                STAT,
            );
        }
        assert_eq!(
            r.prob_improvement.len(),
            exp["prob_improvement"].as_object().expect("pi").len()
        );
        for (m, p) in &r.prob_improvement {
            close(
                &case,
                &format!("{m} P(improve)"),
                Some(*p),
                &exp["prob_improvement"][m],
                STAT,
            );
        }
    }
}

#[test]
fn five_seed_reports_say_the_wilcoxon_floor() {
    let (_, input, _) = cases()
        .into_iter()
        .find(|(n, _, _)| n == "five_seeds_three_methods.json")
        .expect("case");
    let r = report(&input);
    assert!(
        r.notes.iter().any(|n| n.contains("0.0625")),
        "{:?}",
        r.notes
    );
    // Every difference agtrl − mean-gnn is positive: the floor itself.
    let p = &r.pairwise[0];
    assert_eq!(
        (p.p_wilcoxon, p.p_wilcoxon_min),
        (Some(0.0625), Some(0.0625))
    );
}

#[test]
fn bootstrap_interval_contains_the_iqm_is_deterministic_and_narrows_with_seeds() {
    for (case, input, _) in cases() {
        let a = report(&input);
        let b = report(&input);
        assert_eq!(a, b, "{case}: same input, same report");
        for (m, q) in &a.iqm {
            assert!(q.lo <= q.iqm && q.iqm <= q.hi, "{case} {m}: {q:?}");
            assert!(q.lo < q.hi, "{case} {m}: {q:?}");
        }
    }
    // The same spread of values, 5 seeds vs 40 (the pattern repeated): the 40-seed
    // interval is narrower.
    let base = [1.0, 4.0, 2.5, 7.0, 3.0];
    let many: Vec<f64> = (0..8).flat_map(|_| base).collect();
    let w = |x: &[f64]| {
        let q = iqm_interval(x, BOOTSTRAP_RESAMPLES, &mut SplitMix64(7));
        q.hi - q.lo
    };
    let (w5, w40) = (w(&base), w(&many));
    assert!(w40 < 0.6 * w5, "5 seeds {w5}, 40 seeds {w40}");
    // Another generator seed changes the resamples.
    let distinct: Vec<f64> = (0..30).map(|i| (i as f64 * 1.37).sin()).collect();
    let q1 = iqm_interval(&distinct, 500, &mut SplitMix64(1));
    let q2 = iqm_interval(&distinct, 500, &mut SplitMix64(2));
    assert_ne!((q1.lo, q1.hi), (q2.lo, q2.hi));
}

#[test]
fn bad_input_is_a_typed_error() {
    let err = |s: &str| analyse_json(s).expect_err(s);
    assert!(matches!(
        err(r#"{"higher_is_better": true, "reference": "a", "scores": {"a": [1, 2]}}"#),
        StatsError::TooFewMethods(1)
    ));
    assert!(matches!(
        err(r#"{"higher_is_better": true, "reference": "a", "scores": {"a": [1, 2], "b": [1]}}"#),
        StatsError::TooFewSeeds { n: 1, .. }
    ));
    assert!(matches!(
        err(
            r#"{"higher_is_better": true, "reference": "a", "scores": {"a": [1, 2, 3], "b": [1, 2]}}"#
        ),
        StatsError::UnequalLengths {
            n: 2,
            expected: 3,
            ..
        }
    ));
    let e = err(
        r#"{"higher_is_better": true, "reference": "z", "scores": {"a": [1, 2], "b": [1, 2]}}"#,
    );
    assert!(matches!(e, StatsError::UnknownReference { .. }));
    assert!(e.to_string().contains("a, b"), "{e}");
    let mut input: Input = serde_json::from_str(
        r#"{"higher_is_better": true, "reference": "a", "scores": {"a": [1, 2], "b": [3, 4]}}"#,
    )
    .expect("input");
    input.scores.get_mut("b").expect("b")[1] = f64::NAN;
    assert!(matches!(
        analyse(&input),
        Err(StatsError::NonFinite { index: 1, .. })
    ));
    assert!(matches!(
        err(
            r#"{"higher_is_better": true, "reference": "a", "scores": {"a": [1, 2], "b": [1, 2]}, "alpha": 0.1}"#
        ),
        StatsError::Json(_)
    ));
    assert!(matches!(err("[1, 2]"), StatsError::Json(_)));
}

#[test]
fn identical_methods_give_null_tests_not_nan() {
    let r = analyse_json(
        r#"{"higher_is_better": true, "reference": "a", "scores": {"a": [1, 2, 3], "b": [1, 2, 3]}}"#,
    )
    .expect("valid");
    let p = &r.pairwise[0];
    assert_eq!(
        (p.t, p.p_t, p.cohens_d, p.p_wilcoxon),
        (None, None, None, None)
    );
    assert_eq!((p.w, p.n_nonzero), (0.0, 0));
    assert_eq!(r.prob_improvement["b"], 0.5);
    let json = serde_json::to_string(&r).expect("json");
    assert!(
        !json.contains("NaN") && json.contains(r#""t":null"#),
        "{json}"
    );
}
