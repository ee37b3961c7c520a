//! The locomotion models without MuJoCo: the Gaussian normaliser, episode windows and their
//! conditioning mix, the denoiser's checkpoints and resumable training, the value network and
//! its input gradient, guided sampling, and the value guide's targets and fit.

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use g2sd::dataset::LocomotionDataset;
use g2sd::diffusion::{
    Conditions, Denoiser, DiffusionError, DiffusionModel, GradScale, Guidance, Guide, Sampler,
    Schedule, Split,
};
use g2sd::locomotion::{
    GaussianNormalizer, LocoDiffusionModel, LocoDiffusionPreset, LocoTrainingRun, LocoWindows,
    ValueGuideModel, ValueGuidePreset, ValueGuideRun, episodes, returns_to_go,
};
use g2sd::nn::{ParamStore, ValueConfig, ValueNet};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::loco_data;
use loco_data::{ACT, OBS, synthetic};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("g2sd-loco-models-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn gaussian_normaliser_matches_the_population_moments_and_inverts() {
    let data = synthetic(&[40, 60, 25]);
    let norm = GaussianNormalizer::fit(&data);
    for k in 0..OBS {
        let col: Vec<f64> = (0..data.len())
            .map(|i| f64::from(data.observations[i * OBS + k]))
            .collect();
        let mean = col.iter().sum::<f64>() / col.len() as f64;
        let var = col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / col.len() as f64;
        // Same sums in the same order: equal up to rounding of the division.
        assert!((norm.obs_mean[k] - mean).abs() <= 1e-12 * mean.abs().max(1.0));
        assert!((norm.obs_std[k] - var.sqrt()).abs() <= 1e-12 * var.sqrt().max(1.0));
    }
    // Observation 1 (the marker) varies; a constant column would get std 1: make one.
    let mut flat = data.clone();
    for i in 0..flat.len() {
        flat.observations[i * OBS + 3] = 0.25;
    }
    let n2 = GaussianNormalizer::fit(&flat);
    assert_eq!(n2.obs_std[3], 1.0);
    assert_eq!(n2.obs_mean[3], 0.25);
    let s: Vec<f64> = (0..OBS).map(|k| 0.1 * k as f64 - 0.3).collect();
    let back = norm.unnormalize_obs(&norm.normalize_obs(&s));
    for (a, b) in s.iter().zip(&back) {
        assert!((a - b).abs() < 1e-12);
    }
    let row = norm.row(&data, 7);
    assert_eq!(row.len(), ACT + OBS);
    let a0 = (f64::from(data.actions[7 * ACT]) - norm.act_mean[0]) / norm.act_std[0];
    assert_eq!(row[0], a0 as f32);
}

#[test]
fn windows_stay_inside_one_episode_and_padding_reaches_past_its_end() {
    let lens = [
        50, 9, 70, 33, 64, 41, 58, 80, 45, 52, 60, 66, 35, 48, 75, 40, 55, 62, 38, 49, 70,
    ];
    let data = synthetic(&lens);
    let eps = episodes(&data);
    assert_eq!(eps.len(), lens.len());
    assert!(eps.iter().zip(&lens).all(|(r, &l)| r.len() == l));
    let norm = GaussianNormalizer::fit(&data);
    let train = LocoWindows::new(&data, Split::Train, false).unwrap();
    let held = LocoWindows::new(&data, Split::HeldOut, false).unwrap();
    // 5 % of 21 episodes, rounded up: 2 held out, the last two.
    assert_eq!(held.episodes().len(), 2);
    assert_eq!(train.episodes().len() + 2, lens.len());
    assert_eq!(
        held.episodes()[0].start,
        train.episodes().last().unwrap().end
    );
    // The 9-row episode has no window of 16 rows; the others L − 15 each.
    let h = 16;
    let expected: usize = lens[..19].iter().map(|&l| (l + 1).saturating_sub(h)).sum();
    assert_eq!(train.count(h), expected);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let starts = train.starts(h, 500, &mut rng).unwrap();
    let x = train.windows(&data, &norm, &starts, h).unwrap();
    let v: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
    let w = ACT + OBS;
    for b in 0..starts.len() {
        let marker = |t: usize| v[(b * h + t) * w + ACT + 1];
        assert!(
            (0..h).all(|t| marker(t) == marker(0)),
            "window {b} crosses an episode end"
        );
    }
    // Control: with padding, windows starting late in an episode run into the padding rows.
    let padded = LocoWindows::new(&data, Split::Train, true).unwrap();
    assert!(padded.count(h) > train.count(h));
    let late = eps[0].end - 3;
    let x = padded.windows(&data, &norm, &[late], h).unwrap();
    let v: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(&v[3 * w..4 * w], norm.padding_row().as_slice());
    assert!(train.windows(&data, &norm, &[late], h).is_err());
}

