//! The usage-weight ablation of the paper's Table 3 on small models trained in the test: every
//! row against an independent recomputation (its VQ-VAE trained directly, its codes counted, its
//! G2SD run through `g2sd eval`'s path on the saved files), resuming by weight, refusals of bad
//! settings, and the verdict rules on constructed outcomes with their controls.

use std::path::{Path, PathBuf};

use g2sd::ablation::usage::DEFAULT_USAGE_WEIGHT;
use g2sd::ablation::{
    UsageAblation, UsageAblationConfig, UsageError, UsageProgress, UsageRow, UsageRun,
    UsageSettings, run_usage_ablation, usage_markdown,
};
use g2sd::dataset::{Dataset, GeneratorConfig, generate};
use g2sd::diffusion::{DiffusionPreset, TrainingRun};
use g2sd::env::Scene;
use g2sd::eval::{Outcome, make_episodes, no_route_result, run_episodes, summarize};
use g2sd::planners::methods::{self, ModelFiles, PlannerOptions};
use g2sd::report::claims::Verdict;
use g2sd::report::usage::usage_verdicts;
use g2sd::vq::{EpochLog, VqVaeConfig, dataset_states, train};

fn data() -> Dataset {
    generate(
        &GeneratorConfig {
            steps: 30_000,
            seed: 8,
            ..GeneratorConfig::default()
        },
        |_| {},
    )
    .unwrap()
}

fn tiny_vq() -> VqVaeConfig {
    VqVaeConfig {
        hidden: 32,
        latent_dim: 4,
        codebook_size: 32,
        epochs: 3,
        states_per_epoch: 20_000,
        lr: 1e-3,
        ..VqVaeConfig::default()
    }
}

/// The smoke denoiser after 30 steps, saved.
fn model(data: &Dataset, dir: &Path) -> PathBuf {
    let mut preset = DiffusionPreset::smoke();
    preset.steps = 30;
    let mut run = TrainingRun::new(data, preset).unwrap();
    for _ in 0..30 {
        run.step().unwrap();
    }
    let path = dir.join("model.safetensors");
    run.model().unwrap().save(&path).unwrap();
    path
}

#[derive(Default)]
struct Count {
    batches: usize,
    weights: Vec<f64>,
    rows_done: usize,
}

impl UsageProgress for Count {
    fn weight_started(&mut self, w: f64, _: usize, _: usize) {
        self.weights.push(w);
    }
    fn batch(&mut self, _: usize, _: usize, _: usize) {
        self.batches += 1;
    }
    fn row_done(&mut self, _: &UsageAblation) {
        self.rows_done += 1;
    }
}

