//! g2sd: the Graph-Guided Safe Diffuser planner, its baselines, a faithful Maze2D-large
//! environment, and machine-checked verification of the paper's theory.

#![warn(missing_docs)]

pub mod ablation;
pub mod analysis;
pub mod certify;
pub mod dataset;
pub mod diffusion;
pub mod env;
pub mod eval;
pub mod graph;
pub mod io;
pub mod locomotion;
pub mod nn;
pub mod planners;
pub mod qp;
pub mod report;
pub mod reproduce;
pub mod rl;
pub mod vq;
