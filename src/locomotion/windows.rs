//! Training windows of a locomotion dataset: `H` consecutive rows `[a_k | s_k]` of one episode,
//! normalised, with the start-and-end conditioning mix of the locomotion specification (§2.2).
//!
//! **Episodes** end at a row flagged `terminals` or `timeouts` (the row's step ended the
//! episode); rows after the last flag form a final episode. Without padding a window of `H` rows
//! starts at one of the first `L − H + 1` rows of an episode of `L` rows, and episodes shorter
//! than `H` give no window. With `pad_episodes` (Diffuser's `use_padding: True`) a window starts
//! at any of the first `min(L − 1, 1000 − H)` rows (Diffuser's `make_indices`) and the rows past
//! the episode's end are zero observations and actions, normalised. Every `(episode, start)` pair
//! is equally likely, as in Diffuser's uniform draw over its index list.
//!
//! **Jumps** (SHD's high level, locomotion specification §2.4): with a jump `j > 1` a row holds
//! `j` consecutive actions and the state at the first of them, `[a_{jk} … a_{jk+j−1} | s_{jk}]`,
//! so a window of `H` rows spans `jH` dataset rows; everything above holds with `H` replaced by
//! that span. A jump of 1 is Diffuser's row `[a_k | s_k]`.
//!
//! **Held-out split**: the last [`HELD_OUT_FRACTION`] of the episodes in file order (at least
//! one, leaving at least one for training).
//!
//! **Conditions**: every window pins its first state (`{0: s_0}`, Diffuser's
//! `get_conditions`); with probability `p_end`, drawn per window, it pins its last state too
//! (`{H−1: s_{H−1}}`), so one network serves start-only plans and bridges between two states.

use std::ops::Range;

use candle_core::{Device, Tensor};
use rand::Rng;

use super::GaussianNormalizer;
use crate::dataset::LocomotionDataset;
use crate::diffusion::windows::{draw_starts, split_held_out};
use crate::diffusion::{Batch, Conditions, DiffusionError, Split};

/// Fraction of the episodes, at the end of the file, held out from training (the Maze2D
/// denoiser's).
pub use crate::diffusion::windows::HELD_OUT_FRACTION;

/// Diffuser's `max_path_length` for the locomotion tasks (the environments' time limit), which
/// bounds the starts of padded windows.
pub const MAX_PATH_LENGTH: usize = 1000;

/// The row ranges of the dataset's episodes, in file order.
pub fn episodes(data: &LocomotionDataset) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for t in 0..data.len() {
        if data.terminals[t] || data.timeouts[t] {
            out.push(start..t + 1);
            start = t + 1;
        }
    }
    if start < data.len() {
        out.push(start..data.len());
    }
    out
}

/// The `(train, held_out)` partition of [`episodes`].
pub fn split_episodes(data: &LocomotionDataset) -> (Vec<Range<usize>>, Vec<Range<usize>>) {
    split_held_out(episodes(data))
}

/// Seeded window sampler over the episodes of one split.
#[derive(Debug, Clone)]
pub struct LocoWindows {
    episodes: Vec<Range<usize>>,
    split: Split,
    pad: bool,
    jump: usize,
}

impl LocoWindows {
    /// A sampler over `split`; `pad` lets windows run past an episode's end (see the module docs).
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a split without an episode.
    pub fn new(data: &LocomotionDataset, split: Split, pad: bool) -> Result<Self, DiffusionError> {
        let (train, held_out) = split_episodes(data);
        let episodes = match split {
            Split::Train => train,
            Split::HeldOut => held_out,
            Split::All => episodes(data),
        };
        if episodes.is_empty() {
            return Err(DiffusionError::Config(format!(
                "the {split:?} split of the locomotion dataset has no episode; use a larger dataset"
            )));
        }
        Ok(Self {
            episodes,
            split,
            pad,
            jump: 1,
        })
    }

    /// The same sampler over rows of `jump` actions each (see the module docs).
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a jump of 0.
    pub fn with_jump(mut self, jump: usize) -> Result<Self, DiffusionError> {
        if jump == 0 {
            return Err(DiffusionError::Config(
                "a jump of 0 rows: use 1 for Diffuser's rows or SHD's 4".into(),
            ));
        }
        self.jump = jump;
        Ok(self)
    }

    /// Actions per row.
    pub fn jump(&self) -> usize {
        self.jump
    }

    /// Dataset rows spanned by a window of `h` rows.
    pub fn span(&self, h: usize) -> usize {
        h * self.jump
    }

    /// Width of a row: `jump` actions and one observation.
    pub fn row_width(&self, normalizer: &GaussianNormalizer) -> usize {
        self.jump * normalizer.act_dim() + normalizer.obs_dim()
    }

    /// The episodes drawn from.
    pub fn episodes(&self) -> &[Range<usize>] {
        &self.episodes
    }

    /// Window starts of horizon `h` in an episode of `len` rows.
    fn starts_in(&self, len: usize, h: usize) -> usize {
        let h = self.span(h);
        if self.pad {
            (len.saturating_sub(1)).min(MAX_PATH_LENGTH.saturating_sub(h))
        } else {
            (len + 1).saturating_sub(h)
        }
    }

    /// Number of distinct windows of horizon `h`.
    pub fn count(&self, h: usize) -> usize {
        self.episodes
            .iter()
            .map(|r| self.starts_in(r.len(), h))
            .sum()
    }

