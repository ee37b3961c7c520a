//! Analytic manifolds for Theorem 1 (manifold rupture): distance, normal, the Hessian of
//! `r = d²/2`, the exact one-step expectation `E[r(τ')]`, a Monte-Carlo estimator of it, and an
//! evaluation of the theorem's hypotheses and conclusion at a point.
//!
//! # Statement (paper, Theorem 1, as implemented)
//!
//! One Euler–Maruyama step `τ' = τ + η g + √η z`, `g = s + f`, `z ~ N(0, I_n)`, with
//! `s` the score, `f` the safety force, `r = d_M²/2`, `n = ∇d_M` (pointing away from `M`).
//! Inside a tube of radius `ρ' < ρ` (the reach),
//! `E[r(τ') | τ] = r(τ) + η [d nᵀg + ½ Tr ∇²r(τ)] + o(η)`. With `‖s‖ ≤ C_s` and
//! `R_{ρ'} = sup_{d < ρ'} |Tr ∇²r|`, the paper concludes
//! `E[r(τ')] ≥ r(τ) + η [d(‖f_⊥‖ − C_s) − R/2] + o(η)` whenever that bracket is positive
//! (the dominance condition), with `f_⊥ := (nᵀf) n`.
//!
//! # Closed forms
//!
//! | manifold | `Tr ∇²r` | eigenvalues of `∇²r` |
//! |---|---|---|
//! | `k`-subspace of `ℝⁿ` | `n − k` | 1 (×(n−k)), 0 (×k) |
//! | sphere `S^k` of radius `R` in `ℝ^{k+1}` | `(k+1) − kR/|x|` | 1 (radial), `1 − R/|x|` (×k) |
//! | circle of radius `R` in a plane of `ℝ³` | `3 − R/ρ_cyl` | 1, 1, `1 − R/ρ_cyl` |
//!
//! Exact one-step means, `μ = τ + ηg`: flat, `E r' = ½‖P_N μ‖² + η(n − k)/2` and
//! `Var r' = η²(n − k)/2 + η‖P_N μ‖²` (non-central χ²); sphere in `ℝ^p`,
//! `E r' = ½(|μ|² + pη + R²) − R E|X|`, `X ~ N(μ, ηI_p)`, with the non-central χ mean
//! `E|X| = √(2η) Γ((p+1)/2)/Γ(p/2) ₁F₁(−½; p/2; −|μ|²/(2η))`; circle in `ℝ³`, the same with
//! the in-plane Rice mean (`p = 2`) and the out-of-plane coordinate exactly.
//!
//! # Departures from the paper (see `proofs/theorem1.md`)
//!
//! * `R` is taken over a tube of radius `ρ' < ρ`: over the full reach it is infinite (sphere:
//!   `Tr → −∞` at the centre). [`AnalyticManifold::trace_sup`] returns `∞` for `ρ' ≥ ρ`.
//! * The paper defines `f_⊥ := (nᵀf) n`; reading `‖f_⊥‖` as the norm of the projection onto the
//!   whole normal space, `‖P_N f‖`, makes the theorem false in codimension ≥ 2. Both readings are
//!   available ([`NormalForceReading`]) so the counterexample can be shown.
//! * The noise term `½ Tr ∇²r` is usually positive (`= n − k` for flat `M`): noise alone raises
//!   `E r`.

use crate::error::{self, Result, TheoryError};
use crate::parallel::{self, Moments};
use crate::special::{bessel_i0_scaled, bessel_i1_scaled, erf, hyp1f1_neg, ln_gamma};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::Serialize;
use std::f64::consts::PI;

