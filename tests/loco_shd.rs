//! SHD on the locomotion tasks without MuJoCo (locomotion specification §§2.4, 6.5): the
//! high level's rows of four actions, the presets' odd horizons, one call's plan joined through
//! the high level's subgoals, and the refusals of models that do not fit together.

use g2sd::dataset::LocomotionDataset;
use g2sd::diffusion::Split;
use g2sd::locomotion::{
    DiffuserPlanner, GaussianNormalizer, GuideSettings, LocoDiffusionModel, LocoDiffusionPreset,
    LocoPlanner, LocoTrainingRun, LocoWindows, ShdModels, ShdPlanner, ValueGuideModel,
    ValueGuidePreset, ValueGuideRun, episodes,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::loco_data;
use loco_data::{ACT, OBS, synthetic};

fn norm_f32(v: Vec<f64>) -> Vec<f32> {
    v.into_iter().map(|x| x as f32).collect()
}

#[test]
fn high_level_rows_hold_four_actions_and_the_state_at_the_first() {
    let lens = [
        120, 50, 36, 35, 90, 70, 64, 80, 45, 100, 60, 75, 40, 55, 62, 38, 49, 70, 66, 58,
    ];
    let data = synthetic(&lens);
    let norm = GaussianNormalizer::fit(&data);
    let (h, jump) = (9, 4);
    let hl = LocoWindows::new(&data, Split::Train, false)
        .unwrap()
        .with_jump(jump)
        .unwrap();
    let flat = LocoWindows::new(&data, Split::Train, false).unwrap();
    // A window of 9 rows spans 36 dataset rows: an episode of L rows holds L − 35 of them (the
    // 35-row episode none); the one-action rows would give L − 8 (control).
    let train = &lens[..lens.len() - 1];
    let expected: usize = train.iter().map(|&l| (l + 1).saturating_sub(36)).sum();
    assert_eq!(hl.count(h), expected);
    assert_ne!(flat.count(h), expected);
    assert_eq!(hl.row_width(&norm), jump * ACT + OBS);

    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let starts = hl.starts(h, 200, &mut rng).unwrap();
    let x = hl.windows(&data, &norm, &starts, h).unwrap();
    assert_eq!(x.dims(), &[200, h, jump * ACT + OBS]);
    let v: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
    let w = jump * ACT + OBS;
    // Independent recomputation from the raw arrays.
    for (b, &s) in starts.iter().enumerate() {
        for k in 0..h {
            let row = &v[(b * h + k) * w..(b * h + k + 1) * w];
            for i in 0..jump {
                let t = s + jump * k + i;
                let a: Vec<f64> = data.actions[t * ACT..(t + 1) * ACT]
                    .iter()
                    .map(|&x| f64::from(x))
                    .collect();
                assert_eq!(
                    &row[i * ACT..(i + 1) * ACT],
                    norm_f32(norm.normalize_action(&a)).as_slice()
                );
            }
            let o: Vec<f64> = data
                .observation(s + jump * k)
                .iter()
                .map(|&x| f64::from(x))
                .collect();
            assert_eq!(
                &row[jump * ACT..],
                norm_f32(norm.normalize_obs(&o)).as_slice()
            );
        }
    }
    // A window that would run past its episode's end is refused; one that fits is not.
    let ep = episodes(&data)[0].clone();
    assert!(hl.windows(&data, &norm, &[ep.end - 36], h).is_ok());
    assert!(hl.windows(&data, &norm, &[ep.end - 35], h).is_err());
    assert!(
        LocoWindows::new(&data, Split::Train, false)
            .unwrap()
            .with_jump(0)
            .is_err()
    );
}

#[test]
fn shd_presets_take_their_odd_horizons_and_keep_old_presets_bytes() {
    for task in ["hopper", "walker2d"] {
        let hl = LocoDiffusionPreset::named(&format!("shd-hl-{task}")).unwrap();
        let ll = LocoDiffusionPreset::named(&format!("shd-ll-{task}")).unwrap();
        let dims = hl.task().unwrap();
        assert_eq!(hl.jump, 4);
        assert_eq!(
            hl.unet().unwrap().transition_dim,
            4 * dims.act_dim + dims.obs_dim
        );
        assert!(hl.unet().unwrap().check_horizon(9).is_ok());
        assert!(ll.unet().unwrap().check_horizon(5).is_ok());
        // Control: Diffuser's resampling kernels (3 down, 4 up) do not return 9 or 5 rows.
        let mut plain = hl.clone();
        plain.down_kernels = None;
        plain.up_kernels = None;
        assert!(plain.unet().unwrap().check_horizon(9).is_err());
        assert!(plain.validate().is_err());
        for v in ["hl", "ll"] {
            let g = ValueGuidePreset::named(&format!("value-shd-{v}-{task}")).unwrap();
            assert_eq!(g.jump, if v == "hl" { 4 } else { 1 });
            assert_eq!(g.condition_end, v == "ll");
        }
    }
    // The new fields are left out of presets that do not use them, so recorded presets and the
    // checkpoints' hashes keep their bytes.
    let text = serde_json::to_string(&LocoDiffusionPreset::named("loco-hopper").unwrap()).unwrap();
    assert!(
        !text.contains("jump") && !text.contains("kernels"),
        "{text}"
    );
    let text = serde_json::to_string(&ValueGuidePreset::named("value-hopper").unwrap()).unwrap();
    assert!(!text.contains("jump"), "{text}");
}

/// An untrained, shrunk copy of a built-in denoiser preset on `data`.
fn tiny_model(data: &LocomotionDataset, name: &str) -> LocoDiffusionModel {
    let mut p = LocoDiffusionPreset::named(name).unwrap();
    p.dim = 8;
    p.dim_mults = vec![1, 2];
    p.down_kernels = Some(vec![3]);
    p.up_kernels = Some(vec![3]);
    p.n_diffusion_steps = 6;
    p.micro_batches = 1;
    LocoTrainingRun::new(data, p).unwrap().model().unwrap()
}

/// An untrained, shrunk copy of a built-in value-guide preset on `data`.
fn tiny_value(data: &LocomotionDataset, name: &str) -> ValueGuideModel {
    let mut p = ValueGuidePreset::named(name).unwrap();
    p.dim = 16;
    p.dim_mults = vec![1, 2];
    p.n_diffusion_steps = 6;
    ValueGuideRun::new(data, p).unwrap().model().unwrap()
}

/// Untrained SHD models on the synthetic data (the structure of a call does not need training).
fn tiny_models(data: &LocomotionDataset, guided: bool) -> ShdModels {
    ShdModels {
        high: tiny_model(data, "shd-hl-hopper"),
        low: tiny_model(data, "shd-ll-hopper"),
        high_value: guided.then(|| tiny_value(data, "value-shd-hl-hopper")),
        low_value: guided.then(|| tiny_value(data, "value-shd-ll-hopper")),
        files: Vec::new(),
    }
}

fn bits(t: &[Vec<f64>]) -> Vec<u64> {
    t.iter().flatten().map(|v| v.to_bits()).collect()
}

#[test]
fn a_call_joins_all_segments_through_the_high_levels_subgoals() {
    let data = synthetic(&[120; 24]);
    let models = tiny_models(&data, true);
    assert_eq!(models.plan_rows(), 33);
    let mut planner = ShdPlanner::new(&models, GuideSettings::shd()).unwrap();
    assert_eq!(planner.name(), "shd");
    let obs: Vec<f64> = data.observation(40).iter().map(|&v| f64::from(v)).collect();
    let norm = &models.low.normalizer;

    // The call's pieces, drawn in the planner's order from one stream.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let high = planner.high_level(&obs, &mut rng).unwrap();
    assert_eq!(high.dims(), &[1, 9, 4 * ACT + OBS]);
    let goals = planner.subgoals(&high).unwrap();
    assert_eq!(goals.len(), 9);
    assert_eq!(goals[0], norm_f32(norm.normalize_obs(&obs)));
    let segments = planner.low_level(&goals, &mut rng).unwrap();
    assert_eq!(segments.dims(), &[8, 5, ACT + OBS]);
    let seg: Vec<f32> = segments.flatten_all().unwrap().to_vec1().unwrap();
    let w = ACT + OBS;
    for k in 0..8 {
        let row = |r: usize| &seg[(k * 5 + r) * w + ACT..(k * 5 + r + 1) * w];
        assert_eq!(row(0), goals[k].as_slice(), "segment {k} starts at g_{k}");
        assert_eq!(
            row(4),
            goals[k + 1].as_slice(),
            "segment {k} ends at g_{}",
            k + 1
        );
    }
    // The whole call gives the same bits as its pieces: 33 states, the high level's subgoals at
    // every fourth, the action the first segment's a_0.
    let plan = planner
        .plan(&obs, &mut ChaCha8Rng::seed_from_u64(7))
        .unwrap();
    assert_eq!(plan.states.len(), 33);
    assert!(!plan.fallback && plan.safety.is_none());
    let joined = ShdPlanner::join(&segments).unwrap();
    let flat: Vec<f32> = joined.flatten_all().unwrap().to_vec1().unwrap();
    let expected: Vec<Vec<f32>> = flat.chunks(w).map(<[f32]>::to_vec).collect();
    assert_eq!(plan.normalized, expected);
    for (k, g) in goals.iter().enumerate() {
        assert_eq!(&plan.normalized[4 * k][ACT..], g.as_slice(), "subgoal {k}");
    }
    assert_eq!(plan.action, plan.actions[0]);
    for (a, b) in plan.states[0].iter().zip(&obs) {
        assert!((a - b).abs() < 1e-5, "the plan starts at the observation");
    }
    // Same stream, same bits; another stream, another plan (control).
    let again = planner
        .plan(&obs, &mut ChaCha8Rng::seed_from_u64(7))
        .unwrap();
    assert_eq!(bits(&again.states), bits(&plan.states));
    let other = planner
        .plan(&obs, &mut ChaCha8Rng::seed_from_u64(8))
        .unwrap();
    assert_ne!(bits(&other.states), bits(&plan.states));
    // Control for the subgoal check: another call's subgoals are not this call's junctions.
    assert_ne!(&other.normalized[4][ACT..], &plan.normalized[4][ACT..]);

    // Guidance acts: a large scale moves the plan away from the unguided one on the same stream.
    let unguided = tiny_models(&data, false);
    let mut plain = ShdPlanner::new(&unguided, GuideSettings::shd()).unwrap();
    let p0 = plain.plan(&obs, &mut ChaCha8Rng::seed_from_u64(7)).unwrap();
    let mut strong = GuideSettings::shd();
    strong.scale = 10.0;
    let mut pushed = ShdPlanner::new(&models, strong).unwrap();
    let p1 = pushed
        .plan(&obs, &mut ChaCha8Rng::seed_from_u64(7))
        .unwrap();
    assert_ne!(bits(&p0.states), bits(&p1.states));
}

#[test]
fn models_that_do_not_form_shd_are_refused_by_name() {
    let data = synthetic(&[120; 24]);
    let good = tiny_models(&data, true);
    assert!(good.check().is_ok());
    let err = |m: &ShdModels| m.check().unwrap_err().to_string();

    // A one-action model as the high level.
    let swapped = ShdModels {
        high: tiny_model(&data, "shd-ll-hopper"),
        ..tiny_models(&data, true)
    };
    assert!(
        err(&swapped).contains("one action per row"),
        "{}",
        err(&swapped)
    );
    // A jump model as the low level.
    let twice = ShdModels {
        low: tiny_model(&data, "shd-hl-hopper"),
        ..tiny_models(&data, true)
    };
    assert!(err(&twice).contains("actions per row"), "{}", err(&twice));
    // The high level's guide on the low level: another row layout.
    let guides = ShdModels {
        low_value: Some(tiny_value(&data, "value-shd-hl-hopper")),
        ..tiny_models(&data, true)
    };
    assert!(err(&guides).contains("row layout"), "{}", err(&guides));
    // The high level given to the Diffuser family.
    let e = DiffuserPlanner::new(&good.high, None, 8)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("--method shd"), "{e}");
    // Levels of two datasets.
    let other = synthetic(&[100; 24]);
    let mixed = ShdModels {
        low: tiny_models(&other, false).low,
        ..tiny_models(&data, true)
    };
    assert!(
        err(&mixed).contains("different datasets"),
        "{}",
        err(&mixed)
    );
}

