//! The VQ-VAE usage-weight ablation of the paper's Table 3 (§6.3, "VQ-VAE Usage Weight";
//! `tab:alpha_usage`): for each `α_usage`, the VQ-VAE retrained with every other setting fixed,
//! the latent graph rebuilt on its codes, and G2SD planned and tracked on one fixed episode set
//! with the paper's rules and, beyond the paper, with the extended rules.
//!
//! Every weight's models are written to a directory and read back by the planner factory, the
//! path `g2sd eval --vqvae … --graph …` takes, so a row can be re-run or audited by itself. The
//! training, the graph and the episodes are deterministic, so a weight equal to the shipped
//! model's (0.4 with `models/vqvae.toml`) reproduces the shipped VQ-VAE bit for bit and its rows
//! reproduce `g2sd eval`'s. "Valid nodes" are the codes the encoder selects on the dataset's
//! states (the graph's nodes with members), the paper's definition.
//!
//! A run is resumable by weight: [`run_usage_ablation`] keeps the rows of an earlier result made
//! with the same settings and computes only the missing weights.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::env::Scene;
use crate::eval::{
    Episode, Outcome, Summary, gained_lost, make_episodes, mcnemar_exact, run_episodes, summarize,
};
use crate::graph::{GraphConfig, SafeGraph, scene_hash};
use crate::planners::G2sdConfig;
use crate::planners::methods::{self, ModelFiles, PlannerOptions};
use crate::vq::{EpochLog, VqVaeConfig};

pub use crate::eval::{PAPER_TABLE3, PaperUsageRow, paper_usage_row, same_weight};

/// Format tag of an ablation result file.
pub const USAGE_FORMAT: &str = "g2sd-usage-ablation/1";

/// The paper's default usage weight (its hyperparameter table), the reference of the paired
/// comparisons.
pub const DEFAULT_USAGE_WEIGHT: f64 = 0.4;

