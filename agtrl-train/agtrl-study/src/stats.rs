//! Paired statistics over seeds: `agtrl stats`.
//!
//! The input names a score per seed for every method (the same seed order for all) and a
//! reference method; [`analyse`] returns one [`Report`]. Methods are processed in name
//! order (the input is a JSON object, whose key order carries no meaning).
//!
//! | field | definition |
//! |---|---|
//! | `pairwise[].t`, `p_t` | paired two-sided t-test on `d = a − b` (`scipy.stats.ttest_rel`), `n − 1` degrees of freedom |
//! | `pairwise[].w`, `p_wilcoxon` | Wilcoxon signed-rank test on `d`, two-sided, **exact** (see below) |
//! | `pairwise[].cohens_d` | Cohen's d_z of the paired differences: `mean(d) / sd(d)`, `sd` with `n − 1` |
//! | `friedman` | `scipy.stats.friedmanchisquare` (mid-ranks within each seed, tie correction); `null` with fewer than 3 methods, as scipy refuses them |
//! | `nemenyi.p` | `scikit_posthocs.posthoc_nemenyi_friedman`: `q = |R̄_i − R̄_j| / sqrt(k(k+1)/(6n))`, `p = P(Q_{k,∞} > q·√2)`, diagonal 1 |
//! | `nemenyi.cd` | Demšar's critical difference at α = 0.05: `q_{0.95,k,∞}/√2 · sqrt(k(k+1)/(6n))` |
//! | `ci95` | `mean ± t_{0.975,n−1} · sd/√n` |
//! | `iqm` | `scipy.stats.trim_mean(x, 0.25)` (rliable's IQM): `floor(n/4)` values cut from each end, mean of the rest; bootstrap interval below |
//! | `prob_improvement` | rliable's probability of improvement of the reference over each other method: `P(X > Y) + ½ P(X = Y)` over all seed pairs (Mann–Whitney U / (n·m)); "better" follows `higher_is_better` |
//!
//! **Wilcoxon.** As scipy's default `wilcoxon(a, b)`: zero differences are dropped
//! (`zero_method="wilcox"`), the remaining `|d|` get mid-ranks (ties share the average rank),
//! `w = min(R+, R−)`. The p value is exact: the null distribution of `R+` over all `2^m`
//! sign assignments of the `m` non-zero differences, with the mid-ranks as they are, and
//! `p = min(1, 2·min(P(R+ ≤ r+), P(R+ ≥ r+)))`. Without ties or zeros this is scipy's
//! `method="exact"`; with them it is what scipy's default computes for up to 13 seeds (an
//! exhaustive permutation test). With more than 13 seeds *and* ties or zeros, scipy switches
//! to the normal approximation; this stays exact. With `m` non-zero differences the
//! smallest attainable p is `2 / 2^m` (0.0625 for 5 seeds): `p_wilcoxon_min` reports it.
//! All differences zero: `w = 0`, `p_wilcoxon = null`.
//!
//! **Undefined values** are `null` in the JSON: `t`, `p_t` and `cohens_d` when every
//! difference is the same (sd = 0).
//!
//! **Bootstrap.** Each method's scores are resampled with replacement ([`BOOTSTRAP_RESAMPLES`]
//! resamples, generator SplitMix64 seeded with [`BOOTSTRAP_SEED`] and advanced method by
//! method in name order), the IQM of every resample taken, and the 2.5 % and 97.5 %
//! percentiles (linear interpolation, numpy's default) form the interval. rliable's
//! stratified bootstrap resamples runs within each task; a method here has one task, so the
//! strata are the method itself.
//!
//! ```
//! use agtrl_study::stats::analyse_json;
//!
//! let input = r#"{"higher_is_better": true, "reference": "agtrl",
//!     "scores": {"agtrl": [3.0, 4.0, 5.0, 6.0, 7.0], "mlp": [1.0, 2.0, 2.5, 4.0, 4.5]}}"#;
//! let r = analyse_json(input)?;
//! let p = &r.pairwise[0];
//! assert_eq!((p.a.as_str(), p.b.as_str()), ("agtrl", "mlp"));
//! // Five positive differences: the smallest exact two-sided p with 5 seeds.
//! assert_eq!(p.p_wilcoxon, Some(0.0625));
//! // P(X > Y) + ½ P(X = Y) over the 25 pairs: (3 + 3.5 + 5 + 5 + 5) / 25.
//! assert_eq!(r.prob_improvement["mlp"], 0.86);
//! # Ok::<(), agtrl_study::stats::StatsError>(())
//! ```

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF, Normal, StudentsT};

