//! Denoiser micro-benchmark: one training step (forward, backward, Adam, EMA) of Diffuser's
//! reference network (dim 32, mults (1, 2, 4), transition 6) at horizon 32 and batch 256, and a full
//! 256-step reverse sampling run at batch 8, on as many threads as `RAYON_NUM_THREADS` allows.
//! Prints the CPU model, the thread count and the median of several runs. Inputs and weights are seeded; the timings are the only
//! thing that varies between runs.
//!
//! Run with `RAYON_NUM_THREADS=1 cargo bench --bench unet` (and `=2`); `G2SD_BENCH_RUNS` sets the
//! number of timed runs (default 5 training steps, 3 sampling runs).

use std::time::Instant;

use candle_core::{Device, Tensor};
use g2sd::diffusion::{Batch, Conditions, Sampler, Schedule, TrainConfig, Trainer};
use g2sd::nn::UnetConfig;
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

fn train_step_ms(cfg: &UnetConfig, runs: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let schedule = Schedule::cosine(256).expect("schedule");
    let mut trainer =
        Trainer::new(cfg, schedule, TrainConfig::default(), &mut rng).expect("trainer");
    let x0 = windows(256, &mut rng);
    let batch = Batch::new(
        x0.clone(),
        Conditions::endpoints(&x0, ACTION_DIM).expect("conditions"),
    );
    trainer
        .step(std::slice::from_ref(&batch), &mut rng)
        .expect("warm-up step");
    let times = (0..runs)
        .map(|_| {
            let start = Instant::now();
            trainer
                .step(std::slice::from_ref(&batch), &mut rng)
                .expect("step");
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(times)
}

fn sample_ms(cfg: &UnetConfig, runs: usize) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let schedule = Schedule::cosine(256).expect("schedule");
    let trainer =
        Trainer::new(cfg, schedule.clone(), TrainConfig::default(), &mut rng).expect("trainer");
    let net = trainer.frozen_model().expect("frozen model");
    let x0 = windows(8, &mut rng);
    let conditions = Conditions::endpoints(&x0, ACTION_DIM).expect("conditions");
    let sampler = Sampler::new(schedule);
    let times = (0..runs)
        .map(|_| {
            let start = Instant::now();
            sampler
                .sample(&net, &conditions, &mut rng, None)
                .expect("sample");
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(times)
}

fn main() {
    let runs: usize = std::env::var("G2SD_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let cfg = UnetConfig::diffuser(TRANSITION, 32, &[1, 2, 4]);
    println!("machine: {}", g2sd::io::machine_name());
    println!(
        "network: dim 32, mults (1, 2, 4), transition {TRANSITION}, {} parameters",
        cfg.num_params()
    );
    // candle sizes its own elementwise thread pool from RAYON_NUM_THREADS when it starts, so the
    // thread count is set for the whole process from the environment, not per pool.
    let threads = rayon::current_num_threads();
    let sample_runs = runs.div_ceil(2).max(1);
    let train = train_step_ms(&cfg, runs);
    let sample = sample_ms(&cfg, sample_runs);
    println!(
        "threads {threads}: training step (batch 256, horizon {HORIZON}) median {train:.1} ms over \
         {runs} runs; sampling (256 steps, batch 8) median {sample:.1} ms over {sample_runs} runs"
    );
}
