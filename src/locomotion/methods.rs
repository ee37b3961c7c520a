//! Table 2's methods behind one factory (locomotion specification §§4, 6): the loaded inputs of
//! a locomotion evaluation, the planner of each method, the run's name, one method's run over
//! the episodes, and the result file. `loco eval`, `loco plan` and `reproduce` all go through
//! here. Needs the `mujoco` feature (G2SD's connectors take their actions from the simulator).

use std::path::PathBuf;

use super::graph::{CostWeights, LocoGraph, RouteRule, RouteTable, node_safe_by};
use super::results::{
    G2sdDepartures, LOCO_EVAL_FORMAT, LocoEvalFile, MethodRun, ModelRef, g2sd_run_name,
};
use super::rhc::{EpisodeRecord, run_episodes, state_from_observation, summarise};
use super::roof_filter::{LOCO_METHODS, roof_op};
use super::{
    CacheKey, Connector, DiffuserPlanner, EdgeCache, EdgeSet, G2sdPlanner, Grounding,
    GuideSettings, LocoDiffusionModel, LocoPlanner, LocoVqVae, ShdModels, ShdPlanner,
    ValueGuideModel,
};
use crate::diffusion::DiffusionError;
use crate::env::locomotion::{LocomotionEnv, RoofScene};
use crate::graph::PrunePolicy;
use crate::qp::QpSolver;

/// Where G2SD's connector ablation takes each row's action from (specification §8.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionSource {
    /// Gauss–Newton on the one-step map, exact wherever no constraint acts (the default).
    Shooting,
    /// MuJoCo inverse dynamics of the finite-difference acceleration, clipped to `[−1, 1]` (the
    /// specification's source).
    Inverse,
}

impl ActionSource {
    /// Parses `shooting` or `inverse`.
    ///
    /// # Errors
    /// A message naming the two choices.
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "shooting" => Ok(Self::Shooting),
            "inverse" => Ok(Self::Inverse),
            other => Err(format!(
                "unknown action source {other:?}; use shooting or inverse"
            )),
        }
    }
}

/// The settings of an evaluation that are not files.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MethodOptions {
    /// Plan horizon of the Diffuser family and of G2SD's bridges.
    pub horizon: usize,
    /// How SafeDiffuser's per-waypoint QPs are solved.
    pub solver: QpSolver,
    /// G2SD's density weight β.
    pub beta: f64,
    /// G2SD's connector ablation (every bridge replaced), if any.
    pub connector: Option<Connector>,
    /// The connectors' action source.
    pub action_source: ActionSource,
    /// G2SD's pruning threshold on a node's roof margin, metres.
    pub prune_threshold: f64,
    /// G2SD's pruning rule.
    pub prune: PrunePolicy,
    /// G2SD's routing rule.
    pub route_rule: RouteRule,
    /// Seed of the reset and planner streams (0: test; 1: development).
    pub seed: u64,
    /// Steps per episode.
    pub max_steps: usize,
}

impl MethodOptions {
    /// The specification's defaults: `H = 32`, the closed-form QP, β = 0.1, no connector, the
    /// paper's pruning and routing, seed 0, 500 steps.
    pub fn paper() -> Self {
        Self {
            horizon: 32,
            solver: QpSolver::ClosedForm,
            beta: super::CostWeights::default().beta,
            connector: None,
            action_source: ActionSource::Shooting,
            prune_threshold: 0.0,
            prune: PrunePolicy::Prototype,
            route_rule: RouteRule::default(),
            seed: 0,
            max_steps: super::rhc::PAPER_MAX_STEPS,
        }
    }

    /// The name a run of `method` goes by in result files: a G2SD run under a departure is named
    /// after it ([`g2sd_run_name`]), so ablation rows are never read as G2SD's.
    pub fn run_name(&self, method: &str) -> String {
        if method == "g2sd" {
            g2sd_run_name(G2sdDepartures {
                connector: self.connector.map(Connector::name),
                rule: self.route_rule,
                prune: self.prune,
                beta: self.beta,
                prune_threshold: self.prune_threshold,
            })
        } else {
            method.to_string()
        }
    }
}

