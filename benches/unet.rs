//! Denoiser benchmark: one training step (forward, backward, Adam, EMA) of the shipped network
//! shape (dim 32, mults (1, 2, 4), transition 6) at horizon 32 and batch 256, as one batch and as
//! two data-parallel micro-batches of 128; a full 256-step
//! reverse sampling run at batch 8; one Diffuser chain (H = 384, batch 1) and G2SD's bridge
//! batches (M = 1, 2, 4, 7 segments of N = 32) on the shipped and the paper's (1, 4, 8) network,
//! on as many threads as `RAYON_NUM_THREADS` allows. `benches/pytorch_diffuser.py` times the same
//! list in PyTorch, line for line.
//! Prints the CPU model, the thread count and the median of several runs. Inputs and weights are seeded; the timings are the only
//! thing that varies between runs.
//!
//! Run with `RAYON_NUM_THREADS=1 cargo bench --bench unet` (and `=2`); `G2SD_BENCH_RUNS` sets the
//! number of timed runs (default 5 training steps and chains, 3 batch-8 sampling runs);
//! `G2SD_BENCH_ONLY=train,sample,diffuser,bridges,packing,winograd,mish` (any subset) chooses the
//! parts; `packing` times frozen networks with and without packed convolution weights,
//! alternately, `winograd` with Winograd and with im2col convolutions, and
//! `mish` the Mish op against the same function in a loop compiled for the baseline target.

use std::time::Instant;

