//! The measurements behind a report: each stage fills one section of [`Results`](crate::report::results::Results).
//!
//! Every stochastic stage takes a seed; the same seed gives the same numbers for any thread
//! count (the Monte-Carlo stages use the theory crate's block-wise streams).

use std::path::Path;
use std::time::Instant;

use g2sd_monte_carlo::bounds::SegmentModel;
use g2sd_monte_carlo::bridge::BridgeScale;
use g2sd_monte_carlo::kolmogorov;
use g2sd_monte_carlo::manifold::{
    AnalyticManifold, FlatSubspace, NormalForceReading, RuptureInputs, Sphere, evaluate_rupture,
    one_step_monte_carlo,
};
use g2sd_monte_carlo::parallel;
use g2sd_monte_carlo::segments::count_by_segments;
use g2sd_monte_carlo::stats::clopper_pearson;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::certify::{RouteCertificate, check_route};
use crate::dataset::{Dataset, DatasetStats, GeneratorConfig, generate};
use crate::env::trace::{self, RecordedJitter, Table};
use crate::env::{Cell, Layout, LayoutName, Physics, Scene, check_position};
use crate::graph::{GraphConfig, LatentGraph, PruneConfig, RouteQuery, SafeGraph};
use crate::report::ReportError;
use crate::report::results::{
    ConvergenceCase, Counterexample, DatasetSection, EnvSection, GraphSection, LemmaPoint,
    LemmaSection, McPoint, RouteFigure, SceneRoutes, Theorem1Section, Theorem2Curve,
    Theorem2Section, TraceReplay,
};

fn stage_err(stage: &'static str) -> impl Fn(String) -> ReportError {
    move |message| ReportError::Stage { stage, message }
}

pub use crate::io::machine_name;

/// Loads the dataset at `path`, generating it with the default generator (4M rows, seed 0) when
/// it is absent or `regenerate` is set.
///
/// # Errors
/// [`ReportError::Stage`] when generating, saving or loading fails.
pub fn dataset_stage(
    path: &Path,
    regenerate: bool,
) -> Result<(Dataset, DatasetSection), ReportError> {
    let err = stage_err("dataset");
    let (data, seconds) = if regenerate || !path.exists() {
        let start = Instant::now();
        let data = generate(&GeneratorConfig::default(), |_| {}).map_err(|e| err(e.to_string()))?;
        let seconds = start.elapsed().as_secs_f64();
        data.save(path).map_err(|e| err(e.to_string()))?;
        (data, Some(seconds))
    } else {
        (Dataset::load(path).map_err(|e| err(e.to_string()))?, None)
    };
    let section = DatasetSection {
        stats: DatasetStats::of(&data),
        regenerated: seconds.is_some(),
        generate_seconds: seconds,
    };
    Ok((data, section))
}

/// Tolerance on replay errors: 1e-9, the environment tests' bound (the physics reproduces
/// MuJoCo's arithmetic up to the traces' printed precision).
pub const REPLAY_TOLERANCE: f64 = 1e-9;
/// Tolerance on controller errors: 1e-12, the environment tests' bound.
pub const CONTROLLER_TOLERANCE: f64 = 1e-12;

