//! Diffuser-style training data: a per-dimension limits normaliser over observations and actions,
//! and seeded sampling of trajectory windows `(normalised action, normalised state)` from inside
//! one continuous stretch of the dataset.
//!
//! **Stretches** are, by default, the dataset's goal segments ([`Dataset::segments`]): row ranges that end at a
//! `timeouts` row. A window of horizon `H` starts at any row `s` of a stretch `[a, b)` with
//! `s + H ≤ b`, and every such `(stretch, start)` pair is equally likely (Diffuser indexes all pairs
//! and draws one uniformly). **Stretches shorter than `H` contribute no window**, so long horizons
//! see only the longer segments.
//!
//! **Held-out split**: the last [`HELD_OUT_FRACTION`] of the stretches (in file order, rounded up
//! to at least one) form the held-out split used by `g2sd diffusion check`; the training split is
//! every stretch before them, so training never sees a held-out row.
//!
//! The normaliser is fitted on every row of the dataset (as Diffuser fits on the whole buffer);
//! it uses only the per-dimension extremes, which are physical limits (the maze's extent, the
//! velocity clip, the action clip), so fitting it on the held-out rows too leaks nothing useful.

use std::ops::Range;

use candle_core::{Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::{Batch, Conditions, DiffusionError};
use crate::dataset::Dataset;

/// Observation features per step (x, y, vx, vy).
pub const OBS_DIM: usize = 4;
/// Action features per step.
pub const ACTION_DIM: usize = 2;
/// Features per trajectory step: actions first, then the observation.
pub const TRANSITION_DIM: usize = ACTION_DIM + OBS_DIM;
/// Fraction of the stretches, at the end of the file, held out from training.
pub const HELD_OUT_FRACTION: f64 = 0.05;

/// Diffuser's `LimitsNormalizer` for observations and actions: `x ↦ 2(x − min)/(max − min) − 1`
/// per dimension, fitted on a dataset and stored in every checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryNormalizer {
    /// Per-dimension minimum of the observations.
    pub obs_mins: [f64; OBS_DIM],
    /// Per-dimension maximum of the observations.
    pub obs_maxs: [f64; OBS_DIM],
    /// Per-dimension minimum of the actions.
    pub act_mins: [f64; ACTION_DIM],
    /// Per-dimension maximum of the actions.
    pub act_maxs: [f64; ACTION_DIM],
}

/// Minimum and maximum per dimension of rows of width `W`; a constant dimension gets a unit range.
fn limits<const W: usize>(flat: &[f32]) -> ([f64; W], [f64; W]) {
    let mut mins = [f64::INFINITY; W];
    let mut maxs = [f64::NEG_INFINITY; W];
    for row in flat.chunks_exact(W) {
        for k in 0..W {
            mins[k] = mins[k].min(f64::from(row[k]));
            maxs[k] = maxs[k].max(f64::from(row[k]));
        }
    }
    for k in 0..W {
        if maxs[k].partial_cmp(&mins[k]) != Some(std::cmp::Ordering::Greater) {
            // Empty or constant dimension: keep the map finite.
            mins[k] = if mins[k].is_finite() { mins[k] } else { 0.0 };
            maxs[k] = mins[k] + 1.0;
        }
    }
    (mins, maxs)
}

fn to_unit(x: f64, lo: f64, hi: f64) -> f64 {
    2.0 * (x - lo) / (hi - lo) - 1.0
}

fn from_unit(z: f64, lo: f64, hi: f64) -> f64 {
    (z + 1.0) / 2.0 * (hi - lo) + lo
}

impl TrajectoryNormalizer {
    /// Fits the limits of every observation and action of the dataset.
    pub fn fit(data: &Dataset) -> Self {
        let (obs_mins, obs_maxs) = limits::<OBS_DIM>(&data.observations);
        let (act_mins, act_maxs) = limits::<ACTION_DIM>(&data.actions);
        Self {
            obs_mins,
            obs_maxs,
            act_mins,
            act_maxs,
        }
    }

    /// Maps an observation into `[−1, 1]⁴` (for observations inside the limits).
    pub fn normalize_obs(&self, s: [f64; OBS_DIM]) -> [f64; OBS_DIM] {
        std::array::from_fn(|k| to_unit(s[k], self.obs_mins[k], self.obs_maxs[k]))
    }

