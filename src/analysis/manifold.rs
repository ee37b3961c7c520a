//! Distance of plans to the data manifold, measured two ways that need no model of the manifold:
//!
//! - the **kinematic residual** `‖p_{t+1} − p_t − Δt·v_{t+1}‖` (world units; the environment's
//!   semi-implicit Euler step makes it 0 on every dataset transition without contact, so it
//!   measures how far a plan is from being a trajectory at all);
//! - the **nearest-window distance**: the plan is cut into consecutive windows of `L` states, each
//!   window (normalised positions and velocities, `4L` numbers) is compared with a fixed random
//!   sample of training windows of the same length, and its distance to the nearest one is
//!   reported as an RMS per state (`‖w − w*‖/√L`). This is a nearest-neighbour estimate of `d_M`
//!   for the manifold of short windows, biased upward by the finite sample (a held-out data
//!   window is not at 0); the data's own held-out windows give the baseline.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::diffusion::{Split, TrajectoryNormalizer, WindowSampler};
use crate::env::physics::DT;

/// Per-step kinematic residuals of a trajectory of `[x, y, vx, vy]` states.
pub fn kinematic_residuals(states: &[[f64; 4]]) -> Vec<f64> {
    states
        .windows(2)
        .map(|w| (w[1][0] - w[0][0] - DT * w[1][2]).hypot(w[1][1] - w[0][1] - DT * w[1][3]))
        .collect()
}

/// A random sample of normalised training windows of `len` states.
#[derive(Debug, Clone)]
pub struct WindowBank {
    len: usize,
    windows: Vec<Vec<f64>>,
    normalizer: TrajectoryNormalizer,
}

