//! Arguments and output helpers shared by several commands: the model files and planner flags,
//! the pruning flags, `x,y` pairs, and JSON-or-text output. Command files import these, never
//! each other.
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use serde::Serialize;

use g2sd::env::Scene;
use g2sd::graph::{PruneConfig, PrunePolicy};
use g2sd::io::write_atomic;
use g2sd::planners::{
    AnchorVelocities, DIFFUSER_HORIZON, G2sdConfig, Grounding, KinematicRefinement, ModelFiles,
    Planner, PlannerOptions,
};

use g2sd::diffusion::{TrainSummary, TrainingEvent, TrainingRun};

use super::{print_json, progress_bar};

/// Why a locomotion command stops in a build without the `mujoco` feature, and the two steps
/// that enable it.
#[cfg_attr(feature = "mujoco", allow(dead_code))]
pub(crate) const NEEDS_MUJOCO: &str = "locomotion (Hopper, Walker2d) needs MuJoCo, which this build \
    leaves out: run scripts/setup-mujoco, then build with `cargo build --release --features mujoco`";

/// The shipped models a planner is assembled from.
#[derive(Debug, Clone, Args)]
pub struct ModelArgs {
    /// Latent graph.
    #[arg(long, default_value = "models/graph.json")]
    pub(crate) graph: PathBuf,
    /// VQ-VAE the graph was built with.
    #[arg(long, default_value = "models/vqvae.safetensors")]
    pub(crate) vqvae: PathBuf,
    /// Diffusion model.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    pub(crate) model: PathBuf,
    /// G2SD segment length N.
    #[arg(long, default_value_t = 32)]
    pub(crate) segment_len: usize,
    /// Hierarchical Diffuser's high-level (subgoal) model (default: trained on Diffuser's path
    /// segmentation, `d4rl-target`; `models/hd-high.safetensors` is the goal-stretch one).
    #[arg(long, default_value = "models/hd-high-d4rl.safetensors")]
    pub(crate) hd_high: PathBuf,
    /// Hierarchical Diffuser's low-level (segment) model.
    #[arg(long, default_value = "models/hd-low.safetensors")]
    pub(crate) hd_low: PathBuf,
    /// Plan horizon H of Diffuser and its safety variants.
    #[arg(long, default_value_t = DIFFUSER_HORIZON)]
    pub(crate) horizon: usize,
    /// How G2SD grounds interior route nodes: prototype (the paper's D(z)), member-mean, or
    /// edge-support (dataset states joined by the route edges' observed N-step transitions).
    #[arg(long, default_value = "prototype")]
    pub(crate) grounding: String,
    /// Cut G2SD's (and HD's low-level) batch of segments into this many parts sampled in
    /// parallel, one thread each (use with RAYON_NUM_THREADS ≥ 2). Plans depend on it in the last bits, never on the
    /// thread count; 1 samples the batch whole, as the stored results were.
    #[arg(long, default_value_t = 1)]
    pub(crate) shards: usize,
    /// G2SD only: candidates sampled per segment in the same batch; each segment keeps the one
    /// with the fewest waypoints in a wall or below the safety threshold, then the smallest
    /// kinematic residual. 1 is the paper's G2SD.
    #[arg(long, default_value_t = 1)]
    pub(crate) candidates: usize,
    /// G2SD only, beyond the paper: when the first (last) bridge would cover more than this
    /// distance, also ground the route's start (goal) node, so that bridge is split at that
    /// node's state (`planners::EndpointAnchors`). Pairs with --max-prototype-gap.
    #[arg(long)]
    pub(crate) endpoint_gap: Option<f64>,
    /// G2SD only, beyond the paper: which interior anchors keep their velocity pinned: pinned
    /// (the paper: all), free (none: positions only), or opposed (free where the grounded
    /// velocity points against the route).
    #[arg(long, default_value = "pinned")]
    pub(crate) anchor_velocities: String,
    /// G2SD only, beyond the paper: skip an interior anchor where the route doubles back, when
    /// its neighbours lie within this distance and (under --wall-clearance) see each other.
    #[arg(long)]
    pub(crate) skip_backtracks: Option<f64>,
    /// G2SD only, beyond the paper: answer "no safe route" when start and goal lie in different
    /// components of the scene's free space (`eval::FreeSpace`), instead of planning along a
    /// graph edge through a passage narrower than the ball.
    #[arg(long)]
    pub(crate) check_free_path: bool,
    /// G2SD only: a second diffusion model (same dataset, schedule and normaliser, typically
    /// trained with `predict_epsilon`) that serves the low-noise reverse steps t < --low-noise-below.
    #[arg(long)]
    pub(crate) low_noise_model: Option<PathBuf>,
    /// With `--low-noise-model`: the switch step K (the low-noise model serves t < K).
    #[arg(long, default_value_t = 16)]
    pub(crate) low_noise_below: usize,
    #[command(flatten)]
    pub(crate) prune: PruneArgs,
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
    pub(crate) extended: bool,
    /// Refine every plan before it is tracked (an extension beyond the paper): smooth its path,
    /// re-time it within a speed and acceleration limit, and give it Euler-consistent velocities
    /// (`planners::refine`). The method is then named `<method>+refined` in results.
    #[arg(long)]
    pub(crate) refine: bool,
    /// With `--refine`: weight λ of the smoother's squared second differences.
    #[arg(long, default_value_t = KinematicRefinement::default().smoothing)]
    pub(crate) refine_smoothing: f64,
    /// With `--refine`: top speed of the re-timed plan (world units/s, at most 5).
    #[arg(long, default_value_t = KinematicRefinement::default().max_speed)]
    pub(crate) refine_max_speed: f64,
    /// With `--refine`: largest change of speed along the path (world units/s², below 23.9).
    #[arg(long, default_value_t = KinematicRefinement::default().max_accel)]
    pub(crate) refine_max_accel: f64,
    /// With `--refine`: also limit the acceleration across the path (world units/s², below
    /// 23.9), slowing tight turns to √(a/κ). Off unless given.
    #[arg(long)]
    pub(crate) refine_max_lateral_accel: Option<f64>,
    /// With `--refine`: keep the smoothed path's interior at least this far from every wall
    /// (world units; the ball's radius is 0.1, and the clearance must stay at or below 0.45,
    /// under half a corridor), pushing it out where it comes closer. Off unless given.
    #[arg(long)]
    pub(crate) refine_wall_clearance: Option<f64>,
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
    pub(crate) fn refinement(&self) -> Option<KinematicRefinement> {
        self.refine.then_some(KinematicRefinement {
            smoothing: self.refine_smoothing,
            max_speed: self.refine_max_speed,
            max_accel: self.refine_max_accel,
            max_lateral_accel: self.refine_max_lateral_accel,
            wall_clearance: self.refine_wall_clearance,
        })
    }

