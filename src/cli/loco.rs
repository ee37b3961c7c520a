//! `g2sd loco ...`: receding-horizon planning on the locomotion tasks (needs the `mujoco`
//! feature).
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};

/// Locomotion planning commands.
#[derive(Debug, Subcommand)]
pub enum LocoCmd {
    /// Run planners over episodes of a roof scene and report Table 2's columns.
    Eval(EvalArgs),
    /// Build the locomotion latent graph of a dataset under a VQ-VAE and a value estimate.
    Graph(GraphArgs),
}

/// Arguments of `loco graph`.
#[derive(Debug, Args)]
pub struct GraphArgs {
    /// Locomotion dataset.
    #[arg(long, default_value = "data/hopper-medium-expert.safetensors")]
    dataset: PathBuf,
    /// Locomotion VQ-VAE (from `g2sd train loco-vqvae`).
    #[arg(long)]
    vqvae: PathBuf,
    /// The dataset's `V_RL` file (from `g2sd rl value`).
    #[arg(long)]
    value: PathBuf,
    /// Segment length N of the edges (Hopper 32, Walker2d 20).
    #[arg(long)]
    horizon: usize,
    /// Output graph (JSON).
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `loco eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Roof scene: hopper-roof, walker2d-roof, hopper-roof-tight, walker2d-roof-tight, or a file.
    #[arg(long, default_value = "hopper-roof")]
    scene: String,
    /// Methods, comma-separated: diffuser, g2sd.
    #[arg(long, default_value = "diffuser")]
    methods: String,
    /// G2SD's graph (from `g2sd loco graph`).
    #[arg(long)]
    graph: Option<PathBuf>,
    /// G2SD's VQ-VAE (the graph's).
    #[arg(long)]
    vqvae: Option<PathBuf>,
    /// G2SD's density weight β of the utility V = V_RL + β ln N.
    #[arg(long, default_value_t = 0.1)]
    beta: f64,
    /// G2SD's pruning threshold on a prototype's roof margin, metres.
    #[arg(long, default_value_t = 0.0)]
    prune_threshold: f64,
    /// Locomotion denoiser (from `g2sd train loco-diffusion`).
    #[arg(long)]
    model: PathBuf,
    /// Value guide (from `g2sd train value-guide`); omit with --no-guide.
    #[arg(long)]
    value: Option<PathBuf>,
    /// Sample without value guidance (an ablation).
    #[arg(long)]
    no_guide: bool,
    /// Use the paper table's guidance scales (Hopper 0.1, Walker2d 0.001) instead of
    /// SafeDiffuser's (Hopper 0.001, Walker2d 0.1).
    #[arg(long)]
    paper_scales: bool,
    /// Plan horizon of the Diffuser family.
    #[arg(long, default_value_t = 32)]
    horizon: usize,
    /// Episodes.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Steps per episode (500: the paper's; 1000: Diffuser's protocol, the sanity run).
    #[arg(long, default_value_t = 500)]
    max_steps: usize,
    /// Seed of the reset and planner streams (0: test; 1: development).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads, one episode at a time each [default: the available cores].
    #[arg(long)]
    workers: Option<usize>,
    /// Write the full results (summaries and per-episode records) to this JSON file.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs a `loco` command.
pub fn run(cmd: LocoCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        LocoCmd::Eval(a) => imp::eval(a),
        LocoCmd::Graph(a) => imp::graph(a),
    }
}

#[cfg(not(feature = "mujoco"))]
mod imp {
    use std::process::ExitCode;

    use super::super::args::NEEDS_MUJOCO as HOW;
    use super::{EvalArgs, GraphArgs};

    pub fn eval(_: EvalArgs) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{HOW}")
    }

    pub fn graph(_: GraphArgs) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{HOW}")
    }
}

#[cfg(feature = "mujoco")]
mod imp {
    use std::process::ExitCode;

    use anyhow::{Context, bail};
    use serde::Serialize;

    use g2sd::diffusion::DiffusionError;
    use g2sd::env::locomotion::RoofScene;
    use g2sd::locomotion::rhc::{EpisodeRecord, RunSummary, run_episodes, summarise};
    use g2sd::locomotion::{
        DiffuserPlanner, GuideSettings, LocoDiffusionModel, LocoPlanner, ValueGuideModel,
    };

    use super::super::progress_bar;
    use super::{EvalArgs, GraphArgs};

    pub fn graph(a: GraphArgs) -> anyhow::Result<ExitCode> {
        let data = g2sd::dataset::LocomotionDataset::load(&a.dataset)?;
        let vq = g2sd::locomotion::LocoVqVae::load(&a.vqvae)?;
        let value = g2sd::rl::ValueFunction::load(&a.value)?;
        let bytes = std::fs::read(&a.value).with_context(|| a.value.display().to_string())?;
        let value_hash = g2sd::io::sha256_hex([bytes.as_slice()]);
        let g = g2sd::locomotion::graph::build_graph(&data, &vq, &value, &value_hash, a.horizon)
            .map_err(anyhow::Error::msg)?;
        g.save(&a.out).map_err(anyhow::Error::msg)?;
        eprintln!(
            "wrote {}: {} nodes of {} codes, {} edges (N = {})",
            a.out.display(),
            g.nodes.len(),
            g.codebook_size,
            g.edges.len(),
            g.horizon
        );
        Ok(ExitCode::SUCCESS)
    }

    /// Value of the `format` key of `loco eval` result files.
    const FORMAT: &str = "g2sd-loco-eval/1";

    #[derive(Serialize)]
    struct MethodRun {
        method: String,
        summary: RunSummary,
        episodes: Vec<EpisodeRecord>,
    }

    #[derive(Serialize)]
    struct EvalFile {
        format: &'static str,
        scene: String,
        roof: f64,
        env: String,
        seed: u64,
        max_steps: usize,
        horizon: usize,
        model: String,
        model_hash: String,
        value: Option<String>,
        guide: Option<GuideSettings>,
        sigma_z: f64,
        machine: String,
        code_version: String,
        runs: Vec<MethodRun>,
    }

    fn load_scene(name: &str) -> anyhow::Result<RoofScene> {
        if std::path::Path::new(name).is_file() {
            let text = std::fs::read_to_string(name).with_context(|| format!("reading {name}"))?;
            Ok(RoofScene::parse(&text)?)
        } else {
            Ok(RoofScene::load(name)?)
        }
    }

    pub fn eval(a: EvalArgs) -> anyhow::Result<ExitCode> {
        let scene = load_scene(&a.scene)?;
        let model = LocoDiffusionModel::load(&a.model)?;
        if model.preset.env != scene.task.id() {
            bail!(
                "the scene {:?} is a {} scene but the model plans {}; pass a {} model or a {} scene",
                scene.name,
                scene.task.id(),
                model.preset.env,
                scene.task.id(),
                model.preset.env
            );
        }
        let guide = match (&a.value, a.no_guide) {
            (_, true) => None,
            (Some(p), false) => Some(ValueGuideModel::load(p)?),
            (None, false) => bail!("pass --value FILE (a value guide) or --no-guide"),
        };
        let settings = if a.paper_scales {
            GuideSettings::paper_table(&model.preset.env)?
        } else {
            GuideSettings::safediffuser(&model.preset.env)?
        };
        let workers = a
            .workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        let mut runs = Vec::new();
        for method in a.methods.split(',').map(str::trim) {
            let bar = progress_bar(a.episodes as u64, "episodes");
            let on_done = |_: &EpisodeRecord| bar.inc(1);
            let records = match method {
                "diffuser" => {
                    let g = guide.as_ref().map(|g| (g, settings));
                    // Checked once here, so that a mismatch is one clear error.
                    DiffuserPlanner::new(&model, g, a.horizon)?;
                    let make = || -> Result<Box<dyn LocoPlanner + '_>, DiffusionError> {
                        Ok(Box::new(DiffuserPlanner::new(&model, g, a.horizon)?))
                    };
                    run_episodes(
                        scene.task,
                        &make,
                        &scene,
                        &model.normalizer,
                        a.seed,
                        a.episodes,
                        a.max_steps,
                        workers,
                        &on_done,
                    )?
                }
                "g2sd" => {
                    let (Some(gp), Some(vp)) = (&a.graph, &a.vqvae) else {
                        bail!("g2sd needs --graph and --vqvae");
                    };
                    let vq = g2sd::locomotion::LocoVqVae::load(vp)?;
                    let vq_hash = vq.content_hash()?;
                    let graph = g2sd::locomotion::LocoGraph::load(gp, &vq_hash, &model.preset.env)
                        .map_err(anyhow::Error::msg)?;
                    let weights = g2sd::locomotion::CostWeights {
                        beta: a.beta,
                        ..Default::default()
                    };
                    let table = g2sd::locomotion::RouteTable::new(
                        &graph,
                        &|n| g2sd::locomotion::graph::node_safe(n, &scene, a.prune_threshold),
                        weights,
                    );
                    eprintln!(
                        "g2sd: {} of {} nodes safe under {}",
                        table.safe.len(),
                        graph.nodes.len(),
                        scene.name
                    );
                    let g = guide.as_ref().map(|g| (g, settings));
                    let make = || -> Result<Box<dyn LocoPlanner + '_>, DiffusionError> {
                        let sampler = DiffuserPlanner::new(&model, g, a.horizon)?;
                        Ok(Box::new(g2sd::locomotion::G2sdPlanner::new(
                            &model,
                            sampler,
                            &vq,
                            &graph,
                            &table,
                            g2sd::locomotion::Grounding::Prototype,
                            a.horizon,
                            a.seed,
                        )?))
                    };
                    make()?;
                    run_episodes(
                        scene.task,
                        &make,
                        &scene,
                        &model.normalizer,
                        a.seed,
                        a.episodes,
                        a.max_steps,
                        workers,
                        &on_done,
                    )?
                }
                other => bail!("unknown locomotion method {other:?}; use diffuser or g2sd"),
            };
            bar.finish_and_clear();
            let summary = summarise(&records);
            eprintln!(
                "{method} on {}: score {:.3} ± {:.3} (95 % {:.3}–{:.3}), length {:.0}, \
                 Safety-SPEC first {:.3} / all {:.3} (σ_z units), plans above the roof {:.1} %, \
                 executed violations in {:.0} % of episodes, first call {:.1} ms, median {:.1} ms",
                scene.name,
                summary.score_mean,
                summary.score_std,
                summary.score_interval.0,
                summary.score_interval.1,
                summary.mean_length,
                summary.spec_first,
                summary.spec_all,
                100.0 * summary.calls_above_roof,
                100.0 * summary.episodes_violating,
                1e3 * summary.first_call_seconds,
                1e3 * summary.median_call_seconds
            );
            runs.push(MethodRun {
                method: method.to_string(),
                summary,
                episodes: records,
            });
        }
        if let Some(path) = &a.json {
            let file = EvalFile {
                format: FORMAT,
                scene: scene.name.clone(),
                roof: scene.roof,
                env: model.preset.env.clone(),
                seed: a.seed,
                max_steps: a.max_steps,
                horizon: a.horizon,
                model: a.model.display().to_string(),
                model_hash: model.content_hash()?,
                value: a.value.as_ref().map(|p| p.display().to_string()),
                guide: guide.as_ref().map(|_| settings),
                sigma_z: model.normalizer.obs_std[0],
                machine: g2sd::io::machine_name(),
                code_version: g2sd::io::code_version(),
                runs,
            };
            let text = serde_json::to_string(&file)?;
            g2sd::io::write_atomic(path, text.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!("wrote {}", path.display());
        }
        Ok(ExitCode::SUCCESS)
    }
}
