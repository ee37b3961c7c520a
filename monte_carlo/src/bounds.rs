//! The Lemma's and Theorem 2's bounds, the exact model probability, and the shape of the bound in
//! the number of segments `M`.
//!
//! # Statements
//!
//! * **Lemma.** For a bridge on `[0, Δt]` with diffusion coefficient `σ²`,
//!   `P(sup |B| > β) = Q(b) ≤ min(1, 2e^{−2b²})`, `b = β/(σ√Δt)`. The bound is the one-sided
//!   reflection formula `P(max B > β) = e^{−2b²}` plus a union bound over the two barriers. It is
//!   vacuous (≥ 1) for `b < √(ln 2 / 2) ≈ 0.5887`.
//! * **Theorem 2.** `M` independent bridges of duration `H/M` (anchors hit exactly), margin `δ`,
//!   `a = δ/(σ√H)`, `c = 2a² = 2δ²/(σ²H)`:
//!   `P_ex(M) = 1 − (1 − Q(a√M))^M ≤ min(1, M Q(a√M)) ≤ min(1, f(M))`, `f(M) = 2M e^{−cM}`.
//!
//! # Departures from the paper (see `proofs/theorem2.md`)
//!
//! * `f` is not monotone: `f'(M) = 2e^{−cM}(1 − cM)`, so `M* = 1/c` is its **maximum**
//!   (`f(M*) = 2/(ec)`); `f` increases for `M < 1/c`.
//! * `f(M) ≥ 1` exactly on `[M₋, M₊]`, `M₋,₊ = −W_{0,−1}(−c/2)/c`, which exists iff `c ≤ 2/e`.
//!   The paper's "exponentially tighter as `M` grows" holds only for `M > 1/c`, and says something
//!   only for `M > M₊`.
//! * `min(1, f)` is non-increasing on integers, and `P_ex` is non-increasing in `M`.
//!
//! A vacuous bound is a value ([`BoundReport::vacuous`]), not an error.

use crate::error::{self, Result};
use crate::kolmogorov;
use crate::lambert_w::{lambert_w0, lambert_wm1};
use serde::Serialize;
use std::f64::consts::{E, LN_2};

/// The Lemma's bound `min(1, 2e^{−2b²})` on `Q(b)` in standard units.
pub fn lemma_bound(b: f64) -> f64 {
    (2.0 * (-2.0 * b * b).exp()).min(1.0)
}

/// The Lemma's bound for a margin `beta` on a bridge with `sigma` and duration `dt`.
pub fn lemma_bound_scaled(beta: f64, sigma: f64, dt: f64) -> Result<f64> {
    error::positive("beta", beta)?;
    error::positive("sigma", sigma)?;
    error::positive("dt", dt)?;
    Ok(lemma_bound(beta / (sigma * dt.sqrt())))
}

/// The smallest `b` at which the Lemma's bound is informative (below 1): `√(ln 2 / 2)`.
pub fn lemma_vacuity_threshold() -> f64 {
    (LN_2 / 2.0).sqrt()
}

/// The segment model of Theorem 2, fixed by `c = 2δ²/(σ²H)` (equivalently `a = √(c/2)`).
///
/// ```
/// use g2sd_monte_carlo::bounds::SegmentModel;
/// let model = SegmentModel::from_c(0.05).unwrap();
/// // The paper's bound rises up to M* = 1/c = 20 and is vacuous until M₊ ≈ 107.4 …
/// assert!(model.raw_bound(20.0) > model.raw_bound(10.0));
/// let (_, m_plus) = model.vacuous_interval().unwrap();
/// assert!((m_plus - 107.4).abs() < 0.05);
/// // … while the exact model probability only falls.
/// assert!(model.exact(20) <= model.exact(10));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SegmentModel {
    c: f64,
}

/// Everything about the bound at one `M`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoundReport {
    /// `c = 2δ²/(σ²H)`.
    pub c: f64,
    /// The number of segments `M`.
    pub segments: u64,
    /// The paper's bound `min(1, 2M e^{−cM})`.
    pub bound: f64,
    /// The exact model probability `1 − (1 − Q(a√M))^M`.
    pub exact: f64,
    /// The union bound `min(1, M Q(a√M))`.
    pub union: f64,
    /// Whether `2M e^{−cM} ≥ 1` (the bound says nothing).
    pub vacuous: bool,
    /// `M* = 1/c`, the maximiser of `2M e^{−cM}`.
    pub m_star: f64,
    /// `M₋`, the lower end of the vacuous interval, if there is one.
    pub m_minus: Option<f64>,
    /// `M₊`, the upper end of the vacuous interval, if there is one.
    pub m_plus: Option<f64>,
}

impl SegmentModel {
    /// The model for margin `delta`, `sigma` and horizon `horizon`: `c = 2δ²/(σ²H)`.
    pub fn new(delta: f64, sigma: f64, horizon: f64) -> Result<Self> {
        let delta = error::positive("delta", delta)?;
        let sigma = error::positive("sigma", sigma)?;
        let horizon = error::positive("horizon", horizon)?;
        Self::from_c(2.0 * delta * delta / (sigma * sigma * horizon))
    }

    /// The model with exponent rate `c > 0`.
    pub fn from_c(c: f64) -> Result<Self> {
        Ok(Self {
            c: error::positive("c", c)?,
        })
    }

