//! The diffusion training pipeline: windows inside one stretch, the normaliser, presets, bit-exact
//! resume, checkpoint refusal, and a smoke run that lowers the held-out loss.

use std::sync::OnceLock;

use g2sd::dataset::{Dataset, GeneratorConfig, generate};
use g2sd::diffusion::training::{HorizonLoss, held_out_loss};
use g2sd::diffusion::windows::{ACTION_DIM, TRANSITION_DIM, split_stretches};
use g2sd::diffusion::{
    DiffusionError, DiffusionModel, DiffusionPreset, LrDecay, Split, TrainingRun,
    TrajectoryNormalizer, WindowSampler,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A small dataset (60k rows, a few hundred goal stretches), generated once per test binary.
fn data() -> &'static Dataset {
    static DATA: OnceLock<Dataset> = OnceLock::new();
    DATA.get_or_init(|| {
        let config = GeneratorConfig {
            steps: 60_000,
            ..GeneratorConfig::default()
        };
        generate(&config, |_| {}).unwrap()
    })
}

fn flat(t: &candle_core::Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn windows_stay_inside_one_training_stretch_and_are_normalised() {
    let d = data();
    let norm = TrajectoryNormalizer::fit(d);
    let (train, held) = split_stretches(d);
    assert!(!held.is_empty() && train.len() > 20);
    // The held-out stretches are the last ones and follow the training ones.
    assert_eq!(train.last().unwrap().end, held[0].start);
    assert_eq!(held.last().unwrap().end, d.len());
    let sampler = WindowSampler::new(d, Split::Train, 4).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for h in [8usize, 32, 128] {
        let starts = sampler.starts(h, 3000, &mut rng).unwrap();
        let mut at_last_start = false;
        for &s in &starts {
            let r = train
                .iter()
                .find(|r| r.contains(&s))
                .expect("a window starts inside a training stretch");
            assert!(
                s + h <= r.end,
                "window {s}..{} crosses the end of {r:?}",
                s + h
            );
            assert!(r.len() >= h, "a stretch shorter than the horizon was used");
            at_last_start |= s + h == r.end;
        }
        // Windows ending exactly at a stretch's end are drawn too (no off-by-one at the end).
        assert!(at_last_start, "no window of {h} ended at a stretch end");
        let expected: usize = train.iter().map(|r| (r.len() + 1).saturating_sub(h)).sum();
        assert_eq!(sampler.count(h), expected);

        let batch = sampler.sample(d, &norm, h, 64, &mut rng).unwrap();
        assert_eq!(batch.x0.dims(), [64, h, TRANSITION_DIM]);
        let x = flat(&batch.x0);
        // The limits map the data's own extremes to ±1 exactly (computed in f64, rounded once).
        assert!(x.iter().all(|v| (-1.0..=1.0).contains(v)));
        for item in 0..64 {
            for t in [0, h - 1] {
                for f in 0..TRANSITION_DIM {
                    let pinned = batch.conditions.is_pinned(item, t, f);
                    assert_eq!(
                        pinned,
                        f >= ACTION_DIM,
                        "only states of the endpoints are pinned"
                    );
                    if pinned {
                        let v = x[(item * h + t) * TRANSITION_DIM + f];
                        assert_eq!(batch.conditions.value(item, t, f), v);
                    }
                }
            }
        }
    }
    // A window's rows are the normalised dataset rows, actions first.
    let starts = sampler.starts(16, 1, &mut rng).unwrap();
    let w = flat(&WindowSampler::windows(d, &norm, &starts, 16).unwrap());
    for t in 0..16 {
        let row = norm.transition(d, starts[0] + t);
        assert_eq!(&w[t * TRANSITION_DIM..(t + 1) * TRANSITION_DIM], &row);
        let a = norm.normalize_action(d.action(starts[0] + t).map(f64::from));
        assert_eq!(row[0], a[0] as f32);
    }
    // The held-out sampler never draws a training row.
    let held_sampler = WindowSampler::new(d, Split::HeldOut, 4).unwrap();
    for s in held_sampler.starts(8, 500, &mut rng).unwrap() {
        assert!(s >= held[0].start);
    }
    // Horizons that the U-Net cannot take, or that no stretch holds, are refused.
    assert!(sampler.check_horizon(6).is_err());
    assert!(sampler.check_horizon(4 * d.len()).is_err());
}

#[test]
fn normaliser_round_trips_and_maps_limits_to_unit_interval() {
    let d = data();
    let n = TrajectoryNormalizer::fit(d);
    assert_eq!(n.normalize_obs(n.obs_mins), [-1.0; 4]);
    assert_eq!(n.normalize_obs(n.obs_maxs), [1.0; 4]);
    assert_eq!(n.normalize_action(n.act_maxs), [1.0; 2]);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..1000 {
        let s: [f64; 4] = std::array::from_fn(|_| rng.random_range(-10.0..10.0));
        let a: [f64; 2] = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
        let s2 = n.unnormalize_obs(n.normalize_obs(s));
        let a2 = n.unnormalize_action(n.normalize_action(a));
        // Two affine maps in f64 on values of order 10 with ranges of order 10: a few ulps.
        for k in 0..4 {
            assert!((s2[k] - s[k]).abs() <= 1e-13, "{s:?} → {s2:?}");
        }
        for k in 0..2 {
            assert!((a2[k] - a[k]).abs() <= 1e-13);
        }
    }
}

#[test]
fn preset_files_are_the_built_in_presets() {
    for name in g2sd::diffusion::presets::PRESET_NAMES {
        let path = format!(
            "{}/models/diffusion-{name}.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).unwrap();
        let from_file = DiffusionPreset::from_toml(&text).unwrap();
        // Each file names the preset it defines (a copied file left unrenamed is caught).
        assert_eq!(from_file.name, name, "{path}");
        // Round trip through the serialiser.
        assert_eq!(
            DiffusionPreset::from_toml(&from_file.to_toml()).unwrap(),
            from_file
        );
    }
    // The mixed-horizon presets give every horizon the same tokens per step.
    for (name, tokens) in [("default", 1536), ("paper", 24_576), ("smoke", 64)] {
        for h in DiffusionPreset::named(name).unwrap().horizons {
            assert_eq!(
                h.batch,
                (tokens / h.horizon).max(1),
                "{name}: horizon {}",
                h.horizon
            );
        }
    }
    let paper = DiffusionPreset::paper();
    assert_eq!((paper.dim, paper.dim_mults.clone()), (32, vec![1, 4, 8]));
    assert_eq!(paper.unet().num_params(), 3_682_118);
    assert!(
        paper
            .horizons
            .iter()
            .any(|h| h.horizon == 384 && h.batch == 64)
    );
    assert!(DiffusionPreset::named("huge").is_err());
    let mut bad = DiffusionPreset::smoke();
    bad.horizons[0].horizon = 7; // smoke's U-Net halves the horizon once: it must be even
    assert!(matches!(bad.validate(), Err(DiffusionError::Config(_))));
}

fn smoke(steps: usize) -> DiffusionPreset {
    DiffusionPreset {
        steps,
        ..DiffusionPreset::smoke()
    }
}

fn model_bits(m: &DiffusionModel) -> Vec<Vec<u32>> {
    m.params
        .vars()
        .iter()
        .map(|v| flat(v.as_tensor()).iter().map(|x| x.to_bits()).collect())
        .collect()
}

#[test]
fn resumed_training_equals_straight_training_bit_for_bit() {
    // 260 steps straight against 130 + resume + 130: the split falls after the EMA starts
    // averaging (step 100) and inside a curve interval (every 50), so the average, the Adam
    // moments and the running curve interval all cross the checkpoint. (Longer runs only repeat
    // the same per-step code; this keeps the test at a few seconds.)
    let d = data();
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state.safetensors");
    let mut straight = TrainingRun::new(d, smoke(260)).unwrap();
    while straight.steps() < 260 {
        straight.step().unwrap();
    }
    let mut first = TrainingRun::new(d, smoke(260)).unwrap();
    while first.steps() < 130 {
        first.step().unwrap();
    }
    first.save_state(&state).unwrap();
    drop(first);
    let mut resumed = TrainingRun::resume(d, &state).unwrap();
    assert_eq!(resumed.steps(), 130);
    while resumed.steps() < 260 {
        resumed.step().unwrap();
    }
    let (a, b) = (straight.model().unwrap(), resumed.model().unwrap());
    assert_eq!(model_bits(&a), model_bits(&b), "EMA weights differ");
    let raw = |r: &TrainingRun<'_>| -> Vec<Vec<u32>> {
        r.trainer()
            .params()
            .vars()
            .iter()
            .map(|v| flat(v.as_tensor()).iter().map(|x| x.to_bits()).collect())
            .collect()
    };
    assert_eq!(raw(&straight), raw(&resumed), "trainable weights differ");
    assert_eq!(straight.curve(), resumed.curve());
    assert_eq!(
        straight.trainer().adam().moments(),
        resumed.trainer().adam().moments()
    );
    // Control: the checkpoint really carries state: a run restarted from scratch at step 0 and
    // trained for 130 steps differs from the 260-step run.
    let mut short = TrainingRun::new(d, smoke(130)).unwrap();
    while short.steps() < 130 {
        short.step().unwrap();
    }
    assert_ne!(model_bits(&short.model().unwrap()), model_bits(&a));
}

#[test]
fn learning_rate_decay_is_linear_and_a_resumed_anneal_equals_a_fresh_decayed_run() {
    let decay = LrDecay::parse("100:140:1e-4").unwrap();
    assert_eq!(
        decay,
        LrDecay {
            start: 100,
            end: 140,
            final_lr: 1e-4
        }
    );
    let mut decayed = smoke(160);
    decayed.lr_decay = Some(decay);
    decayed.validate().unwrap();
    let lr = decayed.lr; // smoke: 2e-3
    assert_eq!(decayed.lr_at(0), lr);
    assert_eq!(decayed.lr_at(100), lr);
    assert!((decayed.lr_at(120) - (lr + 1e-4) / 2.0).abs() < 1e-15);
    assert_eq!(decayed.lr_at(140), 1e-4);
    assert_eq!(decayed.lr_at(10_000), 1e-4);
    assert_eq!(smoke(160).lr_at(150), lr, "no decay: the constant rate");
    for bad in ["100:140", "a:140:1e-4", "100:140:x", "1:2:3:4"] {
        assert!(LrDecay::parse(bad).is_err(), "{bad}");
    }
    for (start, end, final_lr) in [(140, 100, 1e-4), (100, 100, 1e-4), (100, 140, 0.0)] {
        let mut p = smoke(160);
        p.lr_decay = Some(LrDecay {
            start,
            end,
            final_lr,
        });
        assert!(p.validate().is_err(), "{start}:{end}:{final_lr}");
    }

    // A constant-rate run resumed at step 100 and given the decay there equals, bit for bit, a
    // fresh run whose preset carries the decay from the start.
    let d = data();
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state.safetensors");
    let mut fresh = TrainingRun::new(d, decayed.clone()).unwrap();
    while fresh.steps() < 160 {
        fresh.step().unwrap();
    }
    assert_eq!(fresh.trainer().lr(), 1e-4);
    let mut first = TrainingRun::new(d, smoke(160)).unwrap();
    while first.steps() < 100 {
        first.step().unwrap();
    }
    first.save_state(&state).unwrap();
    let mut resumed = TrainingRun::resume(d, &state).unwrap();
    let early = LrDecay { start: 99, ..decay };
    let e = resumed.set_lr_decay(early).unwrap_err().to_string();
    assert!(e.contains("start it at 100 or later"), "{e}");
    resumed.set_lr_decay(decay).unwrap();
    assert_eq!(resumed.preset().lr_decay, Some(decay));
    while resumed.steps() < 160 {
        resumed.step().unwrap();
    }
    assert_eq!(
        model_bits(&fresh.model().unwrap()),
        model_bits(&resumed.model().unwrap())
    );
    // Control: without the decay the same 160 steps give other weights.
    while first.steps() < 160 {
        first.step().unwrap();
    }
    assert_ne!(
        model_bits(&first.model().unwrap()),
        model_bits(&fresh.model().unwrap())
    );
    // A decay already under way cannot be swapped for another.
    let e = resumed
        .set_lr_decay(LrDecay {
            start: 200,
            end: 300,
            final_lr: 1e-5,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("already decaying"), "{e}");
}

#[test]
fn damaged_foreign_and_mismatched_checkpoints_are_refused() {
    let d = data();
    let dir = tempfile::tempdir().unwrap();
    let mut run = TrainingRun::new(d, smoke(10)).unwrap();
    for _ in 0..3 {
        run.step().unwrap();
    }
    let model = dir.path().join("model.safetensors");
    let state = dir.path().join("state.safetensors");
    run.save_model(&model).unwrap();
    run.save_state(&state).unwrap();
    let loaded = DiffusionModel::load(&model).unwrap();
    assert_eq!(loaded.step, 3);
    assert_eq!(loaded.normalizer, *run.normalizer());
    assert_eq!(model_bits(&loaded), model_bits(&run.model().unwrap()));

    let message = |r: Result<DiffusionModel, DiffusionError>| match r {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a bad checkpoint was accepted"),
    };
    let bytes = std::fs::read(&model).unwrap();
    // Truncated.
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let m = message(DiffusionModel::load(&cut));
    assert!(
        m.contains("truncated") && m.contains("cut.safetensors"),
        "{m}"
    );
    // Foreign: the training-state file is not a model, and a model is not a training state.
    let m = message(DiffusionModel::load(&state));
    assert!(
        m.contains("format") && m.contains("g2sd-diffusion-model-v1"),
        "{m}"
    );
    let e = TrainingRun::resume(d, &model).err().expect("refused");
    assert!(e.to_string().contains("g2sd-diffusion-state-v1"), "{e}");
    // Modified: one weight byte flipped near the end of the file.
    let mut flipped = bytes.clone();
    let k = flipped.len() - 3;
    flipped[k] ^= 0x40;
    let modified = dir.path().join("modified.safetensors");
    std::fs::write(&modified, &flipped).unwrap();
    let m = message(DiffusionModel::load(&modified));
    assert!(m.contains("modified"), "{m}");
    // Missing.
    let m = message(DiffusionModel::load(&dir.path().join("absent.safetensors")));
    assert!(m.contains("cannot read"), "{m}");
    // Resuming on another dataset.
    let other = other_dataset();
    let e = TrainingRun::resume(&other, &state).err().expect("refused");
    assert!(e.to_string().contains("dataset"), "{e}");
}

fn held_out(run: &TrainingRun<'_>) -> Vec<HorizonLoss> {
    let m = run.model().unwrap();
    held_out_loss(
        &m.network().unwrap(),
        &m.schedule().unwrap(),
        m.preset.prediction(),
        data(),
        &m.normalizer,
        m.preset.segmentation,
        m.unet().horizon_divisor(),
        &[8, 32],
        256,
        11,
    )
    .unwrap()
}

#[test]
fn smoke_training_lowers_the_held_out_loss() {
    // Measured (seed 0, this dataset): after 400 smoke steps the held-out loss of the EMA network
    // is 0.517 / 0.527 of the initial network's at H = 8 / 32. The assertion asks for a ratio below
    // 0.75, a wide margin over the measured values, and the same evaluation (windows, steps and
    // noise fixed by the seed) on a run whose learning rate is 10⁻⁹ must not pass it (measured
    // ratio 1.000).
    let d = data();
    let evaluate = |lr: f64| {
        let mut run = TrainingRun::new(d, DiffusionPreset { lr, ..smoke(400) }).unwrap();
        let before = held_out(&run);
        while run.steps() < 400 {
            run.step().unwrap();
        }
        let after = held_out(&run);
        before
            .iter()
            .zip(&after)
            .map(|(b, a)| {
                assert_eq!(b.horizon, a.horizon);
                a.loss / b.loss
            })
            .collect::<Vec<f64>>()
    };
    let trained = evaluate(2e-3);
    eprintln!("held-out loss ratios (trained): {trained:?}");
    assert!(trained.iter().all(|&r| r < 0.75), "{trained:?}");
    let control = evaluate(1e-9);
    eprintln!("held-out loss ratios (control, lr 1e-9): {control:?}");
    assert!(control.iter().all(|&r| r >= 0.75), "{control:?}");
}

/// Runs the `g2sd` binary and returns its JSON summary.
fn g2sd_json(args: &[&str]) -> serde_json::Value {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_g2sd"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn cli_resume_continues_bit_identically() {
    // Through the command line: 300 smoke steps straight against 150, then --resume to 300. The
    // model's content hash covers every weight, the curve and the step, so equal hashes mean
    // identical files up to the code version; a 150-step model must hash differently (control).
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("data.safetensors");
    data().save(&dataset).unwrap();
    let ds = dataset.to_str().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let (a, a_state, b, b_state) = (path("a.st"), path("a.state"), path("b.st"), path("b.state"));
    let base = [
        "train",
        "diffusion",
        "--preset",
        "smoke",
        "--dataset",
        ds,
        "--json",
    ];
    let run = |out: &str, state: &str, extra: &[&str]| {
        let mut args: Vec<&str> = base.to_vec();
        args.extend(["--out", out, "--state", state]);
        args.extend(extra);
        g2sd_json(&args)
    };
    let straight = run(&a, &a_state, &["--steps", "300"]);
    let half = run(&b, &b_state, &["--steps", "150"]);
    let resumed = run(&b, &b_state, &["--steps", "300", "--resume"]);
    assert_eq!(resumed["steps"], 300);
    assert_eq!(resumed["steps_this_run"], 150);
    assert_eq!(straight["model_hash"], resumed["model_hash"]);
    assert_ne!(straight["model_hash"], half["model_hash"]);
    let (ma, mb) = (
        DiffusionModel::load(std::path::Path::new(&a)).unwrap(),
        DiffusionModel::load(std::path::Path::new(&b)).unwrap(),
    );
    assert_eq!(model_bits(&ma), model_bits(&mb));
}

#[test]
fn training_gives_the_same_bits_on_any_thread_count() {
    // 60 smoke steps inside rayon pools of 1 and 3 threads: the kernels split work without
    // changing any reduction order, and every draw comes from the step's own generator. With two
    // micro-batches the multi-thread pools run them in parallel (data parallelism, kernels
    // serial inside each) and the one-thread pool one after the other: the same bits again.
    let d = data();
    let train = |threads: usize, micro_batches: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let preset = DiffusionPreset {
                    micro_batches,
                    ..smoke(60)
                };
                let mut run = TrainingRun::new(d, preset).unwrap();
                while run.steps() < 60 {
                    run.step().unwrap();
                }
                model_bits(&run.model().unwrap())
            })
    };
    let whole = train(1, 1);
    assert_eq!(whole, train(3, 1));
    let split = train(1, 2);
    assert_eq!(split, train(3, 2));
    assert_eq!(split, train(2, 2));
    // Control: a split batch draws its noise per part and sums its gradients in another order,
    // so it trains to other bits; the comparisons above are not between identical programs.
    assert_ne!(whole, split);
}

