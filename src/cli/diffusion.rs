//! `g2sd diffusion check`: a trained trajectory denoiser checked on held-out data and on its own
//! samples (the measurement is [`g2sd::analysis::denoiser`]).
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};

use g2sd::analysis::{DenoiserCheckConfig, check_denoiser};
use g2sd::dataset::Dataset;
use g2sd::diffusion::{DiffusionModel, Segmentation};

use super::args::emit;

/// Diffusion-model commands.
#[derive(Debug, Subcommand)]
pub enum DiffusionCmd {
    /// Check a trained model: held-out loss, and the kinematics, wall contacts and endpoints of
    /// conditioned samples at N = 32 and H = 384 against the data's own.
    Check(CheckArgs),
}

/// Arguments of `diffusion check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// Model file.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Dataset (safetensors); its held-out stretches supply the windows.
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Samples per horizon.
    #[arg(long, default_value_t = 4)]
    samples: usize,
    /// Held-out windows per horizon for the loss.
    #[arg(long, default_value_t = 256)]
    eval_windows: usize,
    /// Seed of windows, diffusion steps and noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Segmentation whose held-out paths supply the windows (goal-stretch or d4rl-target)
    /// [default: the model's own]; give the same one to compare two models on the same windows.
    #[arg(long, value_parser = parse_segmentation)]
    segmentation: Option<Segmentation>,
    /// Evaluation-style queries at H = 384: start and goal at rest at positions drawn as the
    /// benchmark draws them (free cells of `--scene`, a quarter per distance band), unlike the
    /// held-out windows, whose endpoints are real moving states (0: none).
    #[arg(long, default_value_t = 8)]
    queries: usize,
    /// Scene of the evaluation-style queries.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
}

fn parse_segmentation(text: &str) -> Result<Segmentation, String> {
    [Segmentation::GoalStretch, Segmentation::D4rlTarget]
        .into_iter()
        .find(|s| s.name() == text)
        .ok_or_else(|| format!("unknown segmentation {text:?}; choose goal-stretch or d4rl-target"))
}

/// Runs a diffusion-model command.
pub fn run(cmd: DiffusionCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        DiffusionCmd::Check(a) => check(a),
    }
}

fn check(a: CheckArgs) -> anyhow::Result<ExitCode> {
    let model = DiffusionModel::load(&a.model)?;
    let data = Dataset::load(&a.dataset)?;
    if model.dataset_hash != data.meta.content_hash {
        eprintln!(
            "warning: the model was trained on dataset {}, not on {} ({})",
            model.dataset_hash,
            a.dataset.display(),
            data.meta.content_hash
        );
    }
    let config = DenoiserCheckConfig {
        segmentation: a.segmentation,
        eval_windows: a.eval_windows,
        samples: a.samples,
        queries: a.queries,
        scene: a.scene.clone(),
        seed: a.seed,
    };
    let report = check_denoiser(&model, &a.model.display().to_string(), &data, &config)?;
    emit(a.json, &report, || report.summary())
}