/// The files of an evaluation; the methods' own files are optional until a method needs them.
#[derive(Debug, Clone, Default)]
pub struct MethodFiles {
    /// A shipped scene's name or a scene file.
    pub scene: String,
    /// The Diffuser family's denoiser (also G2SD's).
    pub model: PathBuf,
    /// Its value guide (none: unguided).
    pub value: Option<PathBuf>,
    /// Use the paper table's guidance scales instead of SafeDiffuser's.
    pub paper_scales: bool,
    /// G2SD's graph and VQ-VAE.
    pub graph: Option<PathBuf>,
    /// G2SD's VQ-VAE.
    pub vqvae: Option<PathBuf>,
    /// SHD's high-level denoiser.
    pub shd_high: Option<PathBuf>,
    /// SHD's low-level denoiser.
    pub shd_low: Option<PathBuf>,
    /// SHD's high-level value guide (none: unguided, with `shd_low_value` none too).
    pub shd_high_value: Option<PathBuf>,
    /// SHD's low-level value guide.
    pub shd_low_value: Option<PathBuf>,
    /// G2SD's edge cache (`g2sd loco cache build`); none: filled lazily.
    pub edge_cache: Option<PathBuf>,
}

/// G2SD's loaded graph and VQ-VAE.
pub struct G2sdInputs {
    /// The VQ-VAE.
    pub vq: LocoVqVae,
    /// The latent graph built with it.
    pub graph: LocoGraph,
    /// Edge bridges built up front (`g2sd loco cache build`), when a cache file was given.
    pub cache: Option<EdgeCache>,
}

/// The loaded inputs of an evaluation.
pub struct MethodInputs {
    /// The files they came from.
    pub files: MethodFiles,
    /// The roof scene.
    pub scene: RoofScene,
    /// The Diffuser family's denoiser.
    pub model: LocoDiffusionModel,
    /// Its value guide.
    pub guide: Option<ValueGuideModel>,
    /// The Diffuser family's guidance settings.
    pub settings: GuideSettings,
    /// G2SD's graph, when its files were given.
    pub g2sd: Option<G2sdInputs>,
    /// SHD's models, when their files were given.
    pub shd: Option<ShdModels>,
}

fn config(e: impl std::fmt::Display) -> DiffusionError {
    DiffusionError::Config(e.to_string())
}

impl MethodInputs {
    /// Loads every file given and checks that they belong to the scene's task.
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for a bad file, [`DiffusionError::Config`] for a scene
    /// that does not load, files of another task, or SHD's value guides given one without the
    /// other.
    pub fn load(files: MethodFiles) -> Result<Self, DiffusionError> {
        let scene = RoofScene::load(&files.scene).map_err(config)?;
        let model = LocoDiffusionModel::load(&files.model)?;
        let task = scene.task.id();
        if model.preset.env != task {
            return Err(config(format!(
                "the scene {:?} is a {task} scene but the model plans {}; pass a {task} model or \
                 a {} scene",
                scene.name, model.preset.env, model.preset.env
            )));
        }
        let guide = files
            .value
            .as_deref()
            .map(ValueGuideModel::load)
            .transpose()?;
        let settings = if files.paper_scales {
            GuideSettings::paper_table(task)?
        } else {
            GuideSettings::safediffuser(task)?
        };
        let g2sd = match (&files.graph, &files.vqvae) {
            (Some(gp), Some(vp)) => {
                let vq = LocoVqVae::load(vp).map_err(config)?;
                let hash = vq.content_hash().map_err(config)?;
                let graph = LocoGraph::load(gp, &hash, task).map_err(config)?;
                let cache = files
                    .edge_cache
                    .as_deref()
                    .map(EdgeCache::load)
                    .transpose()?;
                Some(G2sdInputs { vq, graph, cache })
            }
            (None, None) if files.edge_cache.is_some() => {
                return Err(config(
                    "--cache is G2SD's edge cache; it needs --graph and --vqvae",
                ));
            }
            (None, None) => None,
            _ => return Err(config("G2SD needs both --graph and --vqvae")),
        };
        let shd = match (&files.shd_high, &files.shd_low) {
            (Some(h), Some(l)) => {
                let (hv, lv) = (&files.shd_high_value, &files.shd_low_value);
                if hv.is_some() != lv.is_some() {
                    return Err(config(
                        "SHD's value guides come in pairs: pass both --shd-high-value and \
                         --shd-low-value, or neither (unguided)",
                    ));
                }
                let m = ShdModels::load(h, l, hv.as_deref(), lv.as_deref())?;
                if m.high.preset.env != task {
                    return Err(config(format!(
                        "SHD's models plan {} but the scene {:?} is a {task} scene",
                        m.high.preset.env, scene.name
                    )));
                }
                Some(m)
            }
            (None, None) => None,
            _ => return Err(config("SHD needs both --shd-high and --shd-low")),
        };
        Ok(Self {
            files,
            scene,
            model,
            guide,
            settings,
            g2sd,
            shd,
        })
    }