#[test]
fn end_conditions_follow_p_end() {
    let data = synthetic(&[
        200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200,
        200, 200, 200,
    ]);
    let norm = GaussianNormalizer::fit(&data);
    let w = LocoWindows::new(&data, Split::Train, false).unwrap();
    let n = 4000;
    let count = |p: f64| {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (x0, end) = w.sample(&data, &norm, 8, n, p, &mut rng).unwrap();
        let c = LocoWindows::conditions(&x0, ACT, &end).unwrap();
        for (i, &e) in end.iter().enumerate() {
            assert!(c.is_pinned(i, 0, ACT));
            assert_eq!(c.is_pinned(i, 7, ACT), e);
            assert!(!c.is_pinned(i, 0, 0), "an action is pinned");
        }
        end.iter().filter(|&&e| e).count()
    };
    assert_eq!(count(0.0), 0);
    assert_eq!(count(1.0), n);
    // Binomial(4000, ½): mean 2000, sd 31.6; |k − 2000| ≤ 5 sd fails with probability 5.7e-7.
    let k = count(0.5) as f64;
    let sd = (n as f64 * 0.25).sqrt();
    let within = |k: f64, p: f64| (k - n as f64 * p).abs() <= 5.0 * sd;
    assert!(within(k, 0.5), "{k} end pins of {n}");
    // Control: the same rule rejects p = 0.3 for this count.
    assert!(!within(k, 0.3));
}

fn smoke_preset() -> LocoDiffusionPreset {
    let mut p = LocoDiffusionPreset::named("loco-smoke").unwrap();
    p.steps = 120;
    p.checkpoint_every = 60;
    // The average copies the weights up to its start: the model is the trained weights.
    p.ema_start = 1000;
    p
}

#[test]
fn locomotion_training_resumes_bit_for_bit_and_learns() {
    let data = synthetic(&[120; 24]);
    let (out, state) = (
        tmp("resume-model.safetensors"),
        tmp("resume-state.safetensors"),
    );
    let mut whole = LocoTrainingRun::new(&data, smoke_preset()).unwrap();
    let full_hash = whole
        .train_to(120, &out, &state, |_| {})
        .unwrap()
        .model_hash;
    let mut first = LocoTrainingRun::new(&data, smoke_preset()).unwrap();
    first.train_to(60, &out, &state, |_| {}).unwrap();
    drop(first);
    let mut resumed = LocoTrainingRun::resume(&data, &state).unwrap();
    assert_eq!(resumed.steps(), 60);
    let hash = resumed
        .train_to(120, &out, &state, |_| {})
        .unwrap()
        .model_hash;
    assert_eq!(hash, full_hash);
    let model = LocoDiffusionModel::load(&out).unwrap();
    assert_eq!(model.content_hash().unwrap(), hash);
    assert_eq!(model.step, 120);
    // The trained weights denoise held-out windows better than the untrained network (the spec's
    // criterion), on the same windows, steps and noise.
    let trained = model.network_with(g2sd::nn::ConvKernels::Im2col).unwrap();
    let fresh = LocoTrainingRun::new(&data, smoke_preset()).unwrap();
    let untrained = fresh.trainer().frozen_model().unwrap();
    let schedule = model.schedule().unwrap();
    let loss = |m: &dyn Denoiser| {
        g2sd::locomotion::held_out_loss(
            m,
            &schedule,
            &data,
            &model.normalizer,
            g2sd::locomotion::WindowShape {
                horizon: 16,
                jump: 1,
            },
            64,
            5,
        )
        .unwrap()
    };
    let (a, b) = (loss(&trained), loss(&untrained));
    assert!(a.0 < b.0 && a.1 < b.1, "trained {a:?}, untrained {b:?}");
}

#[test]
fn locomotion_checkpoints_refuse_foreign_and_damaged_files() {
    // A Maze2D model given to the locomotion loader is named as such.
    let maze = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/diffusion.safetensors");
    let err = LocoDiffusionModel::load(&maze).err().unwrap().to_string();
    assert!(err.contains("Maze2D diffusion checkpoint"), "{err}");
    // And the reverse.
    let data = synthetic(&[120; 24]);
    let (out, state) = (
        tmp("foreign-model.safetensors"),
        tmp("foreign-state.safetensors"),
    );
    let mut run = LocoTrainingRun::new(&data, smoke_preset()).unwrap();
    run.train_to(5, &out, &state, |_| {}).unwrap();
    assert!(DiffusionModel::load(&out).is_err());
    // A truncated file.
    let bytes = std::fs::read(&out).unwrap();
    let cut = tmp("truncated.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert!(LocoDiffusionModel::load(&cut).is_err());
    // A dataset of the other task.
    let walker = LocoDiffusionPreset::named("loco-walker2d").unwrap();
    let err = LocoTrainingRun::new(&data, walker)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("Walker2d-v4") && err.contains("Hopper-v4"),
        "{err}"
    );
    // Resuming on another dataset.
    let mut other = synthetic(&[120; 24]);
    other.meta.content_hash = "another".into();
    let err = LocoTrainingRun::resume(&other, &state)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("not on this one"), "{err}");
}

fn value_config() -> ValueConfig {
    ValueConfig {
        transition_dim: ACT + OBS,
        dim: 16,
        dim_mults: vec![1, 2],
    }
}

fn random_value_net(seed: u64, h: usize) -> (ParamStore, ValueNet) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let params = ParamStore::init(&value_config().param_specs(h), &mut rng).unwrap();
    let net = ValueNet::new(&value_config(), &params.detached(), h, (3.0, 2.0)).unwrap();
    (params, net)
}

fn random_input(seed: u64, h: usize) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    g2sd::diffusion::sampler_gaussian(&mut rng, (2, h, ACT + OBS)).unwrap()
}