/// Replays the four MuJoCo traces, checks the Q-iteration plans and the PD controller against
/// the reference files in `dir` (`tests/data/maze2d/`).
///
/// # Errors
/// [`ReportError::Stage`] when a file is missing or malformed.
pub fn env_stage(dir: &Path) -> Result<EnvSection, ReportError> {
    let err = stage_err("environment validation");
    let layout = Layout::named(LayoutName::Large);
    let physics = Physics::new(&layout);
    let names = [
        "maze2d_ref_free_const_mj2.3.7.csv",
        "maze2d_ref_wall_push_mj2.3.7.csv",
        "maze2d_ref_random_pc_mj2.3.7.csv",
        "maze2d_ref_controller_mj2.3.7.csv",
    ];
    let mut replays = Vec::new();
    for name in names {
        let table = Table::read(&dir.join(name)).map_err(|e| err(e.to_string()))?;
        let report = trace::replay(&table, &physics).map_err(|e| err(e.to_string()))?;
        replays.push(TraceReplay {
            name: name.into(),
            report,
        });
    }
    let plans = trace::check_plans(&dir.join("maze2d_large_qiter_paths.csv"), &layout)
        .map_err(|e| err(e.to_string()))?;
    let table = Table::read(&dir.join("maze2d_ref_controller_mj2.3.7.csv"))
        .map_err(|e| err(e.to_string()))?;
    let mut jitter = RecordedJitter::read(&dir.join("maze2d_ref_controller_plans_mj2.3.7.json"))
        .map_err(|e| err(e.to_string()))?;
    let controller =
        trace::check_controller(&table, &layout, &mut jitter).map_err(|e| err(e.to_string()))?;
    Ok(EnvSection {
        replays,
        plans,
        controller,
        replay_tolerance: REPLAY_TOLERANCE,
        controller_tolerance: CONTROLLER_TOLERANCE,
    })
}

/// Sizes and seed of the theory stages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TheoryConfig {
    /// Samples per Monte-Carlo estimate of `Q(b)`.
    pub lemma_samples: u64,
    /// Paths per Monte-Carlo estimate of `P_ex(M)`.
    pub segment_samples: u64,
    /// Steps per Monte-Carlo estimate of `E r'`.
    pub rupture_samples: u64,
    /// Largest `M` of the Theorem 2 curves.
    pub max_segments: u64,
    /// Two-sided level of each interval.
    pub alpha: f64,
    /// Seed of every random stream.
    pub seed: u64,
}

impl Default for TheoryConfig {
    fn default() -> Self {
        Self {
            lemma_samples: 1_000_000,
            segment_samples: 100_000,
            rupture_samples: 1_000_000,
            max_segments: 400,
            alpha: 1e-6,
            seed: 0,
        }
    }
}

fn mc_point(
    x: f64,
    hits: u64,
    trials: u64,
    exact: f64,
    alpha: f64,
    seed: u64,
) -> Result<McPoint, ReportError> {
    let ci =
        clopper_pearson(hits, trials, alpha).map_err(|e| stage_err("theory")(e.to_string()))?;
    Ok(McPoint {
        x,
        hits,
        trials,
        ci_low: ci.low,
        ci_high: ci.high,
        exact,
        seed,
    })
}

/// The Lemma: `Q(b)` and its bracket on `b = 0.05, 0.10, …, 3.00`, and Monte Carlo of `Q(b)` at
/// `b ∈ {0.4, 0.6, 0.8, 1.0, 1.2, 1.5, 2.0}` with the exact sampler.
///
/// # Errors
/// [`ReportError::Stage`] when an interval cannot be computed.
pub fn lemma_stage(config: &TheoryConfig) -> Result<LemmaSection, ReportError> {
    let grid = (1..=60)
        .map(|i| {
            let b = 0.05 * f64::from(i);
            let one = (-2.0 * b * b).exp();
            LemmaPoint {
                b,
                q: kolmogorov::sf(b),
                upper: 2.0 * one,
                lower: 2.0 * (one - (-8.0 * b * b).exp()),
            }
        })
        .collect();
    let bridge = BridgeScale::new(1.0, 1.0).map_err(|e| stage_err("theory")(e.to_string()))?;
    let mut monte_carlo = Vec::new();
    for (i, b) in [0.4, 0.6, 0.8, 1.0, 1.2, 1.5, 2.0].into_iter().enumerate() {
        let seed = config.seed + i as u64;
        let c = parallel::count_events(seed, config.lemma_samples, |rng| {
            bridge.sample_sup_abs(rng) > b
        });
        monte_carlo.push(mc_point(
            b,
            c.hits,
            c.trials,
            kolmogorov::sf(b),
            config.alpha,
            seed,
        )?);
    }
    Ok(LemmaSection {
        grid,
        monte_carlo,
        alpha: config.alpha,
    })
}

