//! Brownian bridges on `[0, Δt]` with diffusion coefficient `σ²`: exact samplers, grid paths,
//! the two-barrier no-exit probability and the grid-plus-exact-correction estimator.
//!
//! # Statements
//!
//! * Scaling: `B_t = σ√Δt B°_{t/Δt}`, so `sup |B| = σ√Δt K` and
//!   `P(sup |B| > β) = Q(β/(σ√Δt))` ([`BridgeScale`]).
//! * One-sided maximum of a bridge from `x` to `y` over time `h`: for `m ≥ max(x, y)`,
//!   `P(max B > m) = exp(−2(m − x)(m − y)/(σ²h))`, sampled exactly by
//!   `m = ½(x + y + √((y − x)² − 2σ²h ln U))` ([`pinned_max_exceeds`], [`sample_pinned_max`]).
//! * Two barriers `L < x, y < U`, `w = U − L`, `s = σ²h` (method of images):
//!   `P(L < B < U on [0, h]) = Σ_{k∈ℤ} [e^{−((y−x+2kw)² − (y−x)²)/(2s)} − e^{−((y+x−2U+2kw)² − (y−x)²)/(2s)}]`
//!   ([`no_exit_probability`]). At `x = y = 0`, `U = −L = b`, `s = 1` it equals `1 − Q(b)`.
//! * Rao–Blackwellisation: given a bridge on a grid of `n` steps, the sub-bridges between grid
//!   points are independent bridges, so `P(sup |B| ≥ b | grid) = 1 − Π_i P_i` with `P_i` the
//!   two-barrier no-exit probability of step `i` (and `1` if a grid point is already outside).
//!   Averaging this over grid paths is unbiased for `Q` at any `n` ([`rb_exit_probability`]).
//!
//! # Assumptions
//!
//! Scalar bridges. For `ℝ^d` residuals apply the results per coordinate with a union bound.
//!
//! # Departures from the paper
//!
//! The paper states only the Lemma's bound; the exact laws here are what the tests compare
//! Monte-Carlo estimates with.

use crate::error::{self, Result};
use crate::kolmogorov;
use crate::sampler::{KolmogorovSampler, uniform53_open0};
use rand::Rng;
use rand_distr::StandardNormal;

/// The scale of a bridge on `[0, dt]` with diffusion coefficient `sigma²`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BridgeScale {
    sigma: f64,
    dt: f64,
}

impl BridgeScale {
    /// Validates `sigma > 0` and `dt > 0`.
    pub fn new(sigma: f64, dt: f64) -> Result<Self> {
        Ok(Self {
            sigma: error::positive("sigma", sigma)?,
            dt: error::positive("dt", dt)?,
        })
    }

    /// The diffusion coefficient's square root `σ`.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// The duration `Δt`.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// `σ√Δt`, the factor between `sup |B|` and `K`.
    pub fn scale(&self) -> f64 {
        self.sigma * self.dt.sqrt()
    }

    /// The exact `P(sup |B| > beta) = Q(beta / (σ√Δt))`.
    pub fn sup_abs_exceeds(&self, beta: f64) -> f64 {
        kolmogorov::sf(beta / self.scale())
    }

    /// One exact draw of `sup_{[0,Δt]} |B|`.
    pub fn sample_sup_abs<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        self.scale() * KolmogorovSampler::global().sample(rng)
    }

    /// A bridge path at `n + 1` equally spaced times `0, Δt/n, …, Δt` (both ends 0), exact in law
    /// at the grid points: a Brownian motion with its chord removed, `B_i = W_i − (i/n) W_n`.
    pub fn grid_path<R: Rng + ?Sized>(&self, rng: &mut R, n: usize) -> Vec<f64> {
        let mut path = vec![0.0; n + 1];
        self.fill_grid_path(rng, &mut path);
        path
    }

    /// Fills `path` (length `n + 1 ≥ 2`) with a grid bridge, as [`BridgeScale::grid_path`].
    pub fn fill_grid_path<R: Rng + ?Sized>(&self, rng: &mut R, path: &mut [f64]) {
        let n = path.len() - 1;
        let step_sd = self.sigma * (self.dt / n as f64).sqrt();
        path[0] = 0.0;
        for i in 1..=n {
            let z: f64 = rng.sample(StandardNormal);
            path[i] = path[i - 1] + step_sd * z;
        }
        let end = path[n];
        for (i, x) in path.iter_mut().enumerate() {
            *x -= end * i as f64 / n as f64;
        }
    }

    /// The time step of a grid of `n` steps, `Δt/n`.
    pub fn grid_step(&self, n: usize) -> f64 {
        self.dt / n as f64
    }
}

