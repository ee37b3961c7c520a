//! The one-sample Kolmogorov–Smirnov statistic.
//!
//! # Statement
//!
//! For a sample `x₁ ≤ … ≤ x_n` and a continuous cdf `G`,
//! `D_n = max_i max(i/n − G(x_i), G(x_i) − (i − 1)/n)`. Under the null, `√n D_n → K` in law, so
//! `D_n < Q⁻¹(α)/√n` is an asymptotic level-`α` acceptance region (for `n = 10⁶` the finite-`n`
//! correction is below 1e-3 of the threshold).

use crate::error::Result;
use crate::kolmogorov;

/// `D_n` of `sample` (sorted in place) against `cdf`.
pub fn ks_statistic(sample: &mut [f64], cdf: impl Fn(f64) -> f64) -> f64 {
    sample.sort_by(f64::total_cmp);
    let n = sample.len() as f64;
    sample
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            let g = cdf(x);
            ((i + 1) as f64 / n - g).max(g - i as f64 / n)
        })
        .fold(0.0, f64::max)
}

/// The asymptotic critical value `Q⁻¹(alpha)/√n`.
pub fn ks_critical_value(n: usize, alpha: f64) -> Result<f64> {
    Ok(kolmogorov::inverse_sf(alpha)? / (n as f64).sqrt())
}
