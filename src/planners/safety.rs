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

use crate::diffusion::DiffusionError;
pub use crate::diffusion::{SafetyFilter, SafetyStats};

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