/// Path statistics of Diffuser's segmentation of the full default dataset, recomputed by
/// `scripts/d4rl-paths.py` (the reference pipeline, step by step, in plain Python).
#[derive(serde::Deserialize)]
struct ReferencePaths {
    dataset_hash: String,
    rows: usize,
    paths: usize,
    min_length: usize,
    max_length: usize,
    mean_length: f64,
    windows: std::collections::BTreeMap<String, usize>,
}

/// Path count, min, max and mean length of the paths behind a segmentation's stretches (a
/// `d4rl-target` stretch is its path less one row).
fn path_stats(stretches: &[std::ops::Range<usize>], extra: usize) -> (usize, usize, usize, f64) {
    let lens: Vec<usize> = stretches.iter().map(|r| r.len() + extra).collect();
    let mean = lens.iter().sum::<usize>() as f64 / lens.len() as f64;
    (
        lens.len(),
        *lens.iter().min().unwrap(),
        *lens.iter().max().unwrap(),
        mean,
    )
}

#[test]
fn d4rl_target_segmentation_matches_the_reference_recomputation() {
    use g2sd::diffusion::Segmentation;
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/maze2d/d4rl-paths.json"
    ))
    .unwrap();
    let reference: ReferencePaths = serde_json::from_str(&text).unwrap();
    // The full dataset that `g2sd dataset generate` writes by default (about a second).
    let full = generate(&GeneratorConfig::default(), |_| {}).unwrap();
    assert_eq!(full.meta.content_hash, reference.dataset_hash);
    assert_eq!(full.len(), reference.rows);
    let d4rl = Segmentation::D4rlTarget.stretches(&full);
    let (paths, min, max, mean) = path_stats(&d4rl, 1);
    assert_eq!(
        (paths, min, max),
        (reference.paths, reference.min_length, reference.max_length)
    );
    assert!(
        (mean - reference.mean_length).abs() <= 1e-9 * mean,
        "{mean}"
    );
    let all = WindowSampler::segmented(&full, Split::All, 1, Segmentation::D4rlTarget).unwrap();
    for (h, &n) in &reference.windows {
        assert_eq!(all.count(h.parse().unwrap()), n, "windows of {h} steps");
    }
    // Every stretch ends two rows before the ball leaves the target: at the target at its end
    // row + 1, away from it one row later.
    for r in &d4rl {
        let at = |i: usize| {
            let o = full.observation(i);
            (f64::from(o[0]) - 7.0).hypot(f64::from(o[1]) - 9.0) < 0.5
        };
        assert!(at(r.end + 1) && !at(r.end + 2), "{r:?}");
    }
    // Control: the goal stretches cut the same data at every goal switch, into many more and
    // much shorter paths, with far fewer long windows.
    let goal = Segmentation::GoalStretch.stretches(&full);
    let (goal_paths, _, goal_max, goal_mean) = path_stats(&goal, 0);
    assert!(goal_paths > 10 * paths && goal_mean * 10.0 < mean && goal_max < max);
    let goal_all = WindowSampler::new(&full, Split::All, 1).unwrap();
    assert!(goal_all.count(384) * 10 < all.count(384));
}

