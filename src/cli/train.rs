//! `g2sd train ...`: train the models.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};

use g2sd::dataset::Dataset;
use g2sd::vq::{VqVaeConfig, train};

use super::env::emit;
use super::progress_bar;

/// Training commands.
#[derive(Debug, Subcommand)]
pub enum TrainCmd {
    /// Train the VQ-VAE that discretises states into graph nodes.
    Vqvae(VqvaeArgs),
    /// Train the trajectory denoiser (Diffuser's U-Net) with resumable checkpoints.
    Diffusion(super::diffusion::TrainArgs),
}

/// Arguments of `train vqvae`.
#[derive(Debug, Args)]
pub struct VqvaeArgs {
    /// Dataset (safetensors).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Output checkpoint.
    #[arg(long, default_value = "models/vqvae.safetensors")]
    out: PathBuf,
    /// Settings as TOML (fields of the VQ-VAE config); flags below override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// States per epoch.
    #[arg(long)]
    states_per_epoch: Option<usize>,
    /// Seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Print the training report as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs a training command.
pub fn run(cmd: TrainCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        TrainCmd::Diffusion(a) => super::diffusion::train(a),
        TrainCmd::Vqvae(a) => {
            let mut config = match &a.config {
                Some(p) => {
                    let text = std::fs::read_to_string(p)
                        .with_context(|| format!("reading {}", p.display()))?;
                    toml::from_str::<VqVaeConfig>(&text)
                        .with_context(|| format!("{}: not a VQ-VAE config", p.display()))?
                }
                None => VqVaeConfig::default(),
            };
            if let Some(e) = a.epochs {
                config.epochs = e;
            }
            if let Some(s) = a.states_per_epoch {
                config.states_per_epoch = s;
            }
            if let Some(s) = a.seed {
                config.seed = s;
            }
            config.validate()?;
            let data = Dataset::load(&a.dataset)?;
            let per_epoch = config
                .states_per_epoch
                .min(data.len())
                .div_ceil(config.batch_size);
            let bar = progress_bar((config.epochs * per_epoch) as u64, "batches");
            let (model, report) = train(&data, &config, |epoch, b, n| {
                bar.set_position(((epoch - 1) * n + b) as u64);
            })?;
            bar.finish_and_clear();
            for e in &report.epochs {
                eprintln!(
                    "epoch {:3}: total {:.5} recon {:.5} codebook {:.5} commit {:.5} usage {:.4}, {} codes in use, {:.1} s",
                    e.epoch,
                    e.total,
                    e.recon,
                    e.codebook,
                    e.commit,
                    e.usage,
                    e.valid_codes,
                    e.seconds
                );
            }
            let curve = serde_json::to_string(&report)?;
            let hash = model.save(&a.out, &[("training", curve)])?;
            eprintln!("wrote {} (content hash {hash})", a.out.display());
            emit(a.json, &report, || {
                let last = report.epochs.last();
                format!(
                    "{} epochs; final total loss {:.5}, {} of {} codes in use",
                    report.epochs.len(),
                    last.map_or(f64::NAN, |e| e.total),
                    last.map_or(0, |e| e.valid_codes),
                    config.codebook_size
                )
            })
        }
    }
}