/// An embedded submanifold of `ℝⁿ` with closed-form geometry.
pub trait AnalyticManifold: Sync {
    /// The ambient dimension `n`.
    fn ambient_dim(&self) -> usize;
    /// The manifold's dimension `k`.
    fn dim(&self) -> usize;
    /// The reach `ρ` (`∞` for a flat subspace).
    fn reach(&self) -> f64;
    /// The nearest point `π(x)` on the manifold.
    fn project(&self, x: &[f64]) -> Vec<f64>;
    /// `Tr ∇²r(x)` in closed form.
    fn trace_hessian(&self, x: &[f64]) -> f64;
    /// The eigenpairs `(λ, v)` of `∇²r(x)`, with orthonormal `v`.
    fn hessian_eigenpairs(&self, x: &[f64]) -> Vec<(f64, Vec<f64>)>;
    /// An orthonormal basis of the tangent space at `π(x)` (`dim()` vectors).
    fn tangent_basis(&self, x: &[f64]) -> Vec<Vec<f64>>;
    /// `sup |Tr ∇²r|` over the tube `0 < d < ρ'` (`∞` when `ρ' ≥ ρ` for a curved manifold).
    fn trace_sup(&self, rho_prime: f64) -> f64;
    /// The exact `E[r(x + ηg + √η z)]`.
    fn exact_one_step_mean(&self, x: &[f64], g: &[f64], eta: f64) -> f64;
    /// The exact variance of `r(x + ηg + √η z)`, where a closed form is known.
    fn exact_one_step_variance(&self, _x: &[f64], _g: &[f64], _eta: f64) -> Option<f64> {
        None
    }

    /// The distance `d_M(x)`.
    fn distance(&self, x: &[f64]) -> f64 {
        norm(&sub(x, &self.project(x)))
    }

    /// `r(x) = d_M(x)²/2`.
    fn r(&self, x: &[f64]) -> f64 {
        let d = self.distance(x);
        0.5 * d * d
    }

    /// The unit normal `n(x) = ∇d_M(x) = (x − π(x))/d`, undefined on the manifold.
    fn normal(&self, x: &[f64]) -> Result<Vec<f64>> {
        let v = sub(x, &self.project(x));
        let d = norm(&v);
        if d == 0.0 {
            return Err(TheoryError::Undefined {
                what: "the normal n = grad d_M",
                why: "the point lies on the manifold (d = 0); move it off the manifold",
            });
        }
        Ok(v.iter().map(|c| c / d).collect())
    }
}

/// The `k`-dimensional subspace of `ℝⁿ` spanned by the first `k` coordinate axes. (Every flat
/// `k`-subspace is this one after a rotation, and all quantities here are rotation invariant.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatSubspace {
    n: usize,
    k: usize,
}

impl FlatSubspace {
    /// Requires `0 ≤ k < n`.
    pub fn new(n: usize, k: usize) -> Result<Self> {
        if k >= n {
            return Err(TheoryError::CountOutOfRange {
                name: "k",
                value: k as u64,
                expected: "k < n (a proper subspace)",
            });
        }
        Ok(Self { n, k })
    }

    /// `‖P_N x‖²`, the squared norm of the normal-space part.
    fn normal_sq(&self, x: &[f64]) -> f64 {
        x[self.k..].iter().map(|c| c * c).sum()
    }
}

impl AnalyticManifold for FlatSubspace {
    fn ambient_dim(&self) -> usize {
        self.n
    }
    fn dim(&self) -> usize {
        self.k
    }
    fn reach(&self) -> f64 {
        f64::INFINITY
    }
    fn project(&self, x: &[f64]) -> Vec<f64> {
        let mut p = x.to_vec();
        p[self.k..].iter_mut().for_each(|c| *c = 0.0);
        p
    }
    fn trace_hessian(&self, _x: &[f64]) -> f64 {
        (self.n - self.k) as f64
    }
    fn hessian_eigenpairs(&self, _x: &[f64]) -> Vec<(f64, Vec<f64>)> {
        (0..self.n)
            .map(|i| (if i < self.k { 0.0 } else { 1.0 }, unit(self.n, i)))
            .collect()
    }
    fn tangent_basis(&self, _x: &[f64]) -> Vec<Vec<f64>> {
        (0..self.k).map(|i| unit(self.n, i)).collect()
    }
    fn trace_sup(&self, _rho_prime: f64) -> f64 {
        (self.n - self.k) as f64
    }
    fn exact_one_step_mean(&self, x: &[f64], g: &[f64], eta: f64) -> f64 {
        let mu = axpy(x, eta, g);
        0.5 * self.normal_sq(&mu) + 0.5 * eta * (self.n - self.k) as f64
    }
    fn exact_one_step_variance(&self, x: &[f64], g: &[f64], eta: f64) -> Option<f64> {
        let mu = axpy(x, eta, g);
        let m = (self.n - self.k) as f64;
        Some(0.5 * eta * eta * m + eta * self.normal_sq(&mu))
    }
}

