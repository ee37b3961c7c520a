//! `g2sd train ...`: train the models.
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};

use g2sd::dataset::Dataset;
use g2sd::diffusion::{DiffusionModel, DiffusionPreset, TrainingRun};
use g2sd::vq::{VqVaeConfig, train};

use super::args::{emit, train_with_progress, training_events};
use super::progress_bar;

/// Training commands.
#[derive(Debug, Subcommand)]
pub enum TrainCmd {
    /// Train the VQ-VAE that discretises states into graph nodes.
    Vqvae(VqvaeArgs),
    /// Train the trajectory denoiser (Diffuser's U-Net) with resumable checkpoints.
    Diffusion(TrainArgs),
    /// Train a locomotion denoiser (Hopper or Walker2d state–action rows) with resumable
    /// checkpoints.
    LocoDiffusion(LocoTrainArgs),
    /// Train a locomotion value guide (Diffuser's value function on noised windows) with
    /// resumable checkpoints.
    ValueGuide(ValueGuideArgs),
    /// Train a locomotion VQ-VAE on a dataset's Gaussian-normalised observations.
    LocoVqvae(LocoVqArgs),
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
        TrainCmd::Diffusion(a) => train_diffusion(a),
        TrainCmd::LocoDiffusion(a) => train_loco_diffusion(a),
        TrainCmd::ValueGuide(a) => train_value_guide(a),
        TrainCmd::LocoVqvae(a) => train_loco_vqvae(a),
        TrainCmd::Vqvae(a) => {
            let mut config = match &a.config {
                Some(p) => VqVaeConfig::read(p)?,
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

/// Arguments of `train diffusion`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Built-in preset: smoke, default, paper, hd-high, hd-low or diffuser-h384.
    #[arg(long, default_value = "default")]
    preset: String,
    /// A preset as TOML (e.g. models/diffusion-default.toml); replaces --preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Dataset (safetensors).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Output model (EMA weights, normaliser, curve), rewritten at every checkpoint.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    out: PathBuf,
    /// Full training state for --resume [default: runs/<out stem>.state.safetensors].
    #[arg(long)]
    state: Option<PathBuf>,
    /// Continue from the training state instead of starting afresh.
    #[arg(long)]
    resume: bool,
    /// Start the weights (and their average) from this model instead of the seed's
    /// initialisation; the network and normaliser must match (a warm start).
    #[arg(long, conflicts_with = "resume")]
    init_from: Option<PathBuf>,
    /// Total optimiser steps to reach (default: the preset's).
    #[arg(long)]
    steps: Option<usize>,
    /// Decay the learning rate linearly from the preset's to FINAL_LR between steps START and
    /// END (START:END:FINAL_LR, e.g. 133000:143000:2e-5); recorded in the model's preset. With
    /// --resume, START must not lie before the state's step.
    #[arg(long)]
    lr_decay: Option<String>,
    /// Print a summary as one JSON object.
    #[arg(long)]
    json: bool,
}

/// A preset from the TOML file `config` when one is given, else the built-in preset `name`.
fn preset_or_file<T>(
    config: Option<&Path>,
    name: &str,
    from_toml: impl Fn(&str) -> Result<T, g2sd::diffusion::DiffusionError>,
    named: impl Fn(&str) -> Result<T, g2sd::diffusion::DiffusionError>,
) -> anyhow::Result<T> {
    match config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            Ok(from_toml(&text).with_context(|| p.display().to_string())?)
        }
        None => Ok(named(name)?),
    }
}

/// The state file used when `--state` is not given.
fn default_state(out: &Path) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "diffusion".into());
    PathBuf::from("runs").join(format!("{stem}.state.safetensors"))
}

/// Runs `train diffusion`.
fn train_diffusion(a: TrainArgs) -> anyhow::Result<ExitCode> {
    let data = Dataset::load(&a.dataset)?;
    let state = a.state.clone().unwrap_or_else(|| default_state(&a.out));
    let mut run = if a.resume {
        TrainingRun::resume(&data, &state)?
    } else {
        let preset = preset_or_file(
            a.config.as_deref(),
            &a.preset,
            DiffusionPreset::from_toml,
            DiffusionPreset::named,
        )?;
        match &a.init_from {
            Some(source) => {
                let source_model = DiffusionModel::load(source)?;
                TrainingRun::warm_start(&data, preset, &source_model)
                    .with_context(|| format!("--init-from {}", source.display()))?
            }
            None => TrainingRun::new(&data, preset)?,
        }
    };
    if let Some(text) = &a.lr_decay {
        run.set_lr_decay(g2sd::diffusion::LrDecay::parse(text)?)?;
    }
    let target = a.steps.unwrap_or(run.preset().steps);
    let summary = train_with_progress(&mut run, target, &a.out, &state)?;
    emit(a.json, &summary, || {
        format!(
            "{} steps ({} in this run, {:.2} steps/s); wrote {} and {}",
            summary.steps,
            summary.steps_this_run,
            summary.steps_per_second,
            summary.model,
            summary.state
        )
    })
}

