//! The method table: every planner the toolkit measures, by name, and the one factory that
//! assembles each from its model files. `g2sd plan`, `g2sd eval`, `g2sd analyze` and
//! `g2sd reproduce` all build their planners here, so a method means the same planner
//! everywhere.

use std::path::{Path, PathBuf};

use super::{
    DiffuserPlanner, G2SD_EXTENDED, G2sdConfig, G2sdPlanner, HierarchicalPlanner,
    KinematicRefinement, PlanError, Planner, Refined, SafetyMethod,
};
use crate::diffusion::{DiffusionError, DiffusionModel};
use crate::env::Scene;
use crate::graph::{GraphError, LatentGraph};
use crate::vq::{VqError, VqVae};

/// The planners `plan` and `eval` know, by name.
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
pub const TABLE1_METHODS: [&str; 7] = [
    "diffuser",
    "truncated",
    "cg",
    "safediffuser",
    "safediffuser-res",
    "hd",
    "g2sd",
];

/// Errors of method selection and planner assembly.
#[derive(Debug, thiserror::Error)]
pub enum MethodError {
    /// A method name the table does not hold.
    #[error("unknown method {name:?}; available: all, {}", METHODS.join(", "))]
    Unknown {
        /// The name given.
        name: String,
    },
    /// A method list with no method in it.
    #[error("--methods names no method; use all or some of {}", METHODS.join(", "))]
    Empty,
    /// A graph built with another VQ-VAE than the one given.
    #[error(
        "{graph} was built with VQ-VAE {expected} but {vqvae} is {found}; rebuild the graph with \
         `g2sd graph build`"
    )]
    EncoderMismatch {
        /// The graph file.
        graph: String,
        /// The encoder hash the graph records.
        expected: String,
        /// The VQ-VAE file.
        vqvae: String,
        /// That file's content hash.
        found: String,
    },
    /// A model file that cannot be used.
    #[error(transparent)]
    Diffusion(#[from] DiffusionError),
    /// A graph file that cannot be used.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// A VQ-VAE file that cannot be used.
    #[error(transparent)]
    Vq(#[from] VqError),
    /// The planner refused its inputs.
    #[error(transparent)]
    Plan(Box<PlanError>),
    /// A second model for the low-noise steps that does not fit the main one.
    #[error("--low-noise-model {path}: {source}")]
    LowNoise {
        /// The expert's file.
        path: String,
        /// Why it does not fit.
        source: Box<PlanError>,
    },
}

impl From<PlanError> for MethodError {
    fn from(e: PlanError) -> Self {
        Self::Plan(Box::new(e))
    }
}

/// The method list of a `--methods` value: comma-separated names, `all` expanded to
/// [`TABLE1_METHODS`].
///
/// # Errors
/// [`MethodError::Unknown`] for a name not in [`METHODS`], [`MethodError::Empty`] for an empty
/// list.
pub fn method_list(spec: &str) -> Result<Vec<String>, MethodError> {
    let mut out = Vec::new();
    for m in spec.split(',').map(str::trim).filter(|m| !m.is_empty()) {
        if m == "all" {
            out.extend(TABLE1_METHODS.iter().map(|s| s.to_string()));
        } else if METHODS.contains(&m) {
            out.push(m.to_string());
        } else {
            return Err(MethodError::Unknown { name: m.into() });
        }
    }
    if out.is_empty() {
        return Err(MethodError::Empty);
    }
    Ok(out)
}

/// The model files planners are assembled from; [`Default`] gives the shipped ones.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFiles {
    /// The latent graph (G2SD).
    pub graph: PathBuf,
    /// The VQ-VAE the graph was built with (G2SD).
    pub vqvae: PathBuf,
    /// The diffusion model (G2SD and the Diffuser family).
    pub diffusion: PathBuf,
    /// The Hierarchical Diffuser's high level.
    pub hd_high: PathBuf,
    /// The Hierarchical Diffuser's low level.
    pub hd_low: PathBuf,
}

impl Default for ModelFiles {
    fn default() -> Self {
        Self {
            graph: "models/graph.json".into(),
            vqvae: "models/vqvae.safetensors".into(),
            diffusion: "models/diffusion.safetensors".into(),
            hd_high: "models/hd-high-d4rl.safetensors".into(),
            hd_low: "models/hd-low.safetensors".into(),
        }
    }
}

/// How the planners are set up beyond their model files.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerOptions {
    /// G2SD's settings (the paper's by default).
    pub g2sd: G2sdConfig,
    /// G2SD only: a second model serving the reverse steps `t < below`.
    pub low_noise: Option<(PathBuf, usize)>,
    /// Refine every plan before it is tracked (any method; beyond the paper).
    pub refinement: Option<KinematicRefinement>,
    /// Name the refined planner as the extended G2SD ([`G2SD_EXTENDED`]) rather than
    /// `<method>+refined`.
    pub extended_name: bool,
    /// The Hierarchical Diffuser's sampling shards.
    pub hd_shards: usize,
    /// The plan horizon of Diffuser and its safety variants.
    pub horizon: usize,
}

impl Default for PlannerOptions {
    fn default() -> Self {
        Self {
            g2sd: G2sdConfig::default(),
            low_noise: None,
            refinement: None,
            extended_name: false,
            hd_shards: 1,
            horizon: super::DIFFUSER_HORIZON,
        }
    }
}

