//! `g2sd analyze`: empirical checks of the theory on the shipped models.
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde::Serialize;

use g2sd::analysis::{
    BridgesConfig, ManifoldConfig, RuptureConfig, SegmentsConfig, bridges_study, manifold_study,
    rupture_study, segments_study,
};
use g2sd::diffusion::DiffusionModel;
use g2sd::env::Scene;
use g2sd::planners::DIFFUSER_HORIZON;

use super::print_json;

/// `analyze` subcommands.
#[derive(Debug, Subcommand)]
pub enum AnalyzeCmd {
    /// Rupture dominance: the safety force against the learned score at every constraint-active
    /// state of guided sampling (Truncated, CG, SafeDiffuser) on the evaluation episodes.
    Rupture(RuptureArgs),
    /// Bridge diagnostics: repeated samples of consecutive G2SD segments on graph edges, tested
    /// against the Brownian-bridge assumptions of Theorem 2.
    Bridges(BridgesArgs),
    /// Theorem 2 on the planner: tube-violation frequency of anchored plans against the bound and
    /// the exact model probability, for several segment lengths on the same queries.
    Segments(SegmentsArgs),
    /// Distance of plans to the data: kinematic residual and nearest-training-window distance,
    /// per method, with the held-out data as baseline.
    Manifold(Box<ManifoldArgs>),
}