#[test]
fn d4rl_target_windows_lie_inside_one_path_and_the_split_is_by_path() {
    use g2sd::diffusion::Segmentation;
    use g2sd::diffusion::windows::split_segmented;
    let d = data();
    let (train, held) = split_segmented(d, Segmentation::D4rlTarget);
    assert!(
        !held.is_empty() && train.len() >= 5,
        "{} paths",
        train.len()
    );
    assert!(train.last().unwrap().end <= held[0].start);
    let sampler = WindowSampler::segmented(d, Split::Train, 4, Segmentation::D4rlTarget).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for &s in &sampler.starts(384, 2000, &mut rng).unwrap() {
        let r = train
            .iter()
            .find(|r| r.contains(&s))
            .expect("inside a path");
        assert!(s + 384 <= r.end);
    }
    // A run with the segmentation trains on it and records it in its preset (and so in the
    // checkpoint and its hash).
    let preset = DiffusionPreset {
        segmentation: Segmentation::D4rlTarget,
        ..smoke(2)
    };
    let mut run = TrainingRun::new(d, preset).unwrap();
    run.step().unwrap();
    let m = run.model().unwrap();
    assert_eq!(m.preset.segmentation, Segmentation::D4rlTarget);
    let plain = TrainingRun::new(d, smoke(2)).unwrap().model().unwrap();
    assert!(m.preset.to_toml().contains("d4rl-target"));
    assert!(!plain.preset.to_toml().contains("segmentation"));
}