#[test]
fn value_gradient_matches_central_differences() {
    let h = 8;
    let (params, net) = random_value_net(1, h);
    let x = random_input(2, h);
    let t = [3usize, 3];
    let (values, g) = net.gradient(&x, &t).unwrap();
    assert_eq!(values, net.forward(&x, &t).unwrap());
    // Directional derivatives along random directions, central differences in f32 with a step
    // where rounding (≈1e-7/1e-2) and curvature (≈1e-4) errors are both small.
    let dir = random_input(9, h);
    let eps = 1e-2;
    let sum = |x: &Tensor| net.forward(x, &t).unwrap().iter().sum::<f64>();
    let plus = (&x + dir.affine(eps, 0.0).unwrap()).unwrap();
    let minus = (&x - dir.affine(eps, 0.0).unwrap()).unwrap();
    let fd = (sum(&plus) - sum(&minus)) / (2.0 * eps);
    let analytic = f64::from(
        (&g * &dir)
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
    );
    let rel = (fd - analytic).abs() / analytic.abs().max(1e-6);
    assert!(rel < 1e-3, "finite difference {fd}, gradient {analytic}");
    // Control: the gradient of a network whose kernels are flipped in time (a backward pass
    // that forgets to flip the transposed kernel computes this) fails the same check.
    let mut flipped = std::collections::HashMap::new();
    for (name, var) in params.names().iter().zip(params.vars()) {
        let t = var.as_tensor().detach();
        let t = if t.rank() == 3 && t.dim(2).unwrap() > 1 {
            let k = t.dim(2).unwrap();
            let idx =
                Tensor::from_vec((0..k as u32).rev().collect::<Vec<_>>(), k, &Device::Cpu).unwrap();
            t.index_select(&idx, 2).unwrap()
        } else {
            t
        };
        flipped.insert(name.clone(), t);
    }
    let wrong = ValueNet::new(&value_config(), &flipped, h, (3.0, 2.0)).unwrap();
    let (_, gw) = wrong.gradient(&x, &t).unwrap();
    let aw = f64::from(
        (&gw * &dir)
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
    );
    assert!((fd - aw).abs() / fd.abs().max(1e-6) > 1e-2, "{fd} vs {aw}");
}

/// The hand-written reverse pass against candle's reverse mode through the same network on
/// tracked inputs, at horizons whose downsamplers meet odd and even lengths (8 → 4 → 2 → 1 → 1;
/// 7 → 4 → 2 → 1 → 1; 5 → 3 → 2 → 1 → 1) and with a different step per item.
#[test]
fn value_gradient_matches_reverse_mode() {
    for (h, seed) in [(8usize, 11u64), (7, 12), (5, 13)] {
        let (_, net) = random_value_net(1, h);
        let x = random_input(seed, h);
        let t = [0usize, 17];
        let (values, g) = net.gradient(&x, &t).unwrap();
        let var = candle_core::Var::from_tensor(&x).unwrap();
        let total = (net
            .forward_raw(var.as_tensor(), &t)
            .unwrap()
            .sum_all()
            .unwrap()
            * 2.0)
            .unwrap();
        let reference = total
            .backward()
            .unwrap()
            .get(var.as_tensor())
            .unwrap()
            .clone();
        let a: Vec<f32> = g.flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = reference.flatten_all().unwrap().to_vec1().unwrap();
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
        let worst = a
            .iter()
            .zip(&b)
            .fold(0f32, |m, (p, q)| m.max((p - q).abs()));
        assert!(
            scale > 0.0 && worst <= 1e-5 * scale,
            "h = {h}: {worst} against {scale}"
        );
        assert_eq!(values, net.forward(&x, &t).unwrap());
        // Control: the reverse-mode gradient of another step differs by far more.
        let var2 = candle_core::Var::from_tensor(&x).unwrap();
        let other = (net
            .forward_raw(var2.as_tensor(), &[5, 5])
            .unwrap()
            .sum_all()
            .unwrap()
            * 2.0)
            .unwrap()
            .backward()
            .unwrap()
            .get(var2.as_tensor())
            .unwrap()
            .clone();
        let c: Vec<f32> = other.flatten_all().unwrap().to_vec1().unwrap();
        let off = a
            .iter()
            .zip(&c)
            .fold(0f32, |m, (p, q)| m.max((p - q).abs()));
        assert!(
            off > 1e-3 * scale,
            "h = {h}: the control differs by only {off}"
        );
    }
}

#[test]
fn value_head_refuses_a_horizon_of_another_final_length() {
    let (_, net) = random_value_net(1, 8);
    // 8 → 4 → 2 → 1 → 1 with four downsamplers; 32 leaves 2.
    assert_eq!(value_config().final_len(8), 1);
    assert_eq!(value_config().final_len(32), 2);
    let err = net
        .forward(&random_input(3, 32), &[0, 0])
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("horizon 32"), "{err}");
    // The recommended (1, 2, 4) network serves Walker2d's 20 and 32 with one head.
    let walker = ValueConfig {
        transition_dim: 23,
        dim: 32,
        dim_mults: vec![1, 2, 4],
    };
    assert!(walker.same_head(20, 32));
    assert_eq!(walker.final_len(20), 1);
}

/// `J(x) = Σ w·x`: gradient `w` everywhere.
struct Linear(Tensor);

impl Guide for Linear {
    fn gradient(&self, x: &Tensor, _t: usize) -> Result<Tensor, DiffusionError> {
        Ok(self.0.broadcast_as(x.dims())?.contiguous()?)
    }
}

/// Returns `x̂₀ = x_t/2` and records every input it is shown.
struct Recorder(std::cell::RefCell<Vec<Tensor>>);

