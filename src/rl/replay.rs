//! The replay buffer: a ring of the last `capacity` transitions, sampled uniformly with
//! replacement (the reference code's `ReplayBuffer`).

use candle_core::{Device, Tensor};
use rand::Rng;

use super::RlError;

/// A minibatch as `(batch, ·)` tensors.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Observations `s`.
    pub obs: Tensor,
    /// Actions `a`.
    pub action: Tensor,
    /// Rewards `r`, `(batch, 1)`.
    pub reward: Tensor,
    /// Next observations `s'`.
    pub next_obs: Tensor,
    /// `1 − terminated`, `(batch, 1)`: zero where `s'` is terminal.
    pub not_done: Tensor,
}

/// Transitions in flat row-major `f32` arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    next: usize,
    len: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    not_done: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer.
    ///
    /// # Errors
    /// [`RlError::Config`] for a zero capacity or dimension.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<Self, RlError> {
        if capacity == 0 || obs_dim == 0 || act_dim == 0 {
            return Err(RlError::Config(format!(
                "a replay buffer needs a positive capacity and dimensions, got capacity {capacity}, \
                 obs_dim {obs_dim}, act_dim {act_dim}"
            )));
        }
        Ok(Self {
            capacity,
            obs_dim,
            act_dim,
            next: 0,
            len: 0,
            obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            not_done: Vec::new(),
        })
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the buffer holds no transition.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The most transitions held.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Observation and action dimensions.
    pub fn dims(&self) -> (usize, usize) {
        (self.obs_dim, self.act_dim)
    }

    /// Stores a transition, overwriting the oldest when full.
    ///
    /// # Errors
    /// [`RlError::Shape`] for vectors of the wrong length.
    pub fn push(
        &mut self,
        obs: &[f64],
        action: &[f32],
        reward: f64,
        next_obs: &[f64],
        terminated: bool,
    ) -> Result<(), RlError> {
        if obs.len() != self.obs_dim || next_obs.len() != self.obs_dim {
            return Err(RlError::Shape(format!(
                "replay buffer: observations have {} and {} components, expected {}",
                obs.len(),
                next_obs.len(),
                self.obs_dim
            )));
        }
        if action.len() != self.act_dim {
            return Err(RlError::Shape(format!(
                "replay buffer: the action has {} components, expected {}",
                action.len(),
                self.act_dim
            )));
        }
        let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let row = (
            f(obs),
            action.to_vec(),
            reward as f32,
            f(next_obs),
            if terminated { 0.0 } else { 1.0 },
        );
        self.write_row(row);
        Ok(())
    }

    fn write_row(&mut self, (o, a, r, n, d): (Vec<f32>, Vec<f32>, f32, Vec<f32>, f32)) {
        let i = self.next;
        if self.len < self.capacity {
            self.obs.extend(o);
            self.action.extend(a);
            self.reward.push(r);
            self.next_obs.extend(n);
            self.not_done.push(d);
            self.len += 1;
        } else {
            let (od, ad) = (self.obs_dim, self.act_dim);
            self.obs[i * od..(i + 1) * od].copy_from_slice(&o);
            self.action[i * ad..(i + 1) * ad].copy_from_slice(&a);
            self.reward[i] = r;
            self.next_obs[i * od..(i + 1) * od].copy_from_slice(&n);
            self.not_done[i] = d;
        }
        self.next = (i + 1) % self.capacity;
    }

    /// `batch` transitions drawn uniformly with replacement, indices from `rng`.
    ///
    /// # Errors
    /// [`RlError::Config`] when the buffer is empty; tensor errors.
    pub fn sample(&self, batch: usize, rng: &mut impl Rng) -> Result<Batch, RlError> {
        if self.is_empty() {
            return Err(RlError::Config(
                "cannot sample from an empty replay buffer".into(),
            ));
        }
        let idx: Vec<usize> = (0..batch).map(|_| rng.random_range(0..self.len)).collect();
        self.gather(&idx)
    }

    /// The transitions at `idx` (storage order: the oldest row is not necessarily 0 once full).
    ///
    /// # Errors
    /// [`RlError::Shape`] for an index past the end; tensor errors.
    pub fn gather(&self, idx: &[usize]) -> Result<Batch, RlError> {
        if let Some(&bad) = idx.iter().find(|&&i| i >= self.len) {
            return Err(RlError::Shape(format!(
                "replay index {bad} is past the {} transitions held",
                self.len
            )));
        }
        let rows = |src: &[f32], w: usize| -> Result<Tensor, RlError> {
            let data: Vec<f32> = idx
                .iter()
                .flat_map(|&i| src[i * w..(i + 1) * w].iter().copied())
                .collect();
            Ok(Tensor::from_vec(data, (idx.len(), w), &Device::Cpu)?)
        };
        Ok(Batch {
            obs: rows(&self.obs, self.obs_dim)?,
            action: rows(&self.action, self.act_dim)?,
            reward: rows(&self.reward, 1)?,
            next_obs: rows(&self.next_obs, self.obs_dim)?,
            not_done: rows(&self.not_done, 1)?,
        })
    }

    /// The stored arrays and the ring position, for the training state:
    /// `(next, [obs, action, reward, next_obs, not_done])`.
    pub(crate) fn parts(&self) -> (usize, [&[f32]; 5]) {
        (
            self.next,
            [
                &self.obs,
                &self.action,
                &self.reward,
                &self.next_obs,
                &self.not_done,
            ],
        )
    }

    /// Rebuilds a buffer from [`ReplayBuffer::parts`].
    pub(crate) fn from_parts(
        capacity: usize,
        obs_dim: usize,
        act_dim: usize,
        next: usize,
        [obs, action, reward, next_obs, not_done]: [Vec<f32>; 5],
    ) -> Result<Self, RlError> {
        let len = reward.len();
        let consistent = obs.len() == len * obs_dim
            && next_obs.len() == len * obs_dim
            && action.len() == len * act_dim
            && not_done.len() == len
            && len <= capacity
            && next < capacity.max(1)
            && (len == capacity || next == len % capacity);
        if !consistent {
            return Err(RlError::Shape(
                "replay buffer arrays do not fit together".into(),
            ));
        }
        let mut buffer = Self::new(capacity, obs_dim, act_dim)?;
        buffer.next = next;
        buffer.len = len;
        (
            buffer.obs,
            buffer.action,
            buffer.reward,
            buffer.next_obs,
            buffer.not_done,
        ) = (obs, action, reward, next_obs, not_done);
        Ok(buffer)
    }
}