/// Bootstrap resamples per interval.
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;
/// Seed of the bootstrap generator.
pub const BOOTSTRAP_SEED: u64 = 0x5EED_1A7E;

/// Why the input could not be analysed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StatsError {
    /// The input is not the expected JSON object.
    #[error("invalid input JSON: {0}")]
    Json(String),
    /// Fewer than two methods.
    #[error("need at least 2 methods, got {0}")]
    TooFewMethods(usize),
    /// A method has fewer than two seeds.
    #[error("method `{method}` has {n} score(s); need at least 2 seeds")]
    TooFewSeeds {
        /// The method.
        method: String,
        /// Its number of scores.
        n: usize,
    },
    /// Methods have different numbers of scores (seeds must pair up).
    #[error(
        "method `{method}` has {n} scores but `{first}` has {expected}; every method needs one score per seed, same seed order"
    )]
    UnequalLengths {
        /// The method.
        method: String,
        /// Its number of scores.
        n: usize,
        /// The first method (by name).
        first: String,
        /// Its number of scores.
        expected: usize,
    },
    /// The reference is not one of the methods.
    #[error("reference `{reference}` is not among the methods ({known})")]
    UnknownReference {
        /// The name given.
        reference: String,
        /// The methods, comma-separated.
        known: String,
    },
    /// A score is NaN or infinite.
    #[error("method `{method}`: score {index} is not finite ({value})")]
    NonFinite {
        /// The method.
        method: String,
        /// Index of the score (0-based seed position).
        index: usize,
        /// The value as written.
        value: String,
    },
}

/// The input of [`analyse`].
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Input {
    /// Whether larger scores are better (returns) or smaller (losses, steps to solve).
    pub higher_is_better: bool,
    /// Method → one score per seed, the same seed order for every method.
    pub scores: BTreeMap<String, Vec<f64>>,
    /// The method compared against every other.
    pub reference: String,
}

/// The reference against one other method.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Pairwise {
    /// The reference.
    pub a: String,
    /// The other method.
    pub b: String,
    /// Mean of `a`.
    pub mean_a: f64,
    /// Mean of `b`.
    pub mean_b: f64,
    /// Paired t statistic of `a − b` (`null` when all differences are equal).
    pub t: Option<f64>,
    /// Its two-sided p value.
    pub p_t: Option<f64>,
    /// Wilcoxon `min(R+, R−)`.
    pub w: f64,
    /// Exact two-sided Wilcoxon p (`null` when every difference is zero).
    pub p_wilcoxon: Option<f64>,
    /// The smallest exact two-sided p attainable with this many non-zero differences.
    pub p_wilcoxon_min: Option<f64>,
    /// Non-zero differences (the Wilcoxon sample size).
    pub n_nonzero: usize,
    /// Cohen's d_z: mean / sd of `a − b`.
    pub cohens_d: Option<f64>,
}

/// Friedman's test over all methods.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Friedman {
    /// The tie-corrected statistic.
    pub chi2: f64,
    /// Degrees of freedom, `k − 1`.
    pub df: usize,
    /// Its p value (χ² upper tail).
    pub p: f64,
}

/// The Nemenyi post-hoc test.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Nemenyi {
    /// Critical difference of mean ranks at α = 0.05.
    pub cd: f64,
    /// Mean rank of each method over seeds (1 = best, following `higher_is_better`).
    pub mean_ranks: BTreeMap<String, f64>,
    /// p value of every pair (symmetric, diagonal 1).
    pub p: BTreeMap<String, BTreeMap<String, f64>>,
}