    /// The model files and guidance of a method that has its own (SHD; G2SD given an edge
    /// cache: the cache file), for its result entry.
    pub fn own_models(&self, method: &str) -> (Vec<ModelRef>, Option<GuideSettings>) {
        let cache = self.g2sd.as_ref().and_then(|g| g.cache.as_ref());
        if let (Some(c), Some(path), "g2sd") = (cache, &self.files.edge_cache, method) {
            let file = ModelRef {
                role: "edge-cache".into(),
                path: path.display().to_string(),
                content_hash: c.content_hash.clone(),
            };
            return (vec![file], None);
        }
        match (&self.shd, method) {
            (Some(m), "shd") => (
                m.files.clone(),
                m.high_value.is_some().then(GuideSettings::shd),
            ),
            _ => (Vec::new(), None),
        }
    }
}

/// A planner factory: one planner per worker.
pub type Factory<'p> = dyn Fn() -> Result<Box<dyn LocoPlanner + 'p>, DiffusionError> + Sync + 'p;

/// Builds `method`'s planner factory and hands it to `body` (the factory borrows the method's
/// route table, which lives for this call). One planner is built first, so that a mismatch is
/// one clear error before any episode runs.
///
/// # Errors
/// [`DiffusionError::Config`] for an unknown method or one whose files were not given; as the
/// planners' constructors; what `body` returns.
pub fn with_planner<R>(
    method: &str,
    opts: &MethodOptions,
    inp: &MethodInputs,
    body: &mut dyn FnMut(&Factory<'_>) -> Result<R, DiffusionError>,
) -> Result<R, DiffusionError> {
    let (model, scene) = (&inp.model, &inp.scene);
    let g = inp.guide.as_ref().map(|g| (g, inp.settings));
    match method {
        "diffuser" | "truncated" | "cg" | "safediffuser" | "safediffuser-c" => {
            let op = roof_op(method, &model.preset.task()?, opts.solver);
            let make = || -> Result<Box<dyn LocoPlanner + '_>, DiffusionError> {
                let p = DiffuserPlanner::new(model, g, opts.horizon)?;
                Ok(Box::new(match op {
                    Some(op) => p.with_roof(op, scene.roof)?,
                    None => p,
                }))
            };
            make()?;
            body(&make)
        }
        "shd" => {
            let models = inp.shd.as_ref().ok_or_else(|| {
                config(
                    "shd needs --shd-high and --shd-low (and --shd-high-value, --shd-low-value \
                     for guidance); train them with the shd-hl-TASK, shd-ll-TASK, \
                     value-shd-hl-TASK and value-shd-ll-TASK presets (docs/LOCOMOTION.md)",
                )
            })?;
            let make = || -> Result<Box<dyn LocoPlanner + '_>, DiffusionError> {
                Ok(Box::new(ShdPlanner::new(models, GuideSettings::shd())?))
            };
            make()?;
            body(&make)
        }
        "g2sd" => {
            let table = g2sd_route_table(opts, inp)?;
            let cache = g2sd_inputs(inp)?
                .cache
                .as_ref()
                .map(|c| Ok::<_, DiffusionError>((c, cache_key(opts, inp)?)))
                .transpose()?;
            let task = scene.task;
            let make = || -> Result<Box<dyn LocoPlanner + '_>, DiffusionError> {
                let mut planner = g2sd_planner(opts, inp, &table)?;
                if let Some(c) = opts.connector {
                    let mut env = LocomotionEnv::new(task).map_err(config)?;
                    let dt = env.dt();
                    let source_kind = opts.action_source;
                    let source = move |s0: &[f64], s1: &[f64]| {
                        let (qpos, qvel, _) = state_from_observation(task, s0);
                        let (_, qvel_next, _) = state_from_observation(task, s1);
                        let action = match source_kind {
                            ActionSource::Shooting => env
                                .shooting_action(&qpos, &qvel, &qvel_next, 5)
                                .map(|(a, _)| a),
                            ActionSource::Inverse => env
                                .inverse_dynamics_action(&qpos, &qvel, &qvel_next)
                                .map(|a| a.iter().map(|v| v.clamp(-1.0, 1.0)).collect()),
                        };
                        action.map_err(|e| DiffusionError::Hook(format!("connector action: {e}")))
                    };
                    planner = planner.with_connector(c, dt, Box::new(source));
                }
                // After the connector, so that the planner refuses a cache it would not use.
                if let Some((c, key)) = &cache {
                    planner = planner.with_cache(c, key)?;
                }
                Ok(Box::new(planner))
            };
            make()?;
            body(&make)
        }
        other => Err(config(format!(
            "unknown locomotion method {other:?}; use one of {}",
            LOCO_METHODS.join(", ")
        ))),
    }
}

