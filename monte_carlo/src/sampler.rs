//! Exact sampling of the Kolmogorov variable `K = sup |B°|` by inversion of its cdf.
//!
//! # Statement
//!
//! If `U ~ Uniform(0, 1)` then `F⁻¹(U)` has the law of `K`. The sampler evaluates `F⁻¹(U)` to
//! double precision: a cubic Hermite table of `F⁻¹` on `[2⁻¹⁰, 1 − 2⁻¹⁰]` (values and slopes
//! `1/f`) gives a starting point accurate to about 1e-10, and one Newton step on the cdf residual
//! (below the median) or the survival residual (above it) brings it to rounding level (a second
//! step is taken in the outer 2 % on each side, where the start is less accurate). Outside the
//! table, where `F⁻¹` is steep, the full bracketed inversion of [`crate::kolmogorov`] is used.
//!
//! # Assumptions
//!
//! `U` is drawn as a 53-bit dyadic rational; `1 − U` is then exact for `U ≥ 1/2`, so the upper
//! tail keeps its resolution down to `2⁻⁵³`. (The law of `K` is resolved to within the 53-bit
//! lattice of `U`, the same discretisation every inversion sampler has.)
//!
//! # Departures
//!
//! None from the mathematics. Devroye's series method (1981) would avoid root finding altogether;
//! the table makes inversion as cheap, and inversion keeps a monotone coupling `U ↦ K` that the
//! tests exploit.

use crate::kolmogorov::{self, MEDIAN};
use rand::RngCore;
use std::sync::OnceLock;

/// Lower end of the tabulated range of `U`.
const U_LO: f64 = 1.0 / 1024.0;
/// Upper end of the tabulated range of `U`.
const U_HI: f64 = 1.0 - 1.0 / 1024.0;
/// Number of table intervals.
const INTERVALS: usize = 4096;

/// A precomputed inverse-cdf table for drawing `K`. Build it once ([`KolmogorovSampler::global`])
/// and share it between threads; it holds no random state.
#[derive(Debug, Clone)]
pub struct KolmogorovSampler {
    /// `F⁻¹` at the table nodes.
    b: Vec<f64>,
    /// `d F⁻¹ / dU = 1 / f(F⁻¹(U))` at the table nodes.
    slope: Vec<f64>,
    /// Node spacing in `U`.
    h: f64,
}

impl Default for KolmogorovSampler {
    fn default() -> Self {
        Self::new()
    }
}

impl KolmogorovSampler {
    /// Builds the table (about 4,000 full inversions; a few milliseconds).
    pub fn new() -> Self {
        let h = (U_HI - U_LO) / INTERVALS as f64;
        let mut b = Vec::with_capacity(INTERVALS + 1);
        let mut slope = Vec::with_capacity(INTERVALS + 1);
        for i in 0..=INTERVALS {
            let u = U_LO + h * i as f64;
            let x = invert_full(u);
            b.push(x);
            slope.push(1.0 / kolmogorov::pdf(x));
        }
        Self { b, slope, h }
    }

    /// A process-wide shared table, built on first use.
    pub fn global() -> &'static Self {
        static TABLE: OnceLock<KolmogorovSampler> = OnceLock::new();
        TABLE.get_or_init(Self::new)
    }

    /// `F⁻¹(u)` for `u ∈ [0, 1)`; `u = 0` gives `0`.
    pub fn quantile(&self, u: f64) -> f64 {
        if !(U_LO..U_HI).contains(&u) {
            return if u > 0.0 { invert_full(u) } else { 0.0 };
        }
        let s = (u - U_LO) / self.h;
        let i = (s as usize).min(INTERVALS - 1);
        let t = s - i as f64;
        let start = hermite(
            t,
            self.h,
            self.b[i],
            self.b[i + 1],
            self.slope[i],
            self.slope[i + 1],
        );
        let b = newton_step(start, u);
        // Near the ends of the table F⁻¹ curves sharply on the scale of a table cell (at
        // u = 1 − 2⁻¹⁰ the cell is a quarter of 1 − u), the start is only ~1e-6 accurate, and
        // a second step is needed. It costs one more evaluation on 4 % of the draws.
        if !(0.02..=0.98).contains(&u) {
            newton_step(b, u)
        } else {
            b
        }
    }

    /// Draws one `K` from `rng`.
    pub fn sample<R: RngCore + ?Sized>(&self, rng: &mut R) -> f64 {
        self.quantile(uniform53(rng))
    }
}

/// A uniform on `[0, 1)` with 53 random bits.
pub fn uniform53<R: RngCore + ?Sized>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A uniform on `(0, 1]` with 53 random bits (safe to take the logarithm of).
pub fn uniform53_open0<R: RngCore + ?Sized>(rng: &mut R) -> f64 {
    ((rng.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// One Newton step towards `F(b) = u`, on the cdf residual below the median and the survival
/// residual above it.
fn newton_step(b: f64, u: f64) -> f64 {
    let v = kolmogorov::kolmogorov(b);
    if b <= MEDIAN {
        b - (v.cdf - u) / v.pdf
    } else {
        b + (v.sf - (1.0 - u)) / v.pdf
    }
}

/// Full-precision `F⁻¹(u)` for `0 < u < 1` through the bracketed inversions.
fn invert_full(u: f64) -> f64 {
    let r = if u <= 0.5 {
        kolmogorov::inverse_cdf(u)
    } else {
        kolmogorov::inverse_sf(1.0 - u)
    };
    r.unwrap_or(0.0)
}

/// Cubic Hermite interpolation on one interval of width `h` at fraction `t ∈ [0, 1]`.
fn hermite(t: f64, h: f64, y0: f64, y1: f64, m0: f64, m1: f64) -> f64 {
    let t2 = t * t;
    let t3 = t2 * t;
    let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
    let h10 = t3 - 2.0 * t2 + t;
    let h01 = -2.0 * t3 + 3.0 * t2;
    let h11 = t3 - t2;
    h00 * y0 + h10 * h * m0 + h01 * y1 + h11 * h * m1
}