/// A mean with its 95 % t-interval.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Interval {
    /// The mean.
    pub mean: f64,
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
}

/// The interquartile mean with its bootstrap interval.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Iqm {
    /// The IQM of the scores.
    pub iqm: f64,
    /// 2.5 % percentile of the bootstrap IQMs.
    pub lo: f64,
    /// 97.5 % percentile of the bootstrap IQMs.
    pub hi: f64,
}

/// How the bootstrap intervals were drawn.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BootstrapSetup {
    /// Resamples per interval.
    pub resamples: usize,
    /// Generator seed.
    pub seed: u64,
}

/// Everything [`analyse`] computes.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Report {
    /// As in the input.
    pub higher_is_better: bool,
    /// The reference method.
    pub reference: String,
    /// Seeds per method.
    pub n_seeds: usize,
    /// Reference vs each other method, in name order.
    pub pairwise: Vec<Pairwise>,
    /// `null` with fewer than 3 methods.
    pub friedman: Option<Friedman>,
    /// Nemenyi critical difference and pairwise p values.
    pub nemenyi: Nemenyi,
    /// 95 % t-interval of each method's mean.
    pub ci95: BTreeMap<String, Interval>,
    /// IQM of each method with its bootstrap interval.
    pub iqm: BTreeMap<String, Iqm>,
    /// The bootstrap's setup.
    pub bootstrap: BootstrapSetup,
    /// Probability of improvement of the reference over each other method.
    pub prob_improvement: BTreeMap<String, f64>,
    /// Reading notes (the Wilcoxon floor with this many seeds).
    pub notes: Vec<String>,
}

/// Parses the JSON input and analyses it.
pub fn analyse_json(text: &str) -> Result<Report, StatsError> {
    let input: Input = serde_json::from_str(text).map_err(|e| StatsError::Json(e.to_string()))?;
    analyse(&input)
}

fn validate(input: &Input) -> Result<usize, StatsError> {
    if input.scores.len() < 2 {
        return Err(StatsError::TooFewMethods(input.scores.len()));
    }
    if !input.scores.contains_key(&input.reference) {
        return Err(StatsError::UnknownReference {
            reference: input.reference.clone(),
            known: input.scores.keys().cloned().collect::<Vec<_>>().join(", "),
        });
    }
    let (first, v0) = input.scores.iter().next().expect("two methods");
    for (m, v) in &input.scores {
        if v.len() < 2 {
            return Err(StatsError::TooFewSeeds {
                method: m.clone(),
                n: v.len(),
            });
        }
        if v.len() != v0.len() {
            return Err(StatsError::UnequalLengths {
                method: m.clone(),
                n: v.len(),
                first: first.clone(),
                expected: v0.len(),
            });
        }
        if let Some((index, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(StatsError::NonFinite {
                method: m.clone(),
                index,
                value: x.to_string(),
            });
        }
    }
    Ok(v0.len())
}

/// Analyses validated scores (see the module docs for every definition).
pub fn analyse(input: &Input) -> Result<Report, StatsError> {
    let n = validate(input)?;
    let reference = &input.scores[&input.reference];
    let pairwise = input
        .scores
        .iter()
        .filter(|(m, _)| **m != input.reference)
        .map(|(m, b)| pairwise(&input.reference, reference, m, b))
        .collect();
    let prob_improvement = input
        .scores
        .iter()
        .filter(|(m, _)| **m != input.reference)
        .map(|(m, b)| {
            (
                m.clone(),
                prob_improvement(reference, b, input.higher_is_better),
            )
        })
        .collect();
    let ci95 = input
        .scores
        .iter()
        .map(|(m, v)| (m.clone(), t_interval(v)))
        .collect();
    let mut rng = SplitMix64(BOOTSTRAP_SEED);
    let iqm = input
        .scores
        .iter()
        .map(|(m, v)| (m.clone(), iqm_interval(v, BOOTSTRAP_RESAMPLES, &mut rng)))
        .collect();
    let methods: Vec<&Vec<f64>> = input.scores.values().collect();
    let friedman = (methods.len() >= 3).then(|| friedman(&methods));
    let nemenyi = nemenyi(input, &methods);
    let notes = vec![format!(
        "With {n} seeds the smallest exact two-sided Wilcoxon p is {} (fewer if some differences are zero).",
        wilcoxon_min_p(n)
    )];
    Ok(Report {
        higher_is_better: input.higher_is_better,
        reference: input.reference.clone(),
        n_seeds: n,
        pairwise,
        friedman,
        nemenyi,
        ci95,
        iqm,
        bootstrap: BootstrapSetup {
            resamples: BOOTSTRAP_RESAMPLES,
            seed: BOOTSTRAP_SEED,
        },
        prob_improvement,
        notes,
    })
}

/// The smallest exact two-sided Wilcoxon p with `m` non-zero differences, `2 / 2^m`.
pub fn wilcoxon_min_p(m: usize) -> f64 {
    (2.0 * 0.5f64.powi(m as i32)).min(1.0)
}

/// Mean.
pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Sample standard deviation (n − 1).
pub fn sample_std(x: &[f64]) -> f64 {
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() as f64 - 1.0)).sqrt()
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