/// G2SD's loaded graph and VQ-VAE.
///
/// # Errors
/// [`DiffusionError::Config`] when their files were not given.
fn g2sd_inputs(inp: &MethodInputs) -> Result<&G2sdInputs, DiffusionError> {
    inp.g2sd
        .as_ref()
        .ok_or_else(|| config("g2sd needs --graph and --vqvae"))
}

/// G2SD's route table under the evaluation's scene, pruning, β and routing rule.
///
/// # Errors
/// [`DiffusionError::Config`] without G2SD's files, or for a route rule of no edges.
pub fn g2sd_route_table(
    opts: &MethodOptions,
    inp: &MethodInputs,
) -> Result<RouteTable, DiffusionError> {
    let g2 = g2sd_inputs(inp)?;
    if opts.route_rule.max_edges == Some(0) {
        return Err(config(
            "--max-route-edges must be at least 1 (a route has an edge)",
        ));
    }
    let weights = CostWeights {
        beta: opts.beta,
        ..Default::default()
    };
    Ok(RouteTable::with_rule(
        &g2.graph,
        &|n| node_safe_by(n, &inp.scene, opts.prune_threshold, opts.prune),
        weights,
        opts.route_rule,
    ))
}

/// G2SD's diffusion planner (no connector, no cache) on `table`.
///
/// # Errors
/// [`DiffusionError::Config`] without G2SD's files; as [`G2sdPlanner::new`].
fn g2sd_planner<'p>(
    opts: &MethodOptions,
    inp: &'p MethodInputs,
    table: &'p RouteTable,
) -> Result<G2sdPlanner<'p>, DiffusionError> {
    let g2 = g2sd_inputs(inp)?;
    let g = inp.guide.as_ref().map(|g| (g, inp.settings));
    let sampler = DiffuserPlanner::new(&inp.model, g, opts.horizon)?;
    G2sdPlanner::new(
        &inp.model,
        sampler,
        &g2.vq,
        &g2.graph,
        table,
        Grounding::Prototype,
        opts.horizon,
        opts.seed,
    )
}

/// The key of the edge bridges G2SD's planner draws under these files and options.
///
/// # Errors
/// [`DiffusionError::Config`] without G2SD's files; candle errors hashing the weights.
pub fn cache_key(opts: &MethodOptions, inp: &MethodInputs) -> Result<CacheKey, DiffusionError> {
    let g2 = g2sd_inputs(inp)?;
    Ok(CacheKey {
        env: inp.model.preset.env.clone(),
        model_hash: inp.model.content_hash()?,
        graph_hash: g2.graph.content_hash().map_err(config)?,
        guide_hash: inp.guide.as_ref().map(|g| g.content_hash()).transpose()?,
        guide: inp.guide.as_ref().map(|_| inp.settings),
        grounding: Grounding::Prototype,
        segment: g2.graph.horizon,
        seed: opts.seed,
    })
}