/// Arguments of `train loco-diffusion`.
#[derive(Debug, Args)]
pub struct LocoTrainArgs {
    /// Built-in preset: loco-smoke, loco-hopper, loco-walker2d, or SHD's levels shd-hl-TASK and
    /// shd-ll-TASK (TASK hopper or walker2d).
    #[arg(long, default_value = "loco-hopper")]
    preset: String,
    /// A preset as TOML (e.g. models/loco/diffusion-hopper.toml); replaces --preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Locomotion dataset (from `g2sd dataset locomotion`).
    #[arg(long, default_value = "data/hopper-medium-expert.safetensors")]
    dataset: PathBuf,
    /// Output model, rewritten at every checkpoint.
    #[arg(long, default_value = "models/loco/hopper-diffusion.safetensors")]
    out: PathBuf,
    /// Full training state for --resume [default: runs/<out stem>.state.safetensors].
    #[arg(long)]
    state: Option<PathBuf>,
    /// Continue from the training state instead of starting afresh.
    #[arg(long)]
    resume: bool,
    /// Total optimiser steps to reach (default: the preset's).
    #[arg(long)]
    steps: Option<usize>,
    /// Print a summary as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs `train loco-diffusion`.
fn train_loco_diffusion(a: LocoTrainArgs) -> anyhow::Result<ExitCode> {
    use g2sd::locomotion::{LocoDiffusionPreset, LocoTrainingRun};
    let data = g2sd::dataset::LocomotionDataset::load(&a.dataset)?;
    let state = a.state.clone().unwrap_or_else(|| default_state(&a.out));
    let mut run = if a.resume {
        LocoTrainingRun::resume(&data, &state)?
    } else {
        let preset = preset_or_file(
            a.config.as_deref(),
            &a.preset,
            LocoDiffusionPreset::from_toml,
            LocoDiffusionPreset::named,
        )?;
        LocoTrainingRun::new(&data, preset)?
    };
    let target = a.steps.unwrap_or(run.preset().steps);
    let start = run.steps();
    eprintln!(
        "training preset {:?} on {}: {} parameters, steps {start} → {target}, horizons {:?}",
        run.preset().name,
        run.preset().env,
        run.trainer().params().num_params(),
        run.preset()
            .horizons
            .iter()
            .map(|h| (h.horizon, h.batch))
            .collect::<Vec<_>>()
    );
    let bar = progress_bar(target.saturating_sub(start) as u64, "steps");
    let summary = run.train_to(
        target,
        &a.out,
        &state,
        training_events(&bar, &a.out, &state),
    )?;
    bar.finish_and_clear();
    emit(a.json, &summary, || {
        format!(
            "{} steps ({} in this run, {:.2} steps/s); wrote {} and {}",
            summary.steps,
            summary.steps_this_run,
            summary.steps_per_second,
            summary.model,
            summary.state
        )
    })
}

/// Arguments of `train value-guide`.
#[derive(Debug, Args)]
pub struct ValueGuideArgs {
    /// Built-in preset: value-smoke, value-hopper, value-walker2d, or SHD's level guides
    /// value-shd-hl-TASK and value-shd-ll-TASK (TASK hopper or walker2d).
    #[arg(long, default_value = "value-hopper")]
    preset: String,
    /// A preset as TOML (e.g. models/loco/value-hopper.toml); replaces --preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Locomotion dataset (from `g2sd dataset locomotion`).
    #[arg(long, default_value = "data/hopper-medium-expert.safetensors")]
    dataset: PathBuf,
    /// Output model, rewritten at every checkpoint.
    #[arg(long, default_value = "models/loco/hopper-value.safetensors")]
    out: PathBuf,
    /// Full training state for --resume [default: runs/<out stem>.state.safetensors].
    #[arg(long)]
    state: Option<PathBuf>,
    /// Continue from the training state instead of starting afresh.
    #[arg(long)]
    resume: bool,
    /// Total optimiser steps to reach (default: the preset's).
    #[arg(long)]
    steps: Option<usize>,
    /// Print a summary as one JSON object.
    #[arg(long)]
    json: bool,
}

/// What `train value-guide` reports.
#[derive(serde::Serialize)]
struct ValueGuideSummary {
    preset: String,
    env: String,
    steps: usize,
    steps_this_run: usize,
    seconds: f64,
    model: String,
    model_hash: String,
    held_out_mse_t0: f64,
    held_out_r2_t0: f64,
    held_out_r2_t0_shuffled: f64,
}

/// Runs `train value-guide`.
fn train_value_guide(a: ValueGuideArgs) -> anyhow::Result<ExitCode> {
    use g2sd::locomotion::{ValueGuidePreset, ValueGuideRun};
    let data = g2sd::dataset::LocomotionDataset::load(&a.dataset)?;
    let state = a.state.clone().unwrap_or_else(|| default_state(&a.out));
    let mut run = if a.resume {
        ValueGuideRun::resume(&data, &state)?
    } else {
        let preset = preset_or_file(
            a.config.as_deref(),
            &a.preset,
            ValueGuidePreset::from_toml,
            ValueGuidePreset::named,
        )?;
        ValueGuideRun::new(&data, preset)?
    };
    let target = a.steps.unwrap_or(run.preset().steps);
    let start = run.steps();
    eprintln!(
        "training value guide {:?} on {}: {} parameters, steps {start} → {target}",
        run.preset().name,
        run.preset().env,
        run.num_params()
    );
    let bar = progress_bar(target.saturating_sub(start) as u64, "steps");
    let started = std::time::Instant::now();
    let hash = run.train_to(target, &a.out, &state, |step, point| {
        bar.inc(1);
        if let Some(loss) = point {
            bar.suspend(|| eprintln!("step {step:7}: loss {loss:.5}"));
        }
    })?;
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    let model = run.model()?.network()?;
    let h = run.preset().head_horizon();
    let (mse, r2) = run.held_out_fit(&model, h, 0, 2048, 0, false)?;
    let (_, r2_shuffled) = run.held_out_fit(&model, h, 0, 2048, 0, true)?;
    let summary = ValueGuideSummary {
        preset: run.preset().name.clone(),
        env: run.preset().env.clone(),
        steps: run.steps(),
        steps_this_run: run.steps() - start,
        seconds,
        model: a.out.display().to_string(),
        model_hash: hash,
        held_out_mse_t0: mse,
        held_out_r2_t0: r2,
        held_out_r2_t0_shuffled: r2_shuffled,
    };
    emit(a.json, &summary, || {
        format!(
            "{} steps in {:.0} s; held-out R² at t = 0 {:.3} (shuffled control {:.3}); wrote {}",
            summary.steps, summary.seconds, r2, r2_shuffled, summary.model
        )
    })
}

/// Arguments of `train loco-vqvae`.
#[derive(Debug, Args)]
pub struct LocoVqArgs {
    /// Locomotion dataset.
    #[arg(long, default_value = "data/hopper-medium-expert.safetensors")]
    dataset: PathBuf,
    /// Settings as TOML (e.g. models/loco/vqvae-hopper.toml).
    #[arg(long)]
    config: PathBuf,
    /// Output checkpoint.
    #[arg(long, default_value = "models/loco/hopper-vqvae.safetensors")]
    out: PathBuf,
    /// Epochs (default: the config's).
    #[arg(long)]
    epochs: Option<usize>,
    /// Print the training report as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs `train loco-vqvae`: the normaliser is fitted on the dataset, as the denoiser's is, so a
/// graph built from both checks that they agree.
fn train_loco_vqvae(a: LocoVqArgs) -> anyhow::Result<ExitCode> {
    let mut config = VqVaeConfig::read(&a.config)?;
    if let Some(e) = a.epochs {
        config.epochs = e;
    }
    let data = g2sd::dataset::LocomotionDataset::load(&a.dataset)?;
    let normalizer = g2sd::locomotion::GaussianNormalizer::fit(&data);
    let per_epoch = config
        .states_per_epoch
        .min(data.len())
        .div_ceil(config.batch_size);
    let bar = progress_bar((config.epochs * per_epoch) as u64, "batches");
    let (model, report) =
        g2sd::locomotion::train_loco_vq(&data, &normalizer, &config, |e, b, n| {
            bar.set_position(((e - 1) * n + b) as u64);
        })?;
    bar.finish_and_clear();
    for e in &report.epochs {
        eprintln!(
            "epoch {:3}: total {:.5} recon {:.5} codebook {:.5} commit {:.5}, {} codes in use, {:.1} s",
            e.epoch, e.total, e.recon, e.codebook, e.commit, e.valid_codes, e.seconds
        );
    }
    let hash = model.save(&a.out, &[("training", serde_json::to_string(&report)?)])?;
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