impl Denoiser for Recorder {
    fn predict(&self, x_t: &Tensor, _t: &[usize]) -> Result<Tensor, DiffusionError> {
        self.0.borrow_mut().push(x_t.clone());
        Ok(x_t.affine(0.5, 0.0)?)
    }
}

#[test]
fn guided_steps_shift_the_iterate_by_scale_times_std_times_the_gradient() {
    let (h, w) = (8, ACT + OBS);
    let schedule = Schedule::cosine(6).unwrap();
    let mut sampler = Sampler::new(schedule.clone());
    sampler.clip_denoised = false;
    let wv: Vec<f32> = (0..h * w).map(|i| ((i * 7) % 5) as f32 - 2.0).collect();
    let guide = Linear(Tensor::from_vec(wv.clone(), (1, h, w), &Device::Cpu).unwrap());
    let conditions = Conditions::new(1, h, w, ACT).unwrap();
    let run = |grad_scale, scale: f64, t_stop| {
        let rec = Recorder(Default::default());
        let g = Guidance {
            guide: &guide,
            scale,
            n_guide_steps: 2,
            t_stopgrad: t_stop,
            grad_scale,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let out = sampler
            .sample_guided(&rec, &conditions, &mut rng, None, Some(&g))
            .unwrap();
        (rec.0.into_inner(), out)
    };
    let (seen_std, _) = run(GradScale::Std, 0.5, 0);
    let (seen_var, _) = run(GradScale::Variance, 0.5, 0);
    let (seen_none, plain) = run(GradScale::Std, 0.0, 0);
    // The network's input at the first step T−1 is the initial noise plus
    // n·scale·s_t·w; the unguided run saw the noise alone.
    let t = 5;
    let log_var = f64::from(schedule.posterior_log_variance_clipped()[t]);
    for (seen, s_t) in [
        (&seen_std, (0.5 * log_var).exp()),
        (&seen_var, log_var.exp()),
    ] {
        let shift: Vec<f32> = (&seen[0] - &seen_none[0])
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for (d, &wi) in shift.iter().zip(&wv) {
            let expected = 2.0 * 0.5 * s_t * f64::from(wi);
            assert!((f64::from(*d) - expected).abs() < 1e-5, "{d} vs {expected}");
        }
    }
    // Control: at this step the standard deviation and the variance differ, and so do the moves.
    assert!((log_var.exp() - (0.5 * log_var).exp()).abs() > 1e-2);
    assert_ne!(
        seen_std[0].flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        seen_var[0].flatten_all().unwrap().to_vec1::<f32>().unwrap()
    );
    // Scale 0 and t_stopgrad = T give the unguided chain bit for bit; scale 1e-3 and
    // t_stopgrad = 0 do not.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let rec = Recorder(Default::default());
    let unguided = sampler.sample(&rec, &conditions, &mut rng, None).unwrap();
    let bits = |t: &Tensor| {
        t.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&plain), bits(&unguided));
    assert_eq!(bits(&run(GradScale::Std, 0.5, 6).1), bits(&unguided));
    assert_ne!(bits(&run(GradScale::Std, 1e-3, 0).1), bits(&unguided));
    assert_ne!(bits(&run(GradScale::Std, 0.5, 0).1), bits(&unguided));
}

#[test]
fn returns_to_go_sum_the_episode_with_the_termination_penalty() {
    let data = synthetic(&[30, 25, 40]);
    let (gamma, penalty) = (0.97, -100.0);
    let g = returns_to_go(&data, gamma, penalty);
    for ep in episodes(&data) {
        for s in ep.clone() {
            let mut brute = 0f64;
            for (k, t) in (s..ep.end).enumerate() {
                let mut r = f64::from(data.rewards[t]);
                if t + 1 == ep.end && data.terminals[t] {
                    r += penalty;
                }
                brute += gamma.powi(k as i32) * r;
            }
            assert!(
                (g[s] - brute).abs() < 1e-9 * brute.abs().max(1.0),
                "{} vs {brute}",
                g[s]
            );
        }
    }
    // Control: the timeout episode (the second) has no penalty, the terminated ones do.
    let without = returns_to_go(&data, gamma, 0.0);
    assert_eq!(g[30], without[30]);
    assert!(g[0] < without[0] - 1.0);
}

#[test]
fn value_guide_fits_held_out_returns_and_round_trips() {
    let data = synthetic(&[90; 30]);
    let mut preset = ValueGuidePreset::named("value-smoke").unwrap();
    // Without the penalty the return is a smooth function of the state (the penalty's parity
    // pattern is checked by the targets' test above).
    preset.termination_penalty = 0.0;
    preset.steps = 400;
    let (out, state) = (
        tmp("value-model.safetensors"),
        tmp("value-state.safetensors"),
    );
    let mut run = ValueGuideRun::new(&data, preset.clone()).unwrap();
    let hash = run.train_to(400, &out, &state, |_, _| {}).unwrap();
    let model = ValueGuideModel::load(&out).unwrap();
    assert_eq!(model.content_hash().unwrap(), hash);
    let net = model.network().unwrap();
    let (_, r2) = run.held_out_fit(&net, 8, 0, 256, 1, false).unwrap();
    let (_, r2_control) = run.held_out_fit(&net, 8, 0, 256, 1, true).unwrap();
    assert!(r2 > 0.5, "held-out R² {r2}");
    assert!(r2_control < 0.2, "shuffled control R² {r2_control}");
    // Resumed from the middle, the same bits.
    let mut half = ValueGuideRun::new(&data, preset).unwrap();
    half.train_to(200, &out, &state, |_, _| {}).unwrap();
    let mut resumed = ValueGuideRun::resume(&data, &state).unwrap();
    assert_eq!(
        resumed.train_to(400, &out, &state, |_, _| {}).unwrap(),
        hash
    );
    assert_eq!(net.config().dim, 16);
}