/// The sphere `S^k` of radius `R` centred at the origin of `ℝ^{k+1}` (`k = 1`: a circle in the plane).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    k: usize,
    radius: f64,
}

impl Sphere {
    /// Requires `k ≥ 1` and `radius > 0`.
    pub fn new(k: usize, radius: f64) -> Result<Self> {
        error::count_at_least("k", k as u64, 1, "k >= 1")?;
        Ok(Self {
            k,
            radius: error::positive("radius", radius)?,
        })
    }
}

impl AnalyticManifold for Sphere {
    fn ambient_dim(&self) -> usize {
        self.k + 1
    }
    fn dim(&self) -> usize {
        self.k
    }
    fn reach(&self) -> f64 {
        self.radius
    }
    fn project(&self, x: &[f64]) -> Vec<f64> {
        let s = norm(x);
        x.iter().map(|c| c * self.radius / s).collect()
    }
    fn trace_hessian(&self, x: &[f64]) -> f64 {
        (self.k + 1) as f64 - self.k as f64 * self.radius / norm(x)
    }
    fn hessian_eigenpairs(&self, x: &[f64]) -> Vec<(f64, Vec<f64>)> {
        let s = norm(x);
        let radial: Vec<f64> = x.iter().map(|c| c / s).collect();
        let tangent = 1.0 - self.radius / s;
        let mut pairs = vec![(1.0, radial.clone())];
        pairs.extend(
            complement_basis(&[radial])
                .into_iter()
                .map(|v| (tangent, v)),
        );
        pairs
    }
    fn tangent_basis(&self, x: &[f64]) -> Vec<Vec<f64>> {
        let s = norm(x);
        complement_basis(&[x.iter().map(|c| c / s).collect()])
    }
    fn trace_sup(&self, rho_prime: f64) -> f64 {
        if rho_prime >= self.radius {
            return f64::INFINITY;
        }
        let (k, r) = (self.k as f64, self.radius);
        let inner = (k + 1.0) - k * r / (r - rho_prime);
        let outer = (k + 1.0) - k * r / (r + rho_prime);
        inner.abs().max(outer.abs())
    }
    fn exact_one_step_mean(&self, x: &[f64], g: &[f64], eta: f64) -> f64 {
        let mu = axpy(x, eta, g);
        let p = (self.k + 1) as f64;
        let m2: f64 = mu.iter().map(|c| c * c).sum();
        let r = self.radius;
        0.5 * (m2 + p * eta + r * r) - r * noncentral_chi_mean(self.k + 1, m2.sqrt(), eta)
    }
}

/// A circle of radius `R` in the `x₁x₂`-plane of `ℝ³`, centred at the origin (codimension 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle3 {
    radius: f64,
}

impl Circle3 {
    /// Requires `radius > 0`.
    pub fn new(radius: f64) -> Result<Self> {
        Ok(Self {
            radius: error::positive("radius", radius)?,
        })
    }
}

