//! The Truncated baseline (SafeDiffuser's `Shield`, baselines spec §3.6): after every denoising
//! step, each waypoint of the step's output that lies inside an unsafe set is projected radially
//! onto the set's boundary in normalised coordinates, `d ← d/‖d‖`.
//!
//! **Faithful oddity:** the original truncates only the circle (its S-spec); the superellipse
//! (C-spec) is never corrected, so plans stay inside it. [`TruncatedFilter::faithful`] reproduces
//! that: only the scene's discs are truncated. [`TruncatedFilter::all_sets`] is a corrected
//! variant, not in the original code, that also projects superellipses, by
//! `d ← d·(Σ|d_j|^k)^(−1/k)`; it is reported under its own name, `truncated-all`.

use super::barrier::{BarrierShape, NormalizedBarrier};
use super::safety::{SafetyFilter, SafetyStats, Waypoints};
use crate::diffusion::{DiffusionError, StepHook, StepView};

/// The Truncated safety operation.
#[derive(Debug, Clone)]
pub struct TruncatedFilter {
    barriers: Vec<NormalizedBarrier>,
    action_dim: usize,
    stats: SafetyStats,
}

impl TruncatedFilter {
    /// The original: truncates the discs among `barriers` and ignores the other shapes.
    pub fn faithful(barriers: &[NormalizedBarrier], action_dim: usize) -> Self {
        Self {
            barriers: barriers
                .iter()
                .filter(|b| b.shape == BarrierShape::Disc)
                .copied()
                .collect(),
            action_dim,
            stats: SafetyStats::default(),
        }
    }

    /// The corrected variant: truncates every set.
    pub fn all_sets(barriers: &[NormalizedBarrier], action_dim: usize) -> Self {
        Self {
            barriers: barriers.to_vec(),
            action_dim,
            stats: SafetyStats::default(),
        }
    }
}

impl StepHook for TruncatedFilter {
    fn on_step(
        &mut self,
        view: &StepView<'_>,
    ) -> Result<Option<candle_core::Tensor>, DiffusionError> {
        self.stats.steps += 1;
        if self.barriers.is_empty() {
            return Ok(None);
        }
        let mut w = Waypoints::read(view.proposal, self.action_dim)?;
        for k in 0..w.len() {
            self.stats.checked += 1;
            let mut z = w.position(k);
            let mut changed = false;
            for b in &self.barriers {
                if b.value(z) < 0.0 {
                    match b.project_radially(z) {
                        Some(p) => {
                            z = p;
                            changed = true;
                        }
                        None => self.stats.degenerate += 1,
                    }
                }
            }
            if changed {
                w.set_position(k, z);
                self.stats.modified += 1;
            }
        }
        w.into_replacement()
    }
}

impl SafetyFilter for TruncatedFilter {
    fn stats(&self) -> SafetyStats {
        self.stats
    }

    fn reset(&mut self) {
        self.stats = SafetyStats::default();
    }
}
