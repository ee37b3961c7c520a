//! Model-adequacy diagnostics for Theorem 2's Brownian-bridge assumption, and the paper's two
//! empirical checks in a form that has power.
//!
//! # Statements
//!
//! * **Quadratic variation.** For a Brownian bridge with diffusion coefficient `σ²` on
//!   `[0, Δt]` sampled at `n` steps, the increments have covariance `σ²(h I − h² 11ᵀ/Δt)`,
//!   `h = Δt/n`, whose eigenvalues are `σ²h` (×`n − 1`) and 0, so `Σ ΔB² ~ σ²h χ²_{n−1}`
//!   exactly: mean `σ²Δt(1 − 1/n)`, sd `σ²h√(2(n − 1))` (≈ `σ²Δt√(2/n)`). A smooth process has
//!   `Σ ΔB² → 0`.
//! * **Fitted σ².** Over `N` independent paths, `σ̂² = Σ QV / (N h (n − 1)) ~ σ² χ²_{N(n−1)}/(N(n−1))`,
//!   with sd `σ²√(2/(N(n−1)))`.
//! * **Correlation next to an anchor.** Residuals of different segments of pinned Brownian paths
//!   are independent, so their Pearson `r` over `N` paths has Fisher `z = atanh(r)√(N − 3)`
//!   approximately standard normal. A smooth process pinned at a shared anchor has `r → −1` for
//!   points on either side of it.
//! * **Variance profile.** `Var B_t = σ² t(Δt − t)/Δt`. Its correlation with the empirical
//!   profile is *not* a test: smooth pinned processes reach 0.99 (see `proofs/empirical-claims.md`).

use crate::error::{self, Result, TheoryError};
use serde::Serialize;

/// `Σ (x_{i+1} − x_i)²` of a path.
pub fn quadratic_variation(path: &[f64]) -> f64 {
    path.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum()
}

/// A diagnostic's value, what the Brownian-bridge model predicts, and the verdict.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Diagnostic {
    /// The observed statistic.
    pub value: f64,
    /// Its expectation under the model.
    pub expected: f64,
    /// Its standard deviation under the model.
    pub sd: f64,
    /// `(value − expected)/sd`.
    pub z: f64,
    /// Whether `|z| ≤` the threshold given.
    pub consistent: bool,
}

fn diagnostic(value: f64, expected: f64, sd: f64, z_max: f64) -> Diagnostic {
    let z = (value - expected) / sd;
    Diagnostic {
        value,
        expected,
        sd,
        z,
        consistent: z.abs() <= z_max,
    }
}

/// The quadratic-variation check of one path of `n = path.len() − 1` steps over `[0, dt]`
/// against a bridge with diffusion coefficient `sigma²`, at threshold `z_max`.
pub fn qv_check(path: &[f64], sigma: f64, dt: f64, z_max: f64) -> Result<Diagnostic> {
    error::positive("sigma", sigma)?;
    error::positive("dt", dt)?;
    let n = check_len(path.len())? as f64;
    let h = dt / n;
    let s2 = sigma * sigma;
    Ok(diagnostic(
        quadratic_variation(path),
        s2 * dt * (1.0 - 1.0 / n),
        s2 * h * (2.0 * (n - 1.0)).sqrt(),
        z_max,
    ))
}

/// The pooled estimate `σ̂²` from the quadratic variation of `paths` (each `n + 1` points over
/// `[0, dt]`), checked against the nominal `sigma²`.
pub fn fitted_sigma2(paths: &[Vec<f64>], sigma: f64, dt: f64, z_max: f64) -> Result<Diagnostic> {
    error::positive("sigma", sigma)?;
    error::positive("dt", dt)?;
    let first = paths.first().ok_or(TheoryError::CountOutOfRange {
        name: "paths",
        value: 0,
        expected: "at least one path",
    })?;
    let n = check_len(first.len())? as f64;
    let h = dt / n;
    let dof = paths.len() as f64 * (n - 1.0);
    let total: f64 = paths.iter().map(|p| quadratic_variation(p)).sum();
    let s2 = sigma * sigma;
    Ok(diagnostic(
        total / (h * dof),
        s2,
        s2 * (2.0 / dof).sqrt(),
        z_max,
    ))
}

/// Pearson's correlation of two equally long samples.
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    sxy / (sxx * syy).sqrt()
}

/// The residual correlation between two sampling times across `N` paths, with its Fisher `z`
/// under independence (`atanh(r)√(N − 3)`, expected 0, sd 1).
pub fn correlation_check(left: &[f64], right: &[f64], z_max: f64) -> Result<Diagnostic> {
    if left.len() != right.len() {
        return Err(TheoryError::DimensionMismatch {
            name: "right",
            got: right.len(),
            expected: left.len(),
        });
    }
    error::count_at_least("samples", left.len() as u64, 4, "samples >= 4")?;
    let r = pearson(left, right);
    let z = r.atanh() * (left.len() as f64 - 3.0).sqrt();
    let mut d = diagnostic(z, 0.0, 1.0, z_max);
    d.value = r;
    d.z = z;
    Ok(d)
}

/// The sample variance at each time of `paths` (all of equal length).
pub fn variance_profile(paths: &[Vec<f64>]) -> Vec<f64> {
    let n = paths.len() as f64;
    (0..paths[0].len())
        .map(|i| {
            let mean = paths.iter().map(|p| p[i]).sum::<f64>() / n;
            paths.iter().map(|p| (p[i] - mean).powi(2)).sum::<f64>() / (n - 1.0)
        })
        .collect()
}

/// The paper's "agreement with the parabolic profile": the correlation of `profile` (at equally
/// spaced times over `[0, dt]`) with `t(dt − t)`, and the `R²` of the best scaled parabola.
pub fn parabolic_profile_score(profile: &[f64]) -> (f64, f64) {
    let n = profile.len() - 1;
    let parabola: Vec<f64> = (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            t * (1.0 - t)
        })
        .collect();
    let corr = pearson(profile, &parabola);
    let scale = profile
        .iter()
        .zip(&parabola)
        .map(|(a, b)| a * b)
        .sum::<f64>()
        / parabola.iter().map(|b| b * b).sum::<f64>();
    let mean = profile.iter().sum::<f64>() / profile.len() as f64;
    let ss_res: f64 = profile
        .iter()
        .zip(&parabola)
        .map(|(a, b)| (a - scale * b).powi(2))
        .sum();
    let ss_tot: f64 = profile.iter().map(|a| (a - mean).powi(2)).sum();
    (corr, 1.0 - ss_res / ss_tot)
}

fn check_len(points: usize) -> Result<usize> {
    error::count_at_least(
        "path length",
        points as u64,
        3,
        "at least 3 points (2 steps)",
    )?;
    Ok(points - 1)
}