#[test]
fn rows_match_an_independent_recomputation_and_resume_by_weight() {
    let data = data();
    let dir = tempfile::tempdir().unwrap();
    let scene = Scene::load("paper").unwrap();
    let config = UsageAblationConfig {
        weights: vec![0.0, DEFAULT_USAGE_WEIGHT],
        vqvae: tiny_vq(),
        scene: scene.clone(),
        episodes: 3,
        seed: 0,
        diffusion: model(&data, dir.path()),
        extended: false,
        models: dir.path().join("models"),
    };
    let mut count = Count::default();
    let a = run_usage_ablation(&data, &config, &[], &mut count).unwrap();
    assert_eq!(count.weights, config.weights);
    assert_eq!(count.rows_done, 2);
    let weights: Vec<f64> = a.rows.iter().map(|r| r.usage_weight).collect();
    assert_eq!(weights, config.weights);
    // Control: the usage weight alone separates the two VQ-VAEs.
    assert_ne!(a.rows[0].vqvae_hash, a.rows[1].vqvae_hash);
    let episodes = make_episodes(&scene, 3, 0);
    for row in &a.rows {
        let vq_config = VqVaeConfig {
            usage_weight: row.usage_weight,
            ..tiny_vq()
        };
        let (vq, _) = train(&data, &vq_config, |_, _, _| {}).unwrap();
        assert_eq!(vq.content_hash().unwrap(), row.vqvae_hash);
        let mut codes = vq.encode(&dataset_states(&data)).unwrap();
        codes.sort_unstable();
        codes.dedup();
        assert_eq!(codes.len(), row.valid_nodes);
        assert!(row.safe_nodes <= row.valid_nodes);
        // The planner as `g2sd eval --vqvae … --graph …` assembles it from the saved files.
        let stem = format!("usage-{:.2}", row.usage_weight);
        let files = ModelFiles {
            graph: config.models.join(format!("graph-{stem}.json")),
            vqvae: config.models.join(format!("vqvae-{stem}.safetensors")),
            diffusion: config.diffusion.clone(),
            ..ModelFiles::default()
        };
        let mut planner =
            methods::build("g2sd", &files, &scene, &PlannerOptions::default()).unwrap();
        let rows = run_episodes(planner.as_mut(), &scene, &episodes, |_, _, _| {}).unwrap();
        let outcomes: Vec<Outcome> = rows.iter().map(|r| r.outcome).collect();
        assert_eq!(row.paper.outcomes, outcomes);
        // Everything but the planning times.
        let direct = summarize("g2sd", "paper", &rows);
        let s = &row.paper.summary;
        assert_eq!(
            (
                s.success,
                s.fail_wall,
                s.plan_spec_min,
                s.plan_spec_mean,
                s.plan_len_mean
            ),
            (
                direct.success,
                direct.fail_wall,
                direct.plan_spec_min,
                direct.plan_spec_mean,
                direct.plan_len_mean
            )
        );
        let specs: Vec<Option<f64>> = rows.iter().map(|r| r.plan_spec).collect();
        assert_eq!(row.paper.plan_specs, specs);
        assert_eq!(
            row.paper.successes() as f64 / 3.0,
            row.paper.summary.success
        );
    }
    // A complete earlier result: nothing is retrained and the rows come back as they were.
    let mut again = Count::default();
    let mut earlier = a.clone();
    earlier.code_version = "the code that made the rows".into();
    let b = run_usage_ablation(&data, &config, std::slice::from_ref(&earlier), &mut again).unwrap();
    assert_eq!((again.batches, again.rows_done), (0, 0));
    assert_eq!(b.rows, a.rows);
    // Joining computes nothing, so the rows keep the code version that made them.
    assert_eq!(b.code_version, earlier.code_version);
    // A partial one: only the missing weight is trained, with the same bits.
    let mut partial = a.clone();
    partial.rows.truncate(1);
    let mut some = Count::default();
    let c = run_usage_ablation(&data, &config, &[partial.clone()], &mut some).unwrap();
    assert_eq!(some.weights, vec![DEFAULT_USAGE_WEIGHT]);
    assert!(some.batches > 0);
    // Rows of two earlier results (e.g. made in parallel) join in the order asked for.
    let mut second = a.clone();
    second.rows.remove(0);
    let joined = run_usage_ablation(&data, &config, &[second, partial], &mut again).unwrap();
    assert_eq!((again.batches, again.rows_done), (0, 0));
    assert_eq!(joined.rows, a.rows);
    // Equal but for the clocks.
    let strip = |r: &UsageRow| {
        let mut r = r.clone();
        r.seconds = 0.0;
        r.last_epoch.seconds = 0.0;
        r.paper.summary.time_median = 0.0;
        r.paper.summary.time_mean = 0.0;
        r.paper.summary.phase_means = Default::default();
        r
    };
    let (c_rows, a_rows): (Vec<_>, Vec<_>) = (
        c.rows.iter().map(strip).collect(),
        a.rows.iter().map(strip).collect(),
    );
    assert_eq!(c_rows, a_rows);
    // An earlier result of other settings is refused, not mixed in.
    let mut other = a.clone();
    other.settings.seed = 1;
    let err = run_usage_ablation(&data, &config, &[a.clone(), other], &mut ()).unwrap_err();
    assert!(err.to_string().contains("other settings"), "{err}");
    // The file round-trips and renders a row per weight beside the paper's.
    let path = dir.path().join("usage.json");
    a.save(&path).unwrap();
    assert_eq!(UsageAblation::load(&path).unwrap(), a);
    let md = usage_markdown(&a);
    assert!(
        md.contains("| 0.00 | ours |") && md.contains("| paper | 20 |"),
        "{md}"
    );
}