    /// The inverse of [`TrajectoryNormalizer::normalize_obs`] (no clipping).
    pub fn unnormalize_obs(&self, z: [f64; OBS_DIM]) -> [f64; OBS_DIM] {
        std::array::from_fn(|k| from_unit(z[k], self.obs_mins[k], self.obs_maxs[k]))
    }

    /// Maps an action into `[−1, 1]²`.
    pub fn normalize_action(&self, a: [f64; ACTION_DIM]) -> [f64; ACTION_DIM] {
        std::array::from_fn(|k| to_unit(a[k], self.act_mins[k], self.act_maxs[k]))
    }

    /// The inverse of [`TrajectoryNormalizer::normalize_action`] (no clipping).
    pub fn unnormalize_action(&self, z: [f64; ACTION_DIM]) -> [f64; ACTION_DIM] {
        std::array::from_fn(|k| from_unit(z[k], self.act_mins[k], self.act_maxs[k]))
    }

    /// One normalised trajectory step `[action | observation]` of dataset row `i`.
    pub fn transition(&self, data: &Dataset, i: usize) -> [f32; TRANSITION_DIM] {
        let a = self.normalize_action(data.action(i).map(f64::from));
        let o = self.normalize_obs(data.observation(i).map(f64::from));
        let mut out = [0f32; TRANSITION_DIM];
        for k in 0..ACTION_DIM {
            out[k] = a[k] as f32;
        }
        for k in 0..OBS_DIM {
            out[ACTION_DIM + k] = o[k] as f32;
        }
        out
    }
}

/// The environment target of `maze2d-large-v1` in D4RL's cell coordinates: the single `'G'` cell,
/// set without noise at construction and kept there (`reset_target = False`).
pub const D4RL_TARGET: [f64; 2] = [7.0, 9.0];
/// Distance below which `maze2d_set_terminals` counts the ball as at the target.
pub const D4RL_TARGET_RADIUS: f64 = 0.5;

/// How the dataset's single trajectory is cut into the paths that training windows lie in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Segmentation {
    /// The dataset's goal stretches ([`Dataset::segments`]): a path ends at every `timeouts` row,
    /// that is, at every switch of the controller's goal. The project's first models used it.
    #[default]
    GoalStretch,
    /// Diffuser's preprocessing of Maze2D (`maze2d_set_terminals`, then
    /// `process_maze2d_episode`): row `t` ends a path iff the ball is within
    /// [`D4RL_TARGET_RADIUS`] (strictly) of the **fixed** environment target [`D4RL_TARGET`] at
    /// `t` and not at `t + 1`; each path then loses its last row, and the rows after the last
    /// such event form no path. A window of `H` steps starts at one of the first `L − H` rows of
    /// a path of `L` rows (`use_padding = False`), so the stretch a window lies in is the path
    /// without its last row.
    D4rlTarget,
}

impl Segmentation {
    /// The name used in presets and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::GoalStretch => "goal-stretch",
            Self::D4rlTarget => "d4rl-target",
        }
    }

    /// The row ranges that windows may cover under this segmentation, in file order.
    pub fn stretches(self, data: &Dataset) -> Vec<Range<usize>> {
        match self {
            Self::GoalStretch => data.segments(),
            Self::D4rlTarget => d4rl_target_stretches(data),
        }
    }
}

/// The rows `t` at which `maze2d_set_terminals` puts a timeout: at the target at `t`, not at
/// `t + 1` (the last row never).
pub fn d4rl_target_timeouts(data: &Dataset) -> Vec<usize> {
    let at_goal = |i: usize| {
        let o = data.observation(i);
        let dx = f64::from(o[0]) - D4RL_TARGET[0];
        let dy = f64::from(o[1]) - D4RL_TARGET[1];
        (dx * dx + dy * dy).sqrt() < D4RL_TARGET_RADIUS
    };
    (0..data.len().saturating_sub(1))
        .filter(|&t| at_goal(t) && !at_goal(t + 1))
        .collect()
}

