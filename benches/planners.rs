//! Planning latency of the baselines: one Diffuser plan (H = 384, T = 256) and one
//! SafeDiffuser-RoS plan on the `paper` scene, with the shipped network and with Diffuser's paper
//! network (dim 32, mults (1, 4, 8), 3,682,118 parameters, seeded random weights: the cost does not
//! depend on the values), and one Hierarchical Diffuser plan on networks of the `hd-high` and
//! `hd-low` presets. Prints the machine, the thread count and the median of several runs.
//!
//! Run with `RAYON_NUM_THREADS=1 cargo bench --bench planners`; `G2SD_BENCH_RUNS` sets the number
//! of timed plans per entry (default 3).

mod common;

use std::path::Path;

use g2sd::diffusion::{DiffusionModel, DiffusionPreset};
use g2sd::env::{Scene, State};
use g2sd::nn::ParamStore;
use g2sd::planners::{
    DIFFUSER_HORIZON, DiffuserPlanner, HierarchicalPlanner, Planner, Query, SafetyMethod,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn random_model(like: &DiffusionModel, preset: DiffusionPreset, seed: u64) -> DiffusionModel {
    let params = ParamStore::init(
        &preset.unet().param_specs(),
        &mut ChaCha8Rng::seed_from_u64(seed),
    )
    .expect("weights");
    DiffusionModel {
        preset,
        normalizer: like.normalizer,
        params,
        step: 0,
        dataset_hash: like.dataset_hash.clone(),
        curve: Vec::new(),
    }
}

fn time_plans(planner: &mut dyn Planner, runs: usize) -> f64 {
    let query = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    let mut seed = 0;
    common::time(runs, || {
        seed += 1;
        planner
            .plan(&query, &mut ChaCha8Rng::seed_from_u64(seed))
            .expect("plan");
    })
}

fn main() {
    // As the CLI does: run on a worker of rayon's pool, so that the kernels' parallel loops do
    // not each wake the pool from outside it.
    rayon::scope(|_| bench());
}

fn bench() {
    let runs: usize = std::env::var("G2SD_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let threads = rayon::current_num_threads();
    println!(
        "machine: {}; threads: {threads}; median of {runs} plans",
        g2sd::io::machine_name()
    );
    let shipped =
        DiffusionModel::load(Path::new("models/diffusion.safetensors")).expect("shipped model");
    let scene = Scene::load("paper").expect("scene");
    let ros = SafetyMethod::from_name("safediffuser").expect("method");
    let load = || DiffusionModel::load(Path::new("models/diffusion.safetensors")).expect("model");
    for label in ["shipped (1, 2, 4)", "paper (1, 4, 8)"] {
        let make = || {
            if label.starts_with("paper") {
                random_model(&shipped, DiffusionPreset::paper(), 1)
            } else {
                load()
            }
        };
        let mut d = DiffuserPlanner::new(make(), &scene, SafetyMethod::None, DIFFUSER_HORIZON)
            .expect("diffuser");
        let td = time_plans(&mut d, runs);
        let mut r =
            DiffuserPlanner::new(make(), &scene, ros, DIFFUSER_HORIZON).expect("safediffuser");
        let tr = time_plans(&mut r, runs);
        println!(
            "network {label}: diffuser {td:.3} s, safediffuser-RoS {tr:.3} s (ratio {:.2})",
            tr / td
        );
    }
    let high_path = Path::new("models/hd-high.safetensors");
    let low_path = Path::new("models/hd-low.safetensors");
    let (high, low) = if high_path.exists() && low_path.exists() {
        (
            DiffusionModel::load(high_path).expect("hd-high"),
            DiffusionModel::load(low_path).expect("hd-low"),
        )
    } else {
        (
            random_model(&shipped, DiffusionPreset::hd_high(), 2),
            random_model(&shipped, DiffusionPreset::hd_low(), 3),
        )
    };
    let mut hd = HierarchicalPlanner::new(high, low).expect("hd");
    println!(
        "hd (hd-high + hd-low presets): {:.3} s",
        time_plans(&mut hd, runs)
    );
}