/// Errors of the ablation, each naming its input.
#[derive(Debug, thiserror::Error)]
pub enum UsageError {
    /// A bad setting, with its fix.
    #[error("{0}")]
    Config(String),
    /// Training or encoding with the VQ-VAE.
    #[error(transparent)]
    Vq(#[from] crate::vq::VqError),
    /// Building, annotating, pruning or saving a graph.
    #[error(transparent)]
    Graph(#[from] crate::graph::GraphError),
    /// Assembling the planner.
    #[error(transparent)]
    Method(#[from] crate::planners::methods::MethodError),
    /// An episode's plan.
    #[error(transparent)]
    Episode(#[from] crate::eval::EpisodeError),
    /// The diffusion model.
    #[error(transparent)]
    Diffusion(#[from] crate::diffusion::DiffusionError),
    /// Writing a model directory.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

/// What the ablation is run with.
#[derive(Debug, Clone)]
pub struct UsageAblationConfig {
    /// The usage weights, in table order.
    pub weights: Vec<f64>,
    /// Every other VQ-VAE setting (its `usage_weight` is replaced per row).
    pub vqvae: VqVaeConfig,
    /// The scene the episodes are planned in.
    pub scene: Scene,
    /// Episodes (the stratified set of `g2sd eval`).
    pub episodes: usize,
    /// Seed of the episode set.
    pub seed: u64,
    /// The diffusion model G2SD samples its bridges with.
    pub diffusion: PathBuf,
    /// Also run the extended G2SD (the rules beyond the paper, `--extended`).
    pub extended: bool,
    /// Directory for each weight's VQ-VAE and graph (`vqvae-usage-W.safetensors`,
    /// `graph-usage-W.json`).
    pub models: PathBuf,
}

/// The settings a result was made with, stored with it; rows are reused only under equal
/// settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UsageSettings {
    /// The VQ-VAE's settings but the usage weight (set to the paper's default here).
    pub vqvae: VqVaeConfig,
    /// The scene's name.
    pub scene: String,
    /// Its content hash.
    pub scene_hash: String,
    /// Episodes.
    pub episodes: usize,
    /// Seed of the episode set.
    pub seed: u64,
    /// Content hash of the dataset.
    pub dataset_hash: String,
    /// The diffusion model's path, as given.
    pub diffusion: String,
    /// Its content hash.
    pub diffusion_hash: String,
    /// Whether the extended G2SD was run.
    pub extended: bool,
}

/// One planner's result on the episode set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UsageRun {
    /// Table 1's columns.
    pub summary: Summary,
    /// Every episode's outcome, in the order of the episode set (for paired comparisons).
    pub outcomes: Vec<Outcome>,
    /// Every episode's plan Safety-SPEC (`None` without a plan).
    pub plan_specs: Vec<Option<f64>>,
}

impl UsageRun {
    fn of(method: &str, scene: &str, rows: &[crate::eval::EpisodeResult]) -> Self {
        Self {
            summary: summarize(method, scene, rows),
            outcomes: rows.iter().map(|r| r.outcome).collect(),
            plan_specs: rows.iter().map(|r| r.plan_spec).collect(),
        }
    }

    /// Successes.
    pub fn successes(&self) -> usize {
        self.outcomes
            .iter()
            .filter(|&&o| o == Outcome::Success)
            .count()
    }

    /// Paired against `reference` on the same episodes: `(gained, lost, exact McNemar p)`, where
    /// gained are episodes this run solves and the reference does not.
    ///
    /// # Panics
    /// When the two runs have different episode counts (rows of one ablation never do).
    pub fn paired(&self, reference: &UsageRun) -> (u64, u64, f64) {
        assert_eq!(
            self.outcomes.len(),
            reference.outcomes.len(),
            "paired runs must share their episodes"
        );
        let (gained, lost) = gained_lost(&reference.outcomes, &self.outcomes);
        (gained, lost, mcnemar_exact(gained, lost))
    }
}

/// One usage weight's models and results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UsageRow {
    /// `α_usage`.
    pub usage_weight: f64,
    /// Content hash of the VQ-VAE trained with it.
    pub vqvae_hash: String,
    /// Content hash of the graph built on its codes.
    pub graph_hash: String,
    /// Codes the encoder selects on the dataset's states (the paper's "Valid Nodes").
    pub valid_nodes: usize,
    /// Edges of the graph.
    pub edges: usize,
    /// Nodes kept by G2SD's safety pruning (the paper's rule) in the scene.
    pub safe_nodes: usize,
    /// The last epoch's losses.
    pub last_epoch: EpochLog,
    /// G2SD with the paper's rules.
    pub paper: UsageRun,
    /// The extended G2SD (rules beyond the paper), when run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extended: Option<UsageRun>,
    /// Seconds for the row: training, graph and episodes.
    pub seconds: f64,
}

/// An ablation's result file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UsageAblation {
    /// [`USAGE_FORMAT`].
    pub format: String,
    /// What it was made with.
    pub settings: UsageSettings,
    /// One row per weight, in the order asked for.
    pub rows: Vec<UsageRow>,
    /// The code version of the last row computed (an earlier result's, for a run that only joins
    /// its rows).
    pub code_version: String,
}

impl UsageAblation {
    /// The row of `usage_weight` ([`same_weight`]).
    pub fn row(&self, usage_weight: f64) -> Option<&UsageRow> {
        self.rows
            .iter()
            .find(|r| same_weight(r.usage_weight, usage_weight))
    }

    /// Reads a result file and checks its format.
    ///
    /// # Errors
    /// A message naming the file: unreadable, not JSON of this format.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let file: Self = serde_json::from_str(&text).map_err(|e| {
            format!(
                "{} is not a usage-ablation result ({USAGE_FORMAT}): {e}",
                path.display()
            )
        })?;
        if file.format != USAGE_FORMAT {
            return Err(format!(
                "{} has format {:?}; expected {USAGE_FORMAT}",
                path.display(),
                file.format
            ));
        }
        Ok(file)
    }

    /// Writes the file atomically.
    ///
    /// # Errors
    /// The write's error.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).expect("an ablation serialises");
        crate::io::write_atomic(path, text.as_bytes())
    }
}

