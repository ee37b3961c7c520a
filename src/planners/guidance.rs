//! The "Classifier Guidance" baseline as the SafeDiffuser code implements it (`GD`, baselines spec
//! §3.7): after every denoising step, each waypoint of the step's output whose barrier value is
//! below the margin 0.1 (the first such set in the scene's order takes precedence) is moved, on
//! each position axis `j`, by `z_j ← z_j + 0.001 · 0.2 / (∂h/∂z_j)`.
//!
//! **Faithful oddities:** the step *divides* by each gradient component instead of multiplying,
//! so it is large where the gradient is small and tiny near the boundary (about 1e-5 to 1e-3
//! normalised units per step), and there is no learned classifier and no `σ_t²` scaling. A zero
//! gradient component would divide by zero; such components are left unchanged and counted as
//! degenerate. Near a set's axis, where one component is tiny but not zero, the step explodes, as
//! in the original.

use super::barrier::NormalizedBarrier;
use super::safety::{SafetyFilter, SafetyStats, Waypoints};
use crate::diffusion::{DiffusionError, StepHook, StepView};

/// The barrier value below which the original code guides.
pub const GUIDANCE_MARGIN: f64 = 0.1;
/// The numerator of the original's per-axis step, `0.001 · 0.2`.
pub const GUIDANCE_STEP: f64 = 0.001 * 0.2;

/// The guidance operation.
#[derive(Debug, Clone)]
pub struct GuidanceFilter {
    barriers: Vec<NormalizedBarrier>,
    action_dim: usize,
    stats: SafetyStats,
}

impl GuidanceFilter {
    /// Guidance away from `barriers`.
    pub fn new(barriers: &[NormalizedBarrier], action_dim: usize) -> Self {
        Self {
            barriers: barriers.to_vec(),
            action_dim,
            stats: SafetyStats::default(),
        }
    }
}

impl StepHook for GuidanceFilter {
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
            let z = w.position(k);
            let Some(b) = self.barriers.iter().find(|b| b.value(z) < GUIDANCE_MARGIN) else {
                continue;
            };
            let g = b.gradient(z);
            let mut next = z;
            for j in 0..2 {
                if g[j] == 0.0 {
                    self.stats.degenerate += 1;
                } else {
                    next[j] += GUIDANCE_STEP / g[j];
                }
            }
            if next != z {
                w.set_position(k, next);
                self.stats.modified += 1;
            }
        }
        w.into_replacement()
    }
}

impl SafetyFilter for GuidanceFilter {
    fn stats(&self) -> SafetyStats {
        self.stats
    }

    fn reset(&mut self) {
        self.stats = SafetyStats::default();
    }
}
