//! Hierarchical Diffuser: the resampling kernels of its high level, strided states-only windows,
//! the first-action loss weight, and the planner's structure on small trained levels.

use candle_core::{Device, Tensor};
use g2sd::dataset::{GeneratorConfig, generate};
use g2sd::diffusion::{
    Batch, Conditions, DiffusionPreset, HorizonBatch, LossWeighting, Schedule, TrainingRun,
    TrajectoryNormalizer, WindowSampler, diffusion_loss, first_action_weights,
};
use g2sd::env::State;
use g2sd::nn::{ParamStore, TemporalUnet, UnetConfig};
use g2sd::planners::{HierarchicalPlanner, PlanError, Planner, Query};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn high_level_kernels_return_26_states_and_the_published_pair_does_not() {
    let fixed = UnetConfig::diffuser(4, 8, &[1, 2, 4]).with_resampling(&[4, 3], &[3, 4]);
    fixed.validate().unwrap();
    fixed.check_horizon(26).unwrap();
    let published = UnetConfig::diffuser(4, 8, &[1, 2, 4]).with_resampling(&[4, 3], &[3, 3]);
    let e = published.check_horizon(26).unwrap_err();
    assert!(e.to_string().contains("horizon 26"), "{e}");
    // The network really maps 26 states to 26.
    let store = ParamStore::init(&fixed.param_specs(), &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
    let net = TemporalUnet::new(&fixed, &store.detached()).unwrap();
    let x = Tensor::zeros((2, 26, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert_eq!(net.forward(&x, &[3, 7]).unwrap().dims(), &[2, 26, 4]);
    // The low level: (4, 4) both ways, 16 → 8 → 4 → 8 → 16.
    let low = UnetConfig::diffuser(6, 8, &[1, 2, 4]).with_resampling(&[4, 4], &[4, 4]);
    low.check_horizon(16).unwrap();
    assert!(low.check_horizon(18).is_err());
    // Diffuser's kernels keep the divisibility rule.
    let plain = UnetConfig::diffuser(6, 8, &[1, 2, 4]);
    assert!(plain.check_horizon(384).is_ok() && plain.check_horizon(26).is_err());
    // Kernel lists must match the levels.
    let wrong = UnetConfig::diffuser(6, 8, &[1, 2, 4]).with_resampling(&[4], &[4]);
    assert!(wrong.validate().is_err());
}

fn dataset() -> g2sd::dataset::Dataset {
    generate(
        &GeneratorConfig {
            steps: 60_000,
            ..GeneratorConfig::default()
        },
        |_| {},
    )
    .unwrap()
}

#[test]
fn strided_windows_keep_every_jumpth_state_without_actions() {
    let data = dataset();
    let norm = TrajectoryNormalizer::fit(&data);
    let full = WindowSampler::strided_windows(&data, &norm, &[100], 31, 1, false).unwrap();
    let sub = WindowSampler::strided_windows(&data, &norm, &[100], 3, 15, true).unwrap();
    assert_eq!(sub.dims(), &[1, 3, 4]);
    let full = full.to_vec3::<f32>().unwrap();
    let sub = sub.to_vec3::<f32>().unwrap();
    for (k, row) in sub[0].iter().enumerate() {
        assert_eq!(row.as_slice(), &full[0][15 * k][2..]);
    }
    assert!(WindowSampler::strided_windows(&data, &norm, &[data.len() - 20], 3, 15, true).is_err());
}

#[test]
fn the_first_action_weight_scales_exactly_those_entries() {
    let w = first_action_weights(4, 6, 2, 10.0).unwrap();
    let v = w.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(&v[..3], &[10.0, 10.0, 1.0]);
    assert!(v[2..].iter().all(|&x| x == 1.0));
    // A model whose output is x0 everywhere but the first action: the weighted loss is 10× the
    // unweighted on that error.
    struct Off;
    impl g2sd::diffusion::Denoiser for Off {
        fn predict(
            &self,
            x: &Tensor,
            _t: &[usize],
        ) -> Result<Tensor, g2sd::diffusion::DiffusionError> {
            let mut v = vec![0f32; x.elem_count()];
            v[0] = 1.0;
            Ok(Tensor::from_vec(v, x.dims3()?, &Device::Cpu)?)
        }
    }
    let x0 = Tensor::zeros((1, 4, 6), candle_core::DType::F32, &Device::Cpu).unwrap();
    let cond = Conditions::new(1, 4, 6, 2).unwrap();
    let plain = Batch::new(x0.clone(), cond.clone());
    let weighted = Batch {
        weights: Some(w),
        ..Batch::new(x0, cond)
    };
    let s = Schedule::cosine(8).unwrap();
    let pred = g2sd::diffusion::Prediction::Sample;
    let lp = diffusion_loss(
        &Off,
        &s,
        pred,
        LossWeighting::Uniform,
        &plain,
        &mut ChaCha8Rng::seed_from_u64(0),
    )
    .unwrap();
    let lw = diffusion_loss(
        &Off,
        &s,
        pred,
        LossWeighting::Uniform,
        &weighted,
        &mut ChaCha8Rng::seed_from_u64(0),
    )
    .unwrap();
    let (lp, lw) = (
        lp.to_scalar::<f32>().unwrap(),
        lw.to_scalar::<f32>().unwrap(),
    );
    assert!((lp - 1.0 / 24.0).abs() < 1e-7 && (lw - 10.0 / 24.0).abs() < 1e-6);
}

/// Tiny levels shaped like HD's: a states-only high level (5 subgoals, jump 4) and a low level of
/// 5-state segments, 16 diffusion steps.
fn tiny_levels() -> (DiffusionPreset, DiffusionPreset) {
    let base = DiffusionPreset::smoke();
    let high = DiffusionPreset {
        name: "tiny-high".into(),
        horizons: vec![HorizonBatch {
            horizon: 5,
            batch: 16,
        }],
        steps: 30,
        jump: 4,
        states_only: true,
        down_kernels: Some(vec![3]),
        up_kernels: Some(vec![3]),
        ..base.clone()
    };
    let low = DiffusionPreset {
        name: "tiny-low".into(),
        horizons: vec![HorizonBatch {
            horizon: 5,
            batch: 16,
        }],
        steps: 30,
        first_action_weight: 10.0,
        down_kernels: Some(vec![3]),
        up_kernels: Some(vec![3]),
        ..base
    };
    high.validate().unwrap();
    low.validate().unwrap();
    (high, low)
}

#[test]
fn hd_plans_join_their_segments_at_the_subgoals() {
    let data = dataset();
    let (hp, lp) = tiny_levels();
    let train = |p: DiffusionPreset| {
        let mut run = TrainingRun::new(&data, p).unwrap();
        for _ in 0..30 {
            let (loss, _) = run.step().unwrap();
            assert!(loss.is_finite());
        }
        run.model().unwrap()
    };
    let high = train(hp.clone());
    let low = train(lp.clone());
    // Swapped levels are refused with the fix.
    let e = HierarchicalPlanner::new(train(lp.clone()), train(hp.clone()))
        .err()
        .unwrap();
    assert!(
        matches!(e, PlanError::Mismatch(_)) && e.to_string().contains("hd-high"),
        "{e}"
    );
    let mut planner = HierarchicalPlanner::new(high, low).unwrap();
    assert_eq!(planner.plan_len(), 17);
    let query = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [3.0, 6.0],
    };
    let plan = planner
        .plan(&query, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    assert_eq!(plan.states.len(), 17);
    assert_eq!(plan.segment_starts, vec![0, 5, 9, 13]);
    assert_eq!(plan.anchors.len(), 5);
    assert_eq!(plan.states[0], query.start.to_array());
    assert_eq!(plan.states[16], [3.0, 6.0, 0.0, 0.0]);
    // Interior subgoals are where the segments meet (up to the normalisation round trip).
    for i in 1..4 {
        let s = plan.states[4 * i];
        let a = plan.anchors[i];
        for d in 0..4 {
            assert!((s[d] - a[d]).abs() < 1e-5, "subgoal {i}: {s:?} vs {a:?}");
        }
    }
    let again = planner
        .plan(&query, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    assert_eq!(again.states, plan.states);
    // Sharded low level: the same plan on one thread and on two, and the whole batch's plan up
    // to the rounding of smaller products.
    let mut sharded = planner.with_shards(2);
    let on = |threads: usize, planner: &mut HierarchicalPlanner| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                planner
                    .plan(&query, &mut ChaCha8Rng::seed_from_u64(1))
                    .unwrap()
                    .states
            })
    };
    let one = on(1, &mut sharded);
    assert_eq!(one, on(2, &mut sharded));
    let gap = one
        .iter()
        .zip(&plan.states)
        .flat_map(|(a, b)| (0..4).map(move |d| (a[d] - b[d]).abs()))
        .fold(0f64, f64::max);
    // Measured: 0 on this tiny network (its small products round alike at both batch sizes);
    // the bound allows for products that do not, at f32 resolution of world coordinates.
    assert!(gap < 1e-5, "gap {gap}");
}