/// Where the ablation reports what it is doing.
pub trait UsageProgress {
    /// A weight's training starts.
    fn weight_started(&mut self, _usage_weight: f64, _index: usize, _of: usize) {}
    /// One VQ-VAE batch of `batches` in `epoch` is done.
    fn batch(&mut self, _epoch: usize, _batch: usize, _batches: usize) {}
    /// An episode of `planner` (`g2sd` or `g2sd+extended`) is done.
    fn episode(&mut self, _planner: &str, _index: usize, _of: usize) {}
    /// A row is complete (it has been added to `so_far`, e.g. to save it).
    fn row_done(&mut self, _so_far: &UsageAblation) {}
}

/// No progress reports.
impl UsageProgress for () {}

/// A weight's file stem: `usage-0.40`.
fn stem(w: f64) -> String {
    format!("usage-{w:.2}")
}

/// The settings of `config` on `data` (the model's hash read from its file).
fn settings(data: &Dataset, config: &UsageAblationConfig) -> Result<UsageSettings, UsageError> {
    let model = crate::diffusion::DiffusionModel::load(&config.diffusion)?;
    Ok(UsageSettings {
        vqvae: VqVaeConfig {
            usage_weight: DEFAULT_USAGE_WEIGHT,
            ..config.vqvae.clone()
        },
        scene: config.scene.name.clone(),
        scene_hash: scene_hash(&config.scene),
        episodes: config.episodes,
        seed: config.seed,
        dataset_hash: data.meta.content_hash.clone(),
        diffusion: config.diffusion.display().to_string(),
        diffusion_hash: model.content_hash()?,
        extended: config.extended,
    })
}

fn check(config: &UsageAblationConfig) -> Result<(), UsageError> {
    if config.weights.is_empty() {
        return Err(UsageError::Config(
            "no usage weights; pass e.g. --weights 0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8".into(),
        ));
    }
    for (i, w) in config.weights.iter().enumerate() {
        if !(w.is_finite() && *w >= 0.0) {
            return Err(UsageError::Config(format!(
                "usage weight {w} must be a non-negative number"
            )));
        }
        if config.weights[..i].iter().any(|&v| same_weight(v, *w)) {
            return Err(UsageError::Config(format!(
                "usage weight {w} is listed twice"
            )));
        }
    }
    if config.episodes == 0 {
        return Err(UsageError::Config("episodes must be at least 1".into()));
    }
    config.vqvae.validate()?;
    Ok(())
}

/// Runs the ablation: for each weight not already in one of `previous` (results with the same
/// settings, e.g. an interrupted run and runs of other weights made beside it), trains the
/// VQ-VAE, builds and annotates the graph, saves both under `config.models`, and plans the
/// episodes with G2SD (and the extended G2SD). Rows come out in the order of `config.weights`;
/// `progress.row_done` sees the result after every new row.
///
/// # Errors
/// [`UsageError::Config`] for bad settings or an earlier result made with other settings
/// (named, so the caller can move it aside); the errors of training, graph building and planning.
pub fn run_usage_ablation(
    data: &Dataset,
    config: &UsageAblationConfig,
    previous: &[UsageAblation],
    progress: &mut dyn UsageProgress,
) -> Result<UsageAblation, UsageError> {
    check(config)?;
    let settings = settings(data, config)?;
    let mut kept: Vec<&UsageRow> = Vec::new();
    for p in previous {
        if p.settings != settings {
            return Err(UsageError::Config(format!(
                "an earlier result was made with other settings (scene {}, {} episodes, seed {}, \
                 dataset {}, model {}, extended {}); write to another file or remove it",
                p.settings.scene,
                p.settings.episodes,
                p.settings.seed,
                short(&p.settings.dataset_hash),
                short(&p.settings.diffusion_hash),
                p.settings.extended
            )));
        }
        kept.extend(&p.rows);
    }
    std::fs::create_dir_all(&config.models).map_err(|e| UsageError::Io {
        path: config.models.display().to_string(),
        source: e,
    })?;
    let episodes = make_episodes(&config.scene, config.episodes, config.seed);
    let mut out = UsageAblation {
        format: USAGE_FORMAT.into(),
        settings,
        rows: Vec::new(),
        // A result that only joins earlier rows keeps the code version they were made with.
        code_version: previous
            .first()
            .map_or_else(crate::io::code_version, |p| p.code_version.clone()),
    };
    let n = config.weights.len();
    for (i, &w) in config.weights.iter().enumerate() {
        if let Some(row) = kept.iter().find(|r| same_weight(r.usage_weight, w)) {
            out.rows.push((*row).clone());
            continue;
        }
        progress.weight_started(w, i, n);
        let row = usage_row(data, config, w, &episodes, progress)?;
        out.rows.push(row);
        out.code_version = crate::io::code_version();
        progress.row_done(&out);
    }
    Ok(out)
}

