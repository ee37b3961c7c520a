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

/// CPU time (user + system) of this process so far, in seconds, from `/proc/self/stat`
/// (clock ticks of 10 ms; every measured run lasts about a second or more).
fn process_cpu_secs() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // After the parenthesised command name come the state (field 3), ..., utime (14), stime (15).
    let rest: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let field = |i: usize| rest.get(i).and_then(|x| x.parse::<f64>().ok());
    match (field(11), field(12)) {
        (Some(u), Some(s)) => (u + s) / 100.0,
        _ => f64::NAN,
    }
}

/// Median wall time and median CPU time in seconds of `runs` calls of `f`. On a machine shared
/// with other jobs the wall time is inflated; the CPU time measures the work itself.
fn median_secs(runs: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut wall = Vec::with_capacity(runs);
    let mut cpu = Vec::with_capacity(runs);
    for _ in 0..runs {
        let (t, c) = (Instant::now(), process_cpu_secs());
        f();
        wall.push(t.elapsed().as_secs_f64());
        cpu.push(process_cpu_secs() - c);
    }
    wall.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    (wall[runs / 2], cpu[runs / 2])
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
    let n_eval = 40_000_000u64;
    let (t, c) = median_secs(runs, || {
        let mut acc = 0.0;
        for i in 0..n_eval {
            let b = 0.3 + 2.7 * (i % 1000) as f64 / 1000.0;
            acc += kolmogorov::sf(black_box(b));
        }
        black_box(acc);
    });
    println!(
        "kolmogorov::sf, b in [0.3, 3]: {:.1} ns/eval wall, {:.1} ns/eval CPU",
        t * 1e9 / n_eval as f64,
        c * 1e9 / n_eval as f64
    );

    // The exact sampler on one thread, and the generator alone for reference.
    let sampler = KolmogorovSampler::global();
    let n_draw = 40_000_000u64;
    let (t, c) = median_secs(runs, || {
        let mut rng = parallel::block_rng(1, 0);
        let mut acc = 0.0;
        for _ in 0..n_draw {
            acc += sampler.sample(&mut rng);
        }
        black_box(acc);
    });
    println!(
        "exact sup|B| sampler: {:.1} M samples/s wall, {:.1} M per CPU-second",
        n_draw as f64 / t / 1e6,
        n_draw as f64 / c / 1e6
    );
    let (_, c) = median_secs(runs, || {
        let mut rng = parallel::block_rng(1, 0);
        let mut acc = 0.0;
        for _ in 0..n_draw {
            acc += g2sd_monte_carlo::sampler::uniform53(&mut rng);
        }
        black_box(acc);
    });
    println!(
        "  (ChaCha8 uniforms alone: {:.1} M per CPU-second)",
        n_draw as f64 / c / 1e6
    );

    // Theorem-2 Monte Carlo, one and two threads.
    let (a, m, paths) = (0.45, 10u64, 4_000_000u64);
    let mut rates = Vec::new();
    for threads in [1usize, 2] {
        let p = pool(threads);
        let (t, c) = median_secs(runs, || {
            black_box(p.install(|| count_by_segments(a, m, paths, 3).unwrap()));
        });
        let draws = (paths * m) as f64;
        rates.push((draws / t, draws / c));
        println!(
            "Theorem-2 Monte Carlo (M = {m}), {threads} thread(s): {:.1} M segment draws/s wall, \
             {:.1} M per CPU-second",
            draws / t / 1e6,
            draws / c / 1e6
        );
    }
    println!(
        "2 threads: wall speed-up {:.2} (efficiency {:.0} %); work per CPU-second {:.0} % of 1 thread",
        rates[1].0 / rates[0].0,
        100.0 * rates[1].0 / (2.0 * rates[0].0),
        100.0 * rates[1].1 / rates[0].1
    );
}

fn num_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
