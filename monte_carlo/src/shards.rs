//! Sharded Monte-Carlo runs: the statistic of each random block, the file one shard of a run
//! writes, and the merge that checks a set of shard files is one whole run and combines their
//! blocks in block order, so the result is the one-process run's, bit for bit.
//!
//! A run of `samples` draws is cut into blocks of [`crate::parallel::BLOCK`] draws, each from its
//! own stream; shard `K/N` draws a contiguous range of blocks ([`Shard::blocks`]). The parameters
//! are the caller's type `P` (any serialisable value); two shards belong to one run when their
//! command, parameters, sample count and shard count agree.

use serde::{Deserialize, Serialize};

use crate::parallel::{BLOCK, Counts, Merge, Moments, Shard};

/// One block's statistic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum BlockStat {
    /// Event counts (exact and grid estimators, segments).
    Counts(Counts),
    /// Moments (the grid-corrected estimator).
    Moments(Moments),
}

/// Value of the `format` field of a shard file.
pub const SHARD_FORMAT: &str = "g2sd-mc-shard/1";

/// A shard file: the run's command and parameters, and the statistics of the blocks it drew.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardFile<P> {
    /// [`SHARD_FORMAT`].
    pub format: String,
    /// The command that drew it (e.g. `bridge-tail`).
    pub command: String,
    /// The run's parameters.
    pub params: P,
    /// The run's total sample count.
    pub samples: u64,
    /// Which shard this is.
    pub shard: Shard,
    /// `(block index, statistic)` of every block drawn.
    pub blocks: Vec<(u64, BlockStat)>,
}

impl<P> ShardFile<P> {
    /// The file of `shard` of a run of `command` with `params` and `samples` draws.
    pub fn new(
        command: &str,
        params: P,
        samples: u64,
        shard: Shard,
        blocks: Vec<(u64, BlockStat)>,
    ) -> Self {
        Self {
            format: SHARD_FORMAT.into(),
            command: command.into(),
            params,
            samples,
            shard,
            blocks,
        }
    }
}

/// Why a set of shard files does not make one run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    /// A file of another format.
    #[error(
        "{file} has format {found:?}, not {SHARD_FORMAT:?}; write shards with `g2sd mc … --shard K/N --out F`"
    )]
    Format {
        /// The file.
        file: String,
        /// Its format field.
        found: String,
    },
    /// Two files of different runs.
    #[error(
        "{first} and {other} are shards of different runs (command, parameters or sample count \
         differ); merge the shards of one run"
    )]
    DifferentRuns {
        /// The first file.
        first: String,
        /// The one that differs.
        other: String,
    },
    /// Two files cut the run into different numbers of shards.
    #[error("{file} is shard {index}/{count} but {first} is of {first_count} shards")]
    ShardCount {
        /// The file.
        file: String,
        /// Its shard index.
        index: u64,
        /// Its shard count.
        count: u64,
        /// The first file.
        first: String,
        /// The first file's shard count.
        first_count: u64,
    },
    /// Not every shard exactly once.
    #[error("shards {given:?} given, but the run has shards 0..{count}: each exactly once")]
    Coverage {
        /// The shard indices given, sorted.
        given: Vec<u64>,
        /// The run's shard count.
        count: u64,
    },
    /// The blocks are not those of the run, each once.
    #[error(
        "the shards hold {held} blocks, not the run's {expected} blocks 0..{expected} each once"
    )]
    Blocks {
        /// Blocks held.
        held: usize,
        /// Blocks of the run.
        expected: u64,
    },
    /// Counts and moments mixed.
    #[error("shards mix counts and moments")]
    Mixed,
    /// Nothing to merge.
    #[error("no blocks to merge")]
    Empty,
}

/// Merges block statistics in the order given (block order gives the one-process result).
///
/// # Errors
/// [`ShardError::Empty`] for no blocks, [`ShardError::Mixed`] for counts beside moments.
pub fn merge_blocks(parts: &[(u64, BlockStat)]) -> Result<BlockStat, ShardError> {
    fn merged<S: Merge>(
        parts: &[(u64, BlockStat)],
        pick: impl Fn(&BlockStat) -> Option<&S>,
    ) -> Result<S, ShardError> {
        let mut total = S::empty();
        for (_, p) in parts {
            total.merge(pick(p).ok_or(ShardError::Mixed)?);
        }
        Ok(total)
    }
    match parts.first() {
        None => Err(ShardError::Empty),
        Some((_, BlockStat::Counts(_))) => Ok(BlockStat::Counts(merged(parts, |p| match p {
            BlockStat::Counts(c) => Some(c),
            BlockStat::Moments(_) => None,
        })?)),
        Some((_, BlockStat::Moments(_))) => Ok(BlockStat::Moments(merged(parts, |p| match p {
            BlockStat::Moments(m) => Some(m),
            BlockStat::Counts(_) => None,
        })?)),
    }
}

