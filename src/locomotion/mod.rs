//! Planning on the paper's locomotion benchmark (§6.2): Hopper and Walker2d under a roof.
//!
//! The specification is the project's locomotion spec; this module holds what does not need
//! MuJoCo: the Gaussian normaliser of Diffuser's locomotion setting, the training windows with
//! their start-and-end conditioning mix, the per-task denoiser presets, checkpoints and training
//! runs, and the planners (value-guided Diffuser and its roof operations, SHD, G2SD). The environments themselves are [`crate::env`]'s `locomotion` module (feature
//! `mujoco`).
//!
//! Locomotion checkpoints have their own formats, so the Maze2D checkpoints keep their bytes and
//! hashes, and a Maze2D model given to a locomotion command (or the reverse) is refused by name.

pub mod connectors;
pub mod edge_cache;
pub mod g2sd;
pub mod graph;
#[cfg(feature = "mujoco")]
pub mod methods;
pub mod model;
pub mod normalizer;
pub mod planner;
pub mod preset;
pub mod records;
pub mod results;
#[cfg(feature = "mujoco")]
pub mod rhc;
pub mod roof_filter;
pub mod shd;
pub mod training;
pub mod value_guide;
pub mod vq;
pub mod windows;

pub use connectors::Connector;
pub use edge_cache::{CacheKey, EDGE_CACHE_FORMAT, EdgeCache, EdgeSet};
pub use g2sd::{G2sdPlanner, G2sdStats, Grounding, stitch};
pub use graph::{CostWeights, LocoGraph, LocoNode, LocoRoute, RouteGoal, RouteRule, RouteTable};
pub use model::{LOCO_MODEL_FORMAT, LOCO_STATE_FORMAT, LocoDiffusionModel};
pub use normalizer::GaussianNormalizer;
pub use planner::{DiffuserPlanner, GuideSettings, LocoPlan, LocoPlanner, check_guide};
pub use preset::{LOCO_PRESET_NAMES, LocoDiffusionPreset, TASKS, TaskDims};
pub use roof_filter::{CgHeight, RoofColumns, RoofFilter, RoofOp, RoofSpec};
pub use shd::{ShdModels, ShdPlanner};
pub use training::{LocoTrainSummary, LocoTrainingRun, WindowShape, held_out_loss};
pub use value_guide::{
    VALUE_GUIDE_FORMAT, ValueGuideModel, ValueGuidePreset, ValueGuideRun, returns_to_go,
};
pub use vq::{LOCO_VQ_FORMAT, LocoVqVae, train_loco_vq};
pub use windows::{LocoWindows, episodes, split_episodes};