/// A small dataset from another generator seed (another content hash).
fn other_dataset() -> Dataset {
    generate(
        &GeneratorConfig {
            steps: 20_000,
            seed: 1,
            ..GeneratorConfig::default()
        },
        |_| {},
    )
    .unwrap()
}

#[test]
fn warm_start_copies_the_weights_converts_the_head_and_resumes_bit_for_bit() {
    let d = data();
    let dir = tempfile::tempdir().unwrap();
    let mut source_run = TrainingRun::new(d, smoke(20)).unwrap();
    for _ in 0..20 {
        source_run.step().unwrap();
    }
    let source = source_run.model().unwrap();
    let velocity = DiffusionPreset {
        predict_velocity: true,
        ..smoke(40)
    };
    let warm = TrainingRun::warm_start(d, velocity.clone(), &source).unwrap();
    assert_eq!(warm.steps(), 0);
    assert_eq!(
        warm.preset().init_from.as_deref(),
        Some(source.content_hash().unwrap().as_str())
    );
    // Same weights but the output convolution, which is negated (x̂₀ → v at high noise); the
    // weight average starts from the same values.
    let names = source.params.names();
    let copied = warm.trainer().params();
    let averaged = warm.model().unwrap();
    for (k, name) in names.iter().enumerate() {
        let a = flat(source.params.vars()[k].as_tensor());
        let b = flat(copied.vars()[k].as_tensor());
        let c = flat(averaged.params.vars()[k].as_tensor());
        let expect: Vec<f32> = if name.starts_with("final_conv.1.") {
            a.iter().map(|x| -x).collect()
        } else {
            a.clone()
        };
        assert_eq!(b, expect, "{name}");
        assert_eq!(c, expect, "{name} (average)");
    }
    // Under the source's own target nothing is negated.
    let same = TrainingRun::warm_start(d, smoke(40), &source).unwrap();
    assert_eq!(
        model_bits(&same.model().unwrap()),
        model_bits(&source),
        "a warm start with the same target copies every weight"
    );
    // 6 straight steps against 3 + save + resume + 3.
    let state = dir.path().join("state.safetensors");
    let mut straight = TrainingRun::warm_start(d, velocity.clone(), &source).unwrap();
    let mut first = TrainingRun::warm_start(d, velocity, &source).unwrap();
    for _ in 0..6 {
        straight.step().unwrap();
    }
    for _ in 0..3 {
        first.step().unwrap();
    }
    first.save_state(&state).unwrap();
    let mut resumed = TrainingRun::resume(d, &state).unwrap();
    for _ in 0..3 {
        resumed.step().unwrap();
    }
    assert_eq!(
        model_bits(&straight.model().unwrap()),
        model_bits(&resumed.model().unwrap())
    );
    assert_eq!(resumed.preset().init_from, straight.preset().init_from);
    // Mismatches are refused with the field named.
    let wider = DiffusionPreset {
        dim: 16,
        ..smoke(4)
    };
    let e = TrainingRun::warm_start(d, wider, &source)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("dim is 16") && e.contains("source model's is 8"),
        "{e}"
    );
    let other = other_dataset();
    let e = TrainingRun::warm_start(&other, smoke(4), &source)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("normaliser"), "{e}");
    let both = DiffusionPreset {
        predict_velocity: true,
        predict_epsilon: true,
        ..smoke(4)
    };
    assert!(
        both.validate()
            .unwrap_err()
            .to_string()
            .contains("exclusive")
    );
}