    /// The model with `a = δ/(σ√H) > 0`.
    pub fn from_a(a: f64) -> Result<Self> {
        let a = error::positive("a", a)?;
        Self::from_c(2.0 * a * a)
    }

    /// `c`.
    pub fn c(&self) -> f64 {
        self.c
    }

    /// `a = √(c/2)`.
    pub fn a(&self) -> f64 {
        (self.c / 2.0).sqrt()
    }

    /// The raw bound `f(M) = 2M e^{−cM}` (may exceed 1), for real `M`.
    pub fn raw_bound(&self, m: f64) -> f64 {
        2.0 * m * (-self.c * m).exp()
    }

    /// The paper's bound `min(1, 2M e^{−cM})`.
    pub fn bound(&self, m: u64) -> f64 {
        self.raw_bound(m as f64).min(1.0)
    }

    /// `ln f(M) = ln 2 + ln M − cM`, for bounds far below the smallest double.
    pub fn ln_raw_bound(&self, m: f64) -> f64 {
        LN_2 + m.ln() - self.c * m
    }

    /// The per-segment probability `Q(a√M)`.
    pub fn segment_probability(&self, m: u64) -> f64 {
        kolmogorov::sf(self.a() * (m as f64).sqrt())
    }

    /// The exact model probability `P_ex(M) = 1 − (1 − Q(a√M))^M`, as `−expm1(M ln(1 − Q))`.
    pub fn exact(&self, m: u64) -> f64 {
        let q = self.segment_probability(m);
        -(m as f64 * (-q).ln_1p()).exp_m1()
    }

    /// `ln P_ex(M)`, also where `P_ex` is below the smallest double: `ln P_ex` itself while
    /// `Q(a√M) > 10⁻⁸`, else `ln M + ln Q + ln(1 − (M − 1)Q/2)` with `ln Q` from
    /// [`kolmogorov::ln_sf`] (the next term of `1 − (1 − Q)^M` is of relative order `(MQ)²`).
    pub fn ln_exact(&self, m: u64) -> f64 {
        let q = self.segment_probability(m);
        if q > 1e-8 {
            return self.exact(m).ln();
        }
        let ln_q = kolmogorov::ln_sf(self.a() * (m as f64).sqrt());
        let mf = m as f64;
        mf.ln() + ln_q + (-(mf - 1.0) * ln_q.exp() / 2.0).ln_1p()
    }

    /// The union bound `min(1, M Q(a√M))`.
    pub fn union(&self, m: u64) -> f64 {
        (m as f64 * self.segment_probability(m)).min(1.0)
    }

    /// `M* = 1/c`, the maximiser of `f`.
    pub fn m_star(&self) -> f64 {
        1.0 / self.c
    }

    /// `f(M*) = 2/(ec)`, the largest value of the raw bound.
    pub fn max_raw_bound(&self) -> f64 {
        2.0 / (E * self.c)
    }

    /// The integer threshold of increase: `f(M + 1) > f(M)` exactly when `M < 1/(e^c − 1)`.
    pub fn increase_threshold(&self) -> f64 {
        1.0 / self.c.exp_m1()
    }

    /// The vacuous interval `[M₋, M₊]` on which `f(M) ≥ 1`, or `None` when `c > 2/e`.
    pub fn vacuous_interval(&self) -> Option<(f64, f64)> {
        let x = -self.c / 2.0;
        let lo = lambert_w0(x).ok()?;
        let hi = lambert_wm1(x).ok()?;
        Some((-lo / self.c, -hi / self.c))
    }

    /// The smallest integer `M ≥ 1` with `min(1, f(M)) ≤ eps`, for `0 < eps < 1`.
    ///
    /// It is `1` when `f(1) ≤ eps`; otherwise it is the ceiling of the large root
    /// `−W₋₁(−c eps/2)/c` of `f(M) = eps`, adjusted by one if rounding put it on the wrong side.
    pub fn segments_needed(&self, eps: f64) -> Result<u64> {
        error::level("eps", eps)?;
        if self.raw_bound(1.0) <= eps {
            return Ok(1);
        }
        let root = -lambert_wm1(-self.c * eps / 2.0)? / self.c;
        let mut m = root.ceil().max(1.0) as u64;
        while m > 1 && self.raw_bound((m - 1) as f64) <= eps && (m - 1) as f64 > self.m_star() {
            m -= 1;
        }
        while self.raw_bound(m as f64) > eps {
            m += 1;
        }
        Ok(m)
    }

    /// The smallest `M ≥ 1` with `P_ex(M) ≤ eps`, searching up to `max_segments`; `None` if none.
    pub fn segments_needed_exact(&self, eps: f64, max_segments: u64) -> Result<Option<u64>> {
        error::level("eps", eps)?;
        Ok((1..=max_segments).find(|&m| self.exact(m) <= eps))
    }

    /// The full report at `M`.
    pub fn report(&self, m: u64) -> Result<BoundReport> {
        error::count_at_least("segments", m, 1, "segments >= 1")?;
        let interval = self.vacuous_interval();
        Ok(BoundReport {
            c: self.c,
            segments: m,
            bound: self.bound(m),
            exact: self.exact(m),
            union: self.union(m),
            vacuous: self.raw_bound(m as f64) >= 1.0,
            m_star: self.m_star(),
            m_minus: interval.map(|i| i.0),
            m_plus: interval.map(|i| i.1),
        })
    }
}
