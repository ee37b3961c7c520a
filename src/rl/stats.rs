//! Summaries of evaluation episodes: the mean with a Student-t interval.

use g2sd_monte_carlo::stats::beta::{UnitPoint, ln_beta_inc};
use serde::{Deserialize, Serialize};

/// The quantile `t_p` of Student's t distribution with `nu` degrees of freedom, for
/// `p ∈ (0.5, 1)`: the `t` with `P(|T| > t) = 2(1 − p)`, where
/// `P(|T| > t) = I_{ν/(ν + t²)}(ν/2, 1/2)`, found by bisection to machine precision.
///
/// Returns NaN for `p` outside `(0.5, 1)` or `nu ≤ 0`.
///
/// ```
/// let t = g2sd::rl::student_t_quantile(0.975, 49.0);
/// assert!((t - 2.009_575).abs() < 1e-5);
/// ```
pub fn student_t_quantile(p: f64, nu: f64) -> f64 {
    if !(p > 0.5 && p < 1.0 && nu > 0.0) {
        return f64::NAN;
    }
    let tail = 2.0 * (1.0 - p);
    let two_sided = |t: f64| {
        ln_beta_inc(nu / 2.0, 0.5, UnitPoint::new(nu / (nu + t * t)))
            .0
            .exp()
    };
    let (mut lo, mut hi) = (0.0, 1.0);
    while two_sided(hi) > tail {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if two_sided(mid) > tail {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The sample mean of `values` and its two-sided 95 % Student-t interval
/// `mean ± t_{0.975, n−1}·s/√n`; a single value gives a zero-width interval.
pub fn mean_interval(values: &[f64]) -> (f64, (f64, f64)) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, (f64::NAN, f64::NAN));
    }
    let mean = values.iter().sum::<f64>() / n;
    if values.len() == 1 {
        return (mean, (mean, mean));
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let half = student_t_quantile(0.975, n - 1.0) * (var / n).sqrt();
    (mean, (mean - half, mean + half))
}

/// The outcome of evaluation episodes of a deterministic policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Episodes run.
    pub episodes: usize,
    /// Each episode's undiscounted return.
    pub returns: Vec<f64>,
    /// Each episode's length in steps.
    pub lengths: Vec<usize>,
    /// Mean return.
    pub mean_return: f64,
    /// Mean normalised score (D4RL's for Hopper and Walker2d).
    pub mean_score: f64,
    /// 95 % Student-t interval of the mean normalised score.
    pub score_interval: (f64, f64),
}

impl EvalSummary {
    /// The summary of episode returns and lengths, scored by `normalize`.
    pub fn of(returns: Vec<f64>, lengths: Vec<usize>, normalize: impl Fn(f64) -> f64) -> Self {
        let scores: Vec<f64> = returns.iter().map(|&r| normalize(r)).collect();
        let (mean_score, score_interval) = mean_interval(&scores);
        let mean_return = returns.iter().sum::<f64>() / returns.len().max(1) as f64;
        Self {
            episodes: returns.len(),
            returns,
            lengths,
            mean_return,
            mean_score,
            score_interval,
        }
    }
}
