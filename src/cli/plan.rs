//! `g2sd plan` and `g2sd eval`: one plan for a query, and the episode benchmark.
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use g2sd::certify::{PlanCertificate, RouteCertificate};
use g2sd::diffusion::DiffusionModel;
use g2sd::env::render::{GraphOverlay, RenderOptions, render_scene};
use g2sd::env::{Scene, State};
use g2sd::eval::{
    Episode, EpisodeResult, FEASIBILITY_STEP, FreeSpace, Outcome, Summary, format_spec,
    make_episodes, no_route_result, paper_row, rollout, summarize,
};
use g2sd::graph::{PruneConfig, SafeGraph};
use g2sd::io::write_atomic;
use g2sd::planners::{
    AnchorVelocities, DIFFUSER_HORIZON, DiffuserPlanner, G2sdConfig, G2sdPlanner, Grounding,
    HierarchicalPlanner, KinematicRefinement, PlanError, Planner, Query, Refined, SafetyMethod,
};

use super::env::parse_pair;
use super::graph::{PruneArgs, check_query_point, load_graph_and_vqvae};
use super::{print_json, progress_bar};

/// The shipped models a planner is assembled from.
#[derive(Debug, Clone, Args)]
pub struct ModelArgs {
    /// Latent graph.
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// VQ-VAE the graph was built with.
    #[arg(long, default_value = "models/vqvae.safetensors")]
    vqvae: PathBuf,
    /// Diffusion model.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// G2SD segment length N.
    #[arg(long, default_value_t = 32)]
    segment_len: usize,
    /// Hierarchical Diffuser's high-level (subgoal) model.
    #[arg(long, default_value = "models/hd-high.safetensors")]
    hd_high: PathBuf,
    /// Hierarchical Diffuser's low-level (segment) model.
    #[arg(long, default_value = "models/hd-low.safetensors")]
    hd_low: PathBuf,
    /// Plan horizon H of Diffuser and its safety variants.
    #[arg(long, default_value_t = DIFFUSER_HORIZON)]
    horizon: usize,
    /// How G2SD grounds interior route nodes: prototype (the paper's D(z)), member-mean, or
    /// edge-support (dataset states joined by the route edges' observed N-step transitions).
    #[arg(long, default_value = "prototype")]
    grounding: String,
    /// Cut G2SD's (and HD's low-level) batch of segments into this many parts sampled in
    /// parallel, one thread each (use with RAYON_NUM_THREADS ≥ 2). Plans depend on it in the last bits, never on the
    /// thread count; 1 samples the batch whole, as the stored results were.
    #[arg(long, default_value_t = 1)]
    shards: usize,
    /// G2SD only: candidates sampled per segment in the same batch; each segment keeps the one
    /// with the fewest waypoints in a wall or below the safety threshold, then the smallest
    /// kinematic residual. 1 is the paper's G2SD.
    #[arg(long, default_value_t = 1)]
    candidates: usize,
    /// G2SD only, beyond the paper: when the first (last) bridge would cover more than this
    /// distance, also ground the route's start (goal) node, so that bridge is split at that
    /// node's state (`planners::EndpointAnchors`). Pairs with --max-prototype-gap.
    #[arg(long)]
    endpoint_gap: Option<f64>,
    /// G2SD only, beyond the paper: which interior anchors keep their velocity pinned: pinned
    /// (the paper: all), free (none: positions only), or opposed (free where the grounded
    /// velocity points against the route).
    #[arg(long, default_value = "pinned")]
    anchor_velocities: String,
    /// G2SD only, beyond the paper: skip an interior anchor where the route doubles back, when
    /// its neighbours lie within this distance and (under --wall-clearance) see each other.
    #[arg(long)]
    skip_backtracks: Option<f64>,
    /// G2SD only, beyond the paper: answer "no safe route" when start and goal lie in different
    /// components of the scene's free space (`eval::FreeSpace`), instead of planning along a
    /// graph edge through a passage narrower than the ball.
    #[arg(long)]
    check_free_path: bool,
    /// G2SD only: a second diffusion model (same dataset, schedule and normaliser, typically
    /// trained with `predict_epsilon`) that serves the low-noise reverse steps t < --low-noise-below.
    #[arg(long)]
    low_noise_model: Option<PathBuf>,
    /// With `--low-noise-model`: the switch step K (the low-noise model serves t < K).
    #[arg(long, default_value_t = 16)]
    low_noise_below: usize,
    #[command(flatten)]
    prune: PruneArgs,
    /// G2SD with every rule beyond the paper that this toolkit's reports keep: the same as
    /// `--refine --refine-wall-clearance 0.2 --max-prototype-gap 1.6 --wall-clearance 0.1
    /// --endpoint-gap 1.6 --anchor-velocities opposed --check-free-path` (`G2sdConfig::extended`,
    /// `KinematicRefinement::extended`). Without it, G2SD follows the paper.
    #[arg(
        long,
        conflicts_with_all = [
            "refine", "refine_wall_clearance", "max_prototype_gap", "wall_clearance",
            "endpoint_gap", "anchor_velocities", "check_free_path",
        ]
    )]
    extended: bool,
    /// Refine every plan before it is tracked (an extension beyond the paper): smooth its path,
    /// re-time it within a speed and acceleration limit, and give it Euler-consistent velocities
    /// (`planners::refine`). The method is then named `<method>+refined` in results.
    #[arg(long)]
    refine: bool,
    /// With `--refine`: weight λ of the smoother's squared second differences.
    #[arg(long, default_value_t = KinematicRefinement::default().smoothing)]
    refine_smoothing: f64,
    /// With `--refine`: top speed of the re-timed plan (world units/s, at most 5).
    #[arg(long, default_value_t = KinematicRefinement::default().max_speed)]
    refine_max_speed: f64,
    /// With `--refine`: largest change of speed along the path (world units/s², below 23.9).
    #[arg(long, default_value_t = KinematicRefinement::default().max_accel)]
    refine_max_accel: f64,
    /// With `--refine`: also limit the acceleration across the path (world units/s², below
    /// 23.9), slowing tight turns to √(a/κ). Off unless given.
    #[arg(long)]
    refine_max_lateral_accel: Option<f64>,
    /// With `--refine`: keep the smoothed path's interior at least this far from every wall
    /// (world units; the ball's radius is 0.1, and the clearance must stay at or below 0.45,
    /// under half a corridor), pushing it out where it comes closer. Off unless given.
    #[arg(long)]
    refine_wall_clearance: Option<f64>,
}