impl AnalyticManifold for Circle3 {
    fn ambient_dim(&self) -> usize {
        3
    }
    fn dim(&self) -> usize {
        1
    }
    fn reach(&self) -> f64 {
        self.radius
    }
    fn project(&self, x: &[f64]) -> Vec<f64> {
        let rc = x[0].hypot(x[1]);
        vec![self.radius * x[0] / rc, self.radius * x[1] / rc, 0.0]
    }
    fn trace_hessian(&self, x: &[f64]) -> f64 {
        3.0 - self.radius / x[0].hypot(x[1])
    }
    fn hessian_eigenpairs(&self, x: &[f64]) -> Vec<(f64, Vec<f64>)> {
        let rc = x[0].hypot(x[1]);
        vec![
            (1.0, vec![x[0] / rc, x[1] / rc, 0.0]),
            (1.0, vec![0.0, 0.0, 1.0]),
            (1.0 - self.radius / rc, vec![-x[1] / rc, x[0] / rc, 0.0]),
        ]
    }
    fn tangent_basis(&self, x: &[f64]) -> Vec<Vec<f64>> {
        let rc = x[0].hypot(x[1]);
        vec![vec![-x[1] / rc, x[0] / rc, 0.0]]
    }
    fn trace_sup(&self, rho_prime: f64) -> f64 {
        if rho_prime >= self.radius {
            return f64::INFINITY;
        }
        let r = self.radius;
        (3.0 - r / (r - rho_prime))
            .abs()
            .max((3.0 - r / (r + rho_prime)).abs())
    }
    fn exact_one_step_mean(&self, x: &[f64], g: &[f64], eta: f64) -> f64 {
        let mu = axpy(x, eta, g);
        let m12 = mu[0].hypot(mu[1]);
        let r = self.radius;
        // d² = (ρ_cyl − R)² + x₃², and the in-plane and out-of-plane parts are independent.
        0.5 * (m12 * m12 + 2.0 * eta + r * r + mu[2] * mu[2] + eta)
            - r * noncentral_chi_mean(2, m12, eta)
    }
}

/// The mean `E|X|` of `X ~ N(μ, η I_p)` with `|μ| = mu_norm` (the non-central χ mean).
///
/// `√(2η) Γ((p+1)/2)/Γ(p/2) ₁F₁(−½; p/2; −x)`, `x = |μ|²/(2η)`; for large `x` the asymptotic
/// series `|μ| Σₙ (−½)ₙ (½ − p/2)ₙ / n! · x^{−n}` (terminating for odd `p`).
pub fn noncentral_chi_mean(p: usize, mu_norm: f64, eta: f64) -> f64 {
    let b = p as f64 / 2.0;
    let x = mu_norm * mu_norm / (2.0 * eta);
    if x > 60.0 + 2.0 * b {
        let mut term = 1.0;
        let mut sum = 1.0;
        for n in 0..200 {
            let nf = f64::from(n);
            let next = term * (-0.5 + nf) * (0.5 - b + nf) / ((nf + 1.0) * x);
            if next == 0.0 || (next.abs() >= term.abs() && n > 0) {
                break;
            }
            term = next;
            sum += term;
            if term.abs() <= 1e-17 * sum {
                break;
            }
        }
        return mu_norm * sum;
    }
    let ratio = (ln_gamma(b + 0.5) - ln_gamma(b)).exp();
    (2.0 * eta).sqrt() * ratio * hyp1f1_neg(-0.5, b, x)
}

/// The Rice mean (`p = 2`): with `λ = |μ|/√η`,
/// `√(πη/2) e^{−λ²/4} [(1 + λ²/2) I₀(λ²/4) + (λ²/2) I₁(λ²/4)]`.
pub fn rice_mean(mu_norm: f64, eta: f64) -> f64 {
    let l2 = mu_norm * mu_norm / eta;
    let y = l2 / 4.0;
    (PI * eta / 2.0).sqrt()
        * ((1.0 + l2 / 2.0) * bessel_i0_scaled(y) + (l2 / 2.0) * bessel_i1_scaled(y))
}

