//! Planning latency of the baselines: one Diffuser plan (H = 384, T = 256) and one
//! SafeDiffuser-RoS plan on the `paper` scene, with the shipped network and with Diffuser's paper
//! network (dim 32, mults (1, 4, 8), 3,682,118 parameters, seeded random weights: the cost does not
//! depend on the values), and one Hierarchical Diffuser plan on networks of the `hd-high` and
//! `hd-low` presets. Prints the machine, the thread count and the median of several runs.
//!
//! Run with `RAYON_NUM_THREADS=1 cargo bench --bench planners`; `G2SD_BENCH_RUNS` sets the number
//! of timed plans per entry (default 3), taken round robin over the five planners after one
//! warm-up round.

// `common::time` serves the other benches; this one times its planners round robin.
#[allow(dead_code)]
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

/// One plan from (1, 1) to (7, 9), its seed `seed`; seconds.
fn time_plan(planner: &mut dyn Planner, seed: u64) -> f64 {
    let query = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    let start = std::time::Instant::now();
    planner
        .plan(&query, &mut ChaCha8Rng::seed_from_u64(seed))
        .expect("plan");
    start.elapsed().as_secs_f64()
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
    let paper = || random_model(&shipped, DiffusionPreset::paper(), 1);
    let diffuser = |m| DiffuserPlanner::new(m, &scene, SafetyMethod::None, DIFFUSER_HORIZON);
    let filtered = |m| DiffuserPlanner::new(m, &scene, ros, DIFFUSER_HORIZON);
    let mut planners: Vec<(&str, Box<dyn Planner>)> = vec![
        (
            "diffuser, shipped (1, 2, 4)",
            Box::new(diffuser(load()).expect("diffuser")),
        ),
        (
            "safediffuser-RoS, shipped (1, 2, 4)",
            Box::new(filtered(load()).expect("ros")),
        ),
        (
            "diffuser, paper (1, 4, 8)",
            Box::new(diffuser(paper()).expect("diffuser")),
        ),
        (
            "safediffuser-RoS, paper (1, 4, 8)",
            Box::new(filtered(paper()).expect("ros")),
        ),
        (
            "hd (hd-high + hd-low)",
            Box::new(HierarchicalPlanner::new(high, low).expect("hd")),
        ),
    ];
    // Round robin, one plan of each per round after a warm-up round, so that all five see the
    // same machine state: on a shared host the speed drifts by tens of percent within minutes.
    let mut times = vec![Vec::new(); planners.len()];
    for round in 0..=runs {
        for (i, (_, planner)) in planners.iter_mut().enumerate() {
            let t = time_plan(planner.as_mut(), round as u64 + 1);
            if round > 0 {
                times[i].push(t);
            }
        }
    }
    let medians: Vec<f64> = times.into_iter().map(common::median).collect();
    for ((label, _), m) in planners.iter().zip(&medians) {
        println!("{label}: median {m:.3} s");
    }
    println!(
        "ratios: RoS / Diffuser {:.2} (shipped), {:.2} (paper); HD / Diffuser (shipped) {:.2}",
        medians[1] / medians[0],
        medians[3] / medians[2],
        medians[4] / medians[0]
    );
}