fn students_t(df: f64) -> StudentsT {
    StudentsT::new(0.0, 1.0, df).expect("df >= 1")
}

fn pairwise(a_name: &str, a: &[f64], b_name: &str, b: &[f64]) -> Pairwise {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let n = d.len() as f64;
    let (md, sd) = (mean(&d), sample_std(&d));
    let (t, p_t, cohens_d) = if sd > 0.0 {
        let t = md / (sd / n.sqrt());
        let p = 2.0 * students_t(n - 1.0).sf(t.abs());
        (finite(t), finite(p.min(1.0)), finite(md / sd))
    } else {
        (None, None, None)
    };
    let wil = wilcoxon(&d);
    Pairwise {
        a: a_name.to_string(),
        b: b_name.to_string(),
        mean_a: mean(a),
        mean_b: mean(b),
        t,
        p_t,
        w: wil.w,
        p_wilcoxon: wil.p,
        p_wilcoxon_min: (wil.n_nonzero > 0).then(|| wilcoxon_min_p(wil.n_nonzero)),
        n_nonzero: wil.n_nonzero,
        cohens_d,
    }
}

/// Mid-ranks (1-based, ties get the average rank), as `scipy.stats.rankdata`.
pub fn midranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&i, &j| x[i].total_cmp(&x[j]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        // Positions i..=j (0-based) share ranks i+1..=j+1: their average.
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = avg;
        }
        i = j + 1;
    }
    r
}

/// Result of the signed-rank test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wilcoxon {
    /// `min(R+, R−)`.
    pub w: f64,
    /// Exact two-sided p (`None` when every difference is zero).
    pub p: Option<f64>,
    /// Non-zero differences.
    pub n_nonzero: usize,
}

/// The exact two-sided Wilcoxon signed-rank test of the differences `d` (module docs).
pub fn wilcoxon(d: &[f64]) -> Wilcoxon {
    let nz: Vec<f64> = d.iter().copied().filter(|v| *v != 0.0).collect();
    if nz.is_empty() {
        return Wilcoxon {
            w: 0.0,
            p: None,
            n_nonzero: 0,
        };
    }
    let abs: Vec<f64> = nz.iter().map(|v| v.abs()).collect();
    let r = midranks(&abs);
    // Mid-ranks are multiples of ½: doubled, they are exact integers.
    let r2: Vec<usize> = r.iter().map(|v| (v * 2.0).round() as usize).collect();
    let plus2: usize = nz
        .iter()
        .zip(&r2)
        .filter(|(v, _)| **v > 0.0)
        .map(|(_, r)| r)
        .sum();
    let total2: usize = r2.iter().sum();
    // Null distribution of 2·R+: each doubled rank enters with probability ½.
    let mut dist = vec![0.0f64; total2 + 1];
    dist[0] = 1.0;
    let mut reach = 0;
    for &ri in &r2 {
        for s in (0..=reach).rev() {
            let p = dist[s] * 0.5;
            dist[s] = p;
            dist[s + ri] += p;
        }
        reach += ri;
    }
    let le: f64 = dist[..=plus2].iter().sum();
    let ge: f64 = dist[plus2..].iter().sum();
    let plus = plus2 as f64 / 2.0;
    let minus = (total2 - plus2) as f64 / 2.0;
    Wilcoxon {
        w: plus.min(minus),
        p: Some((2.0 * le.min(ge)).min(1.0)),
        n_nonzero: nz.len(),
    }
}