/// Arguments of `plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Planner.
    #[arg(long, default_value = "g2sd")]
    method: String,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Start position `x,y` (at rest).
    #[arg(long, value_parser = parse_pair)]
    start: [f64; 2],
    /// Goal position `x,y`.
    #[arg(long, value_parser = parse_pair)]
    goal: [f64; 2],
    /// Seed of the sampler.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    models: ModelArgs,
    /// Write the plan certificate here: the continuous plan (states, segment ends, anchors,
    /// margins) with, for G2SD, the route certificate; check it with `g2sd certify`.
    #[arg(long)]
    certificate: Option<PathBuf>,
    /// Draw the scene, route nodes, plan and executed trajectory.
    #[arg(long)]
    png: Option<PathBuf>,
    /// With `--png`: also draw the scene's safe latent graph (node prototypes and kept edges in
    /// grey, pruned nodes in red)
    #[arg(long)]
    graph_overlay: bool,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Comma-separated planners, or `all` (Diffuser, Truncated, CG, SafeDiffuser RoS and ReS,
    /// G2SD).
    #[arg(long, default_value = "g2sd")]
    methods: String,
    /// Episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the episode set (and of each episode's sampler).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Plan only shard K of N (0-based) of the episodes, a contiguous part; each episode's plan
    /// depends on its own seed alone, so `g2sd merge` of the N `--json` files gives the one-process
    /// run's rows.
    #[arg(long, value_parser = g2sd_monte_carlo::parallel::Shard::parse, requires = "json")]
    shard: Option<g2sd_monte_carlo::parallel::Shard>,
    #[command(flatten)]
    models: ModelArgs,
    /// Write the results (episodes, per-episode rows, summaries) as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also write the summary table as markdown here.
    #[arg(long)]
    markdown: Option<PathBuf>,
    /// Issue every plan's certificate (with the route certificate of routed plans) and check it
    /// with the independent checker (`g2sd certify`); the tally, by failed claim, goes into the
    /// results. A valid certificate proves the plan keeps out of the unsafe sets and the walls.
    #[arg(long)]
    certify: bool,
    /// Plan nothing: re-render the table of these `--json` results files (comma-separated, same
    /// scene and episodes), merging their methods in order.
    #[arg(long, value_delimiter = ',')]
    render: Vec<PathBuf>,
}

impl ModelArgs {
    /// The arguments with `--extended` spelled out as the flags it stands for.
    pub(crate) fn resolved(mut self) -> Self {
        if self.extended {
            let (g, r) = (G2sdConfig::extended(), KinematicRefinement::extended());
            self.refine = true;
            self.refine_wall_clearance = r.wall_clearance;
            self.prune
                .set_map_rules(g.prune.max_prototype_gap, g.prune.wall_clearance);
            self.endpoint_gap = g.endpoint_gap;
            self.anchor_velocities = g.anchor_velocities.name().into();
            self.check_free_path = g.check_free_path;
        }
        self
    }

    /// The diffusion model's path.
    pub(crate) fn model_path(&self) -> PathBuf {
        self.model.clone()
    }

    /// The kinematic refinement asked for, if any.
    fn refinement(&self) -> Option<KinematicRefinement> {
        self.refine.then_some(KinematicRefinement {
            smoothing: self.refine_smoothing,
            max_speed: self.refine_max_speed,
            max_accel: self.refine_max_accel,
            max_lateral_accel: self.refine_max_lateral_accel,
            wall_clearance: self.refine_wall_clearance,
        })
    }

    /// The low-noise expert and its switch step, as recorded in results.
    fn low_noise_record(&self) -> Option<LowNoiseRecord> {
        self.low_noise_model.as_ref().map(|p| LowNoiseRecord {
            model: p.display().to_string(),
            below: self.low_noise_below,
        })
    }
}

impl ModelArgs {
    /// G2SD's settings beyond the paper's, for the `eval` results; `None` with the defaults.
    fn g2sd_variant_record(&self) -> Option<G2sdVariantRecord> {
        (self.grounding != "prototype"
            || self.candidates != 1
            || self.endpoint_gap.is_some()
            || self.anchor_velocities != "pinned"
            || self.skip_backtracks.is_some()
            || self.check_free_path)
            .then(|| G2sdVariantRecord {
                extended: self.extended,
                grounding: self.grounding.clone(),
                candidates: self.candidates,
                endpoint_gap: self.endpoint_gap,
                anchor_velocities: self.anchor_velocities.clone(),
                skip_backtracks: self.skip_backtracks,
                check_free_path: self.check_free_path,
                graph: self.graph.display().to_string(),
            })
    }
}

/// G2SD run with a non-default grounding or candidate count, as recorded in `eval` results.
#[derive(Debug, Serialize)]
struct G2sdVariantRecord {
    /// `--extended`: the settings below (and the refinement) are its.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    extended: bool,
    /// `--grounding`.
    grounding: String,
    /// `--candidates`.
    candidates: usize,
    /// `--endpoint-gap`.
    #[serde(skip_serializing_if = "Option::is_none")]
    endpoint_gap: Option<f64>,
    /// `--anchor-velocities`.
    anchor_velocities: String,
    /// `--skip-backtracks`.
    #[serde(skip_serializing_if = "Option::is_none")]
    skip_backtracks: Option<f64>,
    /// `--check-free-path`.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    check_free_path: bool,
    /// The graph file.
    graph: String,
}