/// Stretches of [`Segmentation::D4rlTarget`]: for consecutive paths `[a, t]` ending at a row `t`
/// that is a recomputed timeout or a dataset terminal (Diffuser's `sequence_dataset` ends a path
/// at either; the generator writes no terminal), the rows `a .. t − 1`: the path less the row
/// `process_maze2d_episode` drops, less the row a window may not reach.
fn d4rl_target_stretches(data: &Dataset) -> Vec<Range<usize>> {
    let timeouts = d4rl_target_timeouts(data);
    let mut ends: Vec<usize> = data
        .terminals
        .iter()
        .enumerate()
        .filter_map(|(t, &done)| done.then_some(t))
        .chain(timeouts)
        .collect();
    ends.sort_unstable();
    ends.dedup();
    let mut out = Vec::new();
    let mut start = 0usize;
    for t in ends {
        if t > start + 1 {
            out.push(start..t - 1);
        }
        start = t + 1;
    }
    out
}

/// Which stretches a sampler draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Every stretch before the held-out ones.
    Train,
    /// The last [`HELD_OUT_FRACTION`] of the stretches.
    HeldOut,
    /// Every stretch.
    All,
}

/// The stretches of a split: `(train, held_out)` partition of [`Dataset::segments`].
pub fn split_stretches(data: &Dataset) -> (Vec<Range<usize>>, Vec<Range<usize>>) {
    split_segmented(data, Segmentation::GoalStretch)
}

/// The `(train, held_out)` partition of the stretches of `segmentation`: the held-out split is
/// the last [`HELD_OUT_FRACTION`] of them (at least one).
pub fn split_segmented(
    data: &Dataset,
    segmentation: Segmentation,
) -> (Vec<Range<usize>>, Vec<Range<usize>>) {
    split_held_out(segmentation.stretches(data))
}

/// Splits row ranges in file order into `(train, held_out)`: the last [`HELD_OUT_FRACTION`] of
/// them (rounded up, at least one, leaving at least one) are held out.
pub fn split_held_out(mut all: Vec<Range<usize>>) -> (Vec<Range<usize>>, Vec<Range<usize>>) {
    if all.len() < 2 {
        return (all, Vec::new());
    }
    let held = ((all.len() as f64 * HELD_OUT_FRACTION).ceil() as usize).clamp(1, all.len() - 1);
    let held_out = all.split_off(all.len() - held);
    (all, held_out)
}

/// First rows of `batch` windows, every `(range, start)` pair equally likely, where range `k`
/// offers `starts_in(ranges[k].len())` starts from its first row; one `random_range` draw per
/// window, in order. `None` when no range offers a start.
pub fn draw_starts<R: Rng + ?Sized>(
    ranges: &[Range<usize>],
    starts_in: impl Fn(usize) -> usize,
    batch: usize,
    rng: &mut R,
) -> Option<Vec<usize>> {
    let mut cumulative = Vec::with_capacity(ranges.len());
    let mut total = 0usize;
    for r in ranges {
        total += starts_in(r.len());
        cumulative.push(total);
    }
    if total == 0 {
        return None;
    }
    Some(
        (0..batch)
            .map(|_| {
                let u = rng.random_range(0..total);
                let k = cumulative.partition_point(|&c| c <= u);
                let before = if k == 0 { 0 } else { cumulative[k - 1] };
                ranges[k].start + (u - before)
            })
            .collect(),
    )
}

/// Seeded window sampler over the stretches of one split.
#[derive(Debug, Clone)]
pub struct WindowSampler {
    stretches: Vec<Range<usize>>,
    split: Split,
    divisor: usize,
}

impl WindowSampler {
    /// A sampler over `split`, for horizons divisible by `divisor` (the U-Net's
    /// [`crate::nn::UnetConfig::horizon_divisor`]).
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a zero divisor or a split with no stretch.
    pub fn new(data: &Dataset, split: Split, divisor: usize) -> Result<Self, DiffusionError> {
        Self::segmented(data, split, divisor, Segmentation::GoalStretch)
    }

    /// A sampler over `split` of the stretches of `segmentation`.
    ///
    /// # Errors
    /// As [`WindowSampler::new`].
    pub fn segmented(
        data: &Dataset,
        split: Split,
        divisor: usize,
        segmentation: Segmentation,
    ) -> Result<Self, DiffusionError> {
        if divisor == 0 {
            return Err(DiffusionError::Config(
                "the horizon divisor must be at least 1".into(),
            ));
        }
        let (train, held_out) = split_segmented(data, segmentation);
        let stretches = match split {
            Split::Train => train,
            Split::HeldOut => held_out,
            Split::All => segmentation.stretches(data),
        };
        if stretches.is_empty() {
            return Err(DiffusionError::Config(format!(
                "the {split:?} split of the dataset has no stretch; use a larger dataset"
            )));
        }
        Ok(Self {
            stretches,
            split,
            divisor,
        })
    }