    /// First rows of `batch` windows of horizon `h`, every `(episode, start)` pair equally
    /// likely; one `random_range` draw per window, in order.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] when no episode holds a window of `h` rows.
    pub fn starts<R: Rng + ?Sized>(
        &self,
        h: usize,
        batch: usize,
        rng: &mut R,
    ) -> Result<Vec<usize>, DiffusionError> {
        let drawn = (h > 0)
            .then(|| draw_starts(&self.episodes, |len| self.starts_in(len, h), batch, rng))
            .flatten();
        drawn.ok_or_else(|| {
            let longest = self.episodes.iter().map(Range::len).max().unwrap_or(0);
            DiffusionError::Config(format!(
                "no episode of the {:?} split holds a window of {} rows (the longest has \
                 {longest}); use a shorter horizon",
                self.split,
                self.span(h)
            ))
        })
    }

    /// The episode that row `s` belongs to.
    fn episode_of(&self, s: usize) -> Option<&Range<usize>> {
        let k = self.episodes.partition_point(|r| r.end <= s);
        self.episodes.get(k).filter(|r| r.contains(&s))
    }

    /// The normalised windows starting at `starts`, `(batch, h, jump·act_dim + obs_dim)`; steps
    /// past the episode's end are padding (only reachable with `pad`).
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] for a start outside the sampler's episodes, or a window past an
    /// episode's end without padding.
    pub fn windows(
        &self,
        data: &LocomotionDataset,
        normalizer: &GaussianNormalizer,
        starts: &[usize],
        h: usize,
    ) -> Result<Tensor, DiffusionError> {
        let width = self.row_width(normalizer);
        let (a, padding) = (normalizer.act_dim(), normalizer.padding_row());
        let mut flat = Vec::with_capacity(starts.len() * h * width);
        for &s in starts {
            let episode = self.episode_of(s).ok_or_else(|| {
                DiffusionError::Shape(format!("row {s} lies in no episode of the split"))
            })?;
            let span = self.span(h);
            if !self.pad && s + span > episode.end {
                return Err(DiffusionError::Shape(format!(
                    "window {s}..{} runs past its episode's end at row {}",
                    s + span,
                    episode.end
                )));
            }
            for k in 0..h {
                let first = s + k * self.jump;
                let head = if first < episode.end {
                    normalizer.row(data, first)
                } else {
                    padding.clone()
                };
                flat.extend_from_slice(&head[..a]);
                for i in first + 1..first + self.jump {
                    if i < episode.end {
                        flat.extend(normalizer.action_row(data, i));
                    } else {
                        flat.extend_from_slice(&padding[..a]);
                    }
                }
                flat.extend_from_slice(&head[a..]);
            }
        }
        Ok(Tensor::from_vec(
            flat,
            (starts.len(), h, width),
            &Device::Cpu,
        )?)
    }

    /// The conditions of windows `x0`: the first state always, the last state where `end[i]`.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] for a tensor that is not rank 3 or a flag list of another length.
    pub fn conditions(
        x0: &Tensor,
        act_dim: usize,
        end: &[bool],
    ) -> Result<Conditions, DiffusionError> {
        let (batch, h, width) = x0.dims3()?;
        if end.len() != batch {
            return Err(DiffusionError::Shape(format!(
                "{} end flags for {batch} windows",
                end.len()
            )));
        }
        let mut c = Conditions::new(batch, h, width, act_dim)?;
        let data: Vec<f32> = x0.flatten_all()?.to_vec1()?;
        for (item, &pin_end) in end.iter().enumerate() {
            let times: &[usize] = if pin_end { &[0, h - 1] } else { &[0] };
            for &time in times {
                let start = (item * h + time) * width;
                c.pin(item, time, &data[start + act_dim..start + width])?;
            }
        }
        Ok(c)
    }

    /// A training batch of `batch` windows of horizon `h`: the starts, then one uniform draw per
    /// window for the end condition (pinned when below `p_end`), from `rng` in that order.
    ///
    /// # Errors
    /// As [`LocoWindows::starts`] and [`LocoWindows::windows`].
    pub fn sample<R: Rng + ?Sized>(
        &self,
        data: &LocomotionDataset,
        normalizer: &GaussianNormalizer,
        h: usize,
        batch: usize,
        p_end: f64,
        rng: &mut R,
    ) -> Result<(Tensor, Vec<bool>), DiffusionError> {
        let starts = self.starts(h, batch, rng)?;
        let end: Vec<bool> = (0..batch).map(|_| rng.random::<f64>() < p_end).collect();
        let x0 = self.windows(data, normalizer, &starts, h)?;
        Ok((x0, end))
    }
}

/// Splits windows and their end flags into `parts` micro-batches of nearly equal size, each with
/// its conditions and the loss weights `weights`.
///
/// # Errors
/// Candle errors slicing the tensor; as [`LocoWindows::conditions`].
pub fn micro_batches(
    x0: &Tensor,
    end: &[bool],
    act_dim: usize,
    parts: usize,
    weights: Option<&Tensor>,
) -> Result<Vec<Batch>, DiffusionError> {
    let n = x0.dim(0)?;
    let size = n.div_ceil(parts.max(1));
    let mut out = Vec::new();
    let mut start = 0;
    while start < n {
        let len = size.min(n - start);
        let part = x0.narrow(0, start, len)?;
        let conditions = LocoWindows::conditions(&part, act_dim, &end[start..start + len])?;
        out.push(Batch {
            x0: part,
            conditions,
            weights: weights.cloned(),
        });
        start += len;
    }
    Ok(out)
}
