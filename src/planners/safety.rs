//! What every per-step safety operation of the SafeDiffuser family shares: reading the normalised
//! waypoint positions out of a sampler step, writing changed positions back, and counting what
//! was done.
//!
//! The operations themselves live in [`super::truncated`], [`super::guidance`] and
//! [`super::safediffuser`]; each is a [`StepHook`] of the sampler, applied at every denoising step
//! (including the last, `t = 0`) before inpainting, to the two position columns of every
//! waypoint of every batch item. Waypoints an operation leaves alone keep the sampler's proposal
//! bit for bit, so with no unsafe set near a plan the filtered sampler returns exactly Diffuser's
//! sample for the same seed.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::diffusion::{DiffusionError, StepHook};

/// Counts of one run (one plan) of a safety operation, summed over denoising steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SafetyStats {
    /// Denoising steps the operation ran at.
    pub steps: u64,
    /// Waypoint positions examined (steps × batch × horizon).
    pub checked: u64,
    /// Waypoint positions the operation changed.
    pub modified: u64,
    /// Per-waypoint quadratic programs posed (SafeDiffuser only; one per examined waypoint).
    pub qps: u64,
    /// QPs whose solution has an active constraint (a non-zero multiplier).
    pub active: u64,
    /// QPs handed to the numerical solver (the others were solved by the feasibility check:
    /// when the reference step already satisfies every constraint it is the optimum).
    pub solver_calls: u64,
    /// Solver results of reduced accuracy (clarabel's `AlmostSolved`), accepted and counted.
    pub reduced_accuracy: u64,
    /// Waypoints where the operation is undefined and left the position unchanged (a projection
    /// from the exact centre of a set, a guidance step along a zero gradient component).
    pub degenerate: u64,
}

impl SafetyStats {
    /// Adds another run's counts.
    pub fn add(&mut self, other: &SafetyStats) {
        self.steps += other.steps;
        self.checked += other.checked;
        self.modified += other.modified;
        self.qps += other.qps;
        self.active += other.active;
        self.solver_calls += other.solver_calls;
        self.reduced_accuracy += other.reduced_accuracy;
        self.degenerate += other.degenerate;
    }
}

/// A sampler hook that is a safety operation, with counts.
pub trait SafetyFilter: StepHook {
    /// The counts since the last [`SafetyFilter::reset`].
    fn stats(&self) -> SafetyStats;
    /// Clears the counts (called before each plan).
    fn reset(&mut self);
}

/// A `(batch, horizon, transition)` step tensor as flat `f32`s with its position columns.
pub(crate) struct Waypoints {
    dims: (usize, usize, usize),
    data: Vec<f32>,
    pos: usize,
    changed: bool,
}

impl Waypoints {
    /// Reads `x`, whose position columns start at `pos` (the action width).
    pub(crate) fn read(x: &Tensor, pos: usize) -> Result<Self, DiffusionError> {
        let dims = x.dims3()?;
        if pos + 2 > dims.2 {
            return Err(DiffusionError::Shape(format!(
                "a transition of width {} has no position columns at {pos}..{}",
                dims.2,
                pos + 2
            )));
        }
        let data = x.flatten_all()?.to_vec1::<f32>()?;
        Ok(Self {
            dims,
            data,
            pos,
            changed: false,
        })
    }

    /// Number of waypoints (batch × horizon).
    pub(crate) fn len(&self) -> usize {
        self.dims.0 * self.dims.1
    }

    /// The normalised position of waypoint `w` (row-major over batch and horizon).
    pub(crate) fn position(&self, w: usize) -> [f64; 2] {
        let o = w * self.dims.2 + self.pos;
        [f64::from(self.data[o]), f64::from(self.data[o + 1])]
    }

    /// Replaces the position of waypoint `w`.
    pub(crate) fn set_position(&mut self, w: usize, z: [f64; 2]) {
        let o = w * self.dims.2 + self.pos;
        self.data[o] = z[0] as f32;
        self.data[o + 1] = z[1] as f32;
        self.changed = true;
    }

    /// The tensor with the changes, or `None` when nothing changed (keep the proposal).
    pub(crate) fn into_replacement(self) -> Result<Option<Tensor>, DiffusionError> {
        if !self.changed {
            return Ok(None);
        }
        Ok(Some(Tensor::from_vec(
            self.data,
            self.dims,
            &candle_core::Device::Cpu,
        )?))
    }
}