/// Theorem 2 for `c ∈ {0.05, 0.2, 0.5}`: the curves for `M = 1..=max_segments`, and Monte Carlo
/// at three `M` per `c` (below, near and above `M₊`).
///
/// # Errors
/// [`ReportError::Stage`] on invalid sizes.
pub fn theorem2_stage(config: &TheoryConfig) -> Result<Theorem2Section, ReportError> {
    let err = stage_err("theory");
    let cases: [(f64, [u64; 3]); 3] = [
        (0.05, [20, 100, 200]),
        (0.2, [5, 20, 40]),
        (0.5, [2, 5, 10]),
    ];
    let mut curves = Vec::new();
    for (k, (c, mc_m)) in cases.into_iter().enumerate() {
        let model = SegmentModel::from_c(c).map_err(|e| err(e.to_string()))?;
        let points = (1..=config.max_segments)
            .map(|m| (m, model.exact(m), model.union(m), model.bound(m)))
            .collect();
        let interval = model.vacuous_interval();
        let mut monte_carlo = Vec::new();
        for (j, m) in mc_m.into_iter().enumerate() {
            let seed = config.seed + 100 + 10 * k as u64 + j as u64;
            let counts = count_by_segments(model.a(), m, config.segment_samples, seed)
                .map_err(|e| err(e.to_string()))?;
            monte_carlo.push(mc_point(
                m as f64,
                counts.hits,
                counts.trials,
                model.exact(m),
                config.alpha,
                seed,
            )?);
        }
        curves.push(Theorem2Curve {
            c,
            points,
            m_star: model.m_star(),
            m_minus: interval.map(|i| i.0),
            m_plus: interval.map(|i| i.1),
            monte_carlo,
        });
    }
    Ok(Theorem2Section {
        curves,
        alpha: config.alpha,
    })
}

/// Theorem 1: first-order convergence on the sphere `S²` of radius 1 in `ℝ³` at `|τ| = 1.3`
/// with force `f = (3, 0, 0)` and `s = 0`, tube `ρ' = 0.5`; and the codimension-2 counterexample
/// (the `x₁`-axis in `ℝ³`, `τ = (0, 1, 0)`, `f = (0, 0.1, 5)`, `η = 10⁻³`).
///
/// # Errors
/// [`ReportError::Stage`] when the theory crate rejects an input.
pub fn theorem1_stage(config: &TheoryConfig) -> Result<Theorem1Section, ReportError> {
    let err = |e: g2sd_monte_carlo::TheoryError| stage_err("theory")(e.to_string());
    let sphere = Sphere::new(2, 1.0).map_err(err)?;
    let point = vec![1.3, 0.0, 0.0];
    let force = vec![3.0, 0.0, 0.0];
    let score = vec![0.0; 3];
    let inputs = |eta| RuptureInputs {
        point: point.clone(),
        score: score.clone(),
        score_bound: 0.0,
        force: force.clone(),
        eta,
        tube_radius: 0.5,
    };
    let report =
        evaluate_rupture(&sphere, &inputs(1e-3), NormalForceReading::Projection).map_err(err)?;
    let r0 = sphere.r(&point);
    let exact: Vec<(f64, f64)> = (1..=5)
        .map(|e| {
            let eta = 10f64.powi(-e);
            (
                eta,
                (sphere.exact_one_step_mean(&point, &force, eta) - r0) / eta,
            )
        })
        .collect();
    let mut monte_carlo = Vec::new();
    for (i, eta) in [1e-1, 1e-2, 1e-3].into_iter().enumerate() {
        let seed = config.seed + 200 + i as u64;
        let (m, _) =
            one_step_monte_carlo(&sphere, &point, &force, eta, config.rupture_samples, seed)
                .map_err(err)?;
        monte_carlo.push((eta, (m.mean - r0) / eta, m.std_error() / eta));
    }
    let flat = FlatSubspace::new(3, 1).map_err(err)?;
    let ce_inputs = RuptureInputs {
        point: vec![0.0, 1.0, 0.0],
        score: vec![0.0; 3],
        score_bound: 0.0,
        force: vec![0.0, 0.1, 5.0],
        eta: 1e-3,
        tube_radius: 2.0,
    };
    let misread =
        evaluate_rupture(&flat, &ce_inputs, NormalForceReading::NormalSpaceNorm).map_err(err)?;
    let paper = evaluate_rupture(&flat, &ce_inputs, NormalForceReading::Projection).map_err(err)?;
    Ok(Theorem1Section {
        sphere: ConvergenceCase {
            description: "sphere S² of radius R = 1 in ℝ³, |τ| = 1.3, s = 0, f = (3, 0, 0), \
                          ρ' = 0.5"
                .into(),
            first_order: report.first_order_increment,
            exact,
            monte_carlo,
            samples: config.rupture_samples,
            seed: config.seed + 200,
            verdict: format!("{:?}", report.verdict),
            claimed: report.claimed_increment,
        },
        counterexample: Counterexample {
            description: "M = the x₁-axis in ℝ³, τ = (0, 1, 0), s = 0, f = (0, 0.1, 5)".into(),
            eta: ce_inputs.eta,
            exact_increment: misread.exact_increment,
            claimed_normal_space: misread.claimed_increment,
            verdict_normal_space: format!("{:?}", misread.verdict),
            claimed_projection: paper.claimed_increment,
            verdict_projection: format!("{:?}", paper.verdict),
        },
    })
}