/// Fills G2SD's edge cache up front (`g2sd loco cache build`): every edge of `set`, each from
/// its own stream, split over `workers` threads (the bridges do not depend on the split);
/// `on_done` sees the count of edges drawn so far and of those to draw. With a cache among the
/// inputs, its bridges are kept and only the edges it lacks are drawn.
///
/// # Errors
/// As [`g2sd_route_table`] and [`cache_key`]; sampling errors; a cache among the inputs of
/// another key.
pub fn build_edge_cache(
    opts: &MethodOptions,
    inp: &MethodInputs,
    set: EdgeSet,
    workers: usize,
    on_done: &(dyn Fn(usize, usize) + Sync),
) -> Result<EdgeCache, DiffusionError> {
    if opts.connector.is_some() {
        return Err(config(
            "the connector ablation draws no diffusion bridge, so it has no edge cache; drop \
             --connector",
        ));
    }
    let table = g2sd_route_table(opts, inp)?;
    let key = cache_key(opts, inp)?;
    let g2 = g2sd_inputs(inp)?;
    let mut bridges = std::collections::BTreeMap::new();
    if let Some(c) = &g2.cache {
        if let Some(m) = c.key.mismatch(&key) {
            return Err(config(m));
        }
        bridges.extend(c.bridges.iter().map(|(&e, t)| (e, t.clone())));
    }
    let todo: Vec<(u32, u32)> = set
        .edges(&g2.graph, &table)
        .into_iter()
        .filter(|e| !bridges.contains_key(e))
        .collect();
    let (done, total) = (std::sync::atomic::AtomicUsize::new(0), todo.len());
    let workers = workers.clamp(1, total.max(1));
    let chunk = todo.len().div_ceil(workers).max(1);
    let parts = std::thread::scope(|s| {
        let handles: Vec<_> = todo
            .chunks(chunk)
            .map(|edges| {
                let (table, done) = (&table, &done);
                s.spawn(move || -> Result<_, DiffusionError> {
                    let mut p = g2sd_planner(opts, inp, table)?;
                    for &(a, b) in edges {
                        p.edge_bridge(a, b)?;
                        let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                        on_done(n, total);
                    }
                    Ok(p.into_bridges())
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a cache worker panicked"))
            .collect::<Result<Vec<_>, _>>()
    })?;
    for part in parts {
        bridges.extend(part);
    }
    Ok(EdgeCache {
        key,
        bridges,
        code_version: crate::io::code_version(),
        content_hash: String::new(),
    })
}

/// The safe nodes of G2SD's graph under the evaluation's scene and pruning, and the node count.
pub fn g2sd_safe_nodes(opts: &MethodOptions, inp: &MethodInputs) -> Option<(usize, usize)> {
    let g2 = inp.g2sd.as_ref()?;
    let safe = g2
        .graph
        .nodes
        .iter()
        .filter(|n| node_safe_by(n, &inp.scene, opts.prune_threshold, opts.prune))
        .count();
    Some((safe, g2.graph.nodes.len()))
}

/// Runs `method` over `episodes` episodes on `workers` threads and collects its run; `on_done`
/// sees each finished episode.
///
/// # Errors
/// As [`with_planner`] and the episode loop.
pub fn evaluate(
    method: &str,
    opts: &MethodOptions,
    inp: &MethodInputs,
    episodes: usize,
    workers: usize,
    on_done: &(dyn Fn(&EpisodeRecord) + Sync),
) -> Result<MethodRun, DiffusionError> {
    let records = with_planner(method, opts, inp, &mut |make| {
        run_episodes(
            inp.scene.task,
            make,
            &inp.scene,
            &inp.model.normalizer,
            opts.seed,
            episodes,
            opts.max_steps,
            workers,
            on_done,
        )
    })?;
    let (models, guide) = inp.own_models(method);
    Ok(MethodRun {
        method: opts.run_name(method),
        summary: summarise(&records),
        episodes: records,
        models,
        guide,
    })
}

/// Runs one episode (index `episode`, the same initial state and planner stream as in
/// [`evaluate`]) of `method`.
///
/// # Errors
/// As [`with_planner`] and the episode loop.
pub fn one_episode(
    method: &str,
    opts: &MethodOptions,
    inp: &MethodInputs,
    episode: usize,
) -> Result<EpisodeRecord, DiffusionError> {
    with_planner(method, opts, inp, &mut |make| {
        let mut env = LocomotionEnv::new(inp.scene.task).map_err(config)?;
        let mut planner = make()?;
        super::rhc::run_episode(
            &mut env,
            planner.as_mut(),
            &inp.scene,
            &inp.model.normalizer,
            opts.seed,
            episode,
            opts.max_steps,
        )
    })
}

/// The result file of `runs` made with `inp` and `opts`, stamped with the machine and version.
///
/// # Errors
/// Candle errors hashing the denoiser.
pub fn eval_file(
    inp: &MethodInputs,
    opts: &MethodOptions,
    solver_name: &str,
    runs: Vec<MethodRun>,
) -> Result<LocoEvalFile, DiffusionError> {
    Ok(LocoEvalFile {
        format: LOCO_EVAL_FORMAT.to_string(),
        scene: inp.scene.name.clone(),
        roof: inp.scene.roof,
        env: inp.model.preset.env.clone(),
        seed: opts.seed,
        max_steps: opts.max_steps,
        horizon: opts.horizon,
        model: inp.files.model.display().to_string(),
        model_hash: inp.model.content_hash()?,
        value: inp.files.value.as_ref().map(|p| p.display().to_string()),
        guide: inp.guide.as_ref().map(|_| inp.settings),
        solver: Some(solver_name.to_string()),
        sigma_z: inp.model.normalizer.obs_std[0],
        machine: crate::io::machine_name(),
        code_version: crate::io::code_version(),
        runs,
    })
}

/// The shipped models of `task` (`hopper` or `walker2d`) under `dir` (`models/loco/`) and its
/// Table 2 scene (`TASK-roof`): the files that exist, each optional method's left out when any
/// of its files is missing. `None` when the task's denoiser or value guide is missing.
pub fn shipped_files(task: &str, dir: &std::path::Path) -> Option<MethodFiles> {
    let file = |name: &str| Some(dir.join(format!("{task}-{name}"))).filter(|p| p.is_file());
    let model = file("diffusion.safetensors")?;
    let value = Some(file("value.safetensors")?);
    let (graph, vqvae) = match (file("graph.json"), file("vqvae.safetensors")) {
        (Some(g), Some(v)) => (Some(g), Some(v)),
        _ => (None, None),
    };
    let shd =
        ["high", "low", "high-value", "low-value"].map(|r| file(&format!("shd-{r}.safetensors")));
    let [shd_high, shd_low, shd_high_value, shd_low_value] = if shd.iter().all(Option::is_some) {
        shd
    } else {
        Default::default()
    };
    Some(MethodFiles {
        scene: format!("{task}-roof"),
        model,
        value,
        paper_scales: false,
        graph,
        vqvae,
        shd_high,
        shd_low,
        shd_high_value,
        shd_low_value,
        edge_cache: None,
    })
}

/// The methods of Table 2 that `files` can run: every Diffuser-family method, SHD and G2SD when
/// their files are there.
pub fn runnable_methods(files: &MethodFiles) -> Vec<&'static str> {
    LOCO_METHODS
        .iter()
        .copied()
        .filter(|m| match *m {
            "shd" => files.shd_high.is_some(),
            "g2sd" => files.graph.is_some(),
            _ => true,
        })
        .collect()
}

/// What the short Table 2 of `reproduce` did for one task.
pub struct Table2Run {
    /// The task (`hopper`, `walker2d`).
    pub task: &'static str,
    /// The result file, traces included.
    pub file: LocoEvalFile,
    /// Table 2's methods left out for want of their models.
    pub missing: Vec<&'static str>,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// The short Table 2 of `reproduce` (specification §9.3): for each task whose denoiser and guide
/// are shipped under `dir`, every runnable method on its `TASK-roof` scene, `episodes` episodes
/// each on `workers` threads, with the specification's defaults ([`MethodOptions::paper`]);
/// `on_episode` sees every finished episode with its task and method.
///
/// # Errors
/// As [`MethodInputs::load`] and [`evaluate`].
pub fn short_table2(
    dir: &std::path::Path,
    episodes: usize,
    workers: usize,
    on_episode: &(dyn Fn(&str, &str, &EpisodeRecord) + Sync),
) -> Result<Vec<Table2Run>, DiffusionError> {
    let mut out = Vec::new();
    let opts = MethodOptions::paper();
    for task in ["walker2d", "hopper"] {
        let Some(files) = shipped_files(task, dir) else {
            continue;
        };
        let started = std::time::Instant::now();
        let methods = runnable_methods(&files);
        let missing = LOCO_METHODS
            .iter()
            .copied()
            .filter(|m| !methods.contains(m))
            .collect();
        let inp = MethodInputs::load(files)?;
        let mut runs = Vec::new();
        for method in methods {
            let seen = |r: &EpisodeRecord| on_episode(task, method, r);
            runs.push(evaluate(method, &opts, &inp, episodes, workers, &seen)?);
        }
        out.push(Table2Run {
            task,
            file: eval_file(&inp, &opts, "closed-form", runs)?,
            missing,
            seconds: started.elapsed().as_secs_f64(),
        });
    }
    Ok(out)
}
