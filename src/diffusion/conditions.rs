//! Conditioning by inpainting: pinned state values at given time indices, per batch item.
//!
//! A trajectory step is `[action (action_dim) | state (transition − action_dim)]`, as in Diffuser.
//! A condition pins the state part of step `time` of one batch item; actions are never pinned.
//! Inpainting selects, entry by entry, the pinned value or the input (`where_cond`), so pinned
//! entries equal their condition exactly and the others are untouched.

use candle_core::{Device, Tensor};

use super::DiffusionError;

/// Per-item inpainting conditions for a `(batch, horizon, transition)` batch.
#[derive(Clone, Debug)]
pub struct Conditions {
    batch: usize,
    horizon: usize,
    transition_dim: usize,
    action_dim: usize,
    mask: Vec<u8>,
    values: Vec<f32>,
}

impl Conditions {
    /// No conditions yet, for a batch of the given shape whose first `action_dim` features are
    /// actions.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] when `action_dim ≥ transition_dim` (no state to pin) or the horizon
    /// is zero.
    pub fn new(
        batch: usize,
        horizon: usize,
        transition_dim: usize,
        action_dim: usize,
    ) -> Result<Self, DiffusionError> {
        if horizon == 0 {
            return Err(DiffusionError::Shape(
                "conditions need a horizon of at least one step".into(),
            ));
        }
        if action_dim >= transition_dim {
            return Err(DiffusionError::Shape(format!(
                "action_dim {action_dim} leaves no state in a transition of width {transition_dim}"
            )));
        }
        let n = batch * horizon * transition_dim;
        Ok(Self {
            batch,
            horizon,
            transition_dim,
            action_dim,
            mask: vec![0; n],
            values: vec![0.0; n],
        })
    }

    /// Diffuser's goal conditioning, taken from the windows themselves: each item's first and last
    /// states are pinned (`{0: s₀, H−1: s_{H−1}}`). `x0` is `(batch, horizon, transition)`.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] for a tensor that is not rank 3 or an `action_dim` that leaves no
    /// state.
    pub fn endpoints(x0: &Tensor, action_dim: usize) -> Result<Self, DiffusionError> {
        let (batch, horizon, width) = x0.dims3().map_err(|_| {
            DiffusionError::Shape(format!(
                "windows must be (batch, horizon, transition), got {:?}",
                x0.dims()
            ))
        })?;
        let mut c = Self::new(batch, horizon, width, action_dim)?;
        let data: Vec<f32> = x0.flatten_all()?.to_vec1()?;
        for item in 0..batch {
            for time in [0, horizon - 1] {
                let start = (item * horizon + time) * width;
                c.pin(item, time, &data[start + action_dim..start + width])?;
            }
        }
        Ok(c)
    }

    /// Pins the state of step `time` of batch item `item` to `state`.
    ///
    /// # Errors
    /// [`DiffusionError::Condition`] for an item or time outside the batch, or a state of the wrong
    /// width.
    pub fn pin(&mut self, item: usize, time: usize, state: &[f32]) -> Result<(), DiffusionError> {
        self.pin_features(item, time, state, &vec![true; state.len()])
    }

    /// Pins only the features of `state` whose `pinned` flag is set, at step `time` of item
    /// `item`; the other state features (and any earlier pin of them) are left as they are.
    ///
    /// # Errors
    /// As [`Conditions::pin`], and for a `pinned` mask of another width than the state.
    pub fn pin_features(
        &mut self,
        item: usize,
        time: usize,
        state: &[f32],
        pinned: &[bool],
    ) -> Result<(), DiffusionError> {
        let state_dim = self.transition_dim - self.action_dim;
        let problem = if item >= self.batch || time >= self.horizon {
            Some("outside the batch".to_string())
        } else if state.len() != state_dim {
            Some(format!(
                "state has {} values, expected {state_dim}",
                state.len()
            ))
        } else if pinned.len() != state_dim {
            Some(format!(
                "a mask of {} flags for a state of {state_dim} values",
                pinned.len()
            ))
        } else {
            None
        };
        if let Some(problem) = problem {
            return Err(DiffusionError::Condition {
                item,
                time,
                problem,
                batch: self.batch,
                horizon: self.horizon,
            });
        }
        let start = (item * self.horizon + time) * self.transition_dim + self.action_dim;
        for (f, (&v, &p)) in state.iter().zip(pinned).enumerate() {
            if p {
                self.mask[start + f] = 1;
                self.values[start + f] = v;
            }
        }
        Ok(())
    }

    /// `(batch, horizon, transition)`.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.batch, self.horizon, self.transition_dim)
    }

    /// Number of action features at the start of each step.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Whether entry `(item, time, feature)` is pinned.
    pub fn is_pinned(&self, item: usize, time: usize, feature: usize) -> bool {
        self.mask[(item * self.horizon + time) * self.transition_dim + feature] == 1
    }

    /// The pinned value of an entry (0 where nothing is pinned).
    pub fn value(&self, item: usize, time: usize, feature: usize) -> f32 {
        self.values[(item * self.horizon + time) * self.transition_dim + feature]
    }

    /// Overwrites every pinned entry of `x` with its condition; differentiable in `x`.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] when `x` is not `(batch, horizon, transition)`.
    pub fn inpaint(&self, x: &Tensor) -> Result<Tensor, DiffusionError> {
        if x.dims() != [self.batch, self.horizon, self.transition_dim] {
            return Err(DiffusionError::Shape(format!(
                "cannot inpaint a {:?} tensor with conditions for {:?}",
                x.dims(),
                self.dims()
            )));
        }
        let dims = (self.batch, self.horizon, self.transition_dim);
        let mask = Tensor::from_slice(&self.mask, dims, &Device::Cpu)?;
        let values = Tensor::from_slice(&self.values, dims, &Device::Cpu)?;
        Ok(mask.where_cond(&values, x)?)
    }
}