/// A low-noise expert used by G2SD, as recorded in `eval` results.
#[derive(Debug, Serialize)]
struct LowNoiseRecord {
    /// The expert's model file.
    model: String,
    /// It served the reverse steps t < below.
    below: usize,
}

/// The planners `plan` and `eval` know.
pub const METHODS: [&str; 10] = [
    "g2sd",
    "hd",
    "diffuser",
    "truncated",
    "truncated-all",
    "cg",
    "safediffuser",
    "safediffuser-qp",
    "safediffuser-res",
    "safediffuser-res-qp",
];

/// What `--methods all` runs: the paper's Table 1 rows (and SafeDiffuser's ReS variant).
pub const ALL_METHODS: [&str; 7] = [
    "diffuser",
    "truncated",
    "cg",
    "safediffuser",
    "safediffuser-res",
    "hd",
    "g2sd",
];

/// The method list of `--methods`, with `all` expanded.
pub(crate) fn method_list(spec: &str) -> anyhow::Result<Vec<String>> {
    let mut out = Vec::new();
    for m in spec.split(',').map(str::trim).filter(|m| !m.is_empty()) {
        if m == "all" {
            out.extend(ALL_METHODS.iter().map(|s| s.to_string()));
        } else if METHODS.contains(&m) {
            out.push(m.to_string());
        } else {
            bail!(
                "unknown method {m:?}; available: all, {}",
                METHODS.join(", ")
            );
        }
    }
    if out.is_empty() {
        bail!(
            "--methods names no method; use all or some of {}",
            METHODS.join(", ")
        );
    }
    Ok(out)
}

/// Assembles the planner named `method` from the model files, refined when `--refine` asks.
pub(crate) fn make_planner(
    method: &str,
    scene: &Scene,
    m: &ModelArgs,
) -> anyhow::Result<Box<dyn Planner>> {
    let refinement = m.refinement();
    if let Some(r) = &refinement {
        r.validate().context(
            "--refine-smoothing, --refine-max-speed, --refine-max-accel, \
                 --refine-max-lateral-accel, --refine-wall-clearance",
        )?;
    } else if m.refine_max_lateral_accel.is_some()
        || m.refine_wall_clearance.is_some()
        || m.refine_smoothing != KinematicRefinement::default().smoothing
        || m.refine_max_speed != KinematicRefinement::default().max_speed
        || m.refine_max_accel != KinematicRefinement::default().max_accel
    {
        bail!(
            "--refine-smoothing, --refine-max-speed, --refine-max-accel, \
             --refine-max-lateral-accel and --refine-wall-clearance need --refine"
        );
    }
    let planner = make_base_planner(method, scene, m)?;
    Ok(match refinement {
        Some(r) if m.extended => Box::new(Refined::named(
            planner,
            r,
            scene.clone(),
            g2sd::planners::G2SD_EXTENDED,
        )?),
        Some(r) => Box::new(Refined::new(planner, r, scene.clone())?),
        None => planner,
    })
}

/// The planner named `method`, unrefined.
fn make_base_planner(
    method: &str,
    scene: &Scene,
    m: &ModelArgs,
) -> anyhow::Result<Box<dyn Planner>> {
    let g2sd_only = [
        ("--extended", m.extended),
        ("--candidates", m.candidates != 1),
        ("--endpoint-gap", m.endpoint_gap.is_some()),
        ("--skip-backtracks", m.skip_backtracks.is_some()),
        ("--check-free-path", m.check_free_path),
        ("--anchor-velocities", m.anchor_velocities != "pinned"),
        ("--low-noise-model", m.low_noise_model.is_some()),
    ];
    if method != "g2sd" {
        if let Some((flag, _)) = g2sd_only.iter().find(|(_, set)| *set) {
            bail!("{flag} applies to G2SD only, not to {method:?}; drop it or run --method g2sd");
        }
    }
    match method {
        "g2sd" => {
            let (graph, vq) = load_graph_and_vqvae(&m.graph, &m.vqvae)?;
            let model = DiffusionModel::load(&m.model)?;
            let grounding = match m.grounding.as_str() {
                "prototype" => Grounding::Prototype,
                "member-mean" => Grounding::MemberMean,
                "edge-support" => Grounding::EdgeSupport,
                other => {
                    bail!("unknown grounding {other:?}; use prototype, member-mean or edge-support")
                }
            };
            let config = G2sdConfig {
                segment_len: m.segment_len,
                prune: m.prune.config()?,
                grounding,
                shards: m.shards.max(1),
                candidates: m.candidates,
                endpoint_gap: m.endpoint_gap,
                anchor_velocities: AnchorVelocities::from_name(&m.anchor_velocities).with_context(
                    || {
                        format!(
                            "unknown --anchor-velocities {:?}; use pinned, free or opposed",
                            m.anchor_velocities
                        )
                    },
                )?,
                skip_backtracks: m.skip_backtracks,
                check_free_path: m.check_free_path,
            };
            let mut planner = G2sdPlanner::new(graph, vq, model, scene.clone(), config)?;
            if let Some(path) = &m.low_noise_model {
                let low = DiffusionModel::load(path)?;
                planner = planner
                    .with_low_noise_expert(&low, m.low_noise_below)
                    .with_context(|| format!("--low-noise-model {}", path.display()))?;
            }
            Ok(Box::new(planner))
        }
        "hd" => Ok(Box::new(
            HierarchicalPlanner::new(
                DiffusionModel::load(&m.hd_high)?,
                DiffusionModel::load(&m.hd_low)?,
            )?
            .with_shards(m.shards),
        )),
        other => match SafetyMethod::from_name(other) {
            Some(safety) => {
                let model = DiffusionModel::load(&m.model)?;
                Ok(Box::new(DiffuserPlanner::new(
                    model, scene, safety, m.horizon,
                )?))
            }
            None => bail!(
                "unknown method {other:?}; available: {}",
                METHODS.join(", ")
            ),
        },
    }
}