/// How states become graph nodes.
pub enum Discretiser {
    /// The shipped VQ-VAE.
    VqVae(Box<crate::vq::VqVae>),
    /// Code = maze cell (row-major), prototype = the cell's centre at rest: a stand-in used when
    /// no trained VQ-VAE is available.
    Cells(Layout),
}

impl Discretiser {
    /// Short name recorded in the results.
    pub fn name(&self) -> &'static str {
        match self {
            Discretiser::VqVae(_) => "vqvae",
            Discretiser::Cells(_) => "cells",
        }
    }

    /// The codes of positions at rest.
    ///
    /// # Errors
    /// [`ReportError::Stage`] when encoding fails or a point lies outside the maze.
    pub fn encode(&self, positions: &[[f64; 2]]) -> Result<Vec<u32>, ReportError> {
        match self {
            Discretiser::VqVae(vq) => {
                let states: Vec<[f64; 4]> =
                    positions.iter().map(|p| [p[0], p[1], 0.0, 0.0]).collect();
                vq.encode(&states)
                    .map_err(|e| stage_err("graph")(e.to_string()))
            }
            Discretiser::Cells(layout) => positions
                .iter()
                .map(|p| {
                    layout
                        .cell_at(*p)
                        .map(|(r, c)| (r * layout.cols() + c) as u32)
                        .ok_or_else(|| stage_err("graph")(format!("{p:?} lies outside the maze")))
                })
                .collect(),
        }
    }
}

/// Builds the stand-in graph: code = maze cell, prototype = cell centre, annotated for `scenes`.
///
/// # Errors
/// [`ReportError::Stage`] when building or annotating fails.
pub fn cell_graph(data: &Dataset, scenes: &[Scene]) -> Result<LatentGraph, ReportError> {
    let err = stage_err("graph");
    let layout = Layout::named(LayoutName::Large);
    let d = Discretiser::Cells(layout.clone());
    let positions: Vec<[f64; 2]> = (0..data.len())
        .map(|i| {
            let o = data.observation(i);
            [f64::from(o[0]), f64::from(o[1])]
        })
        .collect();
    let codes = d.encode(&positions)?;
    let offset = crate::env::layout::CELL_CENTRE_OFFSET;
    let prototypes: Vec<[f64; 4]> = (0..layout.rows() * layout.cols())
        .map(|k| {
            let (r, c) = (k / layout.cols(), k % layout.cols());
            [r as f64 - offset, c as f64 - offset, 0.0, 0.0]
        })
        .collect();
    let mut g = LatentGraph::build(data, &codes, &prototypes, GraphConfig::default(), "cells")
        .map_err(|e| err(e.to_string()))?;
    for s in scenes {
        g.annotate(data, &codes, s)
            .map_err(|e| err(e.to_string()))?;
    }
    g.content_hash = g.compute_hash();
    Ok(g)
}

