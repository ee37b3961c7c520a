//! Benchmarks of the theory toolkit: Kolmogorov sf evaluation, the exact sup|B| sampler,
//! Theorem-2 Monte Carlo (segment draws), and parallel efficiency on two threads.
//!
//! Run with `cargo bench -p g2sd-monte-carlo --bench theory`. Prints the CPU model and, for each
//! measurement, the median of `G2SD_BENCH_RUNS` timed runs (default 5). Inputs are seeded; only
//! the timings vary.

use std::hint::black_box;
use std::time::Instant;

use g2sd_monte_carlo::kolmogorov;
use g2sd_monte_carlo::parallel;
use g2sd_monte_carlo::sampler::KolmogorovSampler;
use g2sd_monte_carlo::segments::count_by_segments;

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".to_owned())
}

/// Median wall time in seconds of `runs` calls of `f`.
fn median_secs(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[runs / 2]
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("rayon pool")
}

fn main() {
    let runs: usize = std::env::var("G2SD_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    println!("machine: {} ({} logical CPUs)", cpu_model(), num_cpus());
    println!("median of {runs} runs\n");

    // sf evaluation over b in [0.3, 3], both series.
    let n_eval = 10_000_000u64;
    let t = median_secs(runs, || {
        let mut acc = 0.0;
        for i in 0..n_eval {
            let b = 0.3 + 2.7 * (i % 1000) as f64 / 1000.0;
            acc += kolmogorov::sf(black_box(b));
        }
        black_box(acc);
    });
    println!(
        "kolmogorov::sf, b in [0.3, 3]: {:.1} ns/eval",
        t * 1e9 / n_eval as f64
    );

    // The exact sampler on one thread, and the generator alone for reference.
    let sampler = KolmogorovSampler::global();
    let n_draw = 20_000_000u64;
    let t = median_secs(runs, || {
        let mut rng = parallel::block_rng(1, 0);
        let mut acc = 0.0;
        for _ in 0..n_draw {
            acc += sampler.sample(&mut rng);
        }
        black_box(acc);
    });
    println!(
        "exact sup|B| sampler: {:.1} M samples/s/core",
        n_draw as f64 / t / 1e6
    );
    let t = median_secs(runs, || {
        let mut rng = parallel::block_rng(1, 0);
        let mut acc = 0.0;
        for _ in 0..n_draw {
            acc += g2sd_monte_carlo::sampler::uniform53(&mut rng);
        }
        black_box(acc);
    });
    println!(
        "  (ChaCha8 uniforms alone: {:.1} M/s)",
        n_draw as f64 / t / 1e6
    );

    // Theorem-2 Monte Carlo, one and two threads.
    let (a, m, paths) = (0.45, 10u64, 2_000_000u64);
    let mut per_thread = Vec::new();
    for threads in [1usize, 2] {
        let p = pool(threads);
        let t = median_secs(runs, || {
            black_box(p.install(|| count_by_segments(a, m, paths, 3).unwrap()));
        });
        let rate = (paths * m) as f64 / t / 1e6;
        per_thread.push(rate);
        println!(
            "Theorem-2 Monte Carlo (M = {m}), {threads} thread(s): {rate:.1} M segment draws/s"
        );
    }
    println!(
        "parallel efficiency on 2 threads: {:.0} % (speed-up {:.2})",
        100.0 * per_thread[1] / (2.0 * per_thread[0]),
        per_thread[1] / per_thread[0]
    );
}

fn num_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