    /// The low-noise expert and its switch step, as recorded in results.
    pub(crate) fn low_noise_record(&self) -> Option<LowNoiseRecord> {
        self.low_noise_model.as_ref().map(|p| LowNoiseRecord {
            model: p.display().to_string(),
            below: self.low_noise_below,
        })
    }
}

impl ModelArgs {
    /// G2SD's settings beyond the paper's, for the `eval` results; `None` with the defaults.
    pub(crate) fn g2sd_variant_record(&self) -> Option<G2sdVariantRecord> {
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
pub(crate) struct G2sdVariantRecord {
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
pub(crate) struct LowNoiseRecord {
    /// The expert's model file.
    model: String,
    /// It served the reverse steps t < below.
    below: usize,
}

impl ModelArgs {
    /// The model files these arguments name.
    pub(crate) fn files(&self) -> ModelFiles {
        ModelFiles {
            graph: self.graph.clone(),
            vqvae: self.vqvae.clone(),
            diffusion: self.model.clone(),
            hd_high: self.hd_high.clone(),
            hd_low: self.hd_low.clone(),
        }
    }

    /// The planner named `method`, built by the library's method table
    /// ([`g2sd::planners::build`]) from these arguments; flags that do not apply to `method`
    /// are refused with the flag named.
    pub(crate) fn planner(&self, method: &str, scene: &Scene) -> anyhow::Result<Box<dyn Planner>> {
        let refinement = self.refinement();
        if let Some(r) = &refinement {
            r.validate().context(
                "--refine-smoothing, --refine-max-speed, --refine-max-accel, \
                 --refine-max-lateral-accel, --refine-wall-clearance",
            )?;
        } else if self.refine_max_lateral_accel.is_some()
            || self.refine_wall_clearance.is_some()
            || self.refine_smoothing != KinematicRefinement::default().smoothing
            || self.refine_max_speed != KinematicRefinement::default().max_speed
            || self.refine_max_accel != KinematicRefinement::default().max_accel
        {
            bail!(
                "--refine-smoothing, --refine-max-speed, --refine-max-accel, \
                 --refine-max-lateral-accel and --refine-wall-clearance need --refine"
            );
        }
        let g2sd_only = [
            ("--extended", self.extended),
            ("--candidates", self.candidates != 1),
            ("--endpoint-gap", self.endpoint_gap.is_some()),
            ("--skip-backtracks", self.skip_backtracks.is_some()),
            ("--check-free-path", self.check_free_path),
            ("--anchor-velocities", self.anchor_velocities != "pinned"),
            ("--low-noise-model", self.low_noise_model.is_some()),
        ];
        if method != "g2sd" {
            if let Some((flag, _)) = g2sd_only.iter().find(|(_, set)| *set) {
                bail!(
                    "{flag} applies to G2SD only, not to {method:?}; drop it or run --method g2sd"
                );
            }
        }
        let grounding = match self.grounding.as_str() {
            "prototype" => Grounding::Prototype,
            "member-mean" => Grounding::MemberMean,
            "edge-support" => Grounding::EdgeSupport,
            other => {
                bail!("unknown grounding {other:?}; use prototype, member-mean or edge-support")
            }
        };
        let anchor_velocities =
            AnchorVelocities::from_name(&self.anchor_velocities).with_context(|| {
                format!(
                    "unknown --anchor-velocities {:?}; use pinned, free or opposed",
                    self.anchor_velocities
                )
            })?;
        let options = PlannerOptions {
            g2sd: G2sdConfig {
                segment_len: self.segment_len,
                prune: self.prune.config()?,
                grounding,
                shards: self.shards.max(1),
                candidates: self.candidates,
                endpoint_gap: self.endpoint_gap,
                anchor_velocities,
                skip_backtracks: self.skip_backtracks,
                check_free_path: self.check_free_path,
            },
            low_noise: self
                .low_noise_model
                .clone()
                .map(|p| (p, self.low_noise_below)),
            refinement,
            extended_name: self.extended,
            hd_shards: self.shards,
            horizon: self.horizon,
        };
        Ok(g2sd::planners::build(
            method,
            &self.files(),
            scene,
            &options,
        )?)
    }
}

/// Pruning flags shared by `route` and the planners.
#[derive(Debug, Clone, Args)]
pub struct PruneArgs {
    /// Node rule: prototype (the paper) or members (every member state).
    #[arg(long, default_value = "prototype")]
    policy: String,
    /// Keep edges whose supporting windows leave the safe set (the paper's rule).
    #[arg(long)]
    no_edge_pruning: bool,
    /// Minimum safety margin of a node.
    #[arg(long, default_value_t = 0.0)]
    threshold: f64,
    /// Beyond the paper: drop edges whose end prototypes lie farther apart than this (a 32-step
    /// bridge travels at most about 1.67).
    #[arg(long)]
    max_prototype_gap: Option<f64>,
    /// Beyond the paper: drop nodes whose prototype, and edges whose prototypes' straight line,
    /// come closer than this to a wall (the ball's radius is 0.1).
    #[arg(long)]
    wall_clearance: Option<f64>,
}

impl PruneArgs {
    /// Sets the reach and wall rules (`--max-prototype-gap`, `--wall-clearance`).
    pub(crate) fn set_map_rules(
        &mut self,
        max_prototype_gap: Option<f64>,
        wall_clearance: Option<f64>,
    ) {
        self.max_prototype_gap = max_prototype_gap;
        self.wall_clearance = wall_clearance;
    }

    /// The pruning settings.
    pub fn config(&self) -> anyhow::Result<PruneConfig> {
        let policy = match self.policy.as_str() {
            "prototype" => PrunePolicy::Prototype,
            "members" => PrunePolicy::Members,
            other => bail!("unknown pruning policy {other:?}; use prototype or members"),
        };
        if !self.threshold.is_finite() {
            bail!("the pruning threshold must be a finite number");
        }
        if let Some(c) = self.wall_clearance {
            if !(c.is_finite() && c > 0.0) {
                bail!("--wall-clearance must be a positive distance, not {c}");
            }
        }
        if let Some(g) = self.max_prototype_gap {
            if !(g.is_finite() && g > 0.0) {
                bail!("--max-prototype-gap must be a positive number, not {g}");
            }
        }
        Ok(PruneConfig {
            policy,
            prune_edges: !self.no_edge_pruning,
            threshold: self.threshold,
            max_prototype_gap: self.max_prototype_gap,
            wall_clearance: self.wall_clearance,
        })
    }
}

/// Parses `x,y` into two finite numbers.
pub fn parse_pair(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [a, b] = parts.as_slice() else {
        return Err(format!("expected two numbers as x,y, got {s:?}"));
    };
    let parse = |t: &str| {
        t.parse::<f64>()
            .map_err(|_| format!("{t:?} is not a number"))
            .and_then(|v| {
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(format!("{t:?} is not finite"))
                }
            })
    };
    Ok([parse(a)?, parse(b)?])
}

/// Prints `value` as JSON or `text()` as a line.
pub(crate) fn emit<T: Serialize>(
    json: bool,
    value: &T,
    text: impl FnOnce() -> String,
) -> anyhow::Result<ExitCode> {
    if json {
        print_json(value)?;
    } else {
        println!("{}", text());
    }
    Ok(ExitCode::SUCCESS)
}

/// Writes `value` as pretty JSON, atomically.
pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    write_atomic(path, serde_json::to_string_pretty(value)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Trains `run` to step `target` ([`TrainingRun::train_to`]), with a progress bar and the loss
/// every `curve_every` steps on stderr.
pub(crate) fn train_with_progress(
    run: &mut TrainingRun<'_>,
    target: usize,
    out: &Path,
    state: &Path,
) -> anyhow::Result<TrainSummary> {
    let start_step = run.steps();
    let preset = run.preset();
    let params = run.trainer().params().num_params();
    eprintln!(
        "training preset {:?}: {params} parameters, steps {start_step} → {target}, horizons {:?}",
        preset.name,
        preset
            .horizons
            .iter()
            .map(|h| (h.horizon, h.batch))
            .collect::<Vec<_>>()
    );
    let bar = progress_bar(target.saturating_sub(start_step) as u64, "steps");
    let summary = run.train_to(target, out, state, training_events(&bar, out, state))?;
    bar.finish_and_clear();
    Ok(summary)
}

/// The progress display of a training run: the bar advances per step, curve points and saves are
/// printed above it.
pub(crate) fn training_events<'a>(
    bar: &'a indicatif::ProgressBar,
    out: &'a Path,
    state: &'a Path,
) -> impl FnMut(TrainingEvent) + 'a {
    move |event| match event {
        TrainingEvent::Step { .. } => bar.inc(1),
        TrainingEvent::Curve {
            step,
            loss,
            steps_per_second,
        } => bar
            .suspend(|| eprintln!("step {step:7}: loss {loss:.5} ({steps_per_second:.2} steps/s)")),
        TrainingEvent::Saved { step } => bar.suspend(|| {
            eprintln!(
                "step {step:7}: wrote {} and {}",
                out.display(),
                state.display()
            )
        }),
    }
}