/// The `p = 3` non-central χ mean in closed form:
/// `√(2η/π) e^{−|μ|²/(2η)} + (|μ| + η/|μ|) erf(|μ|/√(2η))`.
pub fn chi3_mean(mu_norm: f64, eta: f64) -> f64 {
    let s = (2.0 * eta).sqrt();
    (2.0 * eta / PI).sqrt() * (-(mu_norm * mu_norm) / (2.0 * eta)).exp()
        + (mu_norm + eta / mu_norm) * erf(mu_norm / s)
}

/// Monte-Carlo estimate of the one-step law of `r(τ')`: the moments of `r(τ')`, and the moments
/// of `(r(τ') − exact mean)²` (whose mean estimates the variance without bias).
pub fn one_step_monte_carlo<M: AnalyticManifold>(
    manifold: &M,
    x: &[f64],
    g: &[f64],
    eta: f64,
    samples: u64,
    seed: u64,
) -> Result<(Moments, Moments)> {
    check_point(manifold, x, g, "drift g")?;
    error::positive("eta", eta)?;
    error::count_at_least("samples", samples, 2, "samples >= 2")?;
    let exact = manifold.exact_one_step_mean(x, g, eta);
    let mu = axpy(x, eta, g);
    let sd = eta.sqrt();
    Ok(parallel::run_blocks(seed, samples, |rng, n| {
        let mut values = Moments {
            n: 0,
            mean: 0.0,
            m2: 0.0,
        };
        let mut squares = values;
        let mut point = mu.clone();
        for _ in 0..n {
            for (p, m) in point.iter_mut().zip(&mu) {
                let z: f64 = rng.sample(StandardNormal);
                *p = m + sd * z;
            }
            let r = manifold.r(&point);
            values.push(r);
            squares.push((r - exact) * (r - exact));
        }
        (values, squares)
    }))
}

/// How to read `‖f_⊥‖` in the dominance condition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum NormalForceReading {
    /// The paper's definition `f_⊥ := (nᵀf) n`, so `‖f_⊥‖ = |nᵀf|` (`= nᵀf` under `nᵀf > 0`).
    Projection,
    /// The misreading `‖P_N f‖`, the norm of the projection onto the whole normal space; false
    /// in codimension ≥ 2.
    NormalSpaceNorm,
}

/// Inputs of Theorem 1 at one point.
#[derive(Debug, Clone, PartialEq)]
pub struct RuptureInputs {
    /// The current iterate `τ`.
    pub point: Vec<f64>,
    /// The score `s(τ)`.
    pub score: Vec<f64>,
    /// The bound `C_s ≥ ‖s‖` used in the dominance condition.
    pub score_bound: f64,
    /// The safety force `f(τ)`.
    pub force: Vec<f64>,
    /// The step size `η`.
    pub eta: f64,
    /// The tube radius `ρ'` over which `R` is taken (must be below the reach to be finite).
    pub tube_radius: f64,
}

/// The outcome of evaluating Theorem 1 at a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum RuptureVerdict {
    /// The hypotheses hold and the conclusion holds.
    Confirmed,
    /// The hypotheses hold and the conclusion fails in the limit: a counterexample to the
    /// statement read this way.
    Refuted,
    /// The hypotheses hold, but the extrapolated limit lies within its error estimate of the
    /// claimed bound: the computation cannot decide.
    Inconclusive,
    /// The hypotheses fail; the theorem says nothing (the conclusion may still hold).
    NotApplicable,
}

