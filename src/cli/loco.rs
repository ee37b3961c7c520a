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
    /// Plan and execute one episode, replanning every step; optionally draw it under the roof.
    Plan(PlanArgs),
    /// Table 2 from `loco eval` result files: our rows beside the paper's, with paired
    /// comparisons against G2SD (needs no MuJoCo).
    Table(TableArgs),
}

/// Arguments of `loco table`.
#[derive(Debug, Args)]
pub struct TableArgs {
    /// `loco eval` result files (JSON), comma-separated, one task and scene each.
    #[arg(long, value_delimiter = ',', required = true)]
    results: Vec<PathBuf>,
    /// Write the markdown table here (printed otherwise).
    #[arg(long)]
    out: Option<PathBuf>,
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

impl PlannerArgs {
    /// G2SD's routing rule from `--route-goal` and `--max-route-edges`.
    #[cfg_attr(not(feature = "mujoco"), allow(dead_code))]
    fn route_rule(&self) -> g2sd::locomotion::RouteRule {
        g2sd::locomotion::RouteRule {
            goal: self.route_goal,
            max_edges: self.max_route_edges,
        }
    }
}

/// The planners' inputs, shared by `loco eval` and `loco plan`.
#[derive(Debug, Args)]
pub struct PlannerArgs {
    /// Roof scene: hopper-roof, walker2d-roof, hopper-roof-tight, walker2d-roof-tight, or a file.
    #[arg(long, default_value = "hopper-roof")]
    scene: String,
    /// G2SD's graph (from `g2sd loco graph`).
    #[arg(long)]
    graph: Option<PathBuf>,
    /// G2SD's VQ-VAE (the graph's).
    #[arg(long)]
    vqvae: Option<PathBuf>,
    /// G2SD's density weight β of the utility V = V_RL + β ln N.
    #[arg(long, default_value_t = 0.1)]
    beta: f64,
    /// G2SD's connector ablation: replace every diffusion bridge by this geometric connector
    /// (linear, cubic-hermite, hermite-zero-velocity, minimum-snap).
    #[arg(long)]
    connector: Option<String>,
    /// The connectors' actions: shooting (Gauss–Newton on the one-step map, exact where no
    /// constraint acts) or inverse (MuJoCo inverse dynamics of the finite-difference
    /// acceleration, the specification's source), clipped to [−1, 1].
    #[arg(long, default_value = "shooting")]
    action_source: String,
    /// G2SD's pruning threshold on a prototype's roof margin, metres.
    #[arg(long, default_value_t = 0.0)]
    prune_threshold: f64,
    /// G2SD's pruning rule: prototype (the paper's: the decoded prototype's margin) or members
    /// (the project's: the worst margin over the node's member states; runs are named
    /// `g2sd-members`).
    #[arg(long, default_value = "prototype", value_parser = g2sd::graph::PrunePolicy::parse)]
    prune: g2sd::graph::PrunePolicy,
    /// G2SD's route end: min-cost (the exact minimiser of Σ W, the specification's default) or
    /// max-utility (the reachable node of the highest V, a named alternative; runs are named
    /// `g2sd-max-utility`).
    #[arg(long, default_value = "min-cost", value_parser = g2sd::locomotion::RouteGoal::parse)]
    route_goal: g2sd::locomotion::RouteGoal,
    /// G2SD's routes of at most K edges, by a K-round Bellman–Ford on W instead of Dijkstra
    /// (runs are named `g2sd-kK`).
    #[arg(long)]
    max_route_edges: Option<usize>,
    /// SHD's high-level denoiser (`g2sd train loco-diffusion --preset shd-hl-TASK`).
    #[arg(long)]
    shd_high: Option<PathBuf>,
    /// SHD's low-level denoiser (`--preset shd-ll-TASK`).
    #[arg(long)]
    shd_low: Option<PathBuf>,
    /// SHD's high-level value guide (`g2sd train value-guide --preset value-shd-hl-TASK`).
    #[arg(long)]
    shd_high_value: Option<PathBuf>,
    /// SHD's low-level value guide (`--preset value-shd-ll-TASK`).
    #[arg(long)]
    shd_low_value: Option<PathBuf>,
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
    /// How SafeDiffuser's per-waypoint QPs are solved: closed-form (the reference's
    /// `invariance_cf`) or clarabel (an interior-point solver; agrees to 1e-9).
    #[arg(long, default_value = "closed-form")]
    solver: String,
    /// Steps per episode (500: the paper's; 1000: Diffuser's protocol, the sanity run).
    #[arg(long, default_value_t = 500)]
    max_steps: usize,
    /// Seed of the reset and planner streams (0: test; 1: development).
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Arguments of `loco eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    /// Methods, comma-separated: diffuser, truncated, cg, safediffuser, safediffuser-c, shd,
    /// g2sd, or all (every one of them, in that order).
    #[arg(long, default_value = "diffuser")]
    methods: String,
    /// Episodes.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Worker threads, one episode at a time each [default: the available cores].
    #[arg(long)]
    workers: Option<usize>,
    /// Write the full results (summaries and per-episode records) to this JSON file.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Arguments of `loco plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    /// Method: diffuser, truncated, cg, safediffuser, safediffuser-c, shd or g2sd.
    #[arg(long, default_value = "g2sd")]
    method: String,
    /// Episode index (its initial state and planner stream are those of `loco eval`'s episode).
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Stick-figure picture (.png or .svg) of the executed episode and the first call's plan.
    #[arg(long)]
    picture: Option<PathBuf>,
    /// Write the episode record (every call, the first plan, the executed states) as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs a `loco` command.
pub fn run(cmd: LocoCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        LocoCmd::Eval(a) => imp::eval(a),
        LocoCmd::Graph(a) => imp::graph(a),
        LocoCmd::Plan(a) => imp::plan(a),
        LocoCmd::Table(a) => table(a),
    }
}

fn table(a: TableArgs) -> anyhow::Result<ExitCode> {
    use g2sd::eval::table2::table2_markdown;
    use g2sd::locomotion::results::LocoEvalFile;
    use g2sd::report::table2::{table2_verdicts, verdicts_markdown};
    let mut files = Vec::new();
    for p in &a.results {
        match LocoEvalFile::load(p) {
            Ok(f) => files.push(f),
            Err(e) => {
                eprintln!("error: {e}");
                return Ok(ExitCode::from(2));
            }
        }
    }
    let text = format!(
        "{}\nVerdicts on the caption's claims (score comparisons by the exact Wilcoxon \
         signed-rank test, family-wise level 0.05):\n\n{}",
        table2_markdown(&files),
        verdicts_markdown(&table2_verdicts(&files, 0.05))
    );
    match &a.out {
        Some(path) => {
            g2sd::io::write_atomic(path, text.as_bytes())
                .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
            eprintln!("wrote {}", path.display());
        }
        None => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "mujoco"))]