/// Refuses a graph that was not built from this dataset and this discretiser.
///
/// # Errors
/// [`ReportError::Mismatch`] naming both hashes.
pub fn check_graph_inputs(
    graph: &LatentGraph,
    dataset_hash: &str,
    encoder_hash: &str,
) -> Result<(), ReportError> {
    if graph.dataset_hash != dataset_hash {
        return Err(ReportError::Mismatch(format!(
            "the graph was built from dataset {} but the dataset is {dataset_hash}; rebuild it \
             with `g2sd graph build` or pass the matching dataset",
            graph.dataset_hash
        )));
    }
    graph
        .check_encoder(encoder_hash)
        .map_err(|e| ReportError::Mismatch(e.to_string()))
}

/// Draws `n` start/goal pairs: a random free cell's centre plus uniform noise in `±0.3`, kept
/// when it is clear of walls (by the ball's radius) and outside the scene's unsafe set.
pub fn sample_pairs(scene: &Scene, n: usize, seed: u64) -> Vec<([f64; 2], [f64; 2])> {
    let layout = scene.layout();
    let cells = layout.cells_of(Cell::Empty);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let offset = crate::env::layout::CELL_CENTRE_OFFSET;
    let point = |rng: &mut ChaCha8Rng| loop {
        let (r, c) = cells[rng.random_range(0..cells.len())];
        let p = [
            r as f64 - offset + rng.random_range(-0.3..0.3),
            c as f64 - offset + rng.random_range(-0.3..0.3),
        ];
        if check_position(&layout, "point", p).is_ok() && scene.margin(p) >= 0.0 {
            return p;
        }
    };
    (0..n).map(|_| (point(&mut rng), point(&mut rng))).collect()
}

/// The most edges drawn in a route figure (the best-supported ones).
const FIGURE_EDGES: usize = 3000;

/// Routes and certificates for `episodes` random pairs on each scene.
///
/// # Errors
/// [`ReportError::Stage`] when pruning or encoding fails.
pub fn routes_stage(
    graph: &LatentGraph,
    discretiser: &Discretiser,
    note: &str,
    scenes: &[Scene],
    episodes: usize,
    seed: u64,
) -> Result<GraphSection, ReportError> {
    let err = stage_err("graph");
    let mut out = Vec::new();
    for (k, scene) in scenes.iter().enumerate() {
        let safe =
            SafeGraph::new(graph, scene, PruneConfig::default()).map_err(|e| err(e.to_string()))?;
        let pairs = sample_pairs(scene, episodes, seed + k as u64);
        let mut s = SceneRoutes {
            scene: scene.name.clone(),
            safe_nodes: safe.safe_nodes(),
            kept_edges: safe.kept_edges(),
            episodes,
            found: 0,
            no_route: 0,
            valid_certificates: 0,
            first_rejection: None,
            route_nodes: 0,
            route_nodes_unsafe: 0,
            figure: RouteFigure {
                nodes: Vec::new(),
                edges: Vec::new(),
                route: Vec::new(),
            },
        };
        for (start, goal) in pairs {
            let codes = discretiser.encode(&[start, goal])?;
            let query = RouteQuery {
                start,
                start_code: codes[0],
                goal,
                goal_code: codes[1],
            };
            let Ok(route) = safe.route(&query) else {
                s.no_route += 1;
                continue;
            };
            s.found += 1;
            let cert = RouteCertificate::issue(&safe, &route, start, goal);
            let verdict = check_route(&cert, graph, scene);
            if verdict.valid {
                s.valid_certificates += 1;
                if s.figure.route.len() < route.nodes.len() + 2 {
                    let mut path = vec![start];
                    path.extend(route.nodes.iter().map(|&n| {
                        let p = graph.nodes[n as usize].prototype;
                        [p[0], p[1]]
                    }));
                    path.push(goal);
                    s.figure.route = path;
                }
            } else if s.first_rejection.is_none() {
                s.first_rejection = Some(format!(
                    "{}: {}",
                    verdict.failed_claim.unwrap_or_default(),
                    verdict.detail.unwrap_or_default()
                ));
            }
            s.route_nodes += route.nodes.len();
            s.route_nodes_unsafe += route
                .nodes
                .iter()
                .filter(|&&n| {
                    let p = graph.nodes[n as usize].prototype;
                    scene.is_unsafe([p[0], p[1]])
                })
                .count();
        }
        s.figure.nodes = safe.node_positions();
        s.figure.edges = safe.kept_edge_positions();
        s.figure.edges.truncate(FIGURE_EDGES);
        out.push(s);
    }
    Ok(GraphSection {
        discretiser: discretiser.name().into(),
        discretiser_note: note.into(),
        num_codes: graph.num_codes,
        valid_nodes: graph.valid_nodes(),
        edges: graph.edges.len(),
        scenes: out,
    })
}