mod stitching {
    use super::*;
    use g2sd::locomotion::graph::{LocoEdge, LocoNode};
    use g2sd::locomotion::{
        CostWeights, DiffuserPlanner, G2sdPlanner, Grounding, LocoGraph, LocoPlanner, LocoVqVae,
        RouteTable, train_loco_vq,
    };
    use g2sd::vq::VqVaeConfig;

    struct Fixture {
        data: LocomotionDataset,
        model: LocoDiffusionModel,
        vq: LocoVqVae,
        graph: LocoGraph,
    }

    /// Smoke models on the synthetic data and a chain graph over every code: `c → c + 1` with
    /// utilities rising along it, so that the route from code `k` runs to the last code over
    /// `Z − 1 − k` edges.
    fn fixture(tag: &str) -> Fixture {
        let data = synthetic(&[150; 24]);
        let out = tmp(&format!("{tag}-model.safetensors"));
        let state = tmp(&format!("{tag}-state.safetensors"));
        let mut p = smoke_preset();
        p.steps = 4;
        let mut run = LocoTrainingRun::new(&data, p).unwrap();
        run.train_to(4, &out, &state, |_| {}).unwrap();
        let model = LocoDiffusionModel::load(&out).unwrap();
        let config = VqVaeConfig {
            codebook_size: 16,
            hidden: 32,
            latent_dim: 4,
            usage_weight: 0.0,
            lr: 1e-3,
            batch_size: 256,
            epochs: 2,
            states_per_epoch: 2000,
            input_dim: OBS,
            ..VqVaeConfig::default()
        };
        let (vq, _) = train_loco_vq(&data, &model.normalizer, &config, |_, _, _| {}).unwrap();
        let prototypes = vq.prototypes().unwrap();
        let graph = LocoGraph {
            format: "g2sd-loco-graph/1".into(),
            env: "Hopper-v4".into(),
            horizon: 8,
            codebook_size: 16,
            dataset_hash: data.meta.content_hash.clone(),
            vq_hash: vq.content_hash().unwrap(),
            value_hash: "none".into(),
            nodes: (0..16u32)
                .map(|c| LocoNode {
                    code: c,
                    count: 1,
                    prototype: prototypes[c as usize].clone(),
                    member_mean: prototypes[c as usize].clone(),
                    member_min: prototypes[c as usize].clone(),
                    member_max: prototypes[c as usize].clone(),
                    v_rl: 10.0 * f64::from(c),
                })
                .collect(),
            edges: (0..15u32)
                .map(|c| LocoEdge {
                    from: c,
                    to: c + 1,
                    count: 1,
                })
                .collect(),
        };
        Fixture {
            data,
            model,
            vq,
            graph,
        }
    }

    /// An observation of the data whose code is at most `max_code`, and that code.
    fn start(f: &Fixture, max_code: u32) -> (Vec<f64>, u32) {
        (0..f.data.len())
            .map(|i| {
                let o: Vec<f64> = f
                    .data
                    .observation(i)
                    .iter()
                    .map(|&v| f64::from(v))
                    .collect();
                let c = f.vq.encode(std::slice::from_ref(&o)).unwrap()[0];
                (o, c)
            })
            .find(|(_, c)| *c <= max_code)
            .expect("an observation with a low code")
    }

    fn bits(t: &Tensor) -> Vec<u32> {
        t.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect()
    }

    #[test]
    fn plans_stitch_exactly_and_cached_edges_do_not_depend_on_order() {
        let f = fixture("stitch");
        let table = RouteTable::new(&f.graph, &|_| true, CostWeights::default());
        let planner = |seed| planner_of(&f, &table, seed);
        let (obs, code) = start(&f, 12);
        let route = table.routes[&code].clone().unwrap();
        assert_eq!(route.codes, (code..16).collect::<Vec<_>>());
        let m = route.codes.len() - 1;
        let mut p = planner(9);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let plan = p.plan(&obs, &mut rng).unwrap();
        let n = 8;
        assert_eq!(plan.states.len(), n + (m - 1) * (n - 1));
        assert!(!plan.fallback);
        // Joints: the online bridge ends at the first subgoal's grounded state, the tail at each
        // further one, exactly (both sides are pinned to the same normalised values).
        let norm = &f.model.normalizer;
        for (k, &code) in route.codes[1..].iter().enumerate() {
            let row = n - 1 + k * (n - 1);
            let g: Vec<f32> = norm
                .normalize_obs(&p.ground(code).unwrap())
                .iter()
                .map(|&v| v as f32)
                .collect();
            assert_eq!(&plan.normalized[row][ACT..], g.as_slice(), "joint {k}");
        }
        // The action is the online bridge's first action, unnormalised.
        let a0: Vec<f64> = plan.normalized[0][..ACT]
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        assert_eq!(plan.action, norm.unnormalize_action(&a0));
        assert_eq!(p.stats().cache_misses, m - 1);
        // Cache order: two planners fill the same two edges in opposite orders.
        let edges: Vec<(u32, u32)> = route.codes.windows(2).map(|w| (w[0], w[1])).collect();
        let (mut x, mut y) = (planner(9), planner(9));
        let (e0, e1) = (edges[0], edges[1]);
        let x0 = x.edge_bridge(e0.0, e0.1).unwrap();
        let x1 = x.edge_bridge(e1.0, e1.1).unwrap();
        let y1 = y.edge_bridge(e1.0, e1.1).unwrap();
        let y0 = y.edge_bridge(e0.0, e0.1).unwrap();
        assert_eq!(bits(&x0), bits(&y0));
        assert_eq!(bits(&x1), bits(&y1));
        // A hit returns the stored bridge.
        assert_eq!(bits(&x.edge_bridge(e0.0, e0.1).unwrap()), bits(&x0));
        assert_eq!(x.stats().cache_hits, 1);
        // Control: bridges drawn in turn from one shared stream depend on the order.
        let s = DiffuserPlanner::new(&f.model, None, 16).unwrap();
        let ground = |c: u32| f.graph.node(c).unwrap().prototype.clone();
        let mut shared = ChaCha8Rng::seed_from_u64(9);
        let first = s
            .sample(&ground(e0.0), Some(&ground(e0.1)), n, &mut shared)
            .unwrap();
        let mut shared = ChaCha8Rng::seed_from_u64(9);
        s.sample(&ground(e1.0), Some(&ground(e1.1)), n, &mut shared)
            .unwrap();
        let second = s
            .sample(&ground(e0.0), Some(&ground(e0.1)), n, &mut shared)
            .unwrap();
        assert_ne!(bits(&first), bits(&second));
    }

