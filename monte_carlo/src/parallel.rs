//! Deterministic parallel Monte Carlo.
//!
//! # Contract
//!
//! A run of `samples` draws with a `seed` is cut into fixed blocks of [`BLOCK`] draws (the last
//! one shorter). Block `j` draws from its own generator, `ChaCha8Rng::seed_from_u64(seed)` with
//! stream `j`, so its draws do not depend on which thread runs it or when. Each block returns a
//! sufficient statistic ([`Counts`], [`Moments`]); the blocks' statistics are merged in block
//! order after the parallel map. The result is therefore bit-identical for any number of threads
//! (checked with two thread pools in `tests/determinism.rs`), and a run can be split across
//! machines by block range and merged afterwards with [`Merge::merge`].

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Draws per block. Fixed: changing it changes the random streams.
pub const BLOCK: u64 = 1 << 14;

/// A statistic that two disjoint sets of draws combine into the statistic of their union.
pub trait Merge: Send {
    /// The statistic of no draws.
    fn empty() -> Self;
    /// Combines `other` (later blocks) into `self`.
    fn merge(&mut self, other: &Self);
}

/// Counts of a Bernoulli event: `hits` out of `trials`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Number of draws where the event occurred.
    pub hits: u64,
    /// Number of draws.
    pub trials: u64,
}

impl Counts {
    /// The proportion `hits / trials` (NaN when there are no trials).
    pub fn proportion(&self) -> f64 {
        self.hits as f64 / self.trials as f64
    }
}

impl Merge for Counts {
    fn empty() -> Self {
        Self { hits: 0, trials: 0 }
    }
    fn merge(&mut self, other: &Self) {
        self.hits += other.hits;
        self.trials += other.trials;
    }
}

/// Count, mean and centred sum of squares of a real statistic (Welford; merged with Chan et al.'s
/// pairwise formula).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// Number of observations.
    pub n: u64,
    /// Their mean.
    pub mean: f64,
    /// `Σ (x − mean)²`.
    pub m2: f64,
}

impl Moments {
    /// Adds one observation.
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }

    /// The unbiased sample variance (NaN for fewer than two observations).
    pub fn variance(&self) -> f64 {
        self.m2 / (self.n as f64 - 1.0)
    }

    /// The estimated standard error of the mean, `√(variance / n)`.
    pub fn std_error(&self) -> f64 {
        (self.variance() / self.n as f64).sqrt()
    }
}

impl Merge for Moments {
    fn empty() -> Self {
        Self {
            n: 0,
            mean: 0.0,
            m2: 0.0,
        }
    }
    fn merge(&mut self, other: &Self) {
        if other.n == 0 {
            return;
        }
        if self.n == 0 {
            *self = *other;
            return;
        }
        let n = self.n + other.n;
        let d = other.mean - self.mean;
        let w = other.n as f64 / n as f64;
        self.mean += d * w;
        self.m2 += other.m2 + d * d * self.n as f64 * w;
        self.n = n;
    }
}

impl<A: Merge, B: Merge> Merge for (A, B) {
    fn empty() -> Self {
        (A::empty(), B::empty())
    }
    fn merge(&mut self, other: &Self) {
        self.0.merge(&other.0);
        self.1.merge(&other.1);
    }
}

/// The generator of block `block` for `seed`.
pub fn block_rng(seed: u64, block: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(block);
    rng
}

/// Runs `samples` draws in blocks on the current rayon pool and merges the blocks' statistics in
/// block order. `block_fn(rng, n)` must make exactly `n` draws' worth of statistic from `rng`.
pub fn run_blocks<S, F>(seed: u64, samples: u64, block_fn: F) -> S
where
    S: Merge,
    F: Fn(&mut ChaCha8Rng, u64) -> S + Sync,
{
    let parts = run_block_range(seed, samples, 0..samples.div_ceil(BLOCK), block_fn);
    merge_in_order(parts.iter().map(|(_, s)| s))
}