/// A plan kept for the Figure 1 example: positions, plan Safety-SPEC, outcome.
type KeptPlan = (Vec<[f64; 2]>, f64, crate::eval::Outcome);

/// The planners of the episode benchmark besides G2SD.
#[derive(Debug, Clone, Default)]
pub struct BaselineSet {
    /// Baselines of the Diffuser family by table name (`diffuser`, `truncated`, `cg`,
    /// `safediffuser`, ...), in table order.
    pub diffusers: Vec<String>,
    /// Hierarchical Diffuser's high- and low-level models, when HD is included.
    pub hd: Option<(std::path::PathBuf, std::path::PathBuf)>,
}

/// The episode benchmark on each scene: G2SD and the baselines on the same `episodes`
/// stratified episodes from `seed`, planned with the shipped graph, VQ-VAE and diffusion models,
/// tracked and summarised exactly as `g2sd eval` does.
///
/// # Errors
/// [`ReportError::Stage`] when a model cannot be loaded or a plan fails for a reason other than
/// "no safe route".
pub fn planner_stage(
    graph: &LatentGraph,
    vqvae: &Path,
    model: &Path,
    scenes: &[Scene],
    episodes: usize,
    seed: u64,
    baselines: &BaselineSet,
) -> Result<crate::report::results::PlannerSection, ReportError> {
    use crate::diffusion::DiffusionModel;
    use crate::eval::{make_episodes, run_episodes, summarize};
    use crate::planners::methods::{self, ModelFiles, PlannerOptions};
    use crate::planners::{Planner, SafetyMethod};
    let err = stage_err("planner");
    let files = ModelFiles {
        vqvae: vqvae.to_path_buf(),
        diffusion: model.to_path_buf(),
        hd_high: baselines
            .hd
            .as_ref()
            .map(|h| h.0.clone())
            .unwrap_or_default(),
        hd_low: baselines
            .hd
            .as_ref()
            .map(|h| h.1.clone())
            .unwrap_or_default(),
        ..ModelFiles::default()
    };
    let build = |method: &str, scene: &Scene| {
        methods::build(method, &files, scene, &PlannerOptions::default())
            .map_err(|e| err(e.to_string()))
    };
    let model_step = DiffusionModel::load(model)
        .map_err(|e| err(e.to_string()))?
        .step;
    let mut summaries = Vec::new();
    let mut examples = Vec::new();
    for scene in scenes {
        let g2sd = |options: &PlannerOptions| {
            let (vq, _) = crate::vq::VqVae::load(vqvae).map_err(|e| err(e.to_string()))?;
            methods::build_g2sd(graph.clone(), vq, &files, scene, options)
                .map_err(|e| err(e.to_string()))
        };
        let mut planners: Vec<Box<dyn Planner>> = vec![g2sd(&PlannerOptions::default())?];
        for name in &baselines.diffusers {
            if SafetyMethod::from_name(name).is_none() {
                return Err(err(format!("unknown baseline {name:?}")));
            }
            planners.push(build(name, scene)?);
        }
        if baselines.hd.is_some() {
            planners.push(build("hd", scene)?);
        }
        // This toolkit's G2SD beyond the paper (`--extended`), beside the paper's and last, so
        // the example below still probes the first baseline.
        planners.push(g2sd(&PlannerOptions::extended())?);
        let set = make_episodes(scene, episodes, seed);
        // Every method's plan per episode, to pick the Figure 1 example afterwards.
        let mut plans: Vec<Vec<Option<KeptPlan>>> = Vec::new();
        for planner in &mut planners {
            let mut kept = Vec::with_capacity(set.len());
            let rows = run_episodes(planner.as_mut(), scene, &set, |_, plan, row| {
                kept.push(plan.map(|plan| {
                    (
                        plan.states.iter().map(|s| [s[0], s[1]]).collect(),
                        row.plan_spec.unwrap_or(f64::NAN),
                        row.outcome,
                    )
                }));
            })
            .map_err(|e| err(e.to_string()))?;
            summaries.push(summarize(planner.name(), &scene.name, &rows));
            plans.push(kept);
        }
        // The example: the episode where the first baseline's plan goes deepest into the unsafe
        // set (the situation of the paper's Figure 1), else the first episode.
        let probe = planners
            .iter()
            .position(|p| !p.name().starts_with("g2sd"))
            .unwrap_or(0);
        let pick = (0..set.len())
            .filter(|&i| plans.iter().all(|p| p[i].is_some()))
            .min_by(|&a, &b| {
                let spec = |i: usize| plans[probe][i].as_ref().map_or(f64::INFINITY, |p| p.1);
                spec(a).total_cmp(&spec(b))
            });
        if let Some(i) = pick {
            examples.push(crate::report::results::ExamplePlans {
                scene: scene.name.clone(),
                episode: i,
                start: set[i].start,
                goal: set[i].goal,
                plans: planners
                    .iter()
                    .zip(&plans)
                    .filter_map(|(pl, p)| {
                        p[i].clone().map(|(path, spec, outcome)| {
                            (pl.name().to_string(), path, spec, outcome)
                        })
                    })
                    .collect(),
            });
        }
    }
    Ok(crate::report::results::PlannerSection {
        model: model.display().to_string(),
        model_step,
        seed,
        summaries,
        examples,
    })
}