/// Checks that `files` (named for messages) are the shards of one run, every shard and every
/// block exactly once, and merges their blocks in block order.
///
/// # Errors
/// The [`ShardError`] that says what is wrong with the set, naming the files.
pub fn merge_run<P: PartialEq>(files: &[(String, ShardFile<P>)]) -> Result<BlockStat, ShardError> {
    let Some((first_name, first)) = files.first() else {
        return Err(ShardError::Empty);
    };
    for (name, f) in files {
        if f.format != SHARD_FORMAT {
            return Err(ShardError::Format {
                file: name.clone(),
                found: f.format.clone(),
            });
        }
    }
    for (name, f) in &files[1..] {
        if f.command != first.command || f.params != first.params || f.samples != first.samples {
            return Err(ShardError::DifferentRuns {
                first: first_name.clone(),
                other: name.clone(),
            });
        }
        if f.shard.count != first.shard.count {
            return Err(ShardError::ShardCount {
                file: name.clone(),
                index: f.shard.index,
                count: f.shard.count,
                first: first_name.clone(),
                first_count: first.shard.count,
            });
        }
    }
    let mut given: Vec<u64> = files.iter().map(|(_, f)| f.shard.index).collect();
    given.sort_unstable();
    if given != (0..first.shard.count).collect::<Vec<_>>() {
        return Err(ShardError::Coverage {
            given,
            count: first.shard.count,
        });
    }
    let mut parts: Vec<(u64, BlockStat)> = files
        .iter()
        .flat_map(|(_, f)| f.blocks.iter().copied())
        .collect();
    parts.sort_by_key(|p| p.0);
    let expected = first.samples.div_ceil(BLOCK);
    if parts.len() as u64 != expected || parts.iter().enumerate().any(|(i, p)| p.0 != i as u64) {
        return Err(ShardError::Blocks {
            held: parts.len(),
            expected,
        });
    }
    merge_blocks(&parts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(hits: u64, trials: u64) -> BlockStat {
        BlockStat::Counts(Counts { hits, trials })
    }

    fn file(index: u64, count: u64, blocks: Vec<(u64, BlockStat)>) -> (String, ShardFile<u32>) {
        let samples = 3 * BLOCK;
        (
            format!("s{index}"),
            ShardFile::new("bridge-tail", 7, samples, Shard { index, count }, blocks),
        )
    }

    #[test]
    fn a_whole_run_merges_in_block_order_and_a_broken_set_is_refused() {
        let whole = vec![
            file(1, 2, vec![(2, counts(3, BLOCK))]),
            file(0, 2, vec![(0, counts(1, BLOCK)), (1, counts(2, BLOCK))]),
        ];
        assert_eq!(merge_run(&whole).unwrap(), counts(6, 3 * BLOCK));
        // A missing shard, a repeated one, another run's, a lost block, mixed statistics.
        assert!(matches!(
            merge_run(&whole[..1]),
            Err(ShardError::Coverage { .. })
        ));
        let twice = vec![whole[1].clone(), whole[1].clone()];
        assert!(
            merge_run(&twice)
                .unwrap_err()
                .to_string()
                .contains("each exactly once")
        );
        let mut other = whole.clone();
        other[0].1.params = 8;
        assert!(matches!(
            merge_run(&other),
            Err(ShardError::DifferentRuns { .. })
        ));
        let mut lost = whole.clone();
        lost[1].1.blocks.pop();
        assert!(matches!(merge_run(&lost), Err(ShardError::Blocks { .. })));
        let mut mixed = whole.clone();
        mixed[0].1.blocks[0].1 = BlockStat::Moments(Moments::empty());
        assert_eq!(merge_run(&mixed), Err(ShardError::Mixed));
        let mut format = whole;
        format[1].1.format = "other/1".into();
        assert!(matches!(merge_run(&format), Err(ShardError::Format { .. })));
    }
}
