//! Same seed, same bits, for any number of threads: runs inside one- and two-thread rayon pools
//! must agree exactly, and different seeds must differ.

use g2sd_monte_carlo::bridge::{BridgeScale, rb_exit_probability};
use g2sd_monte_carlo::parallel::{self, Counts, Moments};
use g2sd_monte_carlo::segments::count_by_segments;

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

fn rb_run(seed: u64) -> Moments {
    let bridge = BridgeScale::new(1.0, 1.0).unwrap();
    parallel::moments_of(seed, 200_000, |rng| {
        rb_exit_probability(&bridge.grid_path(rng, 8), 1.0, 1.0, 1.0 / 8.0)
    })
}

#[test]
fn counts_and_moments_are_bit_identical_across_thread_counts() {
    let c1: Counts = in_pool(1, || count_by_segments(0.45, 10, 100_000, 5).unwrap());
    let c2: Counts = in_pool(2, || count_by_segments(0.45, 10, 100_000, 5).unwrap());
    assert_eq!(c1, c2);
    let m1 = in_pool(1, || rb_run(9));
    let m2 = in_pool(2, || rb_run(9));
    assert_eq!(m1.n, m2.n);
    assert_eq!(m1.mean.to_bits(), m2.mean.to_bits());
    assert_eq!(m1.m2.to_bits(), m2.m2.to_bits());
    let m3 = in_pool(2, || rb_run(10));
    assert_ne!(m1.mean.to_bits(), m3.mean.to_bits());
}

/// Value stability: the first draws of block 0 and block 1 for seed 42 are pinned, so an
/// unintended change of generator or stream layout is caught.
#[test]
fn streams_are_stable() {
    use rand::RngCore;
    let mut r0 = parallel::block_rng(42, 0);
    let mut r1 = parallel::block_rng(42, 1);
    let (a, b) = (r0.next_u64(), r1.next_u64());
    // Snapshot taken with rand_chacha 0.9 (ChaCha8, seed_from_u64, set_stream).
    assert_eq!(a, 12_578_764_544_318_200_737);
    assert_eq!(b, 13_222_472_167_927_179_408);
    let again = parallel::block_rng(42, 0).next_u64();
    assert_eq!(a, again);
}

/// Splitting a run by blocks and merging the parts reproduces the whole run.
#[test]
fn merge_of_parts_equals_whole() {
    use g2sd_monte_carlo::parallel::Merge;
    let mut whole = Moments::empty();
    let mut left = Moments::empty();
    let mut right = Moments::empty();
    for i in 0..1000 {
        let x = f64::from(i).sin();
        whole.push(x);
        if i < 400 { left.push(x) } else { right.push(x) }
    }
    left.merge(&right);
    assert_eq!(left.n, whole.n);
    // Chan's merge and Welford's recurrence differ by rounding only: 1e-12 relative.
    assert!((left.mean - whole.mean).abs() <= 1e-12 * whole.mean.abs());
    assert!((left.m2 - whole.m2).abs() <= 1e-12 * whole.m2);
}

/// Shards partition a run's blocks: contiguous, disjoint, covering, whatever the sample count.
#[test]
fn shards_partition_the_blocks() {
    use g2sd_monte_carlo::parallel::{BLOCK, Shard};
    assert!(Shard::parse("3/3").is_err() && Shard::parse("1/0").is_err());
    assert!(Shard::parse("a/2").is_err() && Shard::parse("1").is_err());
    for samples in [1, BLOCK - 1, BLOCK, 5 * BLOCK + 3, 97 * BLOCK] {
        for count in [1u64, 2, 3, 7, 200] {
            let mut next = 0;
            for index in 0..count {
                let r = Shard::parse(&format!("{index}/{count}"))
                    .unwrap()
                    .blocks(samples);
                assert_eq!(r.start, next);
                next = r.end;
            }
            assert_eq!(next, samples.div_ceil(BLOCK));
        }
    }
}