/// rliable's probability of improvement: `P(X > Y) + ½ P(X = Y)` over all pairs, with
/// "greater" meaning better when `higher_is_better`, smaller otherwise.
pub fn prob_improvement(x: &[f64], y: &[f64], higher_is_better: bool) -> f64 {
    let mut s = 0.0;
    for &a in x {
        for &b in y {
            let better = if higher_is_better { a > b } else { a < b };
            if better {
                s += 1.0;
            } else if a == b {
                s += 0.5;
            }
        }
    }
    s / (x.len() * y.len()) as f64
}

/// The 95 % t-interval of the mean.
pub fn t_interval(x: &[f64]) -> Interval {
    let n = x.len() as f64;
    let m = mean(x);
    let half = students_t(n - 1.0).inverse_cdf(0.975) * sample_std(x) / n.sqrt();
    Interval {
        mean: m,
        lo: m - half,
        hi: m + half,
    }
}

/// The interquartile mean, as `scipy.stats.trim_mean(x, 0.25)`: `floor(n/4)` values cut
/// from each end of the sorted scores, the mean of the rest.
pub fn iqm(x: &[f64]) -> f64 {
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    let cut = x.len() / 4;
    mean(&s[cut..x.len() - cut])
}

/// SplitMix64 (Steele, Lea & Flood 2014): a small, fixed, portable generator.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (Lemire's multiply-shift; the bias is below 2^-50 for small n).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
}

/// Percentile with linear interpolation between order statistics (numpy's default).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (pos - lo as f64) * (sorted[hi] - sorted[lo])
}

