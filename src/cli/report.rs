//! `g2sd report` (results → report) and `g2sd reproduce` (run every stage, then the report).
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use g2sd::env::Scene;
use g2sd::graph::LatentGraph;
use g2sd::report::results::Provenance;
use g2sd::report::stages::{self, Discretiser, TheoryConfig};
use g2sd::report::verify::{ClaimsFile, Verification, verify};
use g2sd::report::{Results, write_report};
use g2sd::vq::{VqVae, VqVaeConfig};

/// Arguments of `report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Directory holding results.json (written by `g2sd reproduce`).
    #[arg(long)]
    results: PathBuf,
    /// Report directory to write (report.md, report.pdf, figures/).
    #[arg(long)]
    out: PathBuf,
    /// Claims file whose verdicts on these results form the claims table (unless the results
    /// already carry a verification from `reproduce`).
    #[arg(long, default_value = "claims/paper.toml")]
    claims: PathBuf,
    /// Write the built-in claims table instead of running a claims file.
    #[arg(long, conflicts_with = "claims")]
    no_claims: bool,
    /// `loco eval` result files (comma-separated, one task each) for the report's Table 2
    /// section; they replace the results' own.
    #[arg(long, value_delimiter = ',')]
    loco_results: Vec<PathBuf>,
    /// Files to write (comma-separated): md (report.md), pdf (report.pdf), typst (report.typ,
    /// the tables and figures as Typst source for a paper).
    #[arg(long, value_delimiter = ',', default_value = "md,pdf")]
    format: Vec<g2sd::report::ReportFormat>,
}

/// The scenes the shipped graph is annotated for (the default of `g2sd graph build`).
const SHIPPED_GRAPH_SCENES: [&str; 4] = ["paper", "paper-transposed", "safediffuser", "free"];

/// Arguments of `reproduce`.
#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Random start/goal pairs per scene for the route stage.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Also regenerate the dataset, retrain the VQ-VAE, rebuild the graph and train the
    /// denoisers (presets `default`, `hd-high`, `hd-low`, then `hd-high-d4rl` warm-started from
    /// `hd-high`), all into OUT/models/; the planner and analysis stages then use those models.
    #[arg(long)]
    from_scratch: bool,
    /// With --from-scratch: train each denoiser for at most this many steps instead of its
    /// preset's (30 000, 12 000, 12 000, 12 000), for a quick end-to-end check of the pipeline; the
    /// models are then undertrained and the results say nothing about the methods.
    #[arg(long, requires = "from_scratch")]
    train_steps: Option<usize>,
    /// Results directory (results.json); the report goes to OUT/report/.
    #[arg(long, default_value = "reports/latest")]
    out: PathBuf,
    /// Dataset file (generated with the default generator when absent).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Shipped graph.
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// Shipped VQ-VAE.
    #[arg(long, default_value = "models/vqvae.safetensors")]
    vqvae: PathBuf,
    /// Directory of the reference traces.
    #[arg(long, default_value = "tests/data/maze2d")]
    traces: PathBuf,
    /// Diffusion model for the planner stage (skipped when absent).
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Episodes per scene for the planner stage (every method plans the same episodes).
    #[arg(long, default_value_t = 40)]
    planner_episodes: usize,
    /// Baselines planned beside G2SD (comma-separated; `none` for G2SD alone).
    #[arg(long, default_value = "diffuser,truncated,cg,safediffuser,hd")]
    baselines: String,
    /// Episodes per guided method for the rupture measurement (0 skips the analysis stage).
    #[arg(long, default_value_t = 20)]
    analysis_episodes: usize,
    /// Pairs of consecutive segments for the bridge diagnostics.
    #[arg(long, default_value_t = 20)]
    bridge_pairs: usize,
    /// Samples of each segment for the bridge diagnostics.
    #[arg(long, default_value_t = 50)]
    bridge_samples: usize,
    /// Hierarchical Diffuser's high-level model.
    #[arg(long, default_value = "models/hd-high-d4rl.safetensors")]
    hd_high: PathBuf,
    /// Hierarchical Diffuser's low-level model.
    #[arg(long, default_value = "models/hd-low.safetensors")]
    hd_low: PathBuf,
    /// Seed of the route and theory stages.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Claims file whose verdicts, computed on this run, form the report's claims table.
    #[arg(long, default_value = "claims/paper.toml")]
    claims: PathBuf,
    /// Episodes per method of the short Table 2 (locomotion; needs the `mujoco` feature; 0
    /// skips it). The 50-episode table is `g2sd loco eval --episodes 50` (docs/LOCOMOTION.md).
    #[arg(long, default_value_t = 10)]
    loco_episodes: usize,
    /// Directory of the shipped locomotion models (TASK-diffusion, TASK-value, TASK-vqvae,
    /// TASK-graph, TASK-shd-*); a task without its denoiser and guide is skipped.
    #[arg(long, default_value = "models/loco")]
    loco_models: PathBuf,
}

