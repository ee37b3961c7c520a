//! The integration tests, one module per file of this directory, built as one test binary: a
//! binary per file would link the whole library once per file, which dominated the suite's build
//! time. Run one file's tests with `cargo test --test integration FILE::` (e.g. `report::`).

// Helpers shared by several files; each file uses only some of them.
mod common;
#[allow(dead_code)]
#[path = "common/loco.rs"]
mod loco_data;
#[allow(dead_code)]
#[path = "common/plans.rs"]
mod plans;

mod analysis;
mod baselines;
mod cli_env;
mod dataset;
mod diffusion;
mod diffusion_training;
mod env_reference;
mod feasibility;
mod g2sd_planner;
mod graph_routing;
mod hierarchical;
mod layers;
mod loco_ablations;
mod loco_connectors;
mod loco_graph;
mod loco_models;
mod loco_rhc;
mod loco_roof;
mod loco_shd;
mod locomotion;
mod nn_ops;
mod noise_experts;
mod paired;
mod paper_tables;
mod refine;
mod report;
mod rl;
mod shards;
mod shipped_models;
mod temporal_unet;
mod usage_ablation;
mod verify;
mod vqvae;
mod winograd;