/// The IQM of `x` with a percentile bootstrap 95 % interval from `resamples` resamples.
pub fn iqm_interval(x: &[f64], resamples: usize, rng: &mut SplitMix64) -> Iqm {
    let mut buf = vec![0.0; x.len()];
    let mut stats: Vec<f64> = (0..resamples)
        .map(|_| {
            for b in buf.iter_mut() {
                *b = x[rng.below(x.len())];
            }
            iqm(&buf)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    Iqm {
        iqm: iqm(x),
        lo: percentile(&stats, 0.025),
        hi: percentile(&stats, 0.975),
    }
}

/// Per-seed mid-ranks of the methods (rank 1 = smallest score), as scipy ranks blocks.
fn block_ranks(methods: &[&Vec<f64>]) -> Vec<Vec<f64>> {
    let n = methods[0].len();
    (0..n)
        .map(|i| midranks(&methods.iter().map(|m| m[i]).collect::<Vec<_>>()))
        .collect()
}

/// `scipy.stats.friedmanchisquare` over `methods` (each one score per seed).
pub fn friedman(methods: &[&Vec<f64>]) -> Friedman {
    let k = methods.len() as f64;
    let n = methods[0].len() as f64;
    let ranks = block_ranks(methods);
    let mut ties = 0.0;
    for row in &ranks {
        let mut sorted = row.clone();
        sorted.sort_by(f64::total_cmp);
        let mut i = 0;
        while i < sorted.len() {
            let mut j = i;
            while j + 1 < sorted.len() && sorted[j + 1] == sorted[i] {
                j += 1;
            }
            let t = (j - i + 1) as f64;
            ties += t * t * t - t;
            i = j + 1;
        }
    }
    let c = 1.0 - ties / (k * (k * k - 1.0) * n);
    let ssbn: f64 = (0..methods.len())
        .map(|j| ranks.iter().map(|r| r[j]).sum::<f64>().powi(2))
        .sum();
    let chi2 = (12.0 / (k * n * (k + 1.0)) * ssbn - 3.0 * n * (k + 1.0)) / c;
    let df = methods.len() - 1;
    let p = ChiSquared::new(df as f64).expect("df >= 2").sf(chi2);
    Friedman { chi2, df, p }
}

fn nemenyi(input: &Input, methods: &[&Vec<f64>]) -> Nemenyi {
    let names: Vec<&String> = input.scores.keys().collect();
    let k = methods.len();
    let n = methods[0].len() as f64;
    let ranks = block_ranks(methods);
    let mean_rank = |j: usize| ranks.iter().map(|r| r[j]).sum::<f64>() / n;
    let scale = (k as f64 * (k as f64 + 1.0) / (6.0 * n)).sqrt();
    let mut p = BTreeMap::new();
    for (i, a) in names.iter().enumerate() {
        let mut row = BTreeMap::new();
        for (j, b) in names.iter().enumerate() {
            let v = if i == j {
                1.0
            } else {
                let q = (mean_rank(i) - mean_rank(j)).abs() / scale;
                studentized_range_sf(q * std::f64::consts::SQRT_2, k)
            };
            row.insert((*b).clone(), v);
        }
        p.insert((*a).clone(), row);
    }
    // Rank 1 = best: flip the ascending ranks when higher is better.
    let mean_ranks = names
        .iter()
        .enumerate()
        .map(|(j, m)| {
            let r = mean_rank(j);
            let r = if input.higher_is_better {
                k as f64 + 1.0 - r
            } else {
                r
            };
            ((*m).clone(), r)
        })
        .collect();
    Nemenyi {
        cd: studentized_range_quantile(0.95, k) / std::f64::consts::SQRT_2 * scale,
        mean_ranks,
        p,
    }
}

/// Nodes of the composite Simpson rule over z (the standard normal's effective support).
const Z_LO: f64 = -12.0;
const Z_HI: f64 = 12.0;
const Z_INTERVALS: usize = 9600;

/// `P(Q ≤ q)` for the studentized range of `k` standard normals with infinite degrees of
/// freedom: `k ∫ φ(z) [Φ(z) − Φ(z − q)]^{k−1} dz`, composite Simpson's rule on [−12, 12]
/// with step 1/400 (the integrand is smooth and below 1e-31 outside; the quadrature error
/// is below 1e-12 for the `k ≤ 50` used here).
pub fn studentized_range_cdf(q: f64, k: usize) -> f64 {
    if q <= 0.0 {
        return 0.0;
    }
    let normal = Normal::standard();
    let h = (Z_HI - Z_LO) / Z_INTERVALS as f64;
    let f = |z: f64| {
        let phi = (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
        phi * (normal.cdf(z) - normal.cdf(z - q)).powi(k as i32 - 1)
    };
    let mut s = f(Z_LO) + f(Z_HI);
    for i in 1..Z_INTERVALS {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        s += w * f(Z_LO + i as f64 * h);
    }
    (k as f64 * s * h / 3.0).clamp(0.0, 1.0)
}

/// `P(Q > q)`, the upper tail of [`studentized_range_cdf`].
pub fn studentized_range_sf(q: f64, k: usize) -> f64 {
    (1.0 - studentized_range_cdf(q, k)).clamp(0.0, 1.0)
}

/// The `prob` quantile of the studentized range (k, ∞), by bisection to 1e-13.
pub fn studentized_range_quantile(prob: f64, k: usize) -> f64 {
    let (mut lo, mut hi) = (0.0, 1.0);
    while studentized_range_cdf(hi, k) < prob {
        hi *= 2.0;
    }
    while hi - lo > 1e-13 {
        let mid = 0.5 * (lo + hi);
        if studentized_range_cdf(mid, k) < prob {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}