impl PlannerOptions {
    /// The extended G2SD's options ([`G2sdConfig::extended`] with
    /// [`KinematicRefinement::extended`]), as `--extended` sets them.
    pub fn extended() -> Self {
        Self {
            g2sd: G2sdConfig::extended(),
            refinement: Some(KinematicRefinement::extended()),
            extended_name: true,
            ..Self::default()
        }
    }
}

/// Loads a graph and the VQ-VAE it was built with, refusing a pair whose hashes differ.
///
/// # Errors
/// File errors of either, and [`MethodError::EncoderMismatch`].
pub fn load_graph_and_vqvae(
    graph: &Path,
    vqvae: &Path,
) -> Result<(LatentGraph, VqVae), MethodError> {
    let g = LatentGraph::load(graph)?;
    let (vq, _) = VqVae::load(vqvae)?;
    let hash = vq.content_hash()?;
    if g.check_encoder(&hash).is_err() {
        return Err(MethodError::EncoderMismatch {
            graph: graph.display().to_string(),
            expected: g.encoder_hash,
            vqvae: vqvae.display().to_string(),
            found: hash,
        });
    }
    Ok((g, vq))
}

/// The latent graph of `vq` on `data`: every row encoded, the graph built on the VQ-VAE's
/// prototypes and stamped with its content hash (so that [`load_graph_and_vqvae`] accepts the
/// pair), then annotated with each of `scenes`.
///
/// # Errors
/// Encoder and graph errors.
pub fn build_graph(
    data: &crate::dataset::Dataset,
    vq: &VqVae,
    config: crate::graph::GraphConfig,
    scenes: &[Scene],
) -> Result<LatentGraph, MethodError> {
    let codes = vq.encode(&crate::vq::dataset_states(data))?;
    let mut graph =
        LatentGraph::build(data, &codes, &vq.prototypes()?, config, &vq.content_hash()?)?;
    for scene in scenes {
        graph.annotate(data, &codes, scene)?;
    }
    Ok(graph)
}

/// The planner named `method` for `scene`, assembled from `files` with `options`, wrapped in its
/// refinement when the options ask for one.
///
/// # Errors
/// [`MethodError::Unknown`] for a name not in [`METHODS`]; file and mismatch errors of the
/// models; the planners' own refusals.
pub fn build(
    method: &str,
    files: &ModelFiles,
    scene: &Scene,
    options: &PlannerOptions,
) -> Result<Box<dyn Planner>, MethodError> {
    let planner = build_unrefined(method, files, scene, options)?;
    refined(planner, scene, options)
}

/// G2SD on a graph and VQ-VAE already in memory (e.g. built by `reproduce --from-scratch`),
/// with the diffusion model and low-noise expert of `files` and `options`, refined as
/// [`build`] refines.
///
/// # Errors
/// As [`build`].
pub fn build_g2sd(
    graph: LatentGraph,
    vq: VqVae,
    files: &ModelFiles,
    scene: &Scene,
    options: &PlannerOptions,
) -> Result<Box<dyn Planner>, MethodError> {
    let planner = g2sd(graph, vq, files, scene, options)?;
    refined(Box::new(planner), scene, options)
}

/// `planner` wrapped in the refinement `options` ask for.
fn refined(
    planner: Box<dyn Planner>,
    scene: &Scene,
    options: &PlannerOptions,
) -> Result<Box<dyn Planner>, MethodError> {
    Ok(match &options.refinement {
        Some(r) if options.extended_name => {
            Box::new(Refined::named(planner, *r, scene.clone(), G2SD_EXTENDED)?)
        }
        Some(r) => Box::new(Refined::new(planner, *r, scene.clone())?),
        None => planner,
    })
}

fn g2sd(
    graph: LatentGraph,
    vq: VqVae,
    files: &ModelFiles,
    scene: &Scene,
    options: &PlannerOptions,
) -> Result<G2sdPlanner, MethodError> {
    let model = DiffusionModel::load(&files.diffusion)?;
    let mut planner = G2sdPlanner::new(graph, vq, model, scene.clone(), options.g2sd)?;
    if let Some((path, below)) = &options.low_noise {
        let low = DiffusionModel::load(path)?;
        planner = planner
            .with_low_noise_expert(&low, *below)
            .map_err(|source| MethodError::LowNoise {
                path: path.display().to_string(),
                source: Box::new(source),
            })?;
    }
    Ok(planner)
}

fn build_unrefined(
    method: &str,
    files: &ModelFiles,
    scene: &Scene,
    options: &PlannerOptions,
) -> Result<Box<dyn Planner>, MethodError> {
    match method {
        "g2sd" => {
            let (graph, vq) = load_graph_and_vqvae(&files.graph, &files.vqvae)?;
            Ok(Box::new(g2sd(graph, vq, files, scene, options)?))
        }
        "hd" => Ok(Box::new(
            HierarchicalPlanner::new(
                DiffusionModel::load(&files.hd_high)?,
                DiffusionModel::load(&files.hd_low)?,
            )?
            .with_shards(options.hd_shards),
        )),
        other => match SafetyMethod::from_name(other) {
            Some(safety) => Ok(Box::new(DiffuserPlanner::new(
                DiffusionModel::load(&files.diffusion)?,
                scene,
                safety,
                options.horizon,
            )?)),
            None => Err(MethodError::Unknown { name: other.into() }),
        },
    }
}
