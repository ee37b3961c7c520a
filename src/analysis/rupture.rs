//! Rupture dominance in guided sampling (Theorem 1's condition `‖f_safe‖ > ‖s‖` at a state).
//!
//! Theorem 1 writes one sampling step as `τ' = τ + η(s(τ) + f_safe(τ)) + √η z`. A DDPM reverse
//! step has the same form with step size `η_t = β_t`: its mean is
//! `(x_t + β_t ŝ_t)/√α_t` with the learned score `ŝ_t = −(x_t − √ᾱ_t x̂₀)/(1 − ᾱ_t)` (Tweedie,
//! [`crate::diffusion::StepView::score`]) and its noise has variance `σ̃_t² ≈ β_t`. A safety
//! operation that moves a waypoint's position by `Δ` after the step therefore applies the force
//! `f_safe = Δ/β_t` per unit step. For every **constraint-active state** (a waypoint whose position
//! the operation changed at a step) this module records `‖f_safe‖`, `‖ŝ‖` restricted to the same
//! two position coordinates (normalised), and their ratio `‖Δ‖/(β_t‖ŝ‖)`: dominance is ratio > 1.
//!
//! What is and is not measurable on a learned model: the score is the network's estimate, not the
//! data distribution's; the manifold `M`, its normal `n` and the distance `d_M` are not known, so
//! `n^⊤ f` (the quantity the corrected theorem needs, theory spec §3.3.4) is not measured here,
//! only the norms the paper's condition compares; and the ratio is per waypoint in position
//! coordinates, while the network's state is the whole trajectory tensor.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::diffusion::{DiffusionError, StepHook, StepView};
use crate::planners::SafetyFilter;

/// One constraint-active state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepForce {
    /// Denoising step `t`.
    pub t: usize,
    /// Waypoint index (row-major over batch and horizon).
    pub waypoint: usize,
    /// `‖f_safe‖ = ‖Δ‖/β_t`.
    pub force: f64,
    /// `‖ŝ‖` on the same coordinates.
    pub score: f64,
}

impl StepForce {
    /// `‖f_safe‖/‖ŝ‖` (∞ where the score vanishes).
    pub fn ratio(&self) -> f64 {
        if self.score > 0.0 {
            self.force / self.score
        } else {
            f64::INFINITY
        }
    }
}

/// Wraps a safety operation and records the force it applies against the score.
pub struct RuptureRecorder<'a> {
    inner: &'a mut dyn SafetyFilter,
    action_dim: usize,
    /// Every constraint-active state, in sampling order.
    pub records: Vec<StepForce>,
}

impl<'a> RuptureRecorder<'a> {
    /// Records `inner`, whose position columns start at `action_dim`.
    pub fn new(inner: &'a mut dyn SafetyFilter, action_dim: usize) -> Self {
        Self {
            inner,
            action_dim,
            records: Vec::new(),
        }
    }
}

fn flat(x: &Tensor) -> Result<(Vec<f32>, usize), DiffusionError> {
    let d = x.dims3()?.2;
    Ok((x.flatten_all()?.to_vec1::<f32>()?, d))
}

impl StepHook for RuptureRecorder<'_> {
    fn on_step(&mut self, view: &StepView<'_>) -> Result<Option<Tensor>, DiffusionError> {
        let out = self.inner.on_step(view)?;
        let Some(new) = &out else {
            return Ok(out);
        };
        let (p, d) = flat(view.proposal)?;
        let (n, _) = flat(new)?;
        let (s, _) = flat(&view.score()?)?;
        let beta = f64::from(view.schedule.betas()[view.t]);
        let a = self.action_dim;
        for w in 0..p.len() / d {
            let o = w * d + a;
            let dx = f64::from(n[o]) - f64::from(p[o]);
            let dy = f64::from(n[o + 1]) - f64::from(p[o + 1]);
            if dx == 0.0 && dy == 0.0 {
                continue;
            }
            self.records.push(StepForce {
                t: view.t,
                waypoint: w,
                force: dx.hypot(dy) / beta,
                score: f64::from(s[o]).hypot(f64::from(s[o + 1])),
            });
        }
        Ok(out)
    }
}