#[test]
fn objective_fields_select_the_prediction_and_weighting_and_are_validated() {
    use g2sd::diffusion::{LossWeighting, Prediction};
    let d = data();
    // A preset without the new fields serialises exactly as before (checkpoint hashes of the
    // shipped models do not move).
    let plain = smoke(2);
    let toml = plain.to_toml();
    assert!(!toml.contains("edm_sigma_data") && !toml.contains("min_snr_gamma"));
    assert_eq!(plain.train_config().weighting, LossWeighting::Uniform);
    let edm = DiffusionPreset {
        edm_sigma_data: Some(0.5),
        min_snr_gamma: Some(5.0),
        ..smoke(2)
    };
    edm.validate().unwrap();
    assert_eq!(
        edm.prediction(),
        Prediction::Preconditioned { sigma_data: 0.5 }
    );
    assert_eq!(
        edm.train_config().weighting,
        LossWeighting::MinSnr { gamma: 5.0 }
    );
    // Recorded in the checkpoint's preset, and read back.
    let mut run = TrainingRun::new(d, edm.clone()).unwrap();
    run.step().unwrap();
    let m = run.model().unwrap();
    assert_eq!(m.preset.edm_sigma_data, Some(0.5));
    assert_eq!(m.preset.min_snr_gamma, Some(5.0));
    assert!(m.preset.to_toml().contains("edm_sigma_data = 0.5"));
    assert_eq!(m.sampler().unwrap().prediction, edm.prediction());
    // Controls: contradictory or meaningless settings are refused with the field named.
    for bad in [
        DiffusionPreset {
            predict_velocity: true,
            ..edm.clone()
        },
        DiffusionPreset {
            edm_sigma_data: Some(0.0),
            ..smoke(2)
        },
        DiffusionPreset {
            min_snr_gamma: Some(f64::NAN),
            ..smoke(2)
        },
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(
            e.contains("edm_sigma_data") || e.contains("min_snr_gamma"),
            "{e}"
        );
    }
    // A velocity model warm-starts a preconditioned run without negating its head (σ_d = 1 is
    // v-prediction); an x̂₀ model's head is negated as for v.
    let velocity = TrainingRun::new(
        d,
        DiffusionPreset {
            predict_velocity: true,
            ..smoke(2)
        },
    )
    .unwrap()
    .model()
    .unwrap();
    let warm = TrainingRun::warm_start(d, edm.clone(), &velocity).unwrap();
    let same = warm
        .trainer()
        .params()
        .vars()
        .iter()
        .zip(velocity.params.vars())
        .all(|(a, b)| flat(a.as_tensor()) == flat(b.as_tensor()));
    assert!(same);
    let sample = TrainingRun::new(d, smoke(2)).unwrap().model().unwrap();
    let warm = TrainingRun::warm_start(d, edm, &sample).unwrap();
    let heads: Vec<bool> = warm
        .trainer()
        .params()
        .vars()
        .iter()
        .zip(sample.params.vars())
        .zip(sample.params.names())
        .filter(|((_, _), name)| name.starts_with("final_conv.1."))
        .map(|((a, b), _)| {
            flat(a.as_tensor())
                .iter()
                .zip(flat(b.as_tensor()))
                .all(|(x, y)| *x == -y && y != 0.0)
        })
        .collect();
    assert!(!heads.is_empty() && heads.iter().all(|&n| n));
}

#[test]
fn hd_default_high_level_is_the_built_in_chain_from_the_shipped_hd_high() {
    // HD's default high level was made by warm-starting `hd-high-d4rl` from the shipped
    // `hd-high`; `reproduce --from-scratch` runs that chain, so the built-in preset must be what
    // the shipped file records, with the source's content hash as its start.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let source = DiffusionModel::load(&root.join("hd-high.safetensors")).unwrap();
    let shipped = DiffusionModel::load(&root.join("hd-high-d4rl.safetensors")).unwrap();
    let expect = DiffusionPreset {
        init_from: Some(source.content_hash().unwrap()),
        ..DiffusionPreset::named("hd-high-d4rl").unwrap()
    };
    assert_eq!(shipped.preset, expect);
    // Control: the plain high-level preset is not it.
    let plain = DiffusionPreset {
        init_from: Some(source.content_hash().unwrap()),
        ..DiffusionPreset::named("hd-high").unwrap()
    };
    assert_ne!(shipped.preset, plain);
}