/// `P(max_{[0,h]} B > m)` for a bridge from `x` to `y` over time `h` with diffusion coefficient
/// `sigma²`: `exp(−2(m − x)(m − y)/(σ²h))` when `m ≥ max(x, y)`, else 1.
pub fn pinned_max_exceeds(x: f64, y: f64, m: f64, sigma: f64, h: f64) -> f64 {
    if m <= x.max(y) {
        return 1.0;
    }
    (-2.0 * (m - x) * (m - y) / (sigma * sigma * h)).exp()
}

/// One exact draw of `max_{[0,h]} B` for a bridge from `x` to `y` over time `h`.
pub fn sample_pinned_max<R: Rng + ?Sized>(rng: &mut R, x: f64, y: f64, sigma: f64, h: f64) -> f64 {
    let u = uniform53_open0(rng);
    let d = y - x;
    0.5 * (x + y + (d * d - 2.0 * sigma * sigma * h * u.ln()).sqrt())
}

/// The method-of-images series of a bridge from `x` to `y` over time `h` between two barriers.
struct Images {
    /// `σ²h`.
    s: f64,
    /// The barriers' distance.
    w: f64,
    /// `y − x`.
    d: f64,
    /// `x + y − 2·upper`.
    e: f64,
}

impl Images {
    fn new(x: f64, y: f64, lower: f64, upper: f64, sigma: f64, h: f64) -> Self {
        Self {
            s: sigma * sigma * h,
            w: upper - lower,
            d: y - x,
            e: y + x - 2.0 * upper,
        }
    }

    /// The image pair of order `k`.
    fn term(&self, k: f64) -> f64 {
        let (s, w, d) = (self.s, self.w, self.d);
        let a = d + 2.0 * k * w;
        let c = self.e + 2.0 * k * w;
        (-(a * a - d * d) / (2.0 * s)).exp() - (-(c * c - d * d) / (2.0 * s)).exp()
    }

    /// `1 − term(0)`: the upper barrier's first image, `e^{−(e² − d²)/(2s)}`.
    fn first_exit(&self) -> f64 {
        (-(self.e * self.e - self.d * self.d) / (2.0 * self.s)).exp()
    }
}

/// `P(lower < B_t < upper for all t ∈ [0, h])` for a bridge from `x` to `y` over time `h` with
/// diffusion coefficient `sigma²`, by the method of images. Zero if an endpoint is outside.
pub fn no_exit_probability(x: f64, y: f64, lower: f64, upper: f64, sigma: f64, h: f64) -> f64 {
    if !(x > lower && x < upper && y > lower && y < upper) {
        return 0.0;
    }
    let images = Images::new(x, y, lower, upper, sigma, h);
    let (w, s) = (images.w, images.s);
    let term = |k: f64| images.term(k);
    let mut sum = term(0.0);
    for k in 1..1000 {
        let k = f64::from(k);
        let pair = term(k) + term(-k);
        sum += pair;
        // Terms decay like e^{−2k²w²/s}; once both images of order k are negligible, stop.
        if pair.abs() < 1e-18 && (2.0 * k * k * w * w / s) > 40.0 {
            break;
        }
    }
    sum.clamp(0.0, 1.0)
}