#[test]
fn bad_settings_are_refused_by_name() {
    let data = data();
    let dir = tempfile::tempdir().unwrap();
    let base = UsageAblationConfig {
        weights: vec![0.1],
        vqvae: tiny_vq(),
        scene: Scene::load("paper").unwrap(),
        episodes: 1,
        seed: 0,
        diffusion: dir.path().join("absent.safetensors"),
        extended: false,
        models: dir.path().join("models"),
    };
    let message = |weights: Vec<f64>, episodes: usize| {
        let c = UsageAblationConfig {
            weights,
            episodes,
            ..base.clone()
        };
        run_usage_ablation(&data, &c, &[], &mut ())
            .unwrap_err()
            .to_string()
    };
    assert!(message(vec![], 1).contains("no usage weights"));
    assert!(message(vec![0.1, 0.1], 1).contains("listed twice"));
    assert!(message(vec![-0.1], 1).contains("non-negative"));
    assert!(message(vec![f64::NAN], 1).contains("non-negative"));
    assert!(message(vec![0.1], 0).contains("at least 1"));
    // Valid settings reach the model file, whose absence is named.
    let err = run_usage_ablation(&data, &base, &[], &mut ()).unwrap_err();
    assert!(matches!(err, UsageError::Diffusion(_)), "{err}");
    assert!(err.to_string().contains("absent.safetensors"), "{err}");
    // A file of another format is refused when read.
    let path = dir.path().join("other.json");
    std::fs::write(&path, r#"{"format": "g2sd-eval/1"}"#).unwrap();
    assert!(UsageAblation::load(&path).is_err());
}

/// A run whose first `successes` of `n` episodes succeed (the others hit a wall).
fn run_of(n: usize, solved: impl Fn(usize) -> bool) -> UsageRun {
    let episodes = make_episodes(&Scene::load("paper").unwrap(), n, 0);
    let rows: Vec<_> = episodes
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let mut r = no_route_result(e);
            r.outcome = if solved(i) {
                Outcome::Success
            } else {
                Outcome::FailWall
            };
            r
        })
        .collect();
    UsageRun {
        summary: summarize("g2sd", "paper", &rows),
        outcomes: rows.iter().map(|r| r.outcome).collect(),
        plan_specs: vec![None; n],
    }
}

fn row(w: f64, valid_nodes: usize, run: UsageRun) -> UsageRow {
    UsageRow {
        usage_weight: w,
        vqvae_hash: String::new(),
        graph_hash: String::new(),
        valid_nodes,
        edges: 0,
        safe_nodes: valid_nodes,
        last_epoch: EpochLog {
            epoch: 1,
            recon: 0.0,
            codebook: 0.0,
            commit: 0.0,
            usage: 0.0,
            total: 0.0,
            valid_codes: valid_nodes,
            seconds: 0.0,
        },
        paper: run,
        extended: None,
        seconds: 0.0,
    }
}

fn ablation(rows: Vec<UsageRow>) -> UsageAblation {
    UsageAblation {
        format: g2sd::ablation::USAGE_FORMAT.into(),
        settings: UsageSettings {
            vqvae: VqVaeConfig::default(),
            scene: "paper".into(),
            scene_hash: String::new(),
            episodes: 100,
            seed: 0,
            dataset_hash: String::new(),
            diffusion: String::new(),
            diffusion_hash: String::new(),
            extended: false,
        },
        rows,
        code_version: String::new(),
    }
}

fn verdict(a: &UsageAblation, id: &str) -> Verdict {
    usage_verdicts(a, 0.05)
        .into_iter()
        .find(|v| v.id == id)
        .unwrap()
        .verdict
}