    #[test]
    fn connectors_replace_every_bridge_with_their_actions() {
        use g2sd::locomotion::Connector;
        let f = fixture("connect");
        let table = RouteTable::new(&f.graph, &|_| true, CostWeights::default());
        let (obs, code) = start(&f, 12);
        let m = table.routes[&code].clone().unwrap().codes.len() - 1;
        // A stub action source: the first action component is the step's height change.
        let source = |s0: &[f64], s1: &[f64]| Ok(vec![s1[0] - s0[0], 0.25, -0.25]);
        let mut p =
            planner_of(&f, &table, 9).with_connector(Connector::Linear, 0.008, Box::new(source));
        assert_eq!(p.name(), "g2sd-linear");
        let plan = p.plan(&obs, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let n = 8;
        assert_eq!(plan.states.len(), n + (m - 1) * (n - 1));
        // The online segment is the straight line from the observation to the first subgoal.
        let goal = p
            .ground(table.routes[&code].clone().unwrap().codes[1])
            .unwrap();
        let line = Connector::Linear.connect(&obs, &goal, n, 6, 0.008);
        for (k, want) in line.iter().enumerate() {
            for (got, w) in plan.states[k].iter().zip(want) {
                assert!(
                    (got - w).abs() <= 1e-5 * (1.0 + w.abs()),
                    "row {k}: {got} vs {w}"
                );
            }
        }
        // The actions are the source's (through the f32 normalised plan), the last row
        // repeating the one before it.
        let dz = line[1][0] - line[0][0];
        assert!((plan.action[0] - dz).abs() < 1e-5 && (plan.action[1] - 0.25).abs() < 1e-5);
        let (last, before) = (&plan.actions[n - 1], &plan.actions[n - 2]);
        assert!(last.iter().zip(before).all(|(a, b)| (a - b).abs() < 1e-5));
        // Control: the diffusion bridge's plan is not the line.
        let mut d = planner_of(&f, &table, 9);
        let diffused = d.plan(&obs, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        assert!(
            diffused.states[1]
                .iter()
                .zip(&line[1])
                .any(|(a, b)| (a - b).abs() > 1e-3)
        );
    }

    /// G2SD on the fixture with an unguided sampler, bridges of the graph's N and a fallback
    /// horizon of 16, its cache drawn from `seed`.
    fn key_of(f: &Fixture, seed: u64) -> g2sd::locomotion::CacheKey {
        g2sd::locomotion::CacheKey {
            env: f.model.preset.env.clone(),
            model_hash: f.model.content_hash().unwrap(),
            graph_hash: f.graph.content_hash().unwrap(),
            guide_hash: None,
            guide: None,
            grounding: Grounding::Prototype,
            segment: f.graph.horizon,
            seed,
        }
    }

    #[test]
    fn a_cache_file_built_up_front_plans_the_bits_of_lazy_filling() {
        use g2sd::locomotion::{EdgeCache, EdgeSet};
        let f = fixture("cache-file");
        let table = RouteTable::new(&f.graph, &|_| true, CostWeights::default());
        let (obs, code) = start(&f, 12);
        let plan_of =
            |p: &mut G2sdPlanner<'_>| p.plan(&obs, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        let plan_with = |p: &mut G2sdPlanner<'_>| plan_of(p).normalized.concat();
        // Lazy: the planner fills the route's tail edges as the call needs them, and the call's
        // record says so.
        let mut lazy = planner_of(&f, &table, 9);
        let first = plan_of(&mut lazy);
        let want = first.normalized.concat();
        let route = table.routes[&code].clone().unwrap().codes;
        let m = route.len() - 1;
        assert!(m >= 3);
        assert_eq!(lazy.stats().cache_misses, m - 1);
        let call = first.g2sd.clone().unwrap();
        assert_eq!(
            (call.code, &call.route, call.recovery),
            (code, &route, None)
        );
        assert_eq!((call.cache_hits, call.cache_misses), (0, m - 1));
        // Up front: every route edge of the table, filled in reverse order, saved and read back.
        let edges = EdgeSet::Routes.edges(&f.graph, &table);
        assert!(edges.len() >= lazy.cache_len());
        let mut builder = planner_of(&f, &table, 9);
        for &(a, b) in edges.iter().rev() {
            builder.edge_bridge(a, b).unwrap();
        }
        let cache = EdgeCache {
            key: key_of(&f, 9),
            bridges: builder.into_bridges(),
            code_version: String::new(),
            content_hash: String::new(),
        };
        let path = tmp("edges.safetensors");
        let hash = cache.save(&path).unwrap();
        let read = EdgeCache::load(&path).unwrap();
        assert_eq!(read.content_hash, hash);
        assert_eq!(read.key, cache.key);
        assert_eq!(read.bridges.len(), edges.len());
        let mut cached = planner_of(&f, &table, 9)
            .with_cache(&read, &key_of(&f, 9))
            .unwrap();
        let cached_plan = plan_of(&mut cached);
        let call = cached_plan.g2sd.clone().unwrap();
        assert_eq!((call.cache_hits, call.cache_misses), (m - 1, 0));
        let got = cached_plan.normalized.concat();
        assert_eq!(
            got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            want.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        // Every tail edge came from the file.
        assert_eq!(cached.stats().cache_misses, 0);
        assert_eq!(cached.stats().cache_hits, lazy.stats().cache_misses);
        // Control: bridges of another seed under this key give other bits, so the equality
        // above is not vacuous.
        let mut other = planner_of(&f, &table, 10);
        for &(a, b) in &edges {
            other.edge_bridge(a, b).unwrap();
        }
        let forged = EdgeCache {
            bridges: other.into_bridges(),
            ..read.clone()
        };
        let mut wrong = planner_of(&f, &table, 9)
            .with_cache(&forged, &key_of(&f, 9))
            .unwrap();
        assert_ne!(plan_with(&mut wrong), want);
        // A cache of another key is refused, naming the field.
        let e = planner_of(&f, &table, 10)
            .with_cache(&read, &key_of(&f, 10))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("seed 9") && e.contains("cache build"), "{e}");
        let e = planner_of(&f, &table, 9)
            .with_cache(
                &read,
                &g2sd::locomotion::CacheKey {
                    model_hash: "0".repeat(64),
                    ..key_of(&f, 9)
                },
            )
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("denoiser"), "{e}");
        // A truncated file is refused, and the `all` set is every non-loop graph edge.
        let bytes = std::fs::read(&path).unwrap();
        let cut = tmp("edges-cut.safetensors");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let e = EdgeCache::load(&cut).unwrap_err().to_string();
        assert!(e.contains("truncated") && e.contains("cache build"), "{e}");
        let all = EdgeSet::All.edges(&f.graph, &table);
        let loops = f.graph.edges.iter().filter(|e| e.from == e.to).count();
        assert_eq!(all.len(), f.graph.edges.len() - loops);
    }

    /// `loco cache build`'s library call through the method factory: the bridges do not depend
    /// on the worker count, and an evaluation given the file records the same episodes as one
    /// that fills the cache lazily, with every tail bridge a hit.
    #[cfg(feature = "mujoco")]
    #[test]
    fn the_built_cache_is_independent_of_workers_and_changes_no_episode() {
        use g2sd::locomotion::EdgeSet;
        use g2sd::locomotion::methods::{self, MethodFiles, MethodInputs, MethodOptions};
        let mut f = fixture("cache-build");
        // Healthy prototypes under the real roof (the synthetic ones are not): a reset pose of
        // the simulator, a little apart per code.
        let mut env =
            g2sd::env::locomotion::LocomotionEnv::new(g2sd::env::locomotion::Task::Hopper).unwrap();
        let pose = env.reset_seeded(0);
        for node in &mut f.graph.nodes {
            let mut p = pose.clone();
            p[0] += 1e-3 * f64::from(node.code);
            node.prototype = p.clone();
            node.member_mean = p.clone();
            node.member_min = p.clone();
            node.member_max = p;
        }
        let (model, vq, graph) = (
            tmp("cb-model.safetensors"),
            tmp("cb-vq.safetensors"),
            tmp("cb-graph.json"),
        );
        f.model.save(&model).unwrap();
        f.vq.save(&vq, &[]).unwrap();
        f.graph.save(&graph).unwrap();
        let files = MethodFiles {
            scene: "hopper-roof".into(),
            model,
            graph: Some(graph),
            vqvae: Some(vq),
            ..MethodFiles::default()
        };
        let opts = MethodOptions {
            horizon: 16,
            max_steps: 3,
            ..MethodOptions::paper()
        };
        let inp = MethodInputs::load(files.clone()).unwrap();
        let one = methods::build_edge_cache(&opts, &inp, EdgeSet::All, 1, &|_, _| {}).unwrap();
        let three = methods::build_edge_cache(&opts, &inp, EdgeSet::All, 3, &|_, _| {}).unwrap();
        assert_eq!(one.bridges.len(), 15);
        assert_eq!(one.key, methods::cache_key(&opts, &inp).unwrap());
        for (e, t) in &one.bridges {
            assert_eq!(bits(t), bits(&three.bridges[e]), "edge {e:?}");
        }
        let path = tmp("cb-cache.safetensors");
        one.save(&path).unwrap();
        let cached = MethodInputs::load(MethodFiles {
            edge_cache: Some(path.clone()),
            ..files.clone()
        })
        .unwrap();
        let lazy_run = methods::evaluate("g2sd", &opts, &inp, 2, 1, &|_| {}).unwrap();
        let cached_run = methods::evaluate("g2sd", &opts, &cached, 2, 1, &|_| {}).unwrap();
        let calls = |r: &g2sd::locomotion::results::MethodRun| -> Vec<_> {
            r.episodes
                .iter()
                .flat_map(|e| e.calls.iter().map(|c| c.g2sd.clone().unwrap()))
                .collect()
        };
        let (lazy, with) = (calls(&lazy_run), calls(&cached_run));
        assert!(
            lazy.iter().map(|c| c.cache_misses).sum::<usize>() > 0,
            "{lazy:?}"
        );
        assert!(
            lazy.iter().all(|c| !c.route.is_empty()),
            "no fallback: {lazy:?}"
        );
        assert_eq!(with.iter().map(|c| c.cache_misses).sum::<usize>(), 0);
        for (a, b) in lazy_run.episodes.iter().zip(&cached_run.episodes) {
            assert_eq!(a.first_plan, b.first_plan);
            assert_eq!(a.executed_qpos, b.executed_qpos);
            assert_eq!(a.episode_return.to_bits(), b.episode_return.to_bits());
        }
        assert_eq!(cached_run.models[0].role, "edge-cache");
        // A cache built under another seed is refused before any episode, naming the seed.
        let reseeded = MethodOptions { seed: 1, ..opts };
        let e = methods::evaluate("g2sd", &reseeded, &cached, 1, 1, &|_| {})
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("seed 0") && e.contains("cache build"), "{e}");
        // The connector ablation draws no bridge, so a cache given with it is an error.
        let linear = MethodOptions {
            connector: Some(g2sd::locomotion::Connector::Linear),
            ..opts
        };
        let e = methods::evaluate("g2sd", &linear, &cached, 1, 1, &|_| {})
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("--connector"), "{e}");
    }

    fn planner_of<'a>(f: &'a Fixture, table: &'a RouteTable, seed: u64) -> G2sdPlanner<'a> {
        let sampler = DiffuserPlanner::new(&f.model, None, 16).unwrap();
        G2sdPlanner::new(
            &f.model,
            sampler,
            &f.vq,
            &f.graph,
            table,
            Grounding::Prototype,
            16,
            seed,
        )
        .unwrap()
    }

    #[test]
    fn unsafe_codes_recover_and_an_empty_safe_set_falls_back() {
        let f = fixture("recover");
        let (obs, code) = start(&f, 12);
        // The current code unsafe: the plan bridges to the recovery start, its only safe
        // out-neighbour code + 1, and carries every edge of that start's route:
        // N + M(N − 1) rows with M = 15 − (code + 1).
        let table = RouteTable::new(&f.graph, &|node| node.code != code, CostWeights::default());
        assert_eq!(table.recovery_neighbour(&f.graph, code), Some(code + 1));
        let mut p = planner_of(&f, &table, 0);
        let plan = p.plan(&obs, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        assert_eq!(p.stats().recoveries_neighbour, 1);
        let call = plan.g2sd.clone().unwrap();
        assert_eq!(
            call.recovery,
            Some(g2sd::locomotion::records::Recovery::Neighbour)
        );
        assert_eq!((call.code, call.route[0]), (code, code + 1));
        let m = (15 - (code + 1)) as usize;
        assert_eq!(plan.states.len(), 8 + m * 7);
        // With no safe out-neighbour (the whole chain below code + 2 unsafe), the nearest safe
        // code by the encoder's distances is taken and flagged.
        let far = RouteTable::new(
            &f.graph,
            &|node| node.code > code + 1,
            CostWeights::default(),
        );
        let sampler = DiffuserPlanner::new(&f.model, None, 16).unwrap();
        let mut r = G2sdPlanner::new(
            &f.model,
            sampler,
            &f.vq,
            &f.graph,
            &far,
            Grounding::Prototype,
            16,
            0,
        )
        .unwrap();
        let near = r.plan(&obs, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        assert_eq!(r.stats().recoveries_nearest, 1);
        assert_eq!(
            near.g2sd.unwrap().recovery,
            Some(g2sd::locomotion::records::Recovery::Nearest)
        );
        // No safe node at all: a counted fallback of the fallback horizon.
        let none = RouteTable::new(&f.graph, &|_| false, CostWeights::default());
        let sampler = DiffuserPlanner::new(&f.model, None, 16).unwrap();
        let mut q = G2sdPlanner::new(
            &f.model,
            sampler,
            &f.vq,
            &f.graph,
            &none,
            Grounding::Prototype,
            16,
            0,
        )
        .unwrap();
        let plan = q.plan(&obs, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        assert!(plan.fallback);
        assert_eq!(plan.states.len(), 16);
        assert_eq!(q.stats().fallbacks, 1);
        assert!(
            plan.g2sd.unwrap().route.is_empty(),
            "a fallback has no route"
        );
        // A graph of another VQ-VAE is refused by name.
        let mut other = f.graph.clone();
        other.vq_hash = "another".into();
        let sampler = DiffuserPlanner::new(&f.model, None, 16).unwrap();
        let err = G2sdPlanner::new(
            &f.model,
            sampler,
            &f.vq,
            &other,
            &none,
            Grounding::Prototype,
            16,
            0,
        )
        .err()
        .unwrap()
        .to_string();
        assert!(err.contains("VQ-VAE"), "{err}");
    }
}