/// One episode's rupture statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRupture {
    /// Constraint-active states.
    pub active: usize,
    /// Of which the force exceeds the score.
    pub dominated: usize,
    /// Median ratio over active states (`None` without any).
    pub median_ratio: Option<f64>,
    /// Largest ratio.
    pub max_ratio: Option<f64>,
    /// Longest run of consecutive denoising steps with at least one dominated state.
    pub longest_dominated_run: usize,
}

impl EpisodeRupture {
    /// Statistics of one sampling run's records.
    pub fn from_records(records: &[StepForce]) -> Self {
        let mut ratios: Vec<f64> = records.iter().map(StepForce::ratio).collect();
        ratios.sort_by(f64::total_cmp);
        let mut steps: Vec<usize> = records
            .iter()
            .filter(|r| r.ratio() > 1.0)
            .map(|r| r.t)
            .collect();
        steps.sort_unstable();
        steps.dedup();
        let (mut best, mut run) = (0usize, 0usize);
        for (i, &t) in steps.iter().enumerate() {
            run = if i > 0 && steps[i - 1] + 1 == t {
                run + 1
            } else {
                1
            };
            best = best.max(run);
        }
        Self {
            active: records.len(),
            dominated: records.iter().filter(|r| r.ratio() > 1.0).count(),
            median_ratio: ratios.get(ratios.len() / 2).copied(),
            max_ratio: ratios.last().copied(),
            longest_dominated_run: best,
        }
    }
}

/// Rupture statistics over episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RuptureSummary {
    /// Episodes.
    pub episodes: usize,
    /// Episodes with at least one constraint-active state.
    pub episodes_active: usize,
    /// Fraction of all episodes with at least one dominated state (the paper: every episode).
    pub fraction_dominated: f64,
    /// Median ratio over all active states (the paper: 78.7).
    pub median_ratio: Option<f64>,
    /// Largest ratio (the paper: above 4000).
    pub max_ratio: Option<f64>,
    /// Fraction of active states that are dominated.
    pub dominated_state_fraction: Option<f64>,
    /// Median over episodes with a dominated state of the longest dominated run (steps).
    pub median_longest_run: Option<usize>,
}

/// Aggregates episodes; `all` holds every episode's records concatenated (for the pooled median).
pub fn summarize_rupture(per_episode: &[EpisodeRupture], all: &[StepForce]) -> RuptureSummary {
    let e = per_episode.len();
    let mut ratios: Vec<f64> = all.iter().map(StepForce::ratio).collect();
    ratios.sort_by(f64::total_cmp);
    let mut runs: Vec<usize> = per_episode
        .iter()
        .filter(|r| r.dominated > 0)
        .map(|r| r.longest_dominated_run)
        .collect();
    runs.sort_unstable();
    RuptureSummary {
        episodes: e,
        episodes_active: per_episode.iter().filter(|r| r.active > 0).count(),
        fraction_dominated: per_episode.iter().filter(|r| r.dominated > 0).count() as f64
            / e.max(1) as f64,
        median_ratio: ratios.get(ratios.len() / 2).copied(),
        max_ratio: ratios.last().copied(),
        dominated_state_fraction: (!all.is_empty())
            .then(|| all.iter().filter(|r| r.ratio() > 1.0).count() as f64 / all.len() as f64),
        median_longest_run: runs.get(runs.len() / 2).copied(),
    }
}

/// Plans every episode with a guided planner, recording its forces; per-episode statistics and
/// the summary.
///
/// # Errors
/// Planner errors, with the episode named.
pub fn measure_rupture(
    planner: &mut crate::planners::DiffuserPlanner,
    episodes: &[crate::eval::Episode],
) -> Result<(Vec<EpisodeRupture>, RuptureSummary), crate::planners::PlanError> {
    use rand::SeedableRng;
    let mut per_episode = Vec::with_capacity(episodes.len());
    let mut all = Vec::new();
    for e in episodes {
        let query = crate::planners::Query {
            start: crate::env::State::new(e.start, [0.0, 0.0]),
            goal: e.goal,
        };
        let (_, records) = planner
            .plan_recording_forces(&query, &mut rand_chacha::ChaCha8Rng::seed_from_u64(e.seed))?;
        per_episode.push(EpisodeRupture::from_records(&records));
        all.extend(records);
    }
    let summary = summarize_rupture(&per_episode, &all);
    Ok((per_episode, summary))
}