    /// The split.
    pub fn split(&self) -> Split {
        self.split
    }

    /// The stretches drawn from (row ranges).
    pub fn stretches(&self) -> &[Range<usize>] {
        &self.stretches
    }

    /// Number of distinct windows of horizon `h` (0 if no stretch is long enough).
    pub fn count(&self, h: usize) -> usize {
        self.stretches
            .iter()
            .map(|r| (r.len() + 1).saturating_sub(h))
            .sum()
    }

    /// Checks that `h` is a positive multiple of the divisor with at least one window.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] naming the problem.
    pub fn check_horizon(&self, h: usize) -> Result<(), DiffusionError> {
        if h == 0 || h % self.divisor != 0 {
            return Err(DiffusionError::Config(format!(
                "horizon {h} must be a positive multiple of {} (the U-Net's divisor)",
                self.divisor
            )));
        }
        if self.count(h) == 0 {
            let longest = self.stretches.iter().map(Range::len).max().unwrap_or(0);
            return Err(DiffusionError::Config(format!(
                "no stretch of the {:?} split holds a window of {h} steps (the longest has \
                 {longest}); use a shorter horizon",
                self.split
            )));
        }
        Ok(())
    }

    /// First rows of `batch` windows of horizon `h`, each pair `(stretch, start)` equally likely;
    /// one `random_range` draw per window, in order.
    ///
    /// # Errors
    /// As [`WindowSampler::check_horizon`].
    pub fn starts<R: Rng + ?Sized>(
        &self,
        h: usize,
        batch: usize,
        rng: &mut R,
    ) -> Result<Vec<usize>, DiffusionError> {
        self.check_horizon(h)?;
        // check_horizon guarantees a window.
        Ok(draw_starts(
            &self.stretches,
            |len| (len + 1).saturating_sub(h),
            batch,
            rng,
        )
        .expect("a horizon with a window"))
    }

    /// The normalised windows starting at `starts`, as a `(batch, h, 6)` tensor.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] for a window that runs past the dataset.
    pub fn windows(
        data: &Dataset,
        normalizer: &TrajectoryNormalizer,
        starts: &[usize],
        h: usize,
    ) -> Result<Tensor, DiffusionError> {
        Self::strided_windows(data, normalizer, starts, h, 1, false)
    }

    /// The normalised windows of `h` states `jump` rows apart starting at `starts`, as a
    /// `(batch, h, 6)` tensor, or `(batch, h, 4)` without the actions when `states_only`.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] for a window that runs past the dataset.
    pub fn strided_windows(
        data: &Dataset,
        normalizer: &TrajectoryNormalizer,
        starts: &[usize],
        h: usize,
        jump: usize,
        states_only: bool,
    ) -> Result<Tensor, DiffusionError> {
        let width = if states_only { OBS_DIM } else { TRANSITION_DIM };
        let span = (h.max(1) - 1) * jump + 1;
        let mut flat = Vec::with_capacity(starts.len() * h * width);
        for &s in starts {
            if s + span > data.len() {
                return Err(DiffusionError::Shape(format!(
                    "window {s}..{} runs past the dataset's {} rows",
                    s + span,
                    data.len()
                )));
            }
            for k in 0..h {
                let row = normalizer.transition(data, s + k * jump);
                flat.extend_from_slice(&row[TRANSITION_DIM - width..]);
            }
        }
        Ok(Tensor::from_vec(
            flat,
            (starts.len(), h, width),
            &Device::Cpu,
        )?)
    }

    /// A training batch: `batch` windows of horizon `h` with Diffuser's endpoint conditions.
    ///
    /// # Errors
    /// As [`WindowSampler::starts`].
    pub fn sample<R: Rng + ?Sized>(
        &self,
        data: &Dataset,
        normalizer: &TrajectoryNormalizer,
        h: usize,
        batch: usize,
        rng: &mut R,
    ) -> Result<Batch, DiffusionError> {
        let starts = self.starts(h, batch, rng)?;
        let x0 = Self::windows(data, normalizer, &starts, h)?;
        let conditions = Conditions::endpoints(&x0, ACTION_DIM)?;
        Ok(Batch::new(x0, conditions))
    }
}