#[test]
fn verdicts_follow_their_rules_with_controls() {
    let n = 100;
    // 0.4 solves 80 episodes, 0 only 20 of them (60 lost, p ≈ 1.7e-18), with fewer nodes.
    let collapse = |zero_nodes: usize, zero: UsageRun| {
        ablation(vec![
            row(0.0, zero_nodes, zero),
            row(0.3, 70, run_of(n, |i| i < 60)),
            row(0.4, 60, run_of(n, |i| i < 80)),
        ])
    };
    let a = collapse(20, run_of(n, |i| i < 20));
    assert_eq!(verdict(&a, "usage-collapse"), Verdict::Holds);
    // Control: more valid nodes at 0 than at a positive weight.
    let a = collapse(65, run_of(n, |i| i < 20));
    assert_eq!(verdict(&a, "usage-collapse"), Verdict::DoesNotHold);
    // Control: the same successes at 0 cannot decide.
    let a = collapse(20, run_of(n, |i| i < 80));
    assert_eq!(verdict(&a, "usage-collapse"), Verdict::Inconclusive);
    // Control: 0 significantly better.
    let a = collapse(20, run_of(n, |_| true));
    assert_eq!(verdict(&a, "usage-collapse"), Verdict::DoesNotHold);

    // The best regime: 0.4 solves 95, every other weight a subset of 50.
    let regime = |other: UsageRun| {
        ablation(vec![
            row(0.0, 20, run_of(n, |i| i < 50)),
            row(0.3, 70, run_of(n, |i| i < 60)),
            row(0.4, 60, run_of(n, |i| i < 95)),
            row(0.6, 52, other),
        ])
    };
    let a = regime(run_of(n, |i| i < 50));
    assert_eq!(verdict(&a, "usage-best-regime"), Verdict::Holds);
    // Control: a weight outside as good as 0.4.
    let a = regime(run_of(n, |i| i < 95));
    assert_eq!(verdict(&a, "usage-best-regime"), Verdict::Inconclusive);
    // Control: a weight outside significantly better than both 0.3 and 0.4 (0.4 at 50).
    let a = ablation(vec![
        row(0.3, 70, run_of(n, |i| i < 40)),
        row(0.4, 60, run_of(n, |i| i < 50)),
        row(0.6, 52, run_of(n, |_| true)),
    ]);
    assert_eq!(verdict(&a, "usage-best-regime"), Verdict::DoesNotHold);
    // Missing weights are not guessed at.
    let a = ablation(vec![row(0.4, 60, run_of(n, |_| true))]);
    assert_eq!(verdict(&a, "usage-best-regime"), Verdict::NotYetChecked);
    assert_eq!(verdict(&a, "usage-collapse"), Verdict::NotYetChecked);
    // The extended rules are judged separately, and only where they were run.
    assert_eq!(usage_verdicts(&a, 0.05).len(), 2);
    let mut b = regime(run_of(n, |i| i < 50));
    for r in &mut b.rows {
        r.extended = Some(r.paper.clone());
    }
    let v = usage_verdicts(&b, 0.05);
    assert_eq!(v.len(), 4);
    assert!(v[2].claim.contains("beyond the paper"));
}

#[test]
fn the_report_has_a_table3_section_with_verdicts_when_given_an_ablation() {
    use g2sd::report::results::{Provenance, Results};
    let mut results = Results::new(Provenance {
        code_version: "test".into(),
        machine: "test machine".into(),
        threads: 1,
        command: "synthetic".into(),
        seeds: vec![],
        hashes: vec![],
        stage_seconds: vec![],
    });
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    g2sd::report::write_report(&results, &out).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    // Control: no ablation, no section.
    assert!(!md.contains("usage weight (Table 3)"));
    let n = 100;
    results.usage_ablation = Some(ablation(vec![
        row(0.0, 20, run_of(n, |i| i < 20)),
        row(0.3, 70, run_of(n, |i| i < 60)),
        row(0.4, 60, run_of(n, |i| i < 95)),
    ]));
    g2sd::report::write_report(&results, &out).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("VQ-VAE usage weight (Table 3)"), "{md}");
    // The paper's row beside ours, and the computed verdicts.
    assert!(md.contains("0.98"), "{md}");
    let collapse = md
        .lines()
        .find(|l| l.contains("codebook collapse"))
        .unwrap();
    assert!(collapse.contains("holds"), "{collapse}");
    // The stored results round-trip with the section, also where a run planned nothing (every
    // episode of these rows is "no route", so their mean plan length and times are NaN, which
    // JSON writes as null).
    results.save(&out).unwrap();
    let again = Results::load(&out).unwrap();
    let json = |r: &Results| serde_json::to_string(&r.usage_ablation).unwrap();
    assert_eq!(json(&again), json(&results));
    assert!(
        again.usage_ablation.unwrap().rows[0]
            .paper
            .summary
            .time_median
            .is_nan()
    );
}