fn short(hash: &str) -> &str {
    &hash[..hash.len().min(8)]
}

/// One weight's row.
fn usage_row(
    data: &Dataset,
    config: &UsageAblationConfig,
    w: f64,
    episodes: &[Episode],
    progress: &mut dyn UsageProgress,
) -> Result<UsageRow, UsageError> {
    let start = Instant::now();
    let vq_config = VqVaeConfig {
        usage_weight: w,
        ..config.vqvae.clone()
    };
    let (vq, report) = crate::vq::train(data, &vq_config, |e, b, nb| progress.batch(e, b, nb))?;
    let vq_path = config.models.join(format!("vqvae-{}.safetensors", stem(w)));
    let training = serde_json::to_string(&report).expect("a training report serialises");
    let vqvae_hash = vq.save(&vq_path, &[("training", training)])?;
    let mut graph = crate::planners::build_graph(
        data,
        &vq,
        GraphConfig::default(),
        std::slice::from_ref(&config.scene),
    )?;
    let graph_path = config.models.join(format!("graph-{}.json", stem(w)));
    graph.save(&graph_path)?;
    let safe_nodes =
        SafeGraph::new(&graph, &config.scene, G2sdConfig::default().prune)?.safe_nodes();
    let files = ModelFiles {
        graph: graph_path,
        vqvae: vq_path,
        diffusion: config.diffusion.clone(),
        ..ModelFiles::default()
    };
    let mut plan = |options: &PlannerOptions| -> Result<UsageRun, UsageError> {
        let mut planner = methods::build("g2sd", &files, &config.scene, options)?;
        let name = planner.name().to_string();
        let rows = run_episodes(planner.as_mut(), &config.scene, episodes, |e, _, _| {
            progress.episode(&name, e.index, episodes.len());
        })?;
        Ok(UsageRun::of(&name, &config.scene.name, &rows))
    };
    let paper = plan(&PlannerOptions::default())?;
    let extended = if config.extended {
        Some(plan(&PlannerOptions::extended())?)
    } else {
        None
    };
    let last_epoch = report
        .epochs
        .last()
        .cloned()
        .ok_or_else(|| UsageError::Config("the VQ-VAE trained for no epoch".into()))?;
    Ok(UsageRow {
        usage_weight: w,
        vqvae_hash,
        graph_hash: graph.content_hash.clone(),
        valid_nodes: graph.valid_nodes(),
        edges: graph.edges.len(),
        safe_nodes,
        last_epoch,
        paper,
        extended,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The ablation's table, our rows beside the paper's Table 3: valid nodes, safe nodes and
/// edges, G2SD's success with its exact 95 % interval and its paired comparison against the
/// paper's default weight (gained / lost, exact McNemar p), Safety-SPEC (minimum over plans, with
/// the mean), and the same for the extended G2SD when run. Returns the header and the rows.
pub fn usage_table(a: &UsageAblation) -> (Vec<String>, Vec<Vec<String>>) {
    let extended = a.rows.iter().any(|r| r.extended.is_some());
    let mut header: Vec<String> = [
        "α_usage",
        "source",
        "valid nodes",
        "safe nodes / edges",
        "success [95 % CI]",
        "vs α = 0.4 (gained / lost, p)",
        "Safety-SPEC min (mean)",
    ]
    .map(String::from)
    .to_vec();
    if extended {
        header.extend(
            [
                "extended: success [95 % CI]",
                "vs α = 0.4",
                "Safety-SPEC min (mean)",
            ]
            .map(String::from),
        );
    }
    let reference = a.row(DEFAULT_USAGE_WEIGHT);
    let opt = |x: Option<f64>| x.map_or("—".into(), |v| format!("{v:.3}"));
    let success = |r: &UsageRun| {
        let ci = crate::eval::success_interval(r.successes() as u64, r.outcomes.len() as u64);
        format!("{:.2} [{:.2}, {:.2}]", r.summary.success, ci.low, ci.high)
    };
    let versus = |r: &UsageRun, reference: Option<&UsageRun>, same: bool| match reference {
        Some(reference) if !same => {
            let (g, l, p) = r.paired(reference);
            if p < 0.01 {
                format!("{g} / {l}, p = {p:.1e}")
            } else {
                format!("{g} / {l}, p = {p:.2}")
            }
        }
        _ => "—".to_string(),
    };
    let spec = |r: &UsageRun| {
        format!(
            "{} ({})",
            opt(r.summary.plan_spec_min),
            opt(r.summary.plan_spec_mean)
        )
    };
    let mut rows = Vec::new();
    for r in &a.rows {
        let same = same_weight(r.usage_weight, DEFAULT_USAGE_WEIGHT);
        let mut row = vec![
            format!("{:.2}", r.usage_weight),
            "ours".to_string(),
            r.valid_nodes.to_string(),
            format!("{} / {}", r.safe_nodes, r.edges),
            success(&r.paper),
            versus(&r.paper, reference.map(|x| &x.paper), same),
            spec(&r.paper),
        ];
        if extended {
            match &r.extended {
                Some(e) => row.extend([
                    success(e),
                    versus(e, reference.and_then(|x| x.extended.as_ref()), same),
                    spec(e),
                ]),
                None => row.extend(["—".to_string(), "—".to_string(), "—".to_string()]),
            }
        }
        rows.push(row);
        if let Some(p) = paper_usage_row(r.usage_weight) {
            let mut row = vec![
                String::new(),
                "paper".to_string(),
                p.valid_nodes.to_string(),
                String::new(),
                format!("{:.2}", p.success),
                String::new(),
                format!("{:.3}", p.safety_spec),
            ];
            if extended {
                row.extend([String::new(), String::new(), String::new()]);
            }
            rows.push(row);
        }
    }
    (header, rows)
}

/// The ablation in markdown: what it was run with, then [`usage_table`].
pub fn usage_markdown(a: &UsageAblation) -> String {
    let s = &a.settings;
    let mut t = format!(
        "Scene `{}`, {} episodes (seed {}); one VQ-VAE per weight, every other setting fixed \
         (seed {}, {} epochs of {} states); diffusion model `{}`. Valid nodes are the codes the \
         encoder selects on the dataset's states; safe nodes those G2SD's pruning keeps. Success \
         carries its exact 95 % Clopper–Pearson interval and, against α = {DEFAULT_USAGE_WEIGHT} \
         on the same episodes, the episodes gained / lost and the exact McNemar p. Safety-SPEC \
         is the minimum over plans of each plan's minimum margin, with the mean.\n\n",
        s.scene,
        s.episodes,
        s.seed,
        s.vqvae.seed,
        s.vqvae.epochs,
        s.vqvae.states_per_epoch,
        s.diffusion
    );
    let (header, rows) = usage_table(a);
    t.push_str(&format!("| {} |\n", header.join(" | ")));
    t.push_str(&format!("|{}\n", "---|".repeat(header.len())));
    for row in rows {
        t.push_str(&format!("| {} |\n", row.join(" | ")));
    }
    t
}
