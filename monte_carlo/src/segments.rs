//! Monte Carlo of Theorem 2's event: some segment of an anchored path leaves the `δ`-tube.
//!
//! # Statement
//!
//! In standard units (`σ = 1`, `H = 1`, so `δ = a`), a path over `[0, 1]` pinned at the
//! `M + 1` anchors `j/M` is a concatenation of `M` independent bridges of duration `1/M`
//! (Markov property). It leaves the tube `|x| ≤ a` with probability `P_ex(M) = 1 − (1 − Q(a√M))^M`.
//!
//! Two simulators of that event:
//!
//! * [`violates_by_segments`]: `M` exact draws of `K`, violation iff some `K_j > a√M`.
//! * [`violates_full_path`]: a Brownian motion on a grid of `n` steps per segment, pinned by
//!   removing the piecewise-linear interpolant of its anchor values, then an exact continuous-time
//!   violation indicator drawn as a Bernoulli of the Rao–Blackwellised probability
//!   `1 − Π_i P_i` (see [`crate::bridge::rb_exit_probability`]). This one does not assume the
//!   independence of segments: it checks it.

use crate::bridge::{no_exit_probability, rb_exit_probability};
use crate::error::{self, Result};
use crate::parallel::{self, Counts};
use crate::sampler::{KolmogorovSampler, uniform53};
use rand::Rng;
use rand_distr::StandardNormal;

/// Whether `segments` exact bridge draws exceed `a√M` in some segment.
pub fn violates_by_segments<R: Rng + ?Sized>(rng: &mut R, a: f64, segments: u64) -> bool {
    let threshold = a * (segments as f64).sqrt();
    let sampler = KolmogorovSampler::global();
    // Draw all segments so the stream consumption does not depend on the outcome.
    let mut any = false;
    for _ in 0..segments {
        any |= sampler.sample(rng) > threshold;
    }
    any
}

/// Whether a full pinned path (grid of `steps_per_segment` per segment, exact correction between
/// grid points) leaves the tube `|x| ≤ a`.
pub fn violates_full_path<R: Rng + ?Sized>(
    rng: &mut R,
    a: f64,
    segments: usize,
    steps_per_segment: usize,
) -> bool {
    let n = segments * steps_per_segment;
    let h = 1.0 / n as f64;
    let sd = h.sqrt();
    let mut w = vec![0.0; n + 1];
    for i in 1..=n {
        let z: f64 = rng.sample(StandardNormal);
        w[i] = w[i - 1] + sd * z;
    }
    let mut stay = 1.0;
    for j in 0..segments {
        let start = j * steps_per_segment;
        let end = start + steps_per_segment;
        let (w0, w1) = (w[start], w[end]);
        let residual: Vec<f64> = (start..=end)
            .map(|i| {
                let t = (i - start) as f64 / steps_per_segment as f64;
                w[i] - (w0 + t * (w1 - w0))
            })
            .collect();
        stay *= 1.0 - rb_exit_probability(&residual, a, 1.0, h);
    }
    uniform53(rng) >= stay
}

/// Counts of [`violates_by_segments`] over `samples` paths.
pub fn count_by_segments(a: f64, segments: u64, samples: u64, seed: u64) -> Result<Counts> {
    error::positive("a", a)?;
    error::count_at_least("segments", segments, 1, "segments >= 1")?;
    error::count_at_least("samples", samples, 1, "samples >= 1")?;
    Ok(parallel::count_events(seed, samples, |rng| {
        violates_by_segments(rng, a, segments)
    }))
}

/// Counts of [`violates_full_path`] over `samples` paths.
pub fn count_full_path(
    a: f64,
    segments: usize,
    steps_per_segment: usize,
    samples: u64,
    seed: u64,
) -> Result<Counts> {
    error::positive("a", a)?;
    error::count_at_least("segments", segments as u64, 1, "segments >= 1")?;
    error::count_at_least(
        "steps_per_segment",
        steps_per_segment as u64,
        1,
        "steps_per_segment >= 1",
    )?;
    error::count_at_least("samples", samples, 1, "samples >= 1")?;
    Ok(parallel::count_events(seed, samples, |rng| {
        violates_full_path(rng, a, segments, steps_per_segment)
    }))
}

/// The no-exit probability of one standard segment of duration `1/M` for the tube `|x| < a`:
/// `1 − Q(a√M)`, through the images formula (an identity the tests check).
pub fn segment_no_exit(a: f64, segments: u64) -> f64 {
    no_exit_probability(0.0, 0.0, -a, a, 1.0, 1.0 / segments as f64)
}