/// Arguments of `verify`.
#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// The claims file (TOML, format g2sd-claims/1).
    #[arg(default_value = "claims/paper.toml")]
    claims: PathBuf,
    /// Results directory for the claims that read a `g2sd reproduce` run (overrides the file's
    /// `results`).
    #[arg(long)]
    results: Option<PathBuf>,
    /// Write the verdicts as one JSON object to this file (`-`: stdout, instead of the table).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs `report`.
pub fn report(a: ReportArgs) -> Result<ExitCode> {
    let mut results = Results::load(&a.results)?;
    if !a.loco_results.is_empty() {
        let mut files = Vec::new();
        for p in &a.loco_results {
            let f = g2sd::locomotion::results::LocoEvalFile::load(p).map_err(anyhow::Error::msg)?;
            files.push(f.without_traces());
        }
        results.locomotion = Some(files);
    }
    if a.no_claims {
        results.verification = None;
    } else if results.verification.is_none() {
        let claims = ClaimsFile::load(&a.claims)?;
        results.verification = Some(verify(&claims, Some(&results), Path::new("."))?);
    }
    let summary = g2sd::report::write_report_as(&results, &a.out, &a.format)?;
    println!(
        "wrote {} ({} PDF pages, {} figures)",
        summary.dir.display(),
        summary.pages,
        summary.figures.len()
    );
    Ok(ExitCode::SUCCESS)
}

fn timed<T>(
    times: &mut Vec<(String, f64)>,
    name: &str,
    f: impl FnOnce() -> Result<T>,
) -> Result<T> {
    let start = Instant::now();
    eprintln!("{name} ...");
    let out = f()?;
    let s = start.elapsed().as_secs_f64();
    eprintln!("{name}: {s:.1} s");
    times.push((name.into(), s));
    Ok(out)
}