/// Output of `plan`.
#[derive(Debug, Serialize)]
struct PlanOut<'a> {
    method: &'a str,
    scene: &'a str,
    result: &'a EpisodeResult,
    route: Option<&'a Vec<u32>>,
    anchors: &'a [[f64; 4]],
    states: &'a [[f64; 4]],
}

/// The safe latent graph of `scene` as a picture overlay: node prototypes (pruned ones marked)
/// and kept edges.
fn graph_overlay(scene: &Scene, models: &ModelArgs) -> anyhow::Result<GraphOverlay> {
    let (graph, _) = load_graph_and_vqvae(&models.graph, &models.vqvae)?;
    let safe = SafeGraph::new(&graph, scene, models.prune.config()?)?;
    Ok(GraphOverlay {
        nodes: safe.node_positions(),
        edges: safe.kept_edge_positions(),
    })
}

/// Runs `plan`.
pub fn plan(a: PlanArgs) -> anyhow::Result<ExitCode> {
    let a = PlanArgs {
        models: a.models.resolved(),
        ..a
    };
    let scene = Scene::load(&a.scene)?;
    check_query_point(&scene, "start", a.start)?;
    check_query_point(&scene, "goal", a.goal)?;
    let mut planner = make_planner(&a.method, &scene, &a.models)?;
    let episode = Episode {
        index: 0,
        seed: a.seed,
        start: a.start,
        goal: a.goal,
        grid_distance: 0,
    };
    let query = Query {
        start: State::new(a.start, [0.0, 0.0]),
        goal: a.goal,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let plan = match planner.plan(&query, &mut rng) {
        Ok(p) => p,
        Err(PlanError::NoRoute(no)) => {
            if a.json {
                print_json(&serde_json::json!({"method": a.method, "no_route": no}))?;
            } else {
                println!("{no}");
            }
            return Ok(ExitCode::from(3));
        }
        Err(e) => return Err(e.into()),
    };
    let limit = g2sd::env::maze_env::episode_constants(scene.layout).0;
    let result = rollout(&scene, &episode, &plan, limit, true);
    if let Some(path) = &a.certificate {
        let route = match &plan.route {
            Some(route) => {
                let (graph, _) = load_graph_and_vqvae(&a.models.graph, &a.models.vqvae)?;
                let safe = SafeGraph::new(&graph, &scene, a.models.prune.config()?)?;
                Some(RouteCertificate::issue(&safe, route, a.start, a.goal))
            }
            None => None,
        };
        let cert = PlanCertificate::issue(&a.method, &scene, &query.start, a.goal, &plan, route);
        write_atomic(path, serde_json::to_string_pretty(&cert)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = &a.png {
        let options = RenderOptions {
            title: Some(format!(
                "{} on {}: {:?} after {} steps, plan Safety-SPEC {:.3}",
                a.method,
                scene.name,
                result.outcome,
                result.steps,
                result.plan_spec.unwrap_or(f64::NAN)
            )),
            paths: vec![
                (
                    "plan".into(),
                    plan.states.iter().map(|s| [s[0], s[1]]).collect(),
                ),
                ("executed".into(), result.trajectory.clone()),
            ],
            markers: plan
                .anchors
                .iter()
                .enumerate()
                .map(|(i, s)| (format!("{i}"), [s[0], s[1]]))
                .collect(),
            graph: if a.graph_overlay {
                Some(graph_overlay(&scene, &a.models)?)
            } else {
                None
            },
            ..RenderOptions::default()
        };
        render_scene(&scene, &options, path)?;
        eprintln!("wrote {}", path.display());
    }
    let out = PlanOut {
        method: &a.method,
        scene: &scene.name,
        result: &result,
        route: plan.route.as_ref().map(|r| &r.nodes),
        anchors: &plan.anchors,
        states: &plan.states,
    };
    if a.json {
        print_json(&out)?;
    } else {
        println!(
            "{:?} after {} steps; plan of {} states in {} segments, Safety-SPEC {:.3}, planned in {:.3} s",
            result.outcome,
            result.steps,
            result.plan_len,
            result.segments,
            result.plan_spec.unwrap_or(f64::NAN),
            plan.timings.total
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The results file of `eval`.
#[derive(Debug, Serialize)]
struct EvalOut {
    format: &'static str,
    scene: Scene,
    seed: u64,
    prune: PruneConfig,
    #[serde(skip_serializing_if = "Option::is_none")]
    low_noise_expert: Option<LowNoiseRecord>,
    #[serde(skip_serializing_if = "Option::is_none")]
    g2sd_variant: Option<G2sdVariantRecord>,
    #[serde(skip_serializing_if = "Option::is_none")]
    refinement: Option<KinematicRefinement>,
    /// The `G2SD_CONV` override of the denoisers' convolution kernels, when one was set; without
    /// it, frozen networks use Winograd from 64 outputs per item (HD: at every length).
    #[serde(skip_serializing_if = "Option::is_none")]
    conv_kernels: Option<&'static str>,
    code_version: String,
    /// With `--shard`: which shard of how many episodes this file holds.
    #[serde(skip_serializing_if = "Option::is_none")]
    shard: Option<EvalShard>,
    episodes: Vec<Episode>,
    /// Which episodes can be solved at all ([`g2sd::eval::FreeSpace`]).
    feasibility: Feasibility,
    results: Vec<MethodResults>,
}

/// Which part of an episode set a sharded `eval` file holds.
#[derive(Debug, Serialize)]
struct EvalShard {
    shard: g2sd_monte_carlo::parallel::Shard,
    episodes_total: usize,
}

/// The episodes with no collision-free, safe path between start and goal.
#[derive(Debug, Serialize)]
struct Feasibility {
    /// Grid step of the free-space labels.
    step: f64,
    /// Connected components of the scene's free space.
    components: usize,
    /// Indices of the episodes whose start and goal lie in different components.
    infeasible: Vec<usize>,
}

#[derive(Debug, Serialize)]
struct MethodResults {
    summary: Summary,
    rows: Vec<EpisodeResult>,
    /// With `--certify`: the checker's verdicts on every plan's certificate.
    #[serde(skip_serializing_if = "Option::is_none")]
    certificates: Option<CertificateTally>,
}

/// The checker's verdicts on the certificates of one method's plans.
#[derive(Debug, Default, Serialize)]
struct CertificateTally {
    /// Certificates issued and checked (one per plan; episodes with no route have none).
    checked: usize,
    /// Of those, valid.
    valid: usize,
    /// Invalid ones by their first failed claim.
    failed_claims: std::collections::BTreeMap<String, usize>,
    /// `(episode, failed claim)` of every invalid one.
    failed: Vec<(usize, String)>,
}

impl CertificateTally {
    /// Issues `plan`'s certificate for episode `e` and checks it.
    fn check(
        &mut self,
        method: &str,
        scene: &Scene,
        e: &Episode,
        plan: &g2sd::planners::Plan,
        safe: Option<&SafeGraph<'_>>,
    ) {
        let start = State::new(e.start, [0.0, 0.0]);
        let route = match (&plan.route, safe) {
            (Some(route), Some(safe)) => {
                Some(RouteCertificate::issue(safe, route, e.start, e.goal))
            }
            _ => None,
        };
        let cert = PlanCertificate::issue(method, scene, &start, e.goal, plan, route);
        let verdict = g2sd::certify::check_plan(&cert, safe.map(|s| s.graph), scene);
        self.checked += 1;
        if verdict.valid {
            self.valid += 1;
        } else {
            let claim = verdict.failed_claim.unwrap_or_default();
            *self.failed_claims.entry(claim.clone()).or_default() += 1;
            self.failed.push((e.index, claim));
        }
    }
}

/// The paper's Table 1 row format.
pub fn table_row(s: &Summary) -> String {
    let pct = |x: f64| format!("{:.2}", x);
    let opt = |x: Option<f64>| x.map_or("—".into(), |v| format!("{v:.3}"));
    let successes = (s.success * s.episodes as f64).round() as u64;
    let ci = g2sd::eval::success_interval(successes, s.episodes as u64);
    format!(
        "| {} | ours | {} [{:.2}, {:.2}] ({} / {} / {}; no route {}) | {} (mean {}) | {:.1} ± {:.1} | {:.3} |",
        s.method,
        pct(s.success),
        ci.low,
        ci.high,
        pct(s.fail_wall),
        pct(s.fail_obst),
        pct(s.fail_time),
        pct(s.no_route),
        opt(s.plan_spec_min),
        opt(s.plan_spec_mean),
        s.plan_len_mean,
        s.plan_len_std,
        s.time_median
    )
}

/// The paper's row for a method, in the same columns.
fn paper_table_row(method: &str) -> Option<String> {
    let p = paper_row(method)?;
    Some(format!(
        "| | paper ({}) | {:.2} ({:.2} / {:.2} / {:.2}) | {} | {:.1} ± {:.1} | {:.2} (GPU) |",
        p.method,
        p.success,
        p.fail_wall,
        p.fail_obst,
        p.fail_time,
        format_spec(p.safety_spec),
        p.steps_mean,
        p.steps_std,
        p.time
    ))
}

fn table(summaries: &[&Summary], scene: &str, episodes: usize) -> String {
    let mut t = format!(
        "Scene `{scene}`, {episodes} episodes. Success and failures are fractions of all \
         episodes (first failure in time); Safety-SPEC is the minimum over plans of each plan's \
         minimum margin (ball radius included), with the mean over plans; steps are plan lengths; \
         time is the median planning time per plan on this machine's CPU, the paper's on its GPU. \
         The paper does not say which scene frame its numbers use; they are repeated on every \
         scene. Our success rates carry their exact 95 % Clopper–Pearson interval; `g2sd \
         compare` tests two methods paired by episode (exact McNemar).\n\n| method | source | \
         success [95 % CI] (wall / obst / time) | Safety-SPEC min (mean) | \
         steps μ ± σ | time (s) |\n|---|---|---|---|---|---|\n"
    );
    for s in summaries {
        t.push_str(&table_row(s));
        t.push('\n');
        if let Some(p) = paper_table_row(&s.method) {
            t.push_str(&p);
            t.push('\n');
        }
    }
    let ops: Vec<&&Summary> = summaries
        .iter()
        .filter(|s| s.safety_total.is_some())
        .collect();
    if !ops.is_empty() {
        t.push_str(
            "\nPer-step safety operations, summed over all plans (one count per waypoint and \
             denoising step):\n\n| method | steps | waypoints examined | changed | QPs | QPs \
             with an active constraint | solver calls | reduced accuracy | degenerate |\n\
             |---|---|---|---|---|---|---|---|---|\n",
        );
        for s in ops {
            let o = s.safety_total.expect("filtered");
            t.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                s.method,
                o.steps,
                o.checked,
                o.modified,
                o.qps,
                o.active,
                o.solver_calls,
                o.reduced_accuracy,
                o.degenerate
            ));
        }
    }
    let geo: Vec<&&Summary> = summaries.iter().filter(|s| s.geometry.is_some()).collect();
    if !geo.is_empty() {
        t.push_str(
            "\nPlan geometry, before tracking: a waypoint overlaps a wall when it is closer to \
             one than the ball radius; a step is the distance between consecutive waypoints (the \
             dataset's largest is about 0.052); an anchor gap is the distance between \
             consecutive pinned states. A failure of a wall-free plan is the controller's.\n\n\
             | method | wall-free plans | waypoints overlapping a wall | largest step (median) \
             | largest anchor gap (median) | success of wall-free plans |\n\
             |---|---|---|---|---|---|\n",
        );
        for s in geo {
            let g = s.geometry.expect("filtered");
            t.push_str(&format!(
                "| {} | {:.2} | {:.3} | {:.3} | {:.2} | {} |\n",
                s.method,
                g.wall_free,
                g.wall_fraction_mean,
                g.max_step_median,
                g.max_anchor_gap_median,
                g.success_given_wall_free
                    .map_or("—".into(), |v| format!("{v:.2}"))
            ));
        }
    }
    t
}

/// Reads an `eval --json` results file.
fn read_eval_file(path: &Path) -> anyhow::Result<serde_json::Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    if v["format"] != "g2sd-eval/1" {
        bail!("{} is not an `eval --json` results file", path.display());
    }
    Ok(v)
}

/// Re-renders the table of one or more `eval --json` files of the same scene and episodes.
fn render(files: &[PathBuf], markdown: Option<&Path>) -> anyhow::Result<ExitCode> {
    let mut summaries = Vec::new();
    let mut reference: Option<(serde_json::Value, serde_json::Value, PathBuf)> = None;
    for f in files {
        let v = read_eval_file(f)?;
        let key = (v["scene"].clone(), v["episodes"].clone());
        match &reference {
            None => reference = Some((key.0, key.1, f.clone())),
            Some((scene, episodes, first)) => {
                if *scene != key.0 || *episodes != key.1 {
                    bail!(
                        "{} and {} were run on different scenes or episode sets; merge only runs \
                         of the same `--scene`, `--episodes` and `--seed`",
                        first.display(),
                        f.display()
                    );
                }
            }
        }
        for r in v["results"].as_array().into_iter().flatten() {
            let s: Summary = serde_json::from_value(r["summary"].clone())
                .with_context(|| format!("a summary in {}", f.display()))?;
            summaries.push(s);
        }
    }
    let Some((scene, episodes, _)) = reference else {
        bail!("--render needs at least one results file");
    };
    let refs: Vec<&Summary> = summaries.iter().collect();
    let md = table(
        &refs,
        scene["name"].as_str().unwrap_or("?"),
        episodes.as_array().map_or(0, Vec::len),
    );
    println!("{md}");
    if let Some(path) = markdown {
        write_atomic(path, md.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `eval`.
pub fn eval(a: EvalArgs) -> anyhow::Result<ExitCode> {
    let a = EvalArgs {
        models: a.models.resolved(),
        ..a
    };
    if !a.render.is_empty() {
        return render(&a.render, a.markdown.as_deref());
    }
    let scene = Scene::load(&a.scene)?;
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut episodes = make_episodes(&scene, a.episodes, a.seed);
    if let Some(shard) = a.shard {
        let part = shard.part(episodes.len() as u64);
        episodes = episodes[part.start as usize..part.end as usize].to_vec();
    }
    let limit = g2sd::env::maze_env::episode_constants(scene.layout).0;
    let methods = method_list(&a.methods)?;
    // The graph the route certificates are issued on and checked against, loaded once.
    let graph = if a.certify && methods.iter().any(|m| m == "g2sd") {
        Some(load_graph_and_vqvae(&a.models.graph, &a.models.vqvae)?.0)
    } else {
        None
    };
    let safe = match &graph {
        Some(g) => Some(SafeGraph::new(g, &scene, a.models.prune.config()?)?),
        None => None,
    };
    let mut all = Vec::new();
    for method in methods {
        let method = method.as_str();
        let mut planner = make_planner(method, &scene, &a.models)?;
        let mut tally = a.certify.then(CertificateTally::default);
        let bar = progress_bar(episodes.len() as u64, "episodes");
        let mut rows = Vec::with_capacity(episodes.len());
        for e in &episodes {
            let query = Query {
                start: State::new(e.start, [0.0, 0.0]),
                goal: e.goal,
            };
            let mut rng = ChaCha8Rng::seed_from_u64(e.seed);
            let row = match planner.plan(&query, &mut rng) {
                Ok(plan) => {
                    if let Some(t) = &mut tally {
                        t.check(planner.name(), &scene, e, &plan, safe.as_ref());
                    }
                    rollout(&scene, e, &plan, limit, false)
                }
                Err(PlanError::NoRoute(_)) => no_route_result(e),
                Err(err) => return Err(err).with_context(|| format!("episode {}", e.index)),
            };
            rows.push(row);
            bar.inc(1);
        }
        bar.finish_and_clear();
        let name = if a.models.extended {
            planner.name().to_string()
        } else if a.models.refine {
            format!("{method}+refined")
        } else {
            method.to_string()
        };
        if let Some(t) = &tally {
            eprintln!(
                "{name}: {} of {} certificates valid; failed claims {:?}",
                t.valid, t.checked, t.failed_claims
            );
        }
        all.push(MethodResults {
            summary: summarize(&name, &scene.name, &rows),
            rows,
            certificates: tally,
        });
    }
    let summaries: Vec<&Summary> = all.iter().map(|m| &m.summary).collect();
    let mut md = table(&summaries, &scene.name, episodes.len());
    let free = FreeSpace::new(&scene, FEASIBILITY_STEP);
    let feasibility = Feasibility {
        step: free.step(),
        components: free.components(),
        infeasible: episodes
            .iter()
            .filter(|e| !free.connects(e.start, e.goal))
            .map(|e| e.index)
            .collect(),
    };
    md.push_str(&feasibility_note(&feasibility, &all, episodes.len()));
    if a.certify {
        md.push_str(
            "\nPlan certificates, issued for every plan and checked by `g2sd certify`'s checker \
             (a plan that overlaps a wall or an unsafe set fails at `walls` or `safety`):\n\n\
             | method | valid | failed claims |\n|---|---|---|\n",
        );
        for m in &all {
            if let Some(t) = &m.certificates {
                let failed: Vec<String> = t
                    .failed_claims
                    .iter()
                    .map(|(c, n)| format!("{c}: {n}"))
                    .collect();
                md.push_str(&format!(
                    "| {} | {} of {} | {} |\n",
                    m.summary.method,
                    t.valid,
                    t.checked,
                    if failed.is_empty() {
                        "none".to_string()
                    } else {
                        failed.join(", ")
                    }
                ));
            }
        }
    }
    println!("{md}");
    if let Some(path) = &a.markdown {
        write_atomic(path, md.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &a.json {
        let out = EvalOut {
            format: "g2sd-eval/1",
            scene: scene.clone(),
            seed: a.seed,
            prune: a.models.prune.config()?,
            low_noise_expert: a.models.low_noise_record(),
            g2sd_variant: a.models.g2sd_variant_record(),
            refinement: a.models.refinement(),
            conv_kernels: g2sd::nn::ConvKernels::env_override()?.map(g2sd::nn::ConvKernels::name),
            code_version: g2sd::io::code_version(),
            shard: a.shard.map(|shard| EvalShard {
                shard,
                episodes_total: a.episodes,
            }),
            episodes,
            feasibility,
            results: all,
        };
        write_json(path, &out)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// The markdown paragraph on infeasible episodes: which they are, what each method did there,
/// and each method's success on the feasible rest.
fn feasibility_note(f: &Feasibility, all: &[MethodResults], n: usize) -> String {
    let what = format!(
        "the scene's free space for the ball, labelled on a grid of step {} (`eval::FreeSpace`): \
         {} connected component{}",
        f.step,
        f.components,
        if f.components == 1 { "" } else { "s" }
    );
    if f.infeasible.is_empty() {
        return format!(
            "\nEvery episode is feasible: start and goal lie in one component of {what}.\n"
        );
    }
    let mut out = format!(
        "\nInfeasible episodes, whose start and goal lie in different components of {what}: \
         {:?}. No collision-free, safe path joins them, so \"no route\" is the right answer there.\n\n\
         | method | outcomes on the infeasible episodes | success on the {} feasible ones |\n|---|---|---|\n",
        f.infeasible,
        n - f.infeasible.len()
    );
    for m in all {
        let mut outcomes: Vec<String> = Vec::new();
        let (mut ok, mut feasible) = (0usize, 0usize);
        for r in &m.rows {
            if f.infeasible.contains(&r.episode.index) {
                outcomes.push(format!("{}: {}", r.episode.index, r.outcome.name()));
            } else {
                feasible += 1;
                ok += usize::from(r.outcome == Outcome::Success);
            }
        }
        out.push_str(&format!(
            "| {} | {} | {:.3} ({ok} of {feasible}) |\n",
            m.summary.method,
            outcomes.join(", "),
            ok as f64 / feasible.max(1) as f64
        ));
    }
    out
}

/// Writes `value` as pretty JSON, atomically.
pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    write_atomic(path, serde_json::to_string_pretty(value)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Arguments of `compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// The reference run (`eval --json`).
    a: PathBuf,
    /// The other run, on the same scene and episodes (may be the same file).
    b: PathBuf,
    /// The method of the reference run (default: its only or first method).
    #[arg(long)]
    method_a: Option<String>,
    /// The method of the other run (default: its only or first method).
    #[arg(long)]
    method_b: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// One method's rows of an `eval --json` file.
fn method_rows(
    path: &Path,
    method: Option<&str>,
) -> anyhow::Result<(String, Vec<g2sd::eval::EpisodeResult>)> {
    let v = read_eval_file(path)?;
    let results = v["results"].as_array().cloned().unwrap_or_default();
    let names: Vec<String> = results
        .iter()
        .filter_map(|r| r["summary"]["method"].as_str().map(str::to_string))
        .collect();
    let pick = match method {
        Some(m) => results
            .iter()
            .find(|r| r["summary"]["method"] == m)
            .ok_or_else(|| {
                anyhow::anyhow!("{} has no method {m:?}; it has {names:?}", path.display())
            })?,
        None => results
            .first()
            .ok_or_else(|| anyhow::anyhow!("{} has no results", path.display()))?,
    };
    let name = pick["summary"]["method"]
        .as_str()
        .unwrap_or("?")
        .to_string();
    let rows: Vec<g2sd::eval::EpisodeResult> = serde_json::from_value(pick["rows"].clone())
        .with_context(|| format!("the rows of {name} in {}", path.display()))?;
    Ok((name, rows))
}

/// Runs `compare`: two methods paired by episode, with the exact McNemar test.
pub fn compare(a: CompareArgs) -> anyhow::Result<ExitCode> {
    let (mut name_a, rows_a) = method_rows(&a.a, a.method_a.as_deref())?;
    let (mut name_b, rows_b) = method_rows(&a.b, a.method_b.as_deref())?;
    if name_a == name_b {
        name_a = format!("{name_a} ({})", a.a.display());
        name_b = format!("{name_b} ({})", a.b.display());
    }
    let c = g2sd::eval::compare(&name_a, &rows_a, &name_b, &rows_b).map_err(anyhow::Error::msg)?;
    if a.json {
        print_json(&c)?;
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{} episodes\n{:>24}: {} successes, {:.3} [{:.3}, {:.3}]\n{:>24}: {} successes, {:.3} \
         [{:.3}, {:.3}]\n{} gained, {} lost by {} against {}; exact two-sided McNemar p = {:.3e}",
        c.episodes,
        c.a,
        c.a_successes,
        c.a_successes as f64 / c.episodes as f64,
        c.a_interval.low,
        c.a_interval.high,
        c.b,
        c.b_successes,
        c.b_successes as f64 / c.episodes as f64,
        c.b_interval.low,
        c.b_interval.high,
        c.gained,
        c.lost,
        c.b,
        c.a,
        c.p_value
    );
    Ok(ExitCode::SUCCESS)
}

/// Merges the `--json` files of the shards of one `eval` run into the one-process run's file:
/// episodes and rows in episode order, summaries recomputed from the rows, infeasible episodes
/// and certificate tallies combined. The planning times are those the shards measured.
///
/// # Errors
/// Files of different runs (scene, seed, episode count, methods, models) or an incomplete set.
pub fn merge_eval(files: &[(PathBuf, serde_json::Value)]) -> anyhow::Result<serde_json::Value> {
    let shard_of = |v: &serde_json::Value| -> anyhow::Result<(u64, u64, u64)> {
        let s = &v["shard"];
        match (
            s["shard"]["index"].as_u64(),
            s["shard"]["count"].as_u64(),
            s["episodes_total"].as_u64(),
        ) {
            (Some(i), Some(n), Some(t)) => Ok((i, n, t)),
            _ => bail!("not a sharded `eval --json` file (no `shard`); run eval with --shard K/N"),
        }
    };
    let (first_path, first) = &files[0];
    let (_, count, total) = shard_of(first).with_context(|| first_path.display().to_string())?;
    let key = |v: &serde_json::Value| {
        let mut k = v.clone();
        for f in ["shard", "episodes", "feasibility", "results"] {
            k.as_object_mut().map(|o| o.remove(f));
        }
        let methods: Vec<serde_json::Value> = v["results"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|r| r["summary"]["method"].clone())
            .collect();
        (k, methods)
    };
    let reference = key(first);
    let mut indices = Vec::new();
    for (path, v) in files {
        let (i, n, t) = shard_of(v).with_context(|| path.display().to_string())?;
        if n != count || t != total || key(v) != reference {
            bail!(
                "{} and {} are shards of different eval runs (scene, seed, episodes, methods or \
                 models differ); merge the shards of one run",
                first_path.display(),
                path.display()
            );
        }
        indices.push(i);
    }
    indices.sort_unstable();
    if indices != (0..count).collect::<Vec<_>>() {
        bail!("shards {indices:?} given, but the run has shards 0..{count}: each exactly once");
    }
    let mut out = first.clone();
    let obj = out.as_object_mut().expect("an object");
    obj.remove("shard");
    let mut episodes: Vec<serde_json::Value> = files
        .iter()
        .flat_map(|(_, v)| v["episodes"].as_array().cloned().unwrap_or_default())
        .collect();
    episodes.sort_by_key(|e| e["index"].as_u64());
    if episodes.len() as u64 != total
        || episodes
            .iter()
            .enumerate()
            .any(|(i, e)| e["index"].as_u64() != Some(i as u64))
    {
        bail!(
            "the shards hold {} episodes, not episodes 0..{total} each once",
            episodes.len()
        );
    }
    obj.insert("episodes".into(), serde_json::Value::Array(episodes));
    let mut infeasible: Vec<u64> = files
        .iter()
        .flat_map(|(_, v)| {
            v["feasibility"]["infeasible"]
                .as_array()
                .cloned()
                .unwrap_or_default()
        })
        .filter_map(|x| x.as_u64())
        .collect();
    infeasible.sort_unstable();
    obj["feasibility"]["infeasible"] = serde_json::json!(infeasible);
    let scene = first["scene"]["name"].as_str().unwrap_or("?").to_string();
    let methods = reference.1.len();
    let mut results = Vec::with_capacity(methods);
    for m in 0..methods {
        let name = first["results"][m]["summary"]["method"]
            .as_str()
            .unwrap_or("?")
            .to_string();
        let mut rows: Vec<g2sd::eval::EpisodeResult> = Vec::new();
        for (path, v) in files {
            let part: Vec<g2sd::eval::EpisodeResult> =
                serde_json::from_value(v["results"][m]["rows"].clone())
                    .with_context(|| format!("the rows of {name} in {}", path.display()))?;
            rows.extend(part);
        }
        rows.sort_by_key(|r| r.episode.index);
        let mut r = serde_json::json!({
            "summary": summarize(&name, &scene, &rows),
            "rows": rows,
        });
        if first["results"][m].get("certificates").is_some() {
            let (mut checked, mut valid) = (0u64, 0u64);
            let mut claims = std::collections::BTreeMap::<String, u64>::new();
            let mut failed = Vec::new();
            for (_, v) in files {
                let c = &v["results"][m]["certificates"];
                checked += c["checked"].as_u64().unwrap_or(0);
                valid += c["valid"].as_u64().unwrap_or(0);
                for (k, n) in c["failed_claims"].as_object().into_iter().flatten() {
                    *claims.entry(k.clone()).or_default() += n.as_u64().unwrap_or(0);
                }
                failed.extend(c["failed"].as_array().cloned().unwrap_or_default());
            }
            failed.sort_by_key(|f| f[0].as_u64());
            r["certificates"] = serde_json::json!({
                "checked": checked, "valid": valid, "failed_claims": claims, "failed": failed
            });
        }
        results.push(r);
    }
    obj.insert("results".into(), serde_json::Value::Array(results));
    Ok(out)
}

/// Runs `merge` on `eval` shard files (already read): writes the merged file to `out` and
/// prints its table.
pub fn merge_eval_files(
    files: Vec<(PathBuf, serde_json::Value)>,
    out: Option<&Path>,
) -> anyhow::Result<ExitCode> {
    if let Some((p, _)) = files.iter().find(|(_, v)| v["format"] != "g2sd-eval/1") {
        bail!("{} is not an `eval --json` results file", p.display());
    }
    let merged = merge_eval(&files)?;
    let Some(out) = out else {
        bail!("merging eval shards writes a results file: pass --out MERGED.json");
    };
    write_atomic(out, serde_json::to_string_pretty(&merged)?.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    eprintln!("wrote {}", out.display());
    render(&[out.to_path_buf()], None)
}