use candle_core::{Device, Tensor};
use g2sd::diffusion::{Batch, Conditions, Sampler, Schedule, Sharded, TrainConfig, Trainer};
use g2sd::nn::{ConvKernels, ParamStore, TemporalUnet, UnetConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const HORIZON: usize = 32;
const TRANSITION: usize = 6;
const ACTION_DIM: usize = 2;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn windows(batch: usize, rng: &mut ChaCha8Rng) -> Tensor {
    let data: Vec<f32> = (0..batch * HORIZON * TRANSITION)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    Tensor::from_vec(data, (batch, HORIZON, TRANSITION), &Device::Cpu).expect("windows")
}

/// One training step on 256 windows, given as `micro` equal micro-batches (data parallel over
/// the pool's threads when `micro > 1`).
fn train_step_ms(cfg: &UnetConfig, micro: usize, runs: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let schedule = Schedule::cosine(256).expect("schedule");
    let mut trainer =
        Trainer::new(cfg, schedule, TrainConfig::default(), &mut rng).expect("trainer");
    let batches: Vec<Batch> = (0..micro)
        .map(|_| {
            let x0 = windows(256 / micro, &mut rng);
            Batch::new(
                x0.clone(),
                Conditions::endpoints(&x0, ACTION_DIM).expect("conditions"),
            )
        })
        .collect();
    trainer.step(&batches, &mut rng).expect("warm-up step");
    let times = (0..runs)
        .map(|_| {
            let start = Instant::now();
            trainer.step(&batches, &mut rng).expect("step");
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(times)
}

fn sample_ms(cfg: &UnetConfig, shards: usize, runs: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let schedule = Schedule::cosine(256).expect("schedule");
    let trainer =
        Trainer::new(cfg, schedule.clone(), TrainConfig::default(), &mut rng).expect("trainer");
    let net = trainer.frozen_model().expect("frozen model");
    let x0 = windows(8, &mut rng);
    let conditions = Conditions::endpoints(&x0, ACTION_DIM).expect("conditions");
    let sampler = Sampler::new(schedule);
    let sharded = Sharded::new(&net, shards);
    let times = (0..runs)
        .map(|_| {
            let start = Instant::now();
            sampler
                .sample(&sharded, &conditions, &mut rng, None)
                .expect("sample");
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(times)
}

/// Start and end states of random trajectories, pinned for inpainting.
fn pinned_ends(batch: usize, horizon: usize, rng: &mut ChaCha8Rng) -> Conditions {
    let data: Vec<f32> = (0..batch * horizon * TRANSITION)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let x0 = Tensor::from_vec(data, (batch, horizon, TRANSITION), &Device::Cpu).expect("x0");
    Conditions::endpoints(&x0, ACTION_DIM).expect("conditions")
}

/// One reverse chain (256 steps) at the given batch and horizon, start and end states pinned,
/// the batch cut into `shards` data-parallel parts.
fn chain_s(net: &TemporalUnet, batch: usize, horizon: usize, shards: usize, runs: usize) -> f64 {
    let net = Sharded::new(net, shards);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let sampler = Sampler::new(Schedule::cosine(256).expect("schedule"));
    let conditions = pinned_ends(batch, horizon, &mut rng);
    sampler
        .sample(&net, &conditions, &mut rng, None)
        .expect("warm-up");
    let times = (0..runs)
        .map(|_| {
            let start = Instant::now();
            sampler
                .sample(&net, &conditions, &mut rng, None)
                .expect("sample");
            start.elapsed().as_secs_f64()
        })
        .collect();
    median(times)
}

/// The same chain on two networks, timed alternately (A, B, A, B, ...) so that both see the
/// same machine state; returns both medians in seconds.
fn chain_pair_s(
    a: &TemporalUnet,
    b: &TemporalUnet,
    batch: usize,
    horizon: usize,
    runs: usize,
) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let sampler = Sampler::new(Schedule::cosine(256).expect("schedule"));
    let conditions = pinned_ends(batch, horizon, &mut rng);
    let mut once = |net: &TemporalUnet| {
        let start = Instant::now();
        sampler
            .sample(net, &conditions, &mut rng, None)
            .expect("sample");
        start.elapsed().as_secs_f64()
    };
    once(a);
    once(b);
    let (mut ta, mut tb) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        ta.push(once(a));
        tb.push(once(b));
    }
    (median(ta), median(tb))
}

/// Seeded weights, detached (as a frozen network's are).
fn seeded_params(cfg: &UnetConfig, seed: u64) -> std::collections::HashMap<String, Tensor> {
    ParamStore::init(&cfg.param_specs(), &mut ChaCha8Rng::seed_from_u64(seed))
        .expect("parameters")
        .detached()
}

fn seeded_network(cfg: &UnetConfig, seed: u64) -> TemporalUnet {
    TemporalUnet::new(cfg, &seeded_params(cfg, seed)).expect("network")
}

fn main() {
    // As the CLI does: candle's own elementwise pool off unless asked for (it serialises
    // concurrent callers, such as data-parallel micro-batches).
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: no other thread exists yet, so nothing reads the environment concurrently.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    // As the CLI does: run on a worker of rayon's pool, so that the kernels' parallel loops do
    // not each wake the pool from outside it.
    rayon::scope(|_| bench());
}

fn bench() {
    let runs: usize = std::env::var("G2SD_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let only = std::env::var("G2SD_BENCH_ONLY").ok();
    let want = |name: &str| {
        only.as_deref()
            .is_none_or(|o| o.split(',').any(|w| w == name))
    };
    let cfg = UnetConfig::diffuser(TRANSITION, 32, &[1, 2, 4]);
    let paper_cfg = UnetConfig::diffuser(TRANSITION, 32, &[1, 4, 8]);
    println!("machine: {}", g2sd::io::machine_name());
    println!(
        "networks: shipped (1, 2, 4) {} parameters, paper (1, 4, 8) {}",
        cfg.num_params(),
        paper_cfg.num_params()
    );
    // candle sizes its own elementwise thread pool from RAYON_NUM_THREADS when it starts, so the
    // thread count is set for the whole process from the environment, not per pool.
    let threads = rayon::current_num_threads();
    println!("threads {threads}");
    let sample_runs = runs.div_ceil(2).max(1);
    if want("train") {
        let train = train_step_ms(&cfg, 1, runs);
        println!("train: batch 256, horizon {HORIZON}, shipped network: median {train:.1} ms");
        let train2 = train_step_ms(&cfg, 2, runs);
        println!(
            "train: batch 256 as 2 data-parallel micro-batches of 128, horizon {HORIZON}, \
             shipped network: median {train2:.1} ms"
        );
    }
    if want("sample") {
        for shards in [1, 2] {
            let sample = sample_ms(&cfg, shards, sample_runs);
            println!(
                "sample: 256 steps, batch 8 in {shards} shard(s), horizon {HORIZON}, shipped \
                 network: median {sample:.1} ms"
            );
        }
    }
    // The cost of a chain does not depend on the weights, so both networks are seeded.
    let nets = [
        ("paper (1, 4, 8)", seeded_network(&paper_cfg, 11)),
        ("shipped (1, 2, 4)", seeded_network(&cfg, 12)),
    ];
    if want("diffuser") {
        for (label, net) in &nets {
            let s = chain_s(net, 1, 384, 1, runs);
            println!("diffuser: H 384, T 256, batch 1, network {label}: median {s:.3} s");
        }
    }
    if want("packing") {
        // Frozen networks read packed convolution weights; the same network without them reads
        // PyTorch's layout, as before packing existed. Same bits, timed alternately.
        for (label, cfg, batch, horizon) in [
            ("shipped (1, 2, 4)", &cfg, 8, 32),
            ("paper (1, 4, 8)", &paper_cfg, 7, 32),
            ("paper (1, 4, 8)", &paper_cfg, 1, 384),
        ] {
            let params = seeded_params(cfg, 13);
            let packed = TemporalUnet::new(cfg, &params).expect("network");
            let plain = TemporalUnet::new_unpacked(cfg, &params).expect("network");
            let (p, u) = chain_pair_s(&packed, &plain, batch, horizon, runs);
            println!(
                "packing: batch {batch} x {horizon}, T 256, network {label}: packed weights \
                 median {p:.3} s, unpacked {u:.3} s ({:.2}x)",
                u / p
            );
        }
    }
    if want("winograd") {
        // Frozen networks convolve with Winograd from WINOGRAD_MIN_LEN outputs per item; the same
        // weights with im2col everywhere, timed alternately, at the horizons of G2SD's bridges
        // (32), Diffuser's plan (384) and in between. At 32 both run im2col: the control.
        for (label, cfg, batch, horizon) in [
            ("paper (1, 4, 8)", &paper_cfg, 1, 32),
            ("paper (1, 4, 8)", &paper_cfg, 1, 64),
            ("paper (1, 4, 8)", &paper_cfg, 1, 128),
            ("paper (1, 4, 8)", &paper_cfg, 1, 384),
            ("shipped (1, 2, 4)", &cfg, 1, 384),
        ] {
            let params = seeded_params(cfg, 14);
            let fast =
                TemporalUnet::with_kernels(cfg, &params, ConvKernels::Winograd).expect("network");
            let plain =
                TemporalUnet::with_kernels(cfg, &params, ConvKernels::Im2col).expect("network");
            let (w, i) = chain_pair_s(&fast, &plain, batch, horizon, runs);
            println!(
                "winograd: batch {batch} x {horizon}, T 256, network {label}: winograd median \
                 {w:.3} s, im2col {i:.3} s ({:.2}x)",
                i / w
            );
        }
    }
    if want("mish") {
        // The Mish op (its loop compiled for the widest vector unit, chosen at run time) against
        // the same scalar function in a loop compiled for this crate's baseline target, on the
        // 16 384 activations of one batch-8 block of the shipped network, repeated.
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let n = 8 * 32 * 64;
        let data: Vec<f32> = (0..n).map(|_| rng.random_range(-4.0..4.0)).collect();
        let x = Tensor::from_vec(data.clone(), n, &Device::Cpu).expect("x");
        let reps = 2000;
        let (mut wide, mut base) = (Vec::new(), Vec::new());
        for _ in 0..runs.max(3) {
            let start = Instant::now();
            for _ in 0..reps {
                std::hint::black_box(g2sd::nn::mish(std::hint::black_box(&x)).expect("mish"));
            }
            wide.push(start.elapsed().as_secs_f64() / reps as f64 * 1e6);
            let start = Instant::now();
            for _ in 0..reps {
                let y: Vec<f32> = std::hint::black_box(&data)
                    .iter()
                    .map(|&v| g2sd::nn::mish_scalar(v))
                    .collect();
                std::hint::black_box(y);
            }
            base.push(start.elapsed().as_secs_f64() / reps as f64 * 1e6);
        }
        let (w, b) = (median(wide), median(base));
        println!(
            "mish: {n} values, op {w:.2} us, baseline-target loop {b:.2} us ({:.2}x)",
            b / w
        );
    }
    if want("bridges") {
        for (label, net) in nets.iter().rev() {
            for m in [1, 2, 4, 7] {
                for shards in [1, 2] {
                    let s = chain_s(net, m, 32, shards, runs);
                    println!(
                        "bridges: M {m} in {shards} shard(s), N 32, T 256, network {label}: \
                         median {s:.3} s"
                    );
                }
            }
        }
    }
}