/// Sizes of the analysis stage.
#[derive(Debug, Clone, Copy)]
pub struct AnalysisConfig {
    /// Evaluation episodes for the rupture measurement.
    pub episodes: usize,
    /// Pairs of consecutive segments for the bridge diagnostics.
    pub pairs: usize,
    /// Samples of each segment.
    pub samples: usize,
    /// Seed of the episodes, the bank and the segments.
    pub seed: u64,
}

/// The empirical checks on the planner: rupture dominance of Truncated, CG and SafeDiffuser-RoS
/// on `episodes` evaluation episodes of `scene` (with the normal-direction proxy over 4096
/// training windows of 8 states of `data`, when given), and the bridge diagnostics of `pairs`
/// pairs of consecutive G2SD segments (`samples` each, `N = 32`, 199 bootstrap sets).
///
/// # Errors
/// [`ReportError::Stage`] when the model cannot be loaded or sampling fails.
pub fn analysis_stage(
    graph: &LatentGraph,
    model: &Path,
    scene: &Scene,
    config: &AnalysisConfig,
    data: Option<&crate::dataset::Dataset>,
) -> Result<crate::report::results::AnalysisSection, ReportError> {
    let &AnalysisConfig {
        episodes,
        pairs,
        samples,
        seed,
    } = config;
    use crate::analysis::{BridgesConfig, RuptureConfig, bridges_study, rupture_study};
    let err = stage_err("analysis");
    let rupture = rupture_study(model, scene, &RuptureConfig::paper(episodes, seed), data)
        .map_err(|e| err(e.to_string()))?
        .methods
        .into_iter()
        .map(|m| (m.method, m.summary))
        .collect();
    let diffusion =
        crate::diffusion::DiffusionModel::load(model).map_err(|e| err(e.to_string()))?;
    let config = BridgesConfig {
        pairs,
        samples,
        segment_len: 32,
        bootstrap: 199,
        seed,
    };
    let mut bridges = bridges_study(graph, &diffusion, &config)
        .map_err(|e| err(e.to_string()))?
        .report;
    bridges.per_pair.clear();
    Ok(crate::report::results::AnalysisSection {
        model_step: diffusion.step,
        scene: scene.name.clone(),
        episodes,
        rupture,
        bridges,
    })
}