/// Arguments of `analyze manifold`.
#[derive(Debug, Args)]
pub struct ManifoldArgs {
    /// Comma-separated planners, or `all`.
    #[arg(long, default_value = "all")]
    methods: String,
    /// Episodes (the evaluation's).
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Seed of the episodes and the window sample.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Dataset the model was trained on (its training windows are the reference).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Window length L.
    #[arg(long, default_value_t = 16)]
    window: usize,
    /// Training windows in the reference sample.
    #[arg(long, default_value_t = 20_000)]
    bank: usize,
    #[command(flatten)]
    models: super::args::ModelArgs,
    /// Write the statistics here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn manifold(a: ManifoldArgs) -> anyhow::Result<ExitCode> {
    let data = g2sd::dataset::Dataset::load(&a.dataset).with_context(|| {
        format!(
            "{} is needed as the reference; make it with `g2sd dataset generate --out {}`",
            a.dataset.display(),
            a.dataset.display()
        )
    })?;
    let model = DiffusionModel::load(&a.models.model_path())?;
    let scene = Scene::load(&a.scene)?;
    let models = a.models.clone().resolved();
    let planners = g2sd::planners::method_list(&a.methods)?
        .into_iter()
        .map(|m| Ok((m.clone(), models.planner(&m, &scene)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let config = ManifoldConfig {
        episodes: a.episodes,
        seed: a.seed,
        window: a.window,
        bank: a.bank,
    };
    let out = manifold_study(&data, &model, &scene, planners, &config)?;
    // Written as a JSON value, keys sorted at every level, as the format has always been.
    save_and_show(
        &serde_json::to_value(&out)?,
        a.out.as_deref(),
        a.json,
        || out.markdown(),
    )
}

/// Arguments of `analyze segments`.
#[derive(Debug, Args)]
pub struct SegmentsArgs {
    /// Queries (the evaluation's episodes on the `free` scene).
    #[arg(long, default_value_t = 25)]
    queries: usize,
    /// Plans per query and segment length.
    #[arg(long, default_value_t = 4)]
    samples: usize,
    /// Segment lengths N (states); M = 256 / N.
    #[arg(long, value_delimiter = ',', default_value = "8,16,32,64")]
    lens: Vec<usize>,
    /// Tube half-width δ (world units, per coordinate).
    #[arg(long, default_value_t = 0.5)]
    delta: f64,
    /// Seed of the queries and the sampler.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Diffusion model.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Write the rows here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn segments(a: SegmentsArgs) -> anyhow::Result<ExitCode> {
    let config = SegmentsConfig {
        queries: a.queries,
        samples: a.samples,
        lens: a.lens,
        delta: a.delta,
        seed: a.seed,
    };
    let out = segments_study(&DiffusionModel::load(&a.model)?, &config)?;
    // Written as a JSON value, keys sorted at every level, as the format has always been.
    save_and_show(
        &serde_json::to_value(&out)?,
        a.out.as_deref(),
        a.json,
        || out.markdown(),
    )
}

/// Arguments of `analyze bridges`.
#[derive(Debug, Args)]
pub struct BridgesArgs {
    /// Pairs of consecutive graph edges `u → v → w`.
    #[arg(long, default_value_t = 50)]
    pairs: usize,
    /// Samples of each segment.
    #[arg(long, default_value_t = 50)]
    samples: usize,
    /// States per segment.
    #[arg(long, default_value_t = 32)]
    segment_len: usize,
    /// Parametric-bootstrap sets per pair for the variance-profile test.
    #[arg(long, default_value_t = 199)]
    bootstrap: usize,
    /// Seed of the pair choice, the sampler and the tests.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Latent graph (its decoded prototypes are the anchors).
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// Diffusion model.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Write the report here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn bridges(a: BridgesArgs) -> anyhow::Result<ExitCode> {
    let graph = g2sd::graph::LatentGraph::load(&a.graph)?;
    let model = DiffusionModel::load(&a.model)?;
    let config = BridgesConfig {
        pairs: a.pairs,
        samples: a.samples,
        segment_len: a.segment_len,
        bootstrap: a.bootstrap,
        seed: a.seed,
    };
    let out = bridges_study(&graph, &model, &config)?;
    save_and_show(&out, a.out.as_deref(), a.json, || out.markdown())
}

/// Arguments of `analyze rupture`.
#[derive(Debug, Args)]
pub struct RuptureArgs {
    /// Comma-separated guided methods.
    #[arg(long, default_value = "truncated,cg,safediffuser")]
    methods: String,
    /// Episodes (the evaluation's, same seed, same queries).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the episode set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Diffusion model.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Plan horizon.
    #[arg(long, default_value_t = DIFFUSER_HORIZON)]
    horizon: usize,
    /// Dataset of the normal-direction proxy's training windows (skipped when absent).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Proxy window length L (states around the waypoint); 0 skips the proxy.
    #[arg(long, default_value_t = 8)]
    proxy_window: usize,
    /// Training windows in the proxy's bank.
    #[arg(long, default_value_t = 4096)]
    proxy_bank: usize,
    /// Write the per-episode and overall statistics here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs an `analyze` subcommand.
pub fn run(cmd: AnalyzeCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        AnalyzeCmd::Rupture(a) => rupture(a),
        AnalyzeCmd::Bridges(a) => bridges(a),
        AnalyzeCmd::Segments(a) => segments(a),
        AnalyzeCmd::Manifold(a) => manifold(*a),
    }
}

fn rupture(a: RuptureArgs) -> anyhow::Result<ExitCode> {
    let scene = Scene::load(&a.scene)?;
    let data = if a.proxy_window == 0 {
        None
    } else if a.dataset.is_file() {
        Some(g2sd::dataset::Dataset::load(&a.dataset)?)
    } else {
        eprintln!(
            "note: no normal-direction proxy ({} missing; make it with `g2sd dataset generate`)",
            a.dataset.display()
        );
        None
    };
    let config = RuptureConfig {
        methods: a
            .methods
            .split(',')
            .map(str::trim)
            .filter(|m| !m.is_empty())
            .map(String::from)
            .collect(),
        episodes: a.episodes,
        seed: a.seed,
        horizon: a.horizon,
        proxy_window: a.proxy_window,
        proxy_bank: a.proxy_bank,
    };
    let out = rupture_study(&a.model, &scene, &config, data.as_ref())?;
    save_and_show(&out, a.out.as_deref(), a.json, || out.markdown())
}

/// Writes an analysis result to `path` (when given) and prints it: as one JSON object with
/// `json`, else its markdown.
fn save_and_show<T: Serialize>(
    out: &T,
    path: Option<&Path>,
    json: bool,
    markdown: impl FnOnce() -> String,
) -> anyhow::Result<ExitCode> {
    if let Some(path) = path {
        super::args::write_json(path, out)?;
        eprintln!("wrote {}", path.display());
    }
    if json {
        print_json(out)?;
    } else {
        print!("{}", markdown());
    }
    Ok(ExitCode::SUCCESS)
}
