//! `g2sd loco ...`: receding-horizon planning on the locomotion tasks (needs the `mujoco`
//! feature).
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};

/// Locomotion planning commands.
#[derive(Debug, Subcommand)]
pub enum LocoCmd {
    /// G2SD's edge-bridge cache: `loco cache build` fills it up front.
    #[command(subcommand)]
    Cache(CacheCmd),
    /// Run planners over episodes of a roof scene and report Table 2's columns.
    Eval(EvalArgs),
    /// Build the locomotion latent graph of a dataset under a VQ-VAE and a value estimate.
    Graph(GraphArgs),
    /// Plan and execute one episode, replanning every step; optionally draw it under the roof.
    Plan(PlanArgs),
    /// Table 2 from `loco eval` result files: our rows beside the paper's, with paired
    /// comparisons against G2SD (needs no MuJoCo); with --ablation, the β or connector table.
    Table(TableArgs),
}

/// `loco cache` commands.
#[derive(Debug, Subcommand)]
pub enum CacheCmd {
    /// Sample G2SD's edge bridges up front (each from its own stream, so a planner given the
    /// file plans the same bits as one that fills them lazily) and write them to a file for
    /// `loco eval --cache` and `loco plan --cache`.
    Build(CacheBuildArgs),
}

/// Arguments of `loco cache build`.
#[derive(Debug, Args)]
pub struct CacheBuildArgs {
    #[command(flatten)]
    planner: PlannerArgs,
    /// Which edges: routes (every edge of the route table under the scene and pruning: all a
    /// planner there can ask for) or all (every edge of the graph: a cache for any scene).
    #[arg(long, default_value = "routes", value_parser = g2sd::locomotion::EdgeSet::parse)]
    edges: g2sd::locomotion::EdgeSet,
    /// Worker threads [default: the available cores].
    #[arg(long)]
    workers: Option<usize>,
    /// Output cache file (safetensors).
    #[arg(long)]
    out: PathBuf,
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
    /// One of the paper's ablations on the tight roofs instead of Table 2: beta (the runs of
    /// `loco eval --methods g2sd --beta B`) or connector (`--connector C`), beside G2SD's own run.
    #[arg(long, value_parser = g2sd::eval::loco_ablations::LocoAblation::parse)]
    ablation: Option<g2sd::eval::loco_ablations::LocoAblation>,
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
    /// G2SD's edge cache (from `g2sd loco cache build` with the same files, seed and guidance);
    /// without it the bridges are filled lazily, with the same bits.
    #[arg(long)]
    cache: Option<PathBuf>,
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
        LocoCmd::Cache(CacheCmd::Build(a)) => imp::cache_build(a),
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
    let files = match LocoEvalFile::load_all(&a.results) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(2));
        }
    };
    let text = match a.ablation {
        Some(kind) => match g2sd::eval::loco_ablations::ablation_markdown(kind, &files) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("error: {e}");
                return Ok(ExitCode::from(2));
            }
        },
        None => format!(
            "{}\nVerdicts on the caption's claims (score comparisons by the exact Wilcoxon \
             signed-rank test, family-wise level 0.05):\n\n{}",
            table2_markdown(&files),
            verdicts_markdown(&table2_verdicts(&files, 0.05))
        ),
    };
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
    use super::{CacheBuildArgs, EvalArgs, GraphArgs, PlanArgs};

    pub fn cache_build(_: CacheBuildArgs) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{HOW}")
    }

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

    use g2sd::locomotion::methods::{self, ActionSource, MethodFiles, MethodInputs, MethodOptions};
    use g2sd::locomotion::rhc::{EpisodeRecord, summarise};
    use g2sd::locomotion::roof_filter::LOCO_METHODS;
    use g2sd::planners::QpSolver;

    use super::super::progress_bar;
    use super::{CacheBuildArgs, EvalArgs, GraphArgs, PlanArgs, PlannerArgs};

    pub fn cache_build(a: CacheBuildArgs) -> anyhow::Result<ExitCode> {
        let (inp, opts) = inputs(&a.planner)?;
        let workers = a
            .workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        let had = inp
            .g2sd
            .as_ref()
            .and_then(|g| g.cache.as_ref())
            .map_or(0, |c| c.bridges.len());
        let bar = progress_bar(0, "edges");
        let started = std::time::Instant::now();
        let on_done = |done: usize, todo: usize| {
            bar.set_length(todo as u64);
            bar.set_position(done as u64);
        };
        let cache = methods::build_edge_cache(&opts, &inp, a.edges, workers, &on_done)?;
        bar.finish_and_clear();
        let hash = cache.save(&a.out)?;
        eprintln!(
            "wrote {}: {} edge bridges of {} rows ({} new) in {:.1} s, content hash {}",
            a.out.display(),
            cache.bridges.len(),
            cache.key.segment,
            cache.bridges.len() - had,
            started.elapsed().as_secs_f64(),
            &hash[..12]
        );
        Ok(ExitCode::SUCCESS)
    }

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

    /// The files and settings of `a`, loaded.
    fn inputs(a: &PlannerArgs) -> anyhow::Result<(MethodInputs, MethodOptions)> {
        let solver = match a.solver.as_str() {
            "closed-form" => QpSolver::ClosedForm,
            "clarabel" => QpSolver::Clarabel,
            other => bail!("unknown --solver {other:?}; use closed-form or clarabel"),
        };
        let opts = MethodOptions {
            horizon: a.horizon,
            solver,
            beta: a.beta,
            connector: a
                .connector
                .as_deref()
                .map(g2sd::locomotion::Connector::parse)
                .transpose()
                .map_err(anyhow::Error::msg)?,
            action_source: ActionSource::parse(&a.action_source).map_err(anyhow::Error::msg)?,
            prune_threshold: a.prune_threshold,
            prune: a.prune,
            route_rule: a.route_rule(),
            seed: a.seed,
            max_steps: a.max_steps,
        };
        if a.value.is_none() && !a.no_guide {
            bail!("pass --value FILE (a value guide) or --no-guide");
        }
        let unless = |p: &Option<std::path::PathBuf>| p.clone().filter(|_| !a.no_guide);
        let files = MethodFiles {
            scene: a.scene.clone(),
            model: a.model.clone(),
            value: unless(&a.value),
            paper_scales: a.paper_scales,
            graph: a.graph.clone(),
            vqvae: a.vqvae.clone(),
            shd_high: a.shd_high.clone(),
            shd_low: a.shd_low.clone(),
            shd_high_value: unless(&a.shd_high_value),
            shd_low_value: unless(&a.shd_low_value),
            edge_cache: a.cache.clone(),
        };
        let inp = MethodInputs::load(files)?;
        if let Some(c) = inp.g2sd.as_ref().and_then(|g| g.cache.as_ref()) {
            let now = g2sd::io::code_version();
            if c.code_version != now {
                eprintln!(
                    "note: the edge cache was written by code version {} (this is {now}); its \
                     bridges equal lazily filled ones only if the sampler's arithmetic is unchanged",
                    c.code_version
                );
            }
        }
        if let Some((safe, all)) = methods::g2sd_safe_nodes(&opts, &inp) {
            eprintln!("g2sd: {safe} of {all} nodes safe under {}", inp.scene.name);
        }
        Ok((inp, opts))
    }

    pub fn plan(a: PlanArgs) -> anyhow::Result<ExitCode> {
        let (inp, opts) = inputs(&a.planner)?;
        let record = methods::one_episode(&a.method, &opts, &inp, a.episode)?;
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
            let task = inp.scene.task;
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
        let (inp, opts) = inputs(&a.planner)?;
        let workers = a
            .workers
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        let methods: Vec<&str> = if a.methods.trim() == "all" {
            LOCO_METHODS.to_vec()
        } else {
            a.methods.split(',').map(str::trim).collect()
        };
        // Every method's planner is built once before any episode runs, so that a missing or
        // mismatched file stops the command before hours of the other methods' episodes.
        for method in &methods {
            methods::with_planner(method, &opts, &inp, &mut |_| Ok(()))?;
        }
        let mut runs = Vec::new();
        for method in methods {
            let bar = progress_bar(a.episodes as u64, "episodes");
            let on_done = |_: &EpisodeRecord| bar.inc(1);
            let run = methods::evaluate(method, &opts, &inp, a.episodes, workers, &on_done)?;
            bar.finish_and_clear();
            eprintln!("{}", run.describe(&inp.scene.name));
            runs.push(run);
        }
        if let Some(path) = &a.json {
            let file = methods::eval_file(&inp, &opts, &a.planner.solver, runs)?;
            let text = serde_json::to_string(&file)?;
            g2sd::io::write_atomic(path, text.as_bytes())
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!("wrote {}", path.display());
        }
        Ok(ExitCode::SUCCESS)
    }
}