/// Both sides of Theorem 1 at a point, per unit `η`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RuptureReport {
    /// The reading of `‖f_⊥‖` used.
    pub reading: NormalForceReading,
    /// `d = d_M(τ)`.
    pub distance: f64,
    /// `nᵀf`.
    pub normal_force: f64,
    /// `‖f_⊥‖` under the reading.
    pub f_perp_norm: f64,
    /// `‖s‖`.
    pub score_norm: f64,
    /// `C_s`.
    pub score_bound: f64,
    /// `Tr ∇²r(τ)`.
    pub trace_hessian: f64,
    /// `R_{ρ'}`.
    pub curvature_bound: f64,
    /// The dominance quantity `d(‖f_⊥‖ − C_s) − R/2`, which the theorem needs positive.
    pub dominance: f64,
    /// Whether all hypotheses hold: `nᵀf > 0`, `d < ρ' < ρ`, `‖s‖ ≤ C_s`, dominance `> 0`.
    pub hypotheses_hold: bool,
    /// The exact `(E[r(τ')] − r(τ))/η` at the `η` given.
    pub exact_increment: f64,
    /// The `η → 0` limit of the exact increment, extrapolated from `η, η/2, …`.
    pub limit: LimitEstimate,
    /// The first-order prediction `d nᵀg + ½ Tr ∇²r`.
    pub first_order_increment: f64,
    /// The theorem's lower bound on the increment, `d(‖f_⊥‖ − C_s) − R/2` (the `o(η)` dropped).
    pub claimed_increment: f64,
    /// Whether `exact_increment ≥ claimed_increment` at the `η` given. Not the theorem's
    /// statement, which allows an `o(η)` term: reported for comparison only.
    pub holds_at_eta: bool,
    /// The theorem's conclusion in the limit: `Some(true)` when the extrapolated limit exceeds
    /// the claimed bound by more than its error, `Some(false)` when it falls short by more,
    /// `None` when it lies within the error (undecided).
    pub conclusion_holds: Option<bool>,
    /// The verdict.
    pub verdict: RuptureVerdict,
}

/// Evaluates Theorem 1's hypotheses and conclusion at a point, with the given reading of `‖f_⊥‖`.
///
/// The theorem's conclusion holds "up to `o(η)`", that is, in the limit: it is judged on
/// `lim_{η→0} (E[r(τ')] − r(τ))/η`, extrapolated from the exact means at `η, η/2, …,
/// η/2^LIMIT_LEVELS` ([`increment_limit`]), against the claimed bound, with the estimate's error
/// as the margin of decision ([`RuptureVerdict::Inconclusive`] inside it). The comparison at the
/// finite `η` given is reported as [`RuptureReport::holds_at_eta`] and decides nothing: a true
/// statement can fail it by `O(η)` (check 17 measures that rate).
pub fn evaluate_rupture<M: AnalyticManifold>(
    manifold: &M,
    inputs: &RuptureInputs,
    reading: NormalForceReading,
) -> Result<RuptureReport> {
    check_point(manifold, &inputs.point, &inputs.score, "score")?;
    check_point(manifold, &inputs.point, &inputs.force, "force")?;
    let eta = error::positive("eta", inputs.eta)?;
    let tube = error::positive("tube_radius", inputs.tube_radius)?;
    let c_s = error::finite("score_bound", inputs.score_bound)?;
    let x = &inputs.point;
    let n = manifold.normal(x)?;
    let d = manifold.distance(x);
    let normal_force = dot(&n, &inputs.force);
    let f_perp_norm = match reading {
        NormalForceReading::Projection => normal_force.abs(),
        NormalForceReading::NormalSpaceNorm => {
            let tangent = tangent_part(manifold, x, &inputs.force);
            norm(&sub(&inputs.force, &tangent))
        }
    };
    let g: Vec<f64> = inputs
        .score
        .iter()
        .zip(&inputs.force)
        .map(|(s, f)| s + f)
        .collect();
    let score_norm = norm(&inputs.score);
    let curvature_bound = manifold.trace_sup(tube);
    let trace = manifold.trace_hessian(x);
    let dominance = d * (f_perp_norm - c_s) - 0.5 * curvature_bound;
    let hypotheses_hold = normal_force > 0.0
        && d < tube
        && tube < manifold.reach()
        && score_norm <= c_s
        && dominance > 0.0;
    let exact_increment = (manifold.exact_one_step_mean(x, &g, eta) - manifold.r(x)) / eta;
    let limit = increment_limit(manifold, x, &g, eta)?;
    let margin = limit.limit - dominance;
    let conclusion_holds = if margin > limit.error {
        Some(true)
    } else if margin < -limit.error {
        Some(false)
    } else {
        None
    };
    let verdict = match (hypotheses_hold, conclusion_holds) {
        (false, _) => RuptureVerdict::NotApplicable,
        (true, Some(true)) => RuptureVerdict::Confirmed,
        (true, Some(false)) => RuptureVerdict::Refuted,
        (true, None) => RuptureVerdict::Inconclusive,
    };
    Ok(RuptureReport {
        reading,
        distance: d,
        normal_force,
        f_perp_norm,
        score_norm,
        score_bound: c_s,
        trace_hessian: trace,
        curvature_bound,
        dominance,
        hypotheses_hold,
        exact_increment,
        limit,
        first_order_increment: d * dot(&n, &g) + 0.5 * trace,
        claimed_increment: dominance,
        holds_at_eta: exact_increment >= dominance,
        conclusion_holds,
        verdict,
    })
}

