//! The `reproduce` pipeline: every stage of the paper's evidence in order (dataset, environment
//! validation, graph, routes and certificates, the denoisers when trained from scratch, the
//! planners, the rupture and bridge analyses, Table 2 where MuJoCo is built in, the theory), the
//! claims verified on the results, then the report. [`crate::report`] only renders; the stages
//! are [`stages`] and, for Table 2, [`crate::locomotion::methods`].
//!
//! Progress goes to a [`Progress`] the caller supplies (the command line's prints and bars).

pub mod stages;

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::diffusion::training::TrainingEvent;
use crate::env::Scene;
use crate::graph::LatentGraph;
use crate::locomotion::records::EpisodeRecord;
use crate::locomotion::results::LocoEvalFile;
use crate::report::results::Provenance;
use crate::report::verify::{ClaimsFile, verify};
use crate::report::{ReportError, Results, write_report};
use crate::vq::{VqVae, VqVaeConfig};
use stages::{Discretiser, TheoryConfig};

/// Errors of the pipeline: the stage's own error, or an input named with its fix.
#[derive(Debug, thiserror::Error)]
pub enum ReproduceError {
    /// A stage, the results or the report.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// A denoiser or a locomotion model.
    #[error(transparent)]
    Diffusion(#[from] crate::diffusion::DiffusionError),
    /// The VQ-VAE.
    #[error(transparent)]
    Vq(#[from] crate::vq::VqError),
    /// The latent graph.
    #[error(transparent)]
    Graph(#[from] crate::graph::GraphError),
    /// The graph and VQ-VAE assembled for the planners.
    #[error(transparent)]
    Method(#[from] crate::planners::MethodError),
    /// A scene.
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
    /// A bad option or input, with its fix.
    #[error("{0}")]
    Input(String),
}

/// Where the pipeline reports what it is doing.
pub trait Progress: Sync {
    /// A stage starts.
    fn stage(&self, _name: &str) {}
    /// A stage ended after `seconds`.
    fn stage_done(&self, _name: &str, _seconds: f64) {}
    /// Something skipped or worth knowing.
    fn note(&self, _text: &str) {}
    /// A denoiser trained from scratch starts (`steps` from `from`) and reports events.
    fn training_started(&self, _preset: &str, _from: usize, _steps: usize) {}
    /// One event of that training run.
    fn training(&self, _event: TrainingEvent) {}
    /// One Table 2 episode finished.
    fn episode(&self, _task: &str, _method: &str, _record: &EpisodeRecord) {}
}

/// The pipeline's settings (the command's options).
#[derive(Debug, Clone)]
pub struct ReproduceConfig {
    /// Random start/goal pairs per scene for the route stage.
    pub episodes: usize,
    /// Regenerate the dataset, retrain the VQ-VAE, rebuild the graph and train the denoisers
    /// into `OUT/models/`, then use those.
    pub from_scratch: bool,
    /// With `from_scratch`: at most this many steps per denoiser.
    pub train_steps: Option<usize>,
    /// Results directory; the report goes to `OUT/report/`.
    pub out: PathBuf,
    /// Dataset file (generated when absent).
    pub dataset: PathBuf,
    /// Shipped graph.
    pub graph: PathBuf,
    /// Shipped VQ-VAE.
    pub vqvae: PathBuf,
    /// Directory of the reference traces.
    pub traces: PathBuf,
    /// Denoiser of the planner stage (skipped when absent).
    pub model: PathBuf,
    /// Episodes per scene of the planner stage.
    pub planner_episodes: usize,
    /// Baselines beside G2SD.
    pub baselines: Vec<String>,
    /// Episodes per guided method of the rupture measurement (0 skips the analysis).
    pub analysis_episodes: usize,
    /// Pairs of consecutive segments of the bridge diagnostics.
    pub bridge_pairs: usize,
    /// Samples of each segment of the bridge diagnostics.
    pub bridge_samples: usize,
    /// Hierarchical Diffuser's high level.
    pub hd_high: PathBuf,
    /// Hierarchical Diffuser's low level.
    pub hd_low: PathBuf,
    /// Seed of the route and theory stages.
    pub seed: u64,
    /// Claims file verified on the results.
    pub claims: PathBuf,
    /// Episodes per method of the short Table 2 (0 skips it).
    pub loco_episodes: usize,
    /// Directory of the shipped locomotion models.
    pub loco_models: PathBuf,
    /// A stored `ablate usage` result for the report's Table 3 section, included when the file
    /// exists (the ablation retrains nine VQ-VAEs, so `reproduce` does not run it).
    pub usage_ablation: Option<PathBuf>,
    /// The command line, for the provenance.
    pub command: String,
    /// Worker threads of the Table 2 stage.
    pub workers: usize,
}

/// What a finished pipeline left.
#[derive(Debug, Clone)]
pub struct ReproduceOutcome {
    /// The report's PDF.
    pub report_pdf: PathBuf,
    /// Whether every verdict is as the claims file expects.
    pub as_expected: bool,
    /// Wall-clock seconds of every stage.
    pub seconds: f64,
}

/// The scenes the shipped graph is annotated for (the default of `g2sd graph build`).
const SHIPPED_GRAPH_SCENES: [&str; 4] = ["paper", "paper-transposed", "safediffuser", "free"];

struct Timer<'a> {
    progress: &'a dyn Progress,
    times: Vec<(String, f64)>,
}

impl Timer<'_> {
    fn run<T>(
        &mut self,
        name: &str,
        f: impl FnOnce() -> Result<T, ReproduceError>,
    ) -> Result<T, ReproduceError> {
        let start = Instant::now();
        self.progress.stage(name);
        let out = f()?;
        let s = start.elapsed().as_secs_f64();
        self.progress.stage_done(name, s);
        self.times.push((name.into(), s));
        Ok(out)
    }
}

/// Runs every stage, verifies the claims, saves `OUT/results.json` and writes the report.
///
/// # Errors
/// The first stage's error, or an input that does not fit (an unknown baseline, a graph of
/// another dataset).
#[allow(clippy::too_many_lines)] // one pipeline, read top to bottom
pub fn reproduce(
    c: &ReproduceConfig,
    progress: &dyn Progress,
) -> Result<ReproduceOutcome, ReproduceError> {
    let total = Instant::now();
    let mut timer = Timer {
        progress,
        times: Vec::new(),
    };
    let mut hashes = Vec::new();
    let models = c.out.join("models");
    let dataset_path = if c.from_scratch {
        models.join("maze2d-large.safetensors")
    } else {
        c.dataset.clone()
    };
    let (data, dataset) = timer.run("dataset", || {
        Ok(stages::dataset_stage(&dataset_path, c.from_scratch)?)
    })?;
    hashes.push(("dataset".to_string(), data.meta.content_hash.clone()));
    let env = timer.run("environment validation", || {
        Ok(stages::env_stage(&c.traces)?)
    })?;
    let scenes = vec![Scene::load("paper")?, Scene::load("paper-transposed")?];
    let (graph, discretiser, note) =
        timer.run("graph", || load_or_build_graph(c, &data, &scenes, &models))?;
    hashes.push(("graph".into(), graph.content_hash.clone()));
    hashes.push(("discretiser".into(), graph.encoder_hash.clone()));
    let routes = timer.run("routes and certificates", || {
        Ok(stages::routes_stage(
            &graph,
            &discretiser,
            &note,
            &scenes,
            c.episodes,
            c.seed,
        )?)
    })?;
    let (model, hd_high, hd_low) = if c.from_scratch {
        let trained = timer.run("denoisers (from scratch)", || {
            train_denoisers(&data, &models, c.train_steps, progress)
        })?;
        hashes.extend(trained);
        (
            models.join("diffusion.safetensors"),
            models.join("hd-high-d4rl.safetensors"),
            models.join("hd-low.safetensors"),
        )
    } else {
        (c.model.clone(), c.hd_high.clone(), c.hd_low.clone())
    };
    // The dataset stays loaded only if the analysis stage (its proxy's training windows) needs it.
    let data = (c.analysis_episodes > 0).then_some(data);
    let vqvae = if c.from_scratch {
        models.join("vqvae.safetensors")
    } else {
        c.vqvae.clone()
    };
    let baselines = baseline_set(&c.baselines, &hd_high, &hd_low, progress)?;
    let planner = if model.is_file() && discretiser.name() == "vqvae" {
        Some(timer.run("planner (G2SD and baseline episodes)", || {
            Ok(stages::planner_stage(
                &graph,
                &vqvae,
                &model,
                &scenes,
                c.planner_episodes,
                c.seed,
                &baselines,
            )?)
        })?)
    } else {
        progress.note(&format!(
            "skipping the planner stage ({} missing or no VQ-VAE graph)",
            model.display()
        ));
        None
    };
    let analysis = if model.is_file() && c.analysis_episodes > 0 && discretiser.name() == "vqvae" {
        let scene = scenes
            .iter()
            .find(|s| !s.unsafe_sets.is_empty())
            .ok_or_else(|| {
                ReproduceError::Input(
                    "no scene with an unsafe set for the rupture measurement".into(),
                )
            })?;
        Some(timer.run("analysis (rupture, bridges)", || {
            Ok(stages::analysis_stage(
                &graph,
                &model,
                scene,
                &stages::AnalysisConfig {
                    episodes: c.analysis_episodes,
                    pairs: c.bridge_pairs,
                    samples: c.bridge_samples,
                    seed: c.seed,
                },
                data.as_ref(),
            )?)
        })?)
    } else {
        None
    };
    let locomotion = if c.loco_episodes > 0 {
        timer.run("table 2 (locomotion)", || table2_stage(c, progress))?
    } else {
        None
    };
    let theory = TheoryConfig {
        seed: c.seed,
        ..TheoryConfig::default()
    };
    let lemma = timer.run("lemma", || Ok(stages::lemma_stage(&theory)?))?;
    let theorem2 = timer.run("theorem 2", || Ok(stages::theorem2_stage(&theory)?))?;
    let theorem1 = timer.run("theorem 1", || Ok(stages::theorem1_stage(&theory)?))?;
    let mut results = Results::new(Provenance {
        code_version: crate::io::code_version(),
        machine: stages::machine_name(),
        threads: rayon::current_num_threads(),
        command: c.command.clone(),
        seeds: vec![
            ("dataset generator".into(), dataset.stats.seed),
            ("routes".into(), c.seed),
            ("theory".into(), c.seed),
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
    results.usage_ablation = match c.usage_ablation.as_deref().filter(|p| p.is_file()) {
        Some(path) => {
            progress.note(&format!(
                "Table 3 from the stored ablation {}",
                path.display()
            ));
            Some(crate::ablation::UsageAblation::load(path).map_err(ReproduceError::Input)?)
        }
        None => None,
    };
    let claims = ClaimsFile::load(&c.claims)?;
    let verification = timer.run("claims", || {
        Ok(verify(&claims, Some(&results), Path::new("."))?)
    })?;
    let as_expected = verification.all_as_expected;
    results.verification = Some(verification);
    let seconds = total.elapsed().as_secs_f64();
    timer.times.push(("all stages".into(), seconds));
    results.provenance.stage_seconds = timer.times;
    results.save(&c.out)?;
    let summary = write_report(&results, &c.out.join("report"))?;
    Ok(ReproduceOutcome {
        report_pdf: summary.dir.join("report.pdf"),
        as_expected,
        seconds: total.elapsed().as_secs_f64(),
    })
}

/// The baselines of the planner stage by name; HD only where both its models exist.
fn baseline_set(
    names: &[String],
    hd_high: &Path,
    hd_low: &Path,
    progress: &dyn Progress,
) -> Result<stages::BaselineSet, ReproduceError> {
    let mut baselines = stages::BaselineSet::default();
    for name in names
        .iter()
        .map(|m| m.trim())
        .filter(|m| !m.is_empty() && *m != "none")
    {
        if name == "hd" {
            if hd_high.is_file() && hd_low.is_file() {
                baselines.hd = Some((hd_high.to_path_buf(), hd_low.to_path_buf()));
            } else {
                progress.note(&format!(
                    "skipping HD ({} or {} missing)",
                    hd_high.display(),
                    hd_low.display()
                ));
            }
        } else if crate::planners::SafetyMethod::from_name(name).is_some() {
            baselines.diffusers.push(name.to_string());
        } else {
            return Err(ReproduceError::Input(format!(
                "unknown baseline {name:?}; use diffuser, truncated, truncated-all, cg, \
                 safediffuser, safediffuser-qp, safediffuser-res, hd or none"
            )));
        }
    }
    Ok(baselines)
}

/// Trains the denoiser and the two Hierarchical Diffuser levels from their presets into
/// `models` (training states beside them, `*.state.safetensors`), each to its preset's step count
/// or `cap`; returns the content hash of each model for the provenance.
fn train_denoisers(
    data: &crate::dataset::Dataset,
    models: &Path,
    cap: Option<usize>,
    progress: &dyn Progress,
) -> Result<Vec<(String, String)>, ReproduceError> {
    let mut hashes = Vec::new();
    // (preset, file, the file it is warm-started from). HD's default high level is `hd-high-d4rl`
    // warm-started from the `hd-high` trained just before it, as the shipped file was made.
    for (preset, file, from) in [
        ("default", "diffusion", None),
        ("hd-high", "hd-high", None),
        ("hd-low", "hd-low", None),
        ("hd-high-d4rl", "hd-high-d4rl", Some("hd-high")),
    ] {
        let preset = crate::diffusion::DiffusionPreset::named(preset)?;
        let target = cap.map_or(preset.steps, |c| c.min(preset.steps));
        let out = models.join(format!("{file}.safetensors"));
        let state = models.join(format!("{file}.state.safetensors"));
        let mut run = match from {
            None => crate::diffusion::TrainingRun::new(data, preset)?,
            Some(source) => {
                let source = models.join(format!("{source}.safetensors"));
                let source = crate::diffusion::DiffusionModel::load(&source)?;
                crate::diffusion::TrainingRun::warm_start(data, preset, &source)?
            }
        };
        progress.training_started(&run.preset().name, run.steps(), target);
        let summary = run.train_to(target, &out, &state, |e| progress.training(e))?;
        let start = from.map_or(String::new(), |f| format!(", warm-started from {f}"));
        progress.note(&format!(
            "{}: {} steps in {:.0} s{start}, wrote {}",
            summary.preset, summary.steps, summary.seconds, summary.model
        ));
        hashes.push((file.to_string(), summary.model_hash));
    }
    Ok(hashes)
}

fn input(what: impl std::fmt::Display, e: impl std::fmt::Display) -> ReproduceError {
    ReproduceError::Input(format!("{what}: {e}"))
}

fn load_or_build_graph(
    c: &ReproduceConfig,
    data: &crate::dataset::Dataset,
    scenes: &[Scene],
    models: &Path,
) -> Result<(LatentGraph, Discretiser, String), ReproduceError> {
    if c.from_scratch {
        let config = VqVaeConfig::read(Path::new("models/vqvae.toml"))?;
        config.validate()?;
        let (vq, report) = crate::vq::train(data, &config, |_, _, _| {})?;
        let path = models.join("vqvae.safetensors");
        let report = serde_json::to_string(&report).expect("a training report serialises");
        vq.save(&path, &[("training", report)])?;
        // The scenes `g2sd graph build` annotates by default, so that the graph equals the
        // shipped one.
        let scenes = SHIPPED_GRAPH_SCENES
            .iter()
            .map(|name| Scene::load(name))
            .collect::<Result<Vec<_>, _>>()?;
        let mut g =
            crate::planners::build_graph(data, &vq, crate::graph::GraphConfig::default(), &scenes)?;
        g.save(&models.join("graph.json"))?;
        let note = "retrained from scratch with models/vqvae.toml".to_string();
        return Ok((g, Discretiser::VqVae(Box::new(vq)), note));
    }
    if c.graph.exists() && c.vqvae.exists() {
        let g = LatentGraph::load(&c.graph)?;
        let (vq, _) = VqVae::load(&c.vqvae)?;
        stages::check_graph_inputs(&g, &data.meta.content_hash, &vq.content_hash()?)
            .map_err(|e| input(format_args!("refusing {}", c.graph.display()), e))?;
        let note = format!("shipped {} and {}", c.graph.display(), c.vqvae.display());
        return Ok((g, Discretiser::VqVae(Box::new(vq)), note));
    }
    let g = stages::cell_graph(data, scenes)?;
    let note = format!(
        "stand-in: {} or {} is not shipped yet, so each maze cell is one node",
        c.graph.display(),
        c.vqvae.display()
    );
    let layout = scenes[0].layout();
    Ok((g, Discretiser::Cells(layout), note))
}

/// The short Table 2: every task with shipped models, each method's full result file written
/// to `OUT/loco-TASK.json`; the results keep them without traces.
#[cfg(feature = "mujoco")]
fn table2_stage(
    c: &ReproduceConfig,
    progress: &dyn Progress,
) -> Result<Option<Vec<LocoEvalFile>>, ReproduceError> {
    let on_episode = |task: &str, method: &str, r: &EpisodeRecord| {
        progress.episode(task, method, r);
    };
    let runs = crate::locomotion::methods::short_table2(
        &c.loco_models,
        c.loco_episodes,
        c.workers,
        &on_episode,
    )?;
    if runs.is_empty() {
        progress.note(&format!(
            "skipping Table 2 (no task has its denoiser and value guide in {})",
            c.loco_models.display()
        ));
        return Ok(None);
    }
    let mut files = Vec::new();
    for run in runs {
        if !run.missing.is_empty() {
            progress.note(&format!(
                "Table 2 on {} without {} (models missing in {})",
                run.file.scene,
                run.missing.join(", "),
                c.loco_models.display()
            ));
        }
        progress.note(&format!(
            "table 2 on {}: {:.1} s",
            run.file.scene, run.seconds
        ));
        let path = c.out.join(format!("loco-{}.json", run.task));
        let io = |e: std::io::Error| ReportError::Io {
            path: path.display().to_string(),
            source: e,
        };
        std::fs::create_dir_all(&c.out).map_err(io)?;
        let text = serde_json::to_string(&run.file).expect("a result file serialises");
        crate::io::write_atomic(&path, text.as_bytes()).map_err(io)?;
        files.push(run.file.without_traces());
    }
    Ok(Some(files))
}

/// Without MuJoCo there is no Table 2: says so and skips it.
#[cfg(not(feature = "mujoco"))]
fn table2_stage(
    _: &ReproduceConfig,
    progress: &dyn Progress,
) -> Result<Option<Vec<LocoEvalFile>>, ReproduceError> {
    progress.note(
        "skipping Table 2 (built without the `mujoco` feature; run scripts/setup-mujoco and \
         `cargo run --release --features mujoco -- reproduce`)",
    );
    Ok(None)
}
