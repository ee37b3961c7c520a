//! The diffusion module: schedule values, posterior identities, inpainting, the sampler's
//! determinism across thread counts, hooks, Adam, the weight average, and a tiny U-Net that learns.

use crate::common;

use candle_core::{Device, Tensor, Var};
use candle_nn::Optimizer;
use g2sd::diffusion::{
    Batch, Conditions, Denoiser, DiffusionError, LossWeighting, Prediction, Sampler, Schedule,
    Sharded, StepHook, StepView, TrainConfig, Trainer, cosine_betas_f64,
};
use g2sd::nn::{Adam, Ema, UnetConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Unit roundoff of `f32`.
const U: f64 = 1.0 / 16_777_216.0;

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn cosine_schedule_matches_hand_computed_values() {
    let s = Schedule::cosine(256).unwrap();
    // Values computed by hand from ᾱ(i) = f(i/T)/f(0), f(u) = cos²(((u + 0.008)/1.008)·π/2), in
    // double precision: β₀ = 1 − f(1/256)/f(0); ᾱ_t telescopes to f((t+1)/T)/f(0) until the last
    // step, whose β is clipped to 0.999 so that ᾱ_255 = 0.001·ᾱ_254.
    let beta0 = 1.888_266_729_946_908e-4;
    let betas64 = cosine_betas_f64(256);
    // f64 against f64: only rounding in the formula (1e−15 relative is ample).
    assert!((betas64[0] - beta0).abs() <= 1e-15);
    assert!((betas64[254] - 0.749_990_736_193_044).abs() <= 1e-13);
    assert_eq!(betas64[255], 0.999);
    // The f32 betas are the f64 ones rounded once: relative error at most U.
    assert!((f64::from(s.betas()[0]) - beta0).abs() <= U * beta0);
    let expected = [
        (0, 0.999_811_173_327_005_3),
        (63, 0.847_012_161_326_904_7),
        (127, 0.493_843_590_440_637_75),
        (191, 0.144_272_102_385_735_8),
        (254, 3.705_961_417_229_708e-5),
        (255, 3.705_961_417_229_711e-8),
    ];
    for (t, value) in expected {
        // ᾱ_t is a sequential f32 product of t + 1 factors 1 − β_s. Each factor carries the f32
        // rounding of β_s (relative U·β_s/(1 − β_s) on the factor) and of 1 − β_s (U); each product
        // one more U. Bound: U·Σ_{s≤t} (2 + β_s/(1 − β_s)).
        let bound: f64 = U * betas64[..=t]
            .iter()
            .map(|&b| 2.0 + b / (1.0 - b))
            .sum::<f64>();
        let got = f64::from(s.alphas_cumprod()[t]);
        assert!(
            (got - value).abs() <= bound * value,
            "ᾱ_{t} = {got}, expected {value} within relative {bound}"
        );
    }
    assert_eq!(s.alphas_cumprod_prev()[0], 1.0);
    assert_eq!(s.reverse_noise_scale(0), 0.0);
    assert!(matches!(
        Schedule::cosine(0),
        Err(DiffusionError::NoSteps(0))
    ));
}

#[test]
fn posterior_identities_hold() {
    let s = Schedule::cosine(256).unwrap();
    for t in 0..256 {
        let g = |v: &[f32]| f64::from(v[t]);
        let (c1, c2, var) = (
            g(s.posterior_mean_coef1()),
            g(s.posterior_mean_coef2()),
            g(s.posterior_variance()),
        );
        let (ab, abp, alpha) = (
            g(s.alphas_cumprod()),
            g(s.alphas_cumprod_prev()),
            g(s.alphas()),
        );
        // The coefficients are f32 expressions with a few roundings each, but divided by 1 − ᾱ_t,
        // which for small t is a cancellation: 1 − ᾱ₀ = β₀ ≈ 1.9e−4 carries an absolute error of
        // about U, i.e. relative U/(1 − ᾱ_t). Tolerance: 8U·(1 + 1/(1 − ᾱ_t)) relative.
        let tol = 8.0 * U * (1.0 + 1.0 / (1.0 - ab));
        // Noise-free consistency: x_t = √ᾱ_t·x₀ must map to √ᾱ_{t−1}·x₀:
        // c1 + c2·√ᾱ_t = √ᾱ_{t−1}.
        let lhs = c1 + c2 * ab.sqrt();
        assert!(
            (lhs - abp.sqrt()).abs() <= tol * abp.sqrt(),
            "t = {t}: {lhs}"
        );
        // Marginal consistency: c2²·(1 − ᾱ_t) + σ̃²_t = 1 − ᾱ_{t−1}.
        let lhs = c2 * c2 * (1.0 - ab) + var;
        assert!(
            (lhs - (1.0 - abp)).abs() <= tol * (1.0 - abp) + 1e-12,
            "t = {t}: {lhs} vs {}",
            1.0 - abp
        );
        // The definitions themselves, evaluated in f64 from the f32 ingredients.
        let beta = g(s.betas());
        assert!((c2 - (1.0 - abp) * alpha.sqrt() / (1.0 - ab)).abs() <= tol * c2.abs() + 1e-12);
        assert!((var - beta * (1.0 - abp) / (1.0 - ab)).abs() <= tol * var + 1e-30);
    }
}

/// A denoiser that returns a fixed `x̂₀`, whatever the input.
struct Oracle(Tensor);

impl Denoiser for Oracle {
    fn predict(&self, _x: &Tensor, _t: &[usize]) -> Result<Tensor, DiffusionError> {
        Ok(self.0.clone())
    }
}

/// A cosine schedule of 64 steps, a clean sample in [−1, 1] and noise in [−2, 2] of shape
/// (2, 4, 3) drawn from `seed`, and an unclipped sampler for `prediction`.
fn reconstruction_case(
    seed: u64,
    prediction: Prediction,
) -> (Schedule, Vec<f32>, Tensor, Tensor, Sampler) {
    let s = Schedule::cosine(64).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data: Vec<f32> = (0..24).map(|_| rng.random_range(-1.0..1.0)).collect();
    let noise: Vec<f32> = (0..24).map(|_| rng.random_range(-2.0..2.0)).collect();
    let x0 = Tensor::from_vec(data.clone(), (2, 4, 3), &Device::Cpu).unwrap();
    let eps = Tensor::from_vec(noise, (2, 4, 3), &Device::Cpu).unwrap();
    let sampler = Sampler {
        schedule: s.clone(),
        prediction,
        clip_denoised: false,
    };
    (s, data, x0, eps, sampler)
}

#[test]
fn noise_prediction_recovers_the_clean_sample() {
    let (s, data, x0, eps, sampler) = reconstruction_case(5, Prediction::Noise);
    for t in [0, 10, 40] {
        let a = f64::from(s.sqrt_alphas_cumprod()[t]);
        let b = f64::from(s.sqrt_one_minus_alphas_cumprod()[t]);
        let x_t = (x0.affine(a, 0.0).unwrap() + eps.affine(b, 0.0).unwrap()).unwrap();
        let rec = flat(&sampler.x0_hat(&x_t, &eps, t).unwrap());
        // x̂₀ = x_t/√ᾱ − ε·√(1/ᾱ − 1): rounding in x_t (|x_t|·2U) is amplified by 1/√ᾱ_t, the
        // coefficients carry a few U each, and their product with |ε| ≤ 2 adds the same again.
        let amp = 1.0 / f64::from(s.alphas_cumprod()[t]).sqrt();
        let tol = 32.0 * U * amp * 4.0;
        for (r, d) in rec.iter().zip(&data) {
            assert!(f64::from(r - d).abs() <= tol, "t = {t}: {r} vs {d}");
        }
    }
}

fn conditions(batch: usize, horizon: usize) -> Conditions {
    let mut c = Conditions::new(batch, horizon, 3, 1).unwrap();
    for item in 0..batch {
        // Each item has its own pins, at its own times.
        let v = 0.1 * item as f32;
        c.pin(item, 0, &[v, -v]).unwrap();
        c.pin(item, (item + 3) % horizon, &[0.5, 0.25 + v]).unwrap();
        c.pin(item, horizon - 1, &[-0.5, v]).unwrap();
    }
    c
}

#[test]
fn inpainting_pins_exactly_and_leaves_the_rest() {
    let c = conditions(3, 8);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let data: Vec<f32> = (0..72).map(|_| rng.random_range(-3.0..3.0)).collect();
    let x = Tensor::from_vec(data.clone(), (3, 8, 3), &Device::Cpu).unwrap();
    let y = flat(&c.inpaint(&x).unwrap());
    let mut pinned = 0;
    for item in 0..3 {
        for time in 0..8 {
            for f in 0..3 {
                let i = (item * 8 + time) * 3 + f;
                if c.is_pinned(item, time, f) {
                    pinned += 1;
                    assert_eq!(y[i], c.value(item, time, f));
                    assert!(f > 0, "actions are never pinned");
                } else {
                    assert_eq!(y[i], data[i]);
                }
            }
        }
    }
    assert_eq!(pinned, 3 * 3 * 2);
    let err = Conditions::new(2, 8, 3, 1)
        .unwrap()
        .pin(2, 0, &[0.0, 0.0])
        .unwrap_err();
    assert_eq!(
        err.to_string(),
        "condition for item 2 at time 0: outside the batch; items are 0..2, times 0..8"
    );
}

/// Pinning some features of a state leaves the others free (and an earlier pin of them
/// untouched); a mask of the wrong width is refused.
#[test]
fn partial_pins_pin_only_their_features() {
    let mut c = Conditions::new(1, 4, 5, 1).unwrap();
    c.pin_features(0, 1, &[1.0, 2.0, 3.0, 4.0], &[true, true, false, false])
        .unwrap();
    assert!(c.is_pinned(0, 1, 1) && c.is_pinned(0, 1, 2));
    assert!(!c.is_pinned(0, 1, 3) && !c.is_pinned(0, 1, 4));
    assert_eq!((c.value(0, 1, 1), c.value(0, 1, 2)), (1.0, 2.0));
    c.pin(0, 2, &[5.0, 6.0, 7.0, 8.0]).unwrap();
    c.pin_features(0, 2, &[0.0, 0.0, -7.0, 0.0], &[false, false, true, false])
        .unwrap();
    assert_eq!(
        (1..5).map(|f| c.value(0, 2, f)).collect::<Vec<_>>(),
        vec![5.0, 6.0, -7.0, 8.0]
    );
    let x = Tensor::zeros((1, 4, 5), candle_core::DType::F32, &Device::Cpu).unwrap();
    let y = flat(&c.inpaint(&x).unwrap());
    assert_eq!(&y[5..10], &[0.0, 1.0, 2.0, 0.0, 0.0]);
    let err = c
        .pin_features(0, 0, &[0.0; 4], &[true, false])
        .unwrap_err()
        .to_string();
    assert!(err.contains("mask of 2 flags"), "{err}");
}

fn tiny_unet() -> UnetConfig {
    UnetConfig::diffuser(3, 16, &[1, 2])
}

/// Wide enough that most of its matrix products exceed gemm's threading threshold (m·n·k ≥
/// 48·48·256) at batch 8 and horizon 16, so two threads really split them.
fn medium_unet() -> UnetConfig {
    UnetConfig::diffuser(3, 32, &[1, 2])
}

fn frozen_net(cfg: &UnetConfig, seed: u64) -> g2sd::nn::TemporalUnet {
    let store =
        g2sd::nn::ParamStore::init(&cfg.param_specs(), &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
    g2sd::nn::TemporalUnet::new(cfg, &store.detached()).unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn samples_are_bit_identical_across_thread_counts_and_keep_conditions() {
    let net = frozen_net(&medium_unet(), 1);
    let c = conditions(8, 16);
    let sampler = Sampler::new(Schedule::cosine(12).unwrap());
    let run = |threads: usize| {
        common::on_threads(threads, || {
            let mut rng = ChaCha8Rng::seed_from_u64(42);
            let x = sampler.sample(&net, &c, &mut rng, None).unwrap();
            assert!(
                !x.track_op(),
                "sampling from frozen weights records no graph"
            );
            flat(&x)
        })
    };
    let one = run(1);
    let two = run(2);
    assert_eq!(bits(&one), bits(&two));
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    let other = flat(&sampler.sample(&net, &c, &mut rng, None).unwrap());
    assert_ne!(one, other, "a different seed must give a different sample");
    for item in 0..8 {
        for time in 0..16 {
            for f in 0..3 {
                if c.is_pinned(item, time, f) {
                    assert_eq!(one[(item * 16 + time) * 3 + f], c.value(item, time, f));
                }
            }
        }
    }
}

#[test]
fn sharded_sampling_depends_on_the_shard_count_not_the_thread_count() {
    let net = frozen_net(&medium_unet(), 1);
    let c = conditions(8, 16);
    let sampler = Sampler::new(Schedule::cosine(12).unwrap());
    let run = |threads: usize, shards: usize| {
        common::on_threads(threads, || {
            let mut rng = ChaCha8Rng::seed_from_u64(42);
            let sharded = Sharded::new(&net, shards);
            flat(&sampler.sample(&sharded, &c, &mut rng, None).unwrap())
        })
    };
    let whole = run(1, 1);
    for shards in [2, 3, 8] {
        let one = run(1, shards);
        assert_eq!(bits(&one), bits(&run(2, shards)), "{shards} shards");
        assert_eq!(bits(&one), bits(&run(3, shards)), "{shards} shards");
        // The same trajectories up to the rounding of the smaller products. Values are of order
        // 1, where an f32 ulp is 1.2e−7; the measured gap is 2–3e−6 (a few rounding
        // differences per step over 12 steps), and the bound allows about 80 ulps.
        let gap = one
            .iter()
            .zip(&whole)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(gap < 1e-5, "{shards} shards: gap {gap}");
    }
    // One shard is the whole batch, bit for bit, on any thread count.
    assert_eq!(bits(&whole), bits(&run(2, 1)));
    // A sharded network rejects a step list of the wrong length instead of mis-slicing it.
    let x = Tensor::zeros((4, 16, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(matches!(
        Sharded::new(&net, 2).predict(&x, &[0, 1, 2]),
        Err(DiffusionError::Shape(_))
    ));
}

/// Replaces every proposal with a constant, recording what it saw.
struct Constant {
    value: f32,
    steps: Vec<usize>,
    x_t_ok: bool,
    conditions: Conditions,
}

impl StepHook for Constant {
    fn on_step(&mut self, view: &StepView<'_>) -> Result<Option<Tensor>, DiffusionError> {
        self.steps.push(view.t);
        if self.steps.len() > 1 {
            // The previous replacement, inpainted, is this step's x_t.
            let expected = self.conditions.inpaint(&Tensor::full(
                self.value,
                view.x_t.dims(),
                &Device::Cpu,
            )?)?;
            self.x_t_ok &= flat(view.x_t) == flat(&expected);
        }
        let score = view.score()?;
        let noise = view.noise()?;
        // Both come from the same x_t − √ᾱ·x̂₀; score·(1 − ᾱ) = −ε̂·√(1 − ᾱ) up to f32 rounding.
        let ab = f64::from(view.schedule.alphas_cumprod()[view.t]);
        let lhs = flat(&score.affine(1.0 - ab, 0.0)?);
        let rhs = flat(&noise.affine(-(1.0 - ab).sqrt(), 0.0)?);
        for (a, b) in lhs.iter().zip(&rhs) {
            // Four f32 roundings on each side, relative to |a|.
            self.x_t_ok &= f64::from(a - b).abs() <= 8.0 * U * f64::from(a.abs()) + 1e-30;
        }
        Ok(Some(Tensor::full(
            self.value,
            view.proposal.dims(),
            &Device::Cpu,
        )?))
    }
}

#[test]
fn a_hook_that_replaces_the_proposal_is_applied() {
    let net = frozen_net(&tiny_unet(), 2);
    let c = conditions(4, 16);
    let sampler = Sampler::new(Schedule::cosine(10).unwrap());
    let mut hook = Constant {
        value: 0.375,
        steps: Vec::new(),
        x_t_ok: true,
        conditions: c.clone(),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let out = flat(&sampler.sample(&net, &c, &mut rng, Some(&mut hook)).unwrap());
    assert_eq!(hook.steps, (0..10).rev().collect::<Vec<_>>());
    assert!(hook.x_t_ok);
    for item in 0..4 {
        for time in 0..16 {
            for f in 0..3 {
                let v = out[(item * 16 + time) * 3 + f];
                if c.is_pinned(item, time, f) {
                    assert_eq!(v, c.value(item, time, f));
                } else {
                    assert_eq!(v, 0.375);
                }
            }
        }
    }
}

#[test]
fn a_perfect_denoiser_lands_on_its_target() {
    // With x̂₀ fixed to the target, the last step (no noise, c1₀ = 1, c2₀ = 0) returns it.
    let target: Vec<f32> = (0..48).map(|i| (i as f32 / 48.0) - 0.5).collect();
    let oracle = Oracle(Tensor::from_vec(target.clone(), (1, 16, 3), &Device::Cpu).unwrap());
    let c = Conditions::new(1, 16, 3, 1).unwrap();
    let sampler = Sampler::new(Schedule::cosine(20).unwrap());
    let out = flat(
        &sampler
            .sample(&oracle, &c, &mut ChaCha8Rng::seed_from_u64(0), None)
            .unwrap(),
    );
    // The last step is x_{−1} = c1₀·x̂₀ + c2₀·x₀ with no noise; c2₀ = (1 − ᾱ_{−1})·… = 0 exactly,
    // so the output is the f32 product c1₀·target, bit for bit.
    let s = sampler.schedule.clone();
    let c1 = s.posterior_mean_coef1()[0];
    assert_eq!(s.posterior_mean_coef2()[0], 0.0);
    for (o, t) in out.iter().zip(&target) {
        assert_eq!(*o, t * c1);
    }
    // c1₀ = β₀/(1 − ᾱ₀) is 1 up to the cancellation in 1 − ᾱ₀ = 1 − fl(1 − β₀), whose absolute
    // error U is relative U/β₀, plus a few roundings: |c1₀ − 1| ≤ 4U/β₀.
    let beta0 = f64::from(s.betas()[0]);
    assert!((f64::from(c1) - 1.0).abs() <= 4.0 * U / beta0, "c1₀ = {c1}");
}

#[test]
fn adam_first_steps_match_hand_computation_and_candle_adamw() {
    let p0 = vec![0.5f32, -1.0, 2.0, 0.0];
    let grads = [vec![0.1f32, -0.2, 3.0, 1e-3], vec![0.3f32, 0.1, -1.0, 1e-3]];
    let lr = 1e-2;
    let mut adam = Adam::new(lr, &[4]);
    let mut p = vec![p0.clone()];
    adam.update(&mut p, &grads[..1]).unwrap();
    // Step 1: m̂ = g and v̂ = g², so p₁ = p₀ − lr·g/(|g| + ε).
    for i in 0..4 {
        let g = f64::from(grads[0][i]);
        let want = f64::from(p0[i]) - lr * g / (g.abs() + 1e-8);
        // A handful of f32 roundings on |p| ≤ 2 and on the step (≤ lr): 8U·(|p| + lr).
        assert!((f64::from(p[0][i]) - want).abs() <= 8.0 * U * (want.abs() + lr));
    }
    adam.update(&mut p, &grads[1..]).unwrap();
    // Step 2 by hand in f64.
    for i in 0..4 {
        let (g1, g2) = (f64::from(grads[0][i]), f64::from(grads[1][i]));
        let m = 0.9 * (0.1 * g1) + 0.1 * g2;
        let v = 0.999 * (0.001 * g1 * g1) + 0.001 * g2 * g2;
        let step = (lr / (1.0 - 0.81)) * m / (v.sqrt() / (1.0 - 0.999f64.powi(2)).sqrt() + 1e-8);
        let step1 = lr * g1 / (g1.abs() + 1e-8);
        let want = f64::from(p0[i]) - step1 - step;
        // Two steps, each within 8U·(|p| + 2·lr) (the second step can reach about 2·lr).
        assert!((f64::from(p[0][i]) - want).abs() <= 16.0 * U * (want.abs() + 2.0 * lr));
    }
    // candle-nn's AdamW with weight decay 0 is the same algorithm written differently.
    let var = Var::from_vec(p0.clone(), 4, &Device::Cpu).unwrap();
    let mut adamw = candle_nn::AdamW::new(
        vec![var.clone()],
        candle_nn::ParamsAdamW {
            lr,
            weight_decay: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let mut ours = Adam::new(lr, &[4]);
    let mut mine = vec![p0];
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let n = 20;
    for _ in 0..n {
        let g: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let gt = Tensor::from_vec(g.clone(), 4, &Device::Cpu).unwrap();
        // The gradient of Σ var·g with respect to var is g, exactly.
        let loss = (var.as_tensor() * &gt).unwrap().sum_all().unwrap();
        adamw.backward_step(&loss).unwrap();
        ours.update(&mut mine, &[g]).unwrap();
    }
    let theirs = flat(var.as_tensor());
    for (a, b) in mine[0].iter().zip(&theirs) {
        // Each step: both round p − step (U·|p|) and compute the step with ~10 roundings
        // (10U·lr·|m̂/√v̂|, and |m̂/√v̂| stays below 3 here). Over n steps: n·(2U·|p| + 60U·lr).
        let tol = n as f64 * (2.0 * U * f64::from(a.abs()) + 60.0 * U * lr);
        assert!(f64::from(a - b).abs() <= tol, "{a} vs {b}");
    }
}

#[test]
fn ema_copies_before_start_then_averages_every_period() {
    let mut ema = Ema::new(0.5, 10, 20, &[vec![0.0]]);
    ema.after_step(0, &[vec![4.0]]).unwrap();
    assert_eq!(ema.values()[0], [4.0]); // copy (step 0 < 20)
    ema.after_step(5, &[vec![8.0]]).unwrap();
    assert_eq!(ema.values()[0], [4.0]); // not a multiple of 10
    ema.after_step(10, &[vec![8.0]]).unwrap();
    assert_eq!(ema.values()[0], [8.0]); // copy (10 < 20)
    ema.after_step(20, &[vec![16.0]]).unwrap();
    assert_eq!(ema.values()[0], [12.0]); // 0.5·8 + 0.5·16, exact in f32
    ema.after_step(30, &[vec![0.0]]).unwrap();
    assert_eq!(ema.values()[0], [6.0]);
}

/// Smooth synthetic windows in [−0.9, 0.9]: one action column, two state columns.
fn synthetic(batch: usize, horizon: usize, seed: u64) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = Vec::with_capacity(batch * horizon * 3);
    for _ in 0..batch {
        let (phase, freq): (f32, f32) = (
            rng.random_range(0.0..std::f32::consts::TAU),
            rng.random_range(0.5..1.5),
        );
        for h in 0..horizon {
            let u = h as f32 / horizon as f32 * std::f32::consts::TAU * freq + phase;
            data.extend([0.9 * (2.0 * u).sin(), 0.9 * u.cos(), 0.9 * u.sin()]);
        }
    }
    Tensor::from_vec(data, (batch, horizon, 3), &Device::Cpu).unwrap()
}

fn train_tiny(cfg: &UnetConfig, steps: usize, threads: usize) -> (f32, f32, Vec<f32>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let x0 = synthetic(16, 16, 7);
        let batch = Batch::new(x0.clone(), Conditions::endpoints(&x0, 1).unwrap());
        let config = TrainConfig {
            lr: 2e-3,
            ..TrainConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let schedule = Schedule::cosine(20).unwrap();
        let mut trainer = Trainer::new(cfg, schedule, config, &mut rng).unwrap();
        // The evaluation loss uses a fixed seed, so the same t and ε before and after training.
        let eval = |t: &Trainer| {
            let mut r = ChaCha8Rng::seed_from_u64(99);
            (0..4).map(|_| t.loss(&batch, &mut r).unwrap()).sum::<f32>() / 4.0
        };
        let before = eval(&trainer);
        let half = Batch::new(
            batch.x0.narrow(0, 0, 8).unwrap(),
            Conditions::endpoints(&batch.x0.narrow(0, 0, 8).unwrap(), 1).unwrap(),
        );
        let rest = Batch::new(
            batch.x0.narrow(0, 8, 8).unwrap(),
            Conditions::endpoints(&batch.x0.narrow(0, 8, 8).unwrap(), 1).unwrap(),
        );
        for _ in 0..steps {
            trainer
                .step(&[half.clone_batch(), rest.clone_batch()], &mut rng)
                .unwrap();
        }
        let after = eval(&trainer);
        let weights = flat(&trainer.params().vars()[0].as_tensor().detach());
        (before, after, weights)
    })
}

trait CloneBatch {
    fn clone_batch(&self) -> Batch;
}

impl CloneBatch for Batch {
    fn clone_batch(&self) -> Batch {
        Batch::new(self.x0.clone(), self.conditions.clone())
    }
}

#[test]
fn a_tiny_unet_learns_a_fixed_batch() {
    // Measured: 0.468 -> 0.0158 after 600 steps, a factor of 29.7 (this seed; the result is the
    // same for any thread count). The assertion asks for a factor of 10, well below that.
    let (before, after, _) = train_tiny(&tiny_unet(), 600, 1);
    assert!(before / after > 10.0, "loss {before} -> {after}");
}

#[test]
fn training_is_bit_identical_across_thread_counts() {
    let (_, a1, w1) = train_tiny(&medium_unet(), 3, 1);
    let (_, a2, w2) = train_tiny(&medium_unet(), 3, 2);
    assert_eq!(a1.to_bits(), a2.to_bits());
    assert_eq!(w1, w2);
}

/// The unweighted training loss of `model` on `batch` under `prediction`.
fn unweighted_loss(
    model: &dyn Denoiser,
    s: &Schedule,
    batch: &Batch,
    prediction: Prediction,
    rng: &mut ChaCha8Rng,
) -> f32 {
    g2sd::diffusion::diffusion_loss(model, s, prediction, LossWeighting::Uniform, batch, rng)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

/// A denoiser that knows the clean sample and returns the velocity `v = √ᾱ·ε − √(1 − ᾱ)·x₀` of
/// the input it is given.
struct VelocityOracle {
    x0: Tensor,
    schedule: Schedule,
}

impl Denoiser for VelocityOracle {
    fn predict(&self, x: &Tensor, t: &[usize]) -> Result<Tensor, DiffusionError> {
        let coef = |c: &[f32]| {
            Tensor::from_vec(
                t.iter().map(|&i| c[i]).collect::<Vec<f32>>(),
                (t.len(), 1, 1),
                &Device::Cpu,
            )
        };
        let a = coef(self.schedule.sqrt_alphas_cumprod())?;
        let b = coef(self.schedule.sqrt_one_minus_alphas_cumprod())?;
        // ε = (x − √ᾱ·x₀)/√(1 − ᾱ); v = √ᾱ·ε − √(1 − ᾱ)·x₀ = (√ᾱ·x − x₀)/√(1 − ᾱ).
        let v = (x.broadcast_mul(&a)? - &self.x0)?.broadcast_div(&b)?;
        Ok(v)
    }
}

#[test]
fn velocity_prediction_recovers_the_clean_sample_and_its_loss_vanishes_at_the_truth() {
    let (s, data, x0, eps, sampler) = reconstruction_case(21, Prediction::Velocity);
    for t in [0, 10, 40, 63] {
        let a = f64::from(s.sqrt_alphas_cumprod()[t]);
        let b = f64::from(s.sqrt_one_minus_alphas_cumprod()[t]);
        let x_t = (x0.affine(a, 0.0).unwrap() + eps.affine(b, 0.0).unwrap()).unwrap();
        let v = (eps.affine(a, 0.0).unwrap() - x0.affine(b, 0.0).unwrap()).unwrap();
        let rec = flat(&sampler.x0_hat(&x_t, &v, t).unwrap());
        // x̂₀ = √ᾱ·x_t − √(1 − ᾱ)·v = (ᾱ + (1 − ᾱ))·x₀ exactly; the coefficients are O(1) and
        // each product and sum rounds once, on values of size ≤ 3.
        for (r, d) in rec.iter().zip(&data) {
            assert!(
                f64::from(r - d).abs() <= 16.0 * U * 3.0,
                "t = {t}: {r} vs {d}"
            );
        }
        // Control: read as an x̂₀ prediction, the same output is not the sample.
        let wrong = flat(&Prediction::Sample.x0(&s, &x_t, &v, t).unwrap());
        assert!(wrong.iter().zip(&data).any(|(r, d)| (r - d).abs() > 0.1));
    }
    // The training loss of the oracle is zero under v-prediction (up to rounding), and not
    // under x̂₀-prediction, where the same outputs are wrong.
    let c = conditions(2, 4);
    let x0 = c.inpaint(&x0).unwrap();
    let batch = g2sd::diffusion::Batch::new(x0.clone(), c);
    let oracle = VelocityOracle {
        x0,
        schedule: s.clone(),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let loss = |p: Prediction, rng: &mut ChaCha8Rng| unweighted_loss(&oracle, &s, &batch, p, rng);
    for _ in 0..8 {
        let l = loss(Prediction::Velocity, &mut rng);
        assert!(l < 1e-8, "v loss of the oracle {l}");
        assert!(loss(Prediction::Sample, &mut rng) > 0.05);
    }
}

/// A denoiser that knows the clean sample and returns the preconditioned output
/// `F = (c_skip·x' − x₀)/c_out` of [`Prediction::Preconditioned`] for the input it is given,
/// undoing the input scaling `c_in` with the schedule's own coefficients (not the crate's).
struct PreconditionedOracle {
    x0: Tensor,
    schedule: Schedule,
    sigma_data: f64,
}

impl Denoiser for PreconditionedOracle {
    fn predict(&self, x: &Tensor, t: &[usize]) -> Result<Tensor, DiffusionError> {
        let sd2 = self.sigma_data * self.sigma_data;
        let per = |f: &dyn Fn(f64, f64) -> f64| {
            let v: Vec<f32> = t
                .iter()
                .map(|&i| {
                    let abar = f64::from(self.schedule.alphas_cumprod()[i]);
                    // EDM's σ of the variance-preserving chain.
                    let sigma = ((1.0 - abar) / abar).sqrt();
                    f(sigma, abar) as f32
                })
                .collect();
            Tensor::from_vec(v, (t.len(), 1, 1), &Device::Cpu)
        };
        // The network saw c_in·x' = c_in·x_t/√ᾱ; recover x' = x_t/√ᾱ.
        let x_prime = x.broadcast_mul(&per(&|s, _| (s * s + sd2).sqrt())?)?;
        let c_skip = per(&|s, _| sd2 / (s * s + sd2))?;
        let c_out = per(&|s, _| s * self.sigma_data / (s * s + sd2).sqrt())?;
        Ok((x_prime.broadcast_mul(&c_skip)? - &self.x0)?.broadcast_div(&c_out)?)
    }
}

#[test]
fn preconditioning_with_unit_data_scale_is_velocity_prediction() {
    // EDM's preconditioning on the variance-preserving chain with σ_d = 1 has c_in·x' = x_t,
    // c_skip·x' = √ᾱ·x_t and c_out = √(1 − ᾱ): the same x̂₀ as v-prediction for the same output.
    let (s, _, x0, eps, _) = reconstruction_case(31, Prediction::Velocity);
    let unit = Prediction::Preconditioned { sigma_data: 1.0 };
    let half = Prediction::Preconditioned { sigma_data: 0.5 };
    let mut half_differs = false;
    for t in [0, 10, 40, 63] {
        let a = f64::from(s.sqrt_alphas_cumprod()[t]);
        let b = f64::from(s.sqrt_one_minus_alphas_cumprod()[t]);
        let x_t = (x0.affine(a, 0.0).unwrap() + eps.affine(b, 0.0).unwrap()).unwrap();
        let out = eps.affine(0.7, 0.1).unwrap();
        let v = flat(&Prediction::Velocity.x0(&s, &x_t, &out, t).unwrap());
        let p = flat(&unit.x0(&s, &x_t, &out, t).unwrap());
        // Both round the same O(1) products once; the unit preconditioning's denominator
        // 1 − ᾱ + ᾱ is 1 to a few U of the f32 coefficients. Measured: at most 1 U apart, and the
        // input scale within 3·10⁻⁸ of 1; the bounds are four ulps of values up to 3, and twice
        // the rounding of two f32 coefficients.
        for (x, y) in v.iter().zip(&p) {
            assert!(f64::from(x - y).abs() <= 16.0 * U, "t = {t}: {x} vs {y}");
        }
        assert!((unit.input_scale(&s, t) - 1.0).abs() < 4.0 * U);
        let h = flat(&half.x0(&s, &x_t, &out, t).unwrap());
        half_differs |= h.iter().zip(&v).any(|(x, y)| (x - y).abs() > 1e-3);
    }
    // Control: another data scale is another parametrisation.
    assert!(half_differs);
}

#[test]
fn preconditioned_prediction_recovers_the_clean_sample_and_its_loss_vanishes_at_the_truth() {
    let sigma_data = 0.5;
    let prediction = Prediction::Preconditioned { sigma_data };
    let (s, data, x0, eps, sampler) = reconstruction_case(37, prediction);
    let oracle = PreconditionedOracle {
        x0: x0.clone(),
        schedule: s.clone(),
        sigma_data,
    };
    let mut velocity_differs = false;
    for t in [0, 10, 40, 63] {
        let a = f64::from(s.sqrt_alphas_cumprod()[t]);
        let b = f64::from(s.sqrt_one_minus_alphas_cumprod()[t]);
        let x_t = (x0.affine(a, 0.0).unwrap() + eps.affine(b, 0.0).unwrap()).unwrap();
        let out = prediction.run(&oracle, &s, &x_t, &[t, t]).unwrap();
        let rec = flat(&sampler.x0_hat(&x_t, &out, t).unwrap());
        // The oracle divides by c_out (down to about 5e-3 at t = 0 of T = 64) and the x̂₀ formula
        // multiplies by it again, so the rounding of the recovered x' is what remains, amplified
        // by 1/√ᾱ at high noise. Measured: at most 1.9·U·amp (t = 10); the bound allows 8×.
        let amp = 1.0 / f64::from(s.alphas_cumprod()[t]).sqrt();
        for (r, d) in rec.iter().zip(&data) {
            assert!(
                f64::from(r - d).abs() <= 16.0 * U * amp,
                "t = {t}: {r} vs {d}"
            );
        }
        // Control: read as a velocity, the same output is not the sample (at low noise both
        // readings tend to x_t, so the difference shows at the higher levels).
        let wrong = flat(&Prediction::Velocity.x0(&s, &x_t, &out, t).unwrap());
        velocity_differs |= wrong.iter().zip(&data).any(|(r, d)| (r - d).abs() > 0.05);
    }
    assert!(velocity_differs);
    let c = conditions(2, 4);
    let x0 = c.inpaint(&x0).unwrap();
    let batch = Batch::new(x0.clone(), c);
    let oracle = PreconditionedOracle {
        x0,
        schedule: s.clone(),
        sigma_data,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let loss = |p: Prediction, rng: &mut ChaCha8Rng| unweighted_loss(&oracle, &s, &batch, p, rng);
    for _ in 0..8 {
        let l = loss(prediction, &mut rng);
        assert!(l < 1e-8, "preconditioned loss of the oracle {l}");
        // Control: the same outputs are wrong under another data scale.
        assert!(loss(Prediction::Preconditioned { sigma_data: 1.0 }, &mut rng) > 1e-3);
    }
}

#[test]
fn min_snr_weights_are_min_snr_gamma_in_clean_sample_terms() {
    // Independent of the weight formulas: the factor k_t by which an output error becomes an x̂₀
    // error is measured through `Prediction::x0` (a finite difference, exact for these linear
    // maps up to rounding), so an output-space weight w_t is the x̂₀-space weight w_t/k_t². Under
    // Min-SNR-γ that must be min(SNR_t, γ) for every prediction.
    let s = Schedule::cosine(64).unwrap();
    let gamma = 5.0;
    let x_t = Tensor::from_vec(vec![0.3f32, -0.2, 0.8, 0.1], (1, 2, 2), &Device::Cpu).unwrap();
    let out = Tensor::from_vec(vec![0.5f32, 0.4, -0.6, 0.2], (1, 2, 2), &Device::Cpu).unwrap();
    let delta = 0.25f64;
    let bumped = out.affine(1.0, delta).unwrap();
    let predictions = [
        Prediction::Sample,
        Prediction::Noise,
        Prediction::Velocity,
        Prediction::Preconditioned { sigma_data: 0.5 },
    ];
    let mut uniform_differs = [false; 4];
    for (i, p) in predictions.into_iter().enumerate() {
        for t in [0, 5, 20, 40, 63] {
            let k = {
                let a = flat(&p.x0(&s, &x_t, &out, t).unwrap());
                let b = flat(&p.x0(&s, &x_t, &bumped, t).unwrap());
                f64::from((b[0] - a[0]).abs()) / delta
            };
            let abar = f64::from(s.alphas_cumprod()[t]);
            let snr = abar / (1.0 - abar);
            let want = snr.min(gamma);
            let got = LossWeighting::MinSnr { gamma }.weight(&s, p, t) / (k * k);
            // Measured: at most 4.1·10⁻⁵ relative (ε-prediction at t = 0, where k is 6·10⁻³
            // and the f32 difference loses the most digits); the bound allows 5×.
            assert!(
                (got / want - 1.0).abs() < 2e-4,
                "{p:?} t = {t}: {got} vs {want}"
            );
            // Control: the uniform weighting is not Min-SNR-γ.
            let u = LossWeighting::Uniform.weight(&s, p, t) / (k * k);
            uniform_differs[i] |= (u / want - 1.0).abs() > 0.1;
        }
    }
    // For every prediction the check tells the uniform weighting apart at some step.
    assert_eq!(uniform_differs, [true; 4]);
}