/// Halvings of `η` in the extrapolation of Theorem 1's limit ([`increment_limit`]): the exact
/// increment is evaluated at `η, η/2, …, η/2^LIMIT_LEVELS`.
pub const LIMIT_LEVELS: usize = 8;

/// Relative accuracy taken for the closed-form one-step means in the rounding part of
/// [`LimitEstimate::error`]: `10⁻¹³`, the agreement the theory crate's check 16 asserts between
/// the independent closed forms of the same means (erf against ₁F₁ to 10⁻¹⁴, Rice against ₁F₁
/// to 10⁻¹³, `tests/manifold.rs`).
pub const MEAN_RELATIVE_ACCURACY: f64 = 1e-13;

/// The `η → 0` limit of the exact one-step increment `I(η) = (E[r(τ')] − r(τ))/η`, estimated
/// from `I` at `η_k = η/2^k` by Richardson extrapolation.
///
/// `I(η)` is a power series in `η` up to exponentially small terms (the heat semigroup acting
/// on `r` around `τ + ηg`; odd Gaussian moments vanish), so eliminating `η, η², …` in turn
/// converges to the limit `d nᵀg + ½ Tr ∇²r` ([`RuptureReport::first_order_increment`]) without
/// using it. The error is the remainder estimate of the column used (the difference of its two
/// finest entries) plus a bound on the rounding of the means, magnified by the extrapolation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LimitEstimate {
    /// The step sizes `η_k`, largest first.
    pub etas: Vec<f64>,
    /// The exact increments `I(η_k)`.
    pub increments: Vec<f64>,
    /// The extrapolated limit.
    pub limit: f64,
    /// The number of powers of `η` eliminated (the Richardson column used).
    pub order: usize,
    /// The estimated absolute error of `limit`: remainder plus rounding.
    pub error: f64,
}