/// `1 − no_exit_probability(x, y, lower, upper, sigma, h)`, computed without forming the
/// difference from 1, so that an exit probability of 10⁻³⁰ keeps its relative precision: the
/// series is the first image term of the upper barrier less the remaining image pairs.
pub fn exit_probability(x: f64, y: f64, lower: f64, upper: f64, sigma: f64, h: f64) -> f64 {
    if !(x > lower && x < upper && y > lower && y < upper) {
        return 1.0;
    }
    let images = Images::new(x, y, lower, upper, sigma, h);
    let (w, s) = (images.w, images.s);
    let term = |k: f64| images.term(k);
    // 1 − term(0) = e^{−(e² − d²)/(2s)}.
    let mut exit = images.first_exit();
    for k in 1..1000 {
        let k = f64::from(k);
        let pair = term(k) + term(-k);
        exit -= pair;
        if pair.abs() < 1e-300 || (pair.abs() < 1e-18 * exit && (2.0 * k * k * w * w / s) > 40.0) {
            break;
        }
    }
    exit.clamp(0.0, 1.0)
}

/// The Rao–Blackwellised exit probability `P(sup |B| ≥ b | grid)` for a grid path with time step
/// `h` between points: 1 if a grid point has `|x| ≥ b`, else `1 − Π_i (1 − e_i)` with `e_i` the
/// sub-bridges' exit probabilities, computed as `−expm1(Σ ln(1 − e_i))` so that rare events
/// (`P ≈ 10⁻⁸` and below) are not lost to rounding, as `1 − Π_i P_i` loses them.
pub fn rb_exit_probability(path: &[f64], b: f64, sigma: f64, h: f64) -> f64 {
    if path.iter().any(|x| x.abs() >= b) {
        return 1.0;
    }
    let ln_stay: f64 = path
        .windows(2)
        .map(|w| (-exit_probability(w[0], w[1], -b, b, sigma, h)).ln_1p())
        .sum();
    -ln_stay.exp_m1()
}

/// The largest `|x|` on a grid path (the raw, downward-biased estimate of `sup |B|`).
pub fn grid_max_abs(path: &[f64]) -> f64 {
    path.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// One exact draw of the continuous `sup |B|` conditional on the grid values of the path.
///
/// Given the grid, the sub-bridges are independent, so `P(sup |B| ≤ m | grid) = Π_i P_i(m)` with
/// barriers `±m`; the draw inverts this by bisection in `m`. By construction it is at least the
/// grid maximum (the coupling of theory.md's check 8).
pub fn sample_sup_given_grid<R: Rng + ?Sized>(
    rng: &mut R,
    path: &[f64],
    sigma: f64,
    h: f64,
) -> f64 {
    let ln_u = uniform53_open0(rng).ln();
    let ln_stay = |m: f64| -> f64 {
        path.windows(2)
            .map(|w| no_exit_probability(w[0], w[1], -m, m, sigma, h).ln())
            .sum()
    };
    let mut lo = grid_max_abs(path);
    let mut width = sigma * h.sqrt();
    let mut hi = lo + width;
    while ln_stay(hi) < ln_u {
        lo = hi;
        width *= 2.0;
        hi = lo + width;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if ln_stay(mid) < ln_u {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-13 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// One draw of the midpoint of a bridge from `x` to `y` over time `h`: `N((x + y)/2, σ²h/4)`.
pub fn sample_midpoint<R: Rng + ?Sized>(rng: &mut R, x: f64, y: f64, sigma: f64, h: f64) -> f64 {
    let z: f64 = rng.sample(StandardNormal);
    0.5 * (x + y) + 0.5 * sigma * h.sqrt() * z
}

/// Refines a grid path with time step `h` to step `h/2` by drawing every midpoint from its exact
/// conditional law; the result is a grid path of twice as many steps, coupled to the input.
pub fn refine_path<R: Rng + ?Sized>(rng: &mut R, path: &[f64], sigma: f64, h: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(2 * path.len() - 1);
    out.push(path[0]);
    for w in path.windows(2) {
        out.push(sample_midpoint(rng, w[0], w[1], sigma, h));
        out.push(w[1]);
    }
    out
}