/// The statistics of the blocks `blocks` of a run of `samples` draws, each with its block index:
/// block `j` draws `min(BLOCK, samples − j·BLOCK)` values from [`block_rng`]`(seed, j)`, so any
/// partition of the blocks over processes reproduces the whole run's draws.
pub fn run_block_range<S, F>(
    seed: u64,
    samples: u64,
    blocks: std::ops::Range<u64>,
    block_fn: F,
) -> Vec<(u64, S)>
where
    S: Merge,
    F: Fn(&mut ChaCha8Rng, u64) -> S + Sync,
{
    let end = blocks.end.min(samples.div_ceil(BLOCK));
    (blocks.start..end)
        .into_par_iter()
        .map(|j| {
            let n = BLOCK.min(samples - j * BLOCK);
            (j, block_fn(&mut block_rng(seed, j), n))
        })
        .collect()
}

/// Merges block statistics in the order given (block order for the bits of [`run_blocks`]).
pub fn merge_in_order<'a, S: Merge + 'a>(parts: impl IntoIterator<Item = &'a S>) -> S {
    let mut total = S::empty();
    for part in parts {
        total.merge(part);
    }
    total
}

/// Shard `index` of `count` (0-based) of a run split over processes: a contiguous range of its
/// blocks, so that the shards' block statistics, merged in block order, are the one-process
/// run's bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// Which shard, `0 ≤ index < count`.
    pub index: u64,
    /// How many shards.
    pub count: u64,
}

impl Shard {
    /// Parses `K/N` (0-based `K`, e.g. `$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT`).
    ///
    /// # Errors
    /// A message for text that is not `K/N` with `0 ≤ K < N`.
    pub fn parse(text: &str) -> std::result::Result<Self, String> {
        let bad = || format!("shard {text:?} is not K/N with 0 <= K < N (e.g. 0/4)");
        let (k, n) = text.split_once('/').ok_or_else(bad)?;
        let index: u64 = k.trim().parse().map_err(|_| bad())?;
        let count: u64 = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }

    /// The blocks of a run of `samples` draws that this shard owns.
    pub fn blocks(&self, samples: u64) -> std::ops::Range<u64> {
        self.part(samples.div_ceil(BLOCK))
    }

    /// This shard's contiguous part of `n` items (blocks, episodes): the parts of the `count`
    /// shards partition `0..n` in order.
    pub fn part(&self, n: u64) -> std::ops::Range<u64> {
        (n * self.index / self.count)..(n * (self.index + 1) / self.count)
    }
}

/// Counts how often `event(rng)` is true in `samples` independent draws.
pub fn count_events<F>(seed: u64, samples: u64, event: F) -> Counts
where
    F: Fn(&mut ChaCha8Rng) -> bool + Sync,
{
    run_blocks(seed, samples, |rng, n| block_counts(rng, n, &event))
}

/// The per-block counts of [`count_events`] for the blocks `blocks` only (a shard's part).
pub fn count_events_in<F>(
    seed: u64,
    samples: u64,
    blocks: std::ops::Range<u64>,
    event: F,
) -> Vec<(u64, Counts)>
where
    F: Fn(&mut ChaCha8Rng) -> bool + Sync,
{
    run_block_range(seed, samples, blocks, |rng, n| block_counts(rng, n, &event))
}

fn block_counts(rng: &mut ChaCha8Rng, n: u64, event: impl Fn(&mut ChaCha8Rng) -> bool) -> Counts {
    let hits = (0..n).filter(|_| event(rng)).count() as u64;
    Counts { hits, trials: n }
}

/// Accumulates the moments of `value(rng)` over `samples` independent draws.
pub fn moments_of<F>(seed: u64, samples: u64, value: F) -> Moments
where
    F: Fn(&mut ChaCha8Rng) -> f64 + Sync,
{
    run_blocks(seed, samples, |rng, n| block_moments(rng, n, &value))
}

/// The per-block moments of [`moments_of`] for the blocks `blocks` only (a shard's part).
pub fn moments_of_in<F>(
    seed: u64,
    samples: u64,
    blocks: std::ops::Range<u64>,
    value: F,
) -> Vec<(u64, Moments)>
where
    F: Fn(&mut ChaCha8Rng) -> f64 + Sync,
{
    run_block_range(seed, samples, blocks, |rng, n| {
        block_moments(rng, n, &value)
    })
}

fn block_moments(rng: &mut ChaCha8Rng, n: u64, value: impl Fn(&mut ChaCha8Rng) -> f64) -> Moments {
    let mut m = Moments::empty();
    for _ in 0..n {
        m.push(value(rng));
    }
    m
}