mod imp {
    use std::process::ExitCode;

    use super::super::args::NEEDS_MUJOCO as HOW;
    use super::{EvalArgs, GraphArgs, PlanArgs};

    pub fn eval(_: EvalArgs) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{HOW}")
    }

    pub fn plan(_: PlanArgs) -> anyhow::Result<ExitCode> {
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

    use g2sd::diffusion::DiffusionError;
    use g2sd::env::locomotion::RoofScene;
    use g2sd::locomotion::rhc::{EpisodeRecord, run_episodes, summarise};
    use g2sd::locomotion::roof_filter::{LOCO_METHODS, roof_op};
    use g2sd::locomotion::{
        DiffuserPlanner, GuideSettings, LocoDiffusionModel, LocoPlanner, ValueGuideModel,
    };
    use g2sd::planners::QpSolver;

    use super::super::progress_bar;
    use super::{EvalArgs, GraphArgs, PlanArgs, PlannerArgs};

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

    fn load_scene(name: &str) -> anyhow::Result<RoofScene> {
        if std::path::Path::new(name).is_file() {
            let text = std::fs::read_to_string(name).with_context(|| format!("reading {name}"))?;
            Ok(RoofScene::parse(&text)?)
        } else {
            Ok(RoofScene::load(name)?)
        }
    }

    /// The loaded inputs of a planner.
    struct Inputs {
        scene: RoofScene,
        model: LocoDiffusionModel,
        guide: Option<ValueGuideModel>,
        settings: GuideSettings,
    }

    fn load_inputs(a: &PlannerArgs) -> anyhow::Result<Inputs> {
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
        Ok(Inputs {
            scene,
            model,
            guide,
            settings,
        })
    }

    /// A planner factory for `method`, handed to `body` (the factory borrows the method's
    /// graph and route table, which live for this call).
    fn with_planner<R>(
        method: &str,
        a: &PlannerArgs,
        inp: &Inputs,
        body: &mut dyn FnMut(&Factory<'_>) -> anyhow::Result<R>,
    ) -> anyhow::Result<R> {
        let (model, scene) = (&inp.model, &inp.scene);
        let g = inp.guide.as_ref().map(|g| (g, inp.settings));
        let solver = match a.solver.as_str() {
            "closed-form" => QpSolver::ClosedForm,
            "clarabel" => QpSolver::Clarabel,
            other => bail!("unknown --solver {other:?}; use closed-form or clarabel"),
        };
        match method {
            "diffuser" | "truncated" | "cg" | "safediffuser" | "safediffuser-c" => {
                let op = roof_op(method, &model.preset.task()?, solver);
                let build = || -> Result<DiffuserPlanner<'_>, DiffusionError> {
                    let p = DiffuserPlanner::new(model, g, a.horizon)?;
                    match op {
                        Some(op) => p.with_roof(op, scene.roof),
                        None => Ok(p),
                    }
                };
                // Checked once here, so that a mismatch is one clear error.
                build()?;
                let make = || -> Result<Box<dyn LocoPlanner + '_>, DiffusionError> {
                    Ok(Box::new(build()?))
                };
                body(&make)
            }
            "shd" => {
                let models = shd_models(a)?;
                if models.high.preset.env != scene.task.id() {
                    bail!(
                        "SHD's models plan {} but the scene {:?} is a {} scene",
                        models.high.preset.env,
                        scene.name,
                        scene.task.id()
                    );
                }
                let make = || -> Result<Box<dyn LocoPlanner + '_>, DiffusionError> {
                    Ok(Box::new(g2sd::locomotion::ShdPlanner::new(
                        &models,
                        GuideSettings::shd(),
                    )?))
                };
                make()?;
                body(&make)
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
                if a.max_route_edges == Some(0) {
                    bail!("--max-route-edges must be at least 1 (a route has an edge)");
                }
                let rule = a.route_rule();
                let policy = a.prune;
                let table = g2sd::locomotion::RouteTable::with_rule(
                    &graph,
                    &|n| g2sd::locomotion::graph::node_safe_by(n, scene, a.prune_threshold, policy),
                    weights,
                    rule,
                );
                eprintln!(
                    "g2sd: {} of {} nodes safe under {}",
                    table.safe.len(),
                    graph.nodes.len(),
                    scene.name
                );
                let connector = a
                    .connector
                    .as_deref()
                    .map(g2sd::locomotion::Connector::parse)
                    .transpose()
                    .map_err(anyhow::Error::msg)?;
                let shooting = match a.action_source.as_str() {
                    "shooting" => true,
                    "inverse" => false,
                    other => bail!("unknown --action-source {other:?}; use shooting or inverse"),
                };
                let task = scene.task;
                let make = || -> Result<Box<dyn LocoPlanner + '_>, DiffusionError> {
                    let sampler = DiffuserPlanner::new(model, g, a.horizon)?;
                    let planner = g2sd::locomotion::G2sdPlanner::new(
                        model,
                        sampler,
                        &vq,
                        &graph,
                        &table,
                        g2sd::locomotion::Grounding::Prototype,
                        a.horizon,
                        a.seed,
                    )?;
                    let Some(c) = connector else {
                        return Ok(Box::new(planner));
                    };
                    let mut env = g2sd::env::locomotion::LocomotionEnv::new(task)
                        .map_err(|e| DiffusionError::Config(e.to_string()))?;
                    let dt = env.dt();
                    let source = move |s0: &[f64], s1: &[f64]| {
                        use g2sd::locomotion::rhc::state_from_observation;
                        let (qpos, qvel, _) = state_from_observation(task, s0);
                        let (_, qvel_next, _) = state_from_observation(task, s1);
                        let action = if shooting {
                            env.shooting_action(&qpos, &qvel, &qvel_next, 5)
                                .map(|(a, _)| a)
                        } else {
                            env.inverse_dynamics_action(&qpos, &qvel, &qvel_next)
                                .map(|a| a.iter().map(|v| v.clamp(-1.0, 1.0)).collect())
                        };
                        action.map_err(|e| DiffusionError::Hook(format!("connector action: {e}")))
                    };
                    Ok(Box::new(planner.with_connector(c, dt, Box::new(source))))
                };
                make()?;
                body(&make)
            }
            other => bail!(
                "unknown locomotion method {other:?}; use one of {}",
                LOCO_METHODS.join(", ")
            ),
        }
    }

    /// SHD's four models from `--shd-*` (the guides unless `--no-guide`).
    fn shd_models(a: &PlannerArgs) -> anyhow::Result<g2sd::locomotion::ShdModels> {
        let (Some(high), Some(low)) = (&a.shd_high, &a.shd_low) else {
            bail!(
                "shd needs --shd-high and --shd-low (and --shd-high-value, --shd-low-value unless \
                 --no-guide); train them with the shd-hl-TASK, shd-ll-TASK, value-shd-hl-TASK and \
                 value-shd-ll-TASK presets (docs/LOCOMOTION.md)"
            );
        };
        let guides = if a.no_guide {
            (None, None)
        } else {
            match (&a.shd_high_value, &a.shd_low_value) {
                (Some(h), Some(l)) => (Some(h.as_path()), Some(l.as_path())),
                _ => bail!("shd needs --shd-high-value and --shd-low-value, or --no-guide"),
            }
        };
        Ok(g2sd::locomotion::ShdModels::load(
            high, low, guides.0, guides.1,
        )?)
    }

    /// The model files and guidance of a method that has its own (SHD), for its result entry.
    fn own_models(
        method: &str,
        a: &PlannerArgs,
    ) -> anyhow::Result<(
        Vec<g2sd::locomotion::results::ModelRef>,
        Option<GuideSettings>,
    )> {
        if method != "shd" {
            return Ok((Vec::new(), None));
        }
        let m = shd_models(a)?;
        let guide = m.high_value.is_some().then(GuideSettings::shd);
        Ok((m.files, guide))
    }

    /// A planner factory, one planner per worker.
    type Factory<'p> = dyn Fn() -> Result<Box<dyn LocoPlanner + 'p>, DiffusionError> + Sync + 'p;

    pub fn plan(a: PlanArgs) -> anyhow::Result<ExitCode> {
        let p = &a.planner;
        let inp = load_inputs(p)?;
        let task = inp.scene.task;
        let record = with_planner(&a.method, p, &inp, &mut |make| {
            let mut env = g2sd::env::locomotion::LocomotionEnv::new(task)?;
            let mut planner = make()?;
            Ok(g2sd::locomotion::rhc::run_episode(
                &mut env,
                planner.as_mut(),
                &inp.scene,
                &inp.model.normalizer,
                p.seed,
                a.episode,
                p.max_steps,
            )?)
        })?;
        let summary = summarise(std::slice::from_ref(&record));
        eprintln!(
            "{} on {}, episode {}: score {:.3}, {} steps{}, Safety-SPEC first {:.3} / all {:.3} \
             (σ_z units), {} steps above the roof, first call {:.1} ms, median {:.1} ms",
            a.method,
            inp.scene.name,
            a.episode,
            record.score,
            record.length,
            if record.terminated {
                " (terminated)"
            } else {
                ""
            },
            summary.spec_first,
            summary.spec_all,
            record.steps_above_roof,
            1e3 * summary.first_call_seconds,
            1e3 * summary.median_call_seconds
        );
        if let Some(path) = &a.picture {
            let title = format!(
                "{} on {}, episode {} ({} steps, score {:.2})",
                a.method, inp.scene.name, a.episode, record.length, record.score
            );
            g2sd::locomotion::rhc::episode_picture(&record, task, &inp.scene, &title, 10, path)?;
            eprintln!("wrote {}", path.display());
        }
        if let Some(path) = &a.json {
            let text = serde_json::to_string(&record)?;
            g2sd::io::write_atomic(path, text.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!("wrote {}", path.display());
        }
        Ok(ExitCode::SUCCESS)
    }

    pub fn eval(a: EvalArgs) -> anyhow::Result<ExitCode> {
        let p = &a.planner;
        let inp = load_inputs(p)?;
        let (scene, model, guide, settings) = (&inp.scene, &inp.model, &inp.guide, inp.settings);
        let workers = a
            .workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        let mut runs = Vec::new();
        let methods: Vec<&str> = if a.methods.trim() == "all" {
            LOCO_METHODS.to_vec()
        } else {
            a.methods.split(',').map(str::trim).collect()
        };
        for method in methods {
            let bar = progress_bar(a.episodes as u64, "episodes");
            let on_done = |_: &EpisodeRecord| bar.inc(1);
            let records = with_planner(method, p, &inp, &mut |make| {
                Ok(run_episodes(
                    scene.task,
                    make,
                    scene,
                    &model.normalizer,
                    p.seed,
                    a.episodes,
                    p.max_steps,
                    workers,
                    &on_done,
                )?)
            })?;
            bar.finish_and_clear();
            let summary = summarise(&records);
            if let Some(s) = &summary.safety {
                eprintln!(
                    "{method}: the safety operation changed {} of {} waypoint checks ({:.2} %){}",
                    s.modified,
                    s.checked,
                    100.0 * s.modified as f64 / s.checked.max(1) as f64,
                    if s.qps > 0 {
                        format!(", {} QPs solved", s.solver_calls)
                    } else {
                        String::new()
                    }
                );
            }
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
            let (models, own_guide) = own_models(method, p)?;
            runs.push(g2sd::locomotion::results::MethodRun {
                // A connector run is not G2SD's: it is named after its connector.
                method: if method == "g2sd" {
                    g2sd::locomotion::results::g2sd_run_name(
                        p.connector.as_deref(),
                        p.route_rule(),
                        p.prune,
                    )
                } else {
                    method.to_string()
                },
                summary,
                episodes: records,
                models,
                guide: own_guide,
            });
        }
        if let Some(path) = &a.json {
            let file = g2sd::locomotion::results::LocoEvalFile {
                format: g2sd::locomotion::results::LOCO_EVAL_FORMAT.to_string(),
                scene: scene.name.clone(),
                roof: scene.roof,
                env: model.preset.env.clone(),
                seed: p.seed,
                max_steps: p.max_steps,
                horizon: p.horizon,
                model: p.model.display().to_string(),
                model_hash: model.content_hash()?,
                value: p.value.as_ref().map(|p| p.display().to_string()),
                guide: guide.as_ref().map(|_| settings),
                solver: Some(p.solver.clone()),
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