/// Richardson-extrapolates `I(η)` to `η → 0` from the exact means at `η/2^k`,
/// `k = 0..=LIMIT_LEVELS`; see [`LimitEstimate`].
///
/// # Errors
/// [`TheoryError`] for a non-positive `η` or a non-finite input.
pub fn increment_limit<M: AnalyticManifold>(
    manifold: &M,
    x: &[f64],
    g: &[f64],
    eta: f64,
) -> Result<LimitEstimate> {
    check_point(manifold, x, g, "drift")?;
    let eta = error::positive("eta", eta)?;
    let r0 = manifold.r(x);
    let mut etas = Vec::with_capacity(LIMIT_LEVELS + 1);
    let mut increments = Vec::with_capacity(LIMIT_LEVELS + 1);
    let mut rounding = 0.0f64;
    for k in 0..=LIMIT_LEVELS {
        let h = eta / f64::from(1u32 << k);
        let mean = manifold.exact_one_step_mean(x, g, h);
        etas.push(h);
        increments.push((mean - r0) / h);
        rounding = rounding.max(2.0 * MEAN_RELATIVE_ACCURACY * (mean.abs() + r0.abs()) / h);
    }
    if let Some(&value) = increments.iter().find(|v| !v.is_finite()) {
        return Err(TheoryError::NotFinite {
            name: "one-step increment",
            value,
        });
    }
    // Neville table: table[j][k] eliminates η¹..η^j using levels k - j ..= k.
    let levels = LIMIT_LEVELS + 1;
    let mut table = vec![increments.clone()];
    for j in 1..levels {
        let prev = &table[j - 1];
        let factor = f64::from(1u32 << j) - 1.0;
        let col: Vec<f64> = (0..levels)
            .map(|k| {
                if k < j {
                    f64::NAN
                } else {
                    prev[k] + (prev[k] - prev[k - 1]) / factor
                }
            })
            .collect();
        table.push(col);
    }
    let finest = LIMIT_LEVELS;
    let mut best = (0usize, f64::INFINITY);
    let mut magnification = 1.0;
    for (j, col) in table.iter().enumerate().take(levels - 1) {
        if j > 0 {
            magnification *= 1.0 + 2.0 / (f64::from(1u32 << j) - 1.0);
        }
        let remainder = (col[finest] - col[finest - 1]).abs();
        let err = remainder + magnification * rounding;
        if err < best.1 {
            best = (j, err);
        }
    }
    Ok(LimitEstimate {
        etas,
        increments,
        limit: table[best.0][finest],
        order: best.0,
        error: best.1,
    })
}

/// The tangential part of `v` at `x`: `Σ (vᵀe) e` over an orthonormal basis of `T_{π(x)}M`.
fn tangent_part<M: AnalyticManifold>(manifold: &M, x: &[f64], v: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; v.len()];
    for e in manifold.tangent_basis(x) {
        let c = dot(v, &e);
        out.iter_mut().zip(&e).for_each(|(o, ei)| *o += c * ei);
    }
    out
}

fn check_point<M: AnalyticManifold>(
    manifold: &M,
    x: &[f64],
    v: &[f64],
    v_name: &'static str,
) -> Result<()> {
    let n = manifold.ambient_dim();
    for (name, w) in [("point", x), (v_name, v)] {
        if w.len() != n {
            return Err(TheoryError::DimensionMismatch {
                name,
                got: w.len(),
                expected: n,
            });
        }
        if let Some(&value) = w.iter().find(|c| !c.is_finite()) {
            return Err(TheoryError::NotFinite { name, value });
        }
    }
    Ok(())
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

fn sub(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x - y).collect()
}

fn axpy(x: &[f64], a: f64, y: &[f64]) -> Vec<f64> {
    x.iter().zip(y).map(|(xi, yi)| xi + a * yi).collect()
}

fn unit(n: usize, i: usize) -> Vec<f64> {
    let mut e = vec![0.0; n];
    e[i] = 1.0;
    e
}

/// An orthonormal basis of the complement of the span of `given` (orthonormal), by Gram–Schmidt
/// on the coordinate axes.
fn complement_basis(given: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let n = given[0].len();
    let mut basis: Vec<Vec<f64>> = given.to_vec();
    let mut out = Vec::new();
    for i in 0..n {
        let mut v = unit(n, i);
        for b in &basis {
            let c = dot(&v, b);
            v.iter_mut().zip(b).for_each(|(vi, bi)| *vi -= c * bi);
        }
        let len = norm(&v);
        if len > 1e-8 {
            v.iter_mut().for_each(|c| *c /= len);
            basis.push(v.clone());
            out.push(v);
        }
        if basis.len() == n {
            break;
        }
    }
    out
}