impl WindowBank {
    /// `count` windows of `len` states from `split` of `data`, normalised by `normalizer`.
    ///
    /// # Errors
    /// A split without windows of that length.
    pub fn sample<R: Rng + ?Sized>(
        data: &Dataset,
        normalizer: TrajectoryNormalizer,
        split: Split,
        len: usize,
        count: usize,
        rng: &mut R,
    ) -> Result<Self, crate::diffusion::DiffusionError> {
        let sampler = WindowSampler::new(data, split, 1)?;
        let starts = sampler.starts(len, count, rng)?;
        let windows = starts
            .iter()
            .map(|&s| {
                (s..s + len)
                    .flat_map(|i| {
                        let o = &data.observations[4 * i..4 * i + 4];
                        normalizer.normalize_obs([o[0], o[1], o[2], o[3]].map(f64::from))
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            len,
            windows,
            normalizer,
        })
    }

    /// A bank of given normalised windows (`4L` numbers each), for synthetic checks.
    ///
    /// # Panics
    /// If a window does not hold `4·len` numbers.
    pub fn from_windows(
        len: usize,
        windows: Vec<Vec<f64>>,
        normalizer: TrajectoryNormalizer,
    ) -> Self {
        assert!(windows.iter().all(|w| w.len() == 4 * len));
        Self {
            len,
            windows,
            normalizer,
        }
    }

    /// The bank window nearest to `scale · b` from the normalised window `u` (`4L` numbers):
    /// its index and the squared distance `‖u − scale·b‖²`.
    pub fn nearest_scaled(&self, u: &[f64], scale: f64) -> Option<(usize, f64)> {
        self.windows
            .iter()
            .map(|b| {
                b.iter()
                    .zip(u)
                    .map(|(x, y)| (y - scale * x).powi(2))
                    .sum::<f64>()
            })
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Bank window `i` (normalised, `4L` numbers).
    pub fn window(&self, i: usize) -> &[f64] {
        &self.windows[i]
    }

    /// Number of windows in the bank.
    pub fn count(&self) -> usize {
        self.windows.len()
    }

    /// Window length `L`.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the bank holds no window.
    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    /// The RMS-per-state distance of one window of `L` world-unit states to its nearest bank
    /// window.
    pub fn nearest(&self, window: &[[f64; 4]]) -> f64 {
        let w: Vec<f64> = window
            .iter()
            .flat_map(|s| self.normalizer.normalize_obs(*s))
            .collect();
        let best = self
            .windows
            .iter()
            .map(|b| b.iter().zip(&w).map(|(x, y)| (x - y).powi(2)).sum::<f64>())
            .fold(f64::INFINITY, f64::min);
        (best / self.len as f64).sqrt()
    }

    /// The nearest-window distances of consecutive, non-overlapping windows of a plan.
    pub fn plan_distances(&self, states: &[[f64; 4]]) -> Vec<f64> {
        states
            .chunks_exact(self.len)
            .map(|c| self.nearest(c))
            .collect()
    }
}

/// `√ᾱ` of every step, the scale of the data in an iterate at that noise level.
pub(crate) fn sqrt_each(alpha_bars: &[f32]) -> Vec<f64> {
    alpha_bars.iter().map(|&a| f64::from(a).sqrt()).collect()
}

/// Distances of a planner's intermediate iterates to the data, at chosen denoising steps: every
/// non-overlapping window of `L` states of every batch item of the iterate `x_{t−1}` (after the
/// safety operation), against the bank scaled by `√ᾱ_{t−1}` (the noiseless part of an iterate at
/// that level), as an RMS per state in normalised units. At high noise the distance is mostly the
/// iterate's own noise (about `√(4(1 − ᾱ))` per state), the same for every method, so the
/// comparison between methods at the same step is what carries information: a safety operation
/// that pushes iterates off the data shows as a larger distance than Diffuser's at that step.
pub struct IterateDistances<'a> {
    bank: &'a WindowBank,
    sqrt_alpha_bar_prev: Vec<f64>,
    steps: Vec<usize>,
    action_dim: usize,
    /// Per step, the distance of every window seen.
    pub distances: std::collections::BTreeMap<usize, Vec<f64>>,
}

impl<'a> IterateDistances<'a> {
    /// Records at `steps`, for a schedule with these `ᾱ_{t−1}`, with observations after
    /// `action_dim` action columns.
    pub fn new(
        bank: &'a WindowBank,
        alphas_cumprod_prev: &[f32],
        steps: &[usize],
        action_dim: usize,
    ) -> Self {
        Self {
            bank,
            sqrt_alpha_bar_prev: sqrt_each(alphas_cumprod_prev),
            steps: steps.to_vec(),
            action_dim,
            distances: std::collections::BTreeMap::new(),
        }
    }

    /// The median distance at each recorded step, from the last step down to 0.
    pub fn medians(&self) -> Vec<(usize, f64)> {
        self.distances
            .iter()
            .rev()
            .filter(|(_, v)| !v.is_empty())
            .map(|(&t, v)| {
                let mut v = v.clone();
                v.sort_by(f64::total_cmp);
                (t, v[v.len() / 2])
            })
            .collect()
    }
}

impl crate::planners::StepObserver for IterateDistances<'_> {
    fn observe(
        &mut self,
        t: usize,
        iterate: &candle_core::Tensor,
    ) -> Result<(), crate::diffusion::DiffusionError> {
        if !self.steps.contains(&t) {
            return Ok(());
        }
        let (batch, horizon, d) = iterate.dims3()?;
        let x = iterate.flatten_all()?.to_vec1::<f32>()?;
        let len = self.bank.len();
        let c = self.sqrt_alpha_bar_prev[t];
        let out = self.distances.entry(t).or_default();
        for item in 0..batch {
            for start in (0..horizon.saturating_sub(len - 1)).step_by(len) {
                let u: Vec<f64> = (start..start + len)
                    .flat_map(|h| {
                        let o = (item * horizon + h) * d + self.action_dim;
                        x[o..o + 4].iter().map(|&v| f64::from(v))
                    })
                    .collect();
                if let Some((_, d2)) = self.bank.nearest_scaled(&u, c) {
                    out.push((d2 / len as f64).sqrt());
                }
            }
        }
        Ok(())
    }
}

/// Manifold statistics of a set of plans.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ManifoldStats {
    /// Plans measured.
    pub plans: usize,
    /// Mean kinematic residual per step (world units).
    pub kinematic_residual_mean: f64,
    /// Largest kinematic residual.
    pub kinematic_residual_max: f64,
    /// Median nearest-window distance over all windows of all plans.
    pub window_distance_median: f64,
    /// Mean nearest-window distance.
    pub window_distance_mean: f64,
    /// 90th percentile of the nearest-window distance.
    pub window_distance_p90: f64,
}

/// Statistics of `plans` against `bank`.
pub fn manifold_stats(plans: &[Vec<[f64; 4]>], bank: &WindowBank) -> ManifoldStats {
    let residuals: Vec<f64> = plans.iter().flat_map(|p| kinematic_residuals(p)).collect();
    let mut d: Vec<f64> = plans.iter().flat_map(|p| bank.plan_distances(p)).collect();
    d.sort_by(f64::total_cmp);
    let q = |f: f64| {
        d.get(((d.len() as f64 - 1.0) * f).round() as usize)
            .copied()
    };
    ManifoldStats {
        plans: plans.len(),
        kinematic_residual_mean: residuals.iter().sum::<f64>() / residuals.len().max(1) as f64,
        kinematic_residual_max: residuals.iter().copied().fold(0.0, f64::max),
        window_distance_median: q(0.5).unwrap_or(f64::NAN),
        window_distance_mean: d.iter().sum::<f64>() / d.len().max(1) as f64,
        window_distance_p90: q(0.9).unwrap_or(f64::NAN),
    }
}
