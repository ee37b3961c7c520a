//! Noise-level experts: routing by step, the ε → x̂₀ conversion against the schedule's closed
//! form, and the mismatches a composite must refuse.

use candle_core::{Device, Tensor};
use g2sd::diffusion::{
    Denoiser, DiffusionModel, DiffusionPreset, NoiseLevelExperts, TrajectoryNormalizer,
};
use g2sd::nn::ParamStore;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn normalizer() -> TrajectoryNormalizer {
    TrajectoryNormalizer {
        obs_mins: [0.0, 0.0, -5.0, -5.0],
        obs_maxs: [8.0, 11.0, 5.0, 5.0],
        act_mins: [-1.0; 2],
        act_maxs: [1.0; 2],
    }
}

fn model(epsilon: bool, seed: u64) -> DiffusionModel {
    let mut preset = DiffusionPreset::smoke();
    preset.predict_epsilon = epsilon;
    let params = ParamStore::init(
        &preset.unet().param_specs(),
        &mut ChaCha8Rng::seed_from_u64(seed),
    )
    .unwrap();
    DiffusionModel {
        preset,
        normalizer: normalizer(),
        params,
        step: 0,
        dataset_hash: "a".repeat(64),
        curve: Vec::new(),
    }
}

fn batch(items: usize, horizon: usize, seed: u64) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data: Vec<f32> = (0..items * horizon * 6)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    Tensor::from_vec(data, (items, horizon, 6), &Device::Cpu).unwrap()
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q).abs())
        .fold(0f32, f32::max)
}

#[test]
fn each_step_goes_to_its_expert_and_noise_becomes_x0_by_the_closed_form() {
    let high = model(false, 1);
    let low = model(true, 2);
    let below = 5;
    let experts = NoiseLevelExperts::new(&high, &low, below).unwrap();
    assert_eq!(experts.below(), below);
    let (hn, ln) = (high.network().unwrap(), low.network().unwrap());
    // Independent oracle for the conversion: ᾱ_t = Π_{s ≤ t} (1 − β_s) from the f64 betas.
    let abar: Vec<f64> = g2sd::diffusion::cosine_betas_f64(high.preset.n_diffusion_steps)
        .iter()
        .scan(1.0, |acc, b| {
            *acc *= 1.0 - b;
            Some(*acc)
        })
        .collect();
    let x = batch(3, 8, 7);
    for t in [0, 1, below - 1, below, 15] {
        let got = flat(&experts.predict(&x, &[t; 3]).unwrap());
        let want: Vec<f32> = if t < below {
            let eps = flat(&ln.forward(&x, &[t; 3]).unwrap());
            let (a, b) = ((1.0 / abar[t]).sqrt(), (1.0 / abar[t] - 1.0).sqrt());
            flat(&x)
                .iter()
                .zip(&eps)
                .map(|(&xv, &e)| (a * f64::from(xv) - b * f64::from(e)) as f32)
                .collect()
        } else {
            flat(&hn.forward(&x, &[t; 3]).unwrap())
        };
        let worst = max_abs_diff(&got, &want);
        // f32 coefficients against f64 ones, on values of order 1 / √ᾱ_t ≈ 1: measured 1–2 ulps
        // (at most 2.4e−7); the bound allows about 8.
        assert!(worst < 1e-6, "t = {t}: largest difference {worst}");
        if t >= below {
            assert_eq!(
                worst, 0.0,
                "the high-noise expert is passed through unchanged"
            );
        }
    }
}

#[test]
fn a_batch_with_mixed_steps_equals_its_items_run_one_by_one() {
    let experts = NoiseLevelExperts::new(&model(false, 1), &model(true, 2), 8).unwrap();
    let x = batch(4, 8, 11);
    let steps = [3, 3, 12, 0];
    let whole = experts.predict(&x, &steps).unwrap();
    for (i, &t) in steps.iter().enumerate() {
        let one = experts.predict(&x.narrow(0, i, 1).unwrap(), &[t]).unwrap();
        let worst = max_abs_diff(&flat(&whole.narrow(0, i, 1).unwrap()), &flat(&one));
        // Measured 0 here; a product's size may change its rounding on other machines.
        assert!(worst < 1e-6, "item {i} (t = {t}): {worst}");
    }
    // Control: routing item 2 (t = 12) to the low-noise expert would give another output.
    let wrong = experts.predict(&x.narrow(0, 2, 1).unwrap(), &[3]).unwrap();
    let right = flat(&whole.narrow(0, 2, 1).unwrap());
    let gap = max_abs_diff(&flat(&wrong), &right);
    assert!(gap > 1e-3, "the control must differ, got {gap}");
}

#[test]
fn mismatched_models_and_switch_steps_are_refused_with_the_reason() {
    let high = model(false, 1);
    let msg = |low: &DiffusionModel, below: usize| match NoiseLevelExperts::new(&high, low, below) {
        Ok(_) => panic!("accepted a mismatch"),
        Err(e) => e.to_string(),
    };
    let mut other_data = model(true, 2);
    other_data.dataset_hash = "b".repeat(64);
    assert!(msg(&other_data, 4).contains("dataset"));
    let mut other_schedule = model(true, 2);
    other_schedule.preset.n_diffusion_steps = 32;
    assert!(msg(&other_schedule, 4).contains("diffusion steps"));
    let mut other_norm = model(true, 2);
    other_norm.normalizer.obs_maxs[0] = 9.0;
    assert!(msg(&other_norm, 4).contains("normaliser"));
    let mut states_only = model(true, 2);
    states_only.preset.states_only = true;
    assert!(msg(&states_only, 4).contains("layout"));
    for below in [0, 16, 99] {
        assert!(
            msg(&model(true, 2), below).contains("switch step"),
            "below {below}"
        );
    }
    // A step outside the schedule is an error, not a panic.
    let experts = NoiseLevelExperts::new(&high, &model(true, 2), 4).unwrap();
    assert!(experts.predict(&batch(1, 8, 0), &[16]).is_err());
    assert!(experts.predict(&batch(2, 8, 0), &[1]).is_err());
}