/// Runs `reproduce`.
pub fn reproduce(a: ReproduceArgs) -> Result<ExitCode> {
    let total = Instant::now();
    let mut times = Vec::new();
    let mut hashes = Vec::new();
    let models = a.out.join("models");
    let dataset_path = if a.from_scratch {
        models.join("maze2d-large.safetensors")
    } else {
        a.dataset.clone()
    };
    let (data, dataset) = timed(&mut times, "dataset", || {
        Ok(stages::dataset_stage(&dataset_path, a.from_scratch)?)
    })?;
    hashes.push(("dataset".to_string(), data.meta.content_hash.clone()));
    let env = timed(&mut times, "environment validation", || {
        Ok(stages::env_stage(&a.traces)?)
    })?;
    let scenes = vec![Scene::load("paper")?, Scene::load("paper-transposed")?];
    let (graph, discretiser, note) = timed(&mut times, "graph", || {
        load_or_build_graph(&a, &data, &scenes, &models)
    })?;
    hashes.push(("graph".into(), graph.content_hash.clone()));
    hashes.push(("discretiser".into(), graph.encoder_hash.clone()));
    let routes = timed(&mut times, "routes and certificates", || {
        Ok(stages::routes_stage(
            &graph,
            &discretiser,
            &note,
            &scenes,
            a.episodes,
            a.seed,
        )?)
    })?;
    let (model, hd_high, hd_low) = if a.from_scratch {
        let trained = timed(&mut times, "denoisers (from scratch)", || {
            train_denoisers(&data, &models, a.train_steps)
        })?;
        hashes.extend(trained);
        (
            models.join("diffusion.safetensors"),
            models.join("hd-high-d4rl.safetensors"),
            models.join("hd-low.safetensors"),
        )
    } else {
        (a.model.clone(), a.hd_high.clone(), a.hd_low.clone())
    };
    // The dataset stays loaded only if the analysis stage (its proxy's training windows) needs it.
    let data = (a.analysis_episodes > 0).then_some(data);
    let vqvae = if a.from_scratch {
        models.join("vqvae.safetensors")
    } else {
        a.vqvae.clone()
    };
    let mut baselines = stages::BaselineSet::default();
    for name in a
        .baselines
        .split(',')
        .map(str::trim)
        .filter(|m| !m.is_empty() && *m != "none")
    {
        if name == "hd" {
            if hd_high.is_file() && hd_low.is_file() {
                baselines.hd = Some((hd_high.clone(), hd_low.clone()));
            } else {
                eprintln!(
                    "note: skipping HD ({} or {} missing)",
                    hd_high.display(),
                    hd_low.display()
                );
            }
        } else if g2sd::planners::SafetyMethod::from_name(name).is_some() {
            baselines.diffusers.push(name.to_string());
        } else {
            anyhow::bail!(
                "unknown baseline {name:?}; use diffuser, truncated, truncated-all, cg, \
                 safediffuser, safediffuser-qp, safediffuser-res, hd or none"
            );
        }
    }
    let planner = if model.is_file() && discretiser.name() == "vqvae" {
        Some(timed(
            &mut times,
            "planner (G2SD and baseline episodes)",
            || {
                Ok(stages::planner_stage(
                    &graph,
                    &vqvae,
                    &model,
                    &scenes,
                    a.planner_episodes,
                    a.seed,
                    &baselines,
                )?)
            },
        )?)
    } else {
        eprintln!(
            "note: skipping the planner stage ({} missing or no VQ-VAE graph)",
            model.display()
        );
        None
    };
    let analysis = if model.is_file() && a.analysis_episodes > 0 && discretiser.name() == "vqvae" {
        let scene = scenes
            .iter()
            .find(|s| !s.unsafe_sets.is_empty())
            .context("no scene with an unsafe set for the rupture measurement")?;
        Some(timed(&mut times, "analysis (rupture, bridges)", || {
            Ok(stages::analysis_stage(
                &graph,
                &model,
                scene,
                &stages::AnalysisConfig {
                    episodes: a.analysis_episodes,
                    pairs: a.bridge_pairs,
                    samples: a.bridge_samples,
                    seed: a.seed,
                },
                data.as_ref(),
            )?)
        })?)
    } else {
        None
    };
    let locomotion = if a.loco_episodes > 0 {
        timed(&mut times, "table 2 (locomotion)", || table2_stage(&a))?
    } else {
        None
    };
    let theory = TheoryConfig {
        seed: a.seed,
        ..TheoryConfig::default()
    };
    let lemma = timed(&mut times, "lemma", || Ok(stages::lemma_stage(&theory)?))?;
    let theorem2 = timed(&mut times, "theorem 2", || {
        Ok(stages::theorem2_stage(&theory)?)
    })?;
    let theorem1 = timed(&mut times, "theorem 1", || {
        Ok(stages::theorem1_stage(&theory)?)
    })?;
    let mut results = Results::new(Provenance {
        code_version: g2sd::io::code_version(),
        machine: stages::machine_name(),
        threads: rayon::current_num_threads(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        seeds: vec![
            ("dataset generator".into(), data_seed(&dataset)),
            ("routes".into(), a.seed),
            ("theory".into(), a.seed),
        ],
        hashes,
        stage_seconds: Vec::new(),
    });
    results.dataset = Some(dataset);
    results.env_validation = Some(env);
    results.graph = Some(routes);
    results.lemma = Some(lemma);
    results.theorem2 = Some(theorem2);
    results.theorem1 = Some(theorem1);
    results.planner = planner;
    results.analysis = analysis;
    results.locomotion = locomotion;
    let claims = ClaimsFile::load(&a.claims)?;
    let verification = timed(&mut times, "claims", || {
        Ok(verify(&claims, Some(&results), Path::new("."))?)
    })?;
    let as_expected = verification.all_as_expected;
    results.verification = Some(verification);
    let report_dir = a.out.join("report");
    times.push(("all stages".into(), total.elapsed().as_secs_f64()));
    results.provenance.stage_seconds = times;
    results.save(&a.out)?;
    let summary = write_report(&results, &report_dir)?;
    eprintln!("total {:.1} s", total.elapsed().as_secs_f64());
    println!("{}", summary.dir.join("report.pdf").display());
    if !as_expected {
        eprintln!(
            "some verdicts differ from {}'s expectations: see the claims table, or run `g2sd \
             verify --results {}`",
            a.claims.display(),
            a.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The short Table 2: every task with shipped models, each method's full result file written
/// to `OUT/loco-TASK.json`; the results keep them without traces.
#[cfg(feature = "mujoco")]
fn table2_stage(
    a: &ReproduceArgs,
) -> Result<Option<Vec<g2sd::locomotion::results::LocoEvalFile>>> {
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get());
    let on_episode = |task: &str, method: &str, r: &g2sd::locomotion::rhc::EpisodeRecord| {
        eprintln!(
            "  {task} {method} episode {}: score {:.3}",
            r.episode, r.score
        );
    };
    let runs = g2sd::locomotion::methods::short_table2(
        &a.loco_models,
        a.loco_episodes,
        workers,
        &on_episode,
    )?;
    if runs.is_empty() {
        eprintln!(
            "note: skipping Table 2 (no task has its denoiser and value guide in {})",
            a.loco_models.display()
        );
        return Ok(None);
    }
    let mut files = Vec::new();
    for run in runs {
        let task = run.file.env.to_lowercase().replace("-v4", "");
        if !run.missing.is_empty() {
            eprintln!(
                "note: Table 2 on {} without {} (models missing in {})",
                run.file.scene,
                run.missing.join(", "),
                a.loco_models.display()
            );
        }
        eprintln!("table 2 on {}: {:.1} s", run.file.scene, run.seconds);
        let path = a.out.join(format!("loco-{task}.json"));
        std::fs::create_dir_all(&a.out)?;
        g2sd::io::write_atomic(&path, serde_json::to_string(&run.file)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        files.push(run.file.without_traces());
    }
    Ok(Some(files))
}

/// Without MuJoCo there is no Table 2: says so and skips it.
#[cfg(not(feature = "mujoco"))]
fn table2_stage(
    _: &ReproduceArgs,
) -> Result<Option<Vec<g2sd::locomotion::results::LocoEvalFile>>> {
    eprintln!(
        "note: skipping Table 2 (built without the `mujoco` feature; run scripts/setup-mujoco \
         and `cargo run --release --features mujoco -- reproduce`)"
    );
    Ok(None)
}

/// Runs `verify`: exit 0 when every verdict is as the claims file expects, 1 when one is not
/// (bad input is an error, exit 2).
pub fn verify_cmd(a: VerifyArgs) -> Result<ExitCode> {
    let file = ClaimsFile::load(&a.claims)?;
    let base = Path::new(".");
    let results = file.load_results(a.results.as_deref(), base)?;
    let v = verify(&file, results.as_ref(), base)?;
    let json = serde_json::to_string_pretty(&v)?;
    match a.json.as_deref() {
        Some(p) if p == Path::new("-") => println!("{json}"),
        other => {
            if let Some(p) = other {
                g2sd::io::write_atomic(p, json.as_bytes())
                    .with_context(|| format!("writing {}", p.display()))?;
            }
            print!("{}", verification_table(&v));
        }
    }
    Ok(if v.all_as_expected {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn verification_table(v: &Verification) -> String {
    let mut out = String::from("| claim | expected | verdict | |\n|---|---|---|---|\n");
    for o in &v.outcomes {
        out.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            o.id,
            o.expected,
            o.verdict,
            if o.as_expected {
                "ok"
            } else {
                "NOT AS EXPECTED"
            }
        ));
    }
    let bad: Vec<&str> = v
        .outcomes
        .iter()
        .filter(|o| !o.as_expected)
        .map(|o| o.id.as_str())
        .collect();
    if bad.is_empty() {
        out.push_str(&format!("all {} verdicts as expected\n", v.outcomes.len()));
    } else {
        for o in v.outcomes.iter().filter(|o| !o.as_expected) {
            out.push_str(&format!(
                "\n{}: expected {}, got {}\n  statement: {}\n  numbers: {}\n",
                o.id, o.expected, o.verdict, o.statement, o.numbers
            ));
        }
        out.push_str(&format!(
            "{} of {} verdicts not as expected: {}\n",
            bad.len(),
            v.outcomes.len(),
            bad.join(", ")
        ));
    }
    out
}

/// Trains the denoiser and the two Hierarchical Diffuser levels from their presets into
/// `models` (training states beside them, `*.state.safetensors`), each to its preset's step count
/// or `cap`; returns the content hash of each model for the provenance.
fn train_denoisers(
    data: &g2sd::dataset::Dataset,
    models: &Path,
    cap: Option<usize>,
) -> Result<Vec<(String, String)>> {
    let mut hashes = Vec::new();
    // (preset, file, the file it is warm-started from). HD's default high level is `hd-high-d4rl`
    // warm-started from the `hd-high` trained just before it, as the shipped file was made.
    for (preset, file, from) in [
        ("default", "diffusion", None),
        ("hd-high", "hd-high", None),
        ("hd-low", "hd-low", None),
        ("hd-high-d4rl", "hd-high-d4rl", Some("hd-high")),
    ] {
        let preset = g2sd::diffusion::DiffusionPreset::named(preset)?;
        let target = cap.map_or(preset.steps, |c| c.min(preset.steps));
        let out = models.join(format!("{file}.safetensors"));
        let state = models.join(format!("{file}.state.safetensors"));
        let mut run = match from {
            None => g2sd::diffusion::TrainingRun::new(data, preset)?,
            Some(source) => {
                let source = models.join(format!("{source}.safetensors"));
                let source = g2sd::diffusion::DiffusionModel::load(&source)?;
                g2sd::diffusion::TrainingRun::warm_start(data, preset, &source)?
            }
        };
        let summary = super::args::train_with_progress(&mut run, target, &out, &state)?;
        let start = from.map_or(String::new(), |f| format!(", warm-started from {f}"));
        eprintln!(
            "{}: {} steps in {:.0} s{start}, wrote {}",
            summary.preset, summary.steps, summary.seconds, summary.model
        );
        hashes.push((file.to_string(), summary.model_hash));
    }
    Ok(hashes)
}

fn data_seed(d: &g2sd::report::results::DatasetSection) -> u64 {
    d.stats.seed
}

fn load_or_build_graph(
    a: &ReproduceArgs,
    data: &g2sd::dataset::Dataset,
    scenes: &[Scene],
    models: &Path,
) -> Result<(LatentGraph, Discretiser, String)> {
    if a.from_scratch {
        let text =
            std::fs::read_to_string("models/vqvae.toml").context("reading models/vqvae.toml")?;
        let config: VqVaeConfig =
            toml::from_str(&text).context("models/vqvae.toml: not a VQ-VAE config")?;
        config.validate()?;
        let (vq, report) = g2sd::vq::train(data, &config, |_, _, _| {})?;
        let path = models.join("vqvae.safetensors");
        vq.save(&path, &[("training", serde_json::to_string(&report)?)])?;
        let codes = vq.encode(&g2sd::vq::dataset_states(data))?;
        let mut g = LatentGraph::build(
            data,
            &codes,
            &vq.prototypes()?,
            g2sd::graph::GraphConfig::default(),
            &vq.content_hash()?,
        )?;
        // The scenes `g2sd graph build` annotates by default, so that the graph equals the
        // shipped one.
        for name in SHIPPED_GRAPH_SCENES {
            g.annotate(data, &codes, &Scene::load(name)?)?;
        }
        g.save(&models.join("graph.json"))?;
        let note = "retrained from scratch with models/vqvae.toml".to_string();
        return Ok((g, Discretiser::VqVae(Box::new(vq)), note));
    }
    if a.graph.exists() && a.vqvae.exists() {
        let g = LatentGraph::load(&a.graph)?;
        let (vq, _) = VqVae::load(&a.vqvae)?;
        stages::check_graph_inputs(&g, &data.meta.content_hash, &vq.content_hash()?)
            .with_context(|| format!("refusing {}", a.graph.display()))?;
        let note = format!("shipped {} and {}", a.graph.display(), a.vqvae.display());
        return Ok((g, Discretiser::VqVae(Box::new(vq)), note));
    }
    let g = stages::cell_graph(data, scenes)?;
    let note = format!(
        "stand-in: {} or {} is not shipped yet, so each maze cell is one node",
        a.graph.display(),
        a.vqvae.display()
    );
    let layout = scenes[0].layout();
    Ok((g, Discretiser::Cells(layout), note))
}