/// SHD through the evaluation's one factory on MuJoCo's Hopper: its models recorded with their
/// hashes, 33 planned states per call, and the same episodes whatever the worker count.
#[cfg(feature = "mujoco")]
#[test]
fn shd_runs_through_the_method_factory_with_its_models_recorded() {
    use g2sd::locomotion::methods::{self, MethodFiles, MethodInputs, MethodOptions};
    let data = synthetic(&[120; 24]);
    let dir = std::env::temp_dir().join(format!("g2sd-loco-shd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let m = tiny_models(&data, true);
    let path = |n: &str| dir.join(n);
    let mut hashes = vec![
        m.high.save(&path("high.safetensors")).unwrap(),
        m.low.save(&path("low.safetensors")).unwrap(),
        m.high_value
            .as_ref()
            .unwrap()
            .save(&path("high-value.safetensors"))
            .unwrap(),
        m.low_value
            .as_ref()
            .unwrap()
            .save(&path("low-value.safetensors"))
            .unwrap(),
    ];
    let mut diffuser = LocoDiffusionPreset::named("loco-smoke").unwrap();
    diffuser.micro_batches = 1;
    let model = LocoTrainingRun::new(&data, diffuser)
        .unwrap()
        .model()
        .unwrap();
    model.save(&path("diffusion.safetensors")).unwrap();
    let files = MethodFiles {
        scene: "hopper-roof".into(),
        model: path("diffusion.safetensors"),
        shd_high: Some(path("high.safetensors")),
        shd_low: Some(path("low.safetensors")),
        shd_high_value: Some(path("high-value.safetensors")),
        shd_low_value: Some(path("low-value.safetensors")),
        ..MethodFiles::default()
    };
    assert!(methods::runnable_methods(&files).contains(&"shd"));
    // Control: without SHD's files the method is not runnable, and asking for it is an error.
    let plain = MethodFiles {
        shd_high: None,
        shd_low: None,
        shd_high_value: None,
        shd_low_value: None,
        ..files.clone()
    };
    assert!(!methods::runnable_methods(&plain).contains(&"shd"));
    let opts = MethodOptions {
        max_steps: 4,
        horizon: 8,
        ..MethodOptions::paper()
    };
    let bare = MethodInputs::load(plain).unwrap();
    let e = methods::evaluate("shd", &opts, &bare, 1, 1, &|_| {})
        .err()
        .unwrap();
    assert!(e.to_string().contains("--shd-high"), "{e}");

    let inp = MethodInputs::load(files).unwrap();
    let one = methods::evaluate("shd", &opts, &inp, 3, 1, &|_| {}).unwrap();
    let two = methods::evaluate("shd", &opts, &inp, 3, 2, &|_| {}).unwrap();
    assert_eq!(one.method, "shd");
    let recorded: Vec<String> = one.models.iter().map(|r| r.content_hash.clone()).collect();
    hashes.sort();
    let mut sorted = recorded.clone();
    sorted.sort();
    assert_eq!(sorted, hashes);
    assert_eq!(one.guide, Some(GuideSettings::shd()));
    for (a, b) in one.episodes.iter().zip(&two.episodes) {
        assert_eq!(a.first_plan.len(), 33);
        assert_eq!(bits(&a.first_plan), bits(&b.first_plan));
        assert_eq!(bits(&a.executed_qpos), bits(&b.executed_qpos));
        assert_eq!(a.score.to_bits(), b.score.to_bits());
    }
    // Another episode starts elsewhere and plans otherwise (control for the comparison above).
    assert_ne!(
        bits(&one.episodes[0].first_plan),
        bits(&one.episodes[1].first_plan)
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `reproduce`'s Table 2 finds a task's shipped files by name: none without the denoiser and its
/// guide, SHD only once all four of its files are there, G2SD only with graph and VQ-VAE.
#[cfg(feature = "mujoco")]
#[test]
fn shipped_files_take_each_method_only_whole() {
    use g2sd::locomotion::methods::{runnable_methods, shipped_files};
    let dir = tempfile::tempdir().unwrap();
    let touch = |n: &str| std::fs::write(dir.path().join(format!("hopper-{n}")), b"").unwrap();
    touch("diffusion.safetensors");
    assert!(
        shipped_files("hopper", dir.path()).is_none(),
        "no guide yet"
    );
    touch("value.safetensors");
    touch("graph.json");
    for r in ["high", "low", "high-value"] {
        touch(&format!("shd-{r}.safetensors"));
    }
    let f = shipped_files("hopper", dir.path()).unwrap();
    assert_eq!(f.scene, "hopper-roof");
    assert!(
        f.shd_high.is_none() && f.graph.is_none(),
        "SHD and G2SD are incomplete"
    );
    assert!(!runnable_methods(&f).contains(&"shd") && !runnable_methods(&f).contains(&"g2sd"));
    touch("shd-low-value.safetensors");
    touch("vqvae.safetensors");
    let f = shipped_files("hopper", dir.path()).unwrap();
    assert!(f.shd_low_value.is_some() && f.vqvae.is_some());
    assert_eq!(runnable_methods(&f).len(), 7);
    assert!(shipped_files("walker2d", dir.path()).is_none());
}
