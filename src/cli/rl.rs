//! `g2sd rl ...`: train TD3 policies on Hopper and Walker2d, evaluate them, and fit the value
//! estimate of a locomotion dataset; `g2sd dataset locomotion` collects the medium-expert data.
//! Training, evaluation and collection need the `mujoco` feature; without it they fail with the
//! steps that enable it. The value fit needs no simulator.
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};
use serde::Serialize;

use g2sd::dataset::LocomotionDataset;
use g2sd::rl::{ValueConfig, beside, fit_value};

use super::args::emit;
use super::progress_bar;

/// Reinforcement-learning commands.
#[derive(Debug, Subcommand)]
pub enum RlCmd {
    /// Train a TD3 policy on Hopper or Walker2d, with snapshots, a curve and a resumable state.
    Train(TrainArgs),
    /// Evaluate a policy: mean D4RL-normalised score over episodes with a 95 % interval.
    Eval(EvalArgs),
    /// Fit the state-value estimate V_RL(s) on a locomotion dataset's discounted returns.
    Value(ValueArgs),
}

/// Arguments of `rl train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Task: hopper or walker2d.
    #[arg(long)]
    env: String,
    /// Environment steps to reach in all.
    #[arg(long, default_value_t = 1_000_000)]
    steps: usize,
    /// The final policy (safetensors); snapshots go beside it.
    #[arg(long)]
    out: PathBuf,
    /// Steps at which to write a snapshot `<out stem>.step-<N>.safetensors`, comma-separated.
    #[arg(long, value_delimiter = ',')]
    save_at: Vec<usize>,
    /// Write `<out stem>.medium.safetensors` at the first evaluation whose mean normalised score
    /// reaches this value (D4RL's medium policies score about a third of the expert's).
    #[arg(long)]
    medium_score: Option<f64>,
    /// Seed of every random stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Uniformly random steps before learning starts.
    #[arg(long, default_value_t = 25_000)]
    start_steps: usize,
    /// Steps between evaluations.
    #[arg(long, default_value_t = 5_000)]
    eval_every: usize,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// The training state; default `runs/<out stem>.state.safetensors`.
    #[arg(long)]
    state: Option<PathBuf>,
    /// Steps between training-state writes (at the next episode end).
    #[arg(long, default_value_t = 50_000)]
    state_every: usize,
    /// Continue from the training state; its seed and schedule win over the flags above.
    #[arg(long)]
    resume: bool,
    /// The evaluation log, one JSON object per line; default `runs/<out stem>.log`.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Print the final curve point as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `rl eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Policy file.
    #[arg(long)]
    policy: PathBuf,
    /// Episodes.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Seed of the reset stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `rl value`.
#[derive(Debug, Args)]
pub struct ValueArgs {
    /// Locomotion dataset (from `g2sd dataset locomotion`).
    #[arg(long)]
    dataset: PathBuf,
    /// Output file; default `<dataset stem>.value.safetensors` beside the dataset.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Adam steps per round.
    #[arg(long, default_value_t = 50_000)]
    steps: usize,
    /// Rounds (1: truncated returns; more: cut tails bootstrapped with the previous fit).
    #[arg(long, default_value_t = 2)]
    rounds: usize,
    /// Seed of the initialisation and minibatches.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the fit report as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs an `rl` command.
pub fn run(cmd: RlCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        RlCmd::Train(a) => locomotion::train(a),
        RlCmd::Eval(a) => locomotion::eval(a),
        RlCmd::Value(a) => value(a),
    }
}

/// Outcome of `rl value`.
#[derive(Debug, Serialize)]
struct ValueReport {
    out: String,
    dataset_hash: String,
    content_hash: String,
    rows: usize,
    fit: g2sd::rl::ValueFit,
}

fn value(a: ValueArgs) -> anyhow::Result<ExitCode> {
    let data = LocomotionDataset::load(&a.dataset)?;
    let config = ValueConfig {
        steps: a.steps,
        rounds: a.rounds,
        seed: a.seed,
        ..ValueConfig::default()
    };
    config.validate()?;
    let bar = progress_bar((config.steps * config.rounds) as u64, "steps");
    let steps = config.steps;
    let vf = fit_value(&data, &config, |round, step| {
        bar.set_position(((round - 1) * steps + step) as u64);
    })?;
    bar.finish_and_clear();
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| beside(&a.dataset, "value.safetensors"));
    let content_hash = vf.save(&out)?;
    eprintln!("wrote {}", out.display());
    let report = ValueReport {
        out: out.display().to_string(),
        dataset_hash: vf.dataset_hash.clone(),
        content_hash,
        rows: data.len(),
        fit: vf.fit.clone(),
    };
    emit(a.json, &report, || {
        let last = |v: &[f64]| v.last().copied().unwrap_or(f64::NAN);
        format!(
            "V_RL fitted on {} rows ({} held out): train MSE {:.3}, held-out MSE {:.3}, held-out R² {}",
            report.fit.train_rows,
            report.fit.holdout_rows,
            last(&report.fit.train_mse),
            last(&report.fit.holdout_mse),
            report
                .fit
                .holdout_r2
                .last()
                .copied()
                .flatten()
                .map_or("n/a".into(), |r| format!("{r:.4}"))
        )
    })
}

/// The commands without MuJoCo: each fails with the steps that enable it (the message of the
/// locomotion `env` commands).
#[cfg(not(feature = "mujoco"))]
mod locomotion {
    use std::process::ExitCode;

    use super::{EvalArgs, TrainArgs};

    use super::super::args::NEEDS_MUJOCO as HOW;

    pub fn train(_: TrainArgs) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{HOW}")
    }

    pub fn eval(_: EvalArgs) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{HOW}")
    }
}

/// Training, evaluation and collection on MuJoCo.
#[cfg(feature = "mujoco")]
mod locomotion {
    use std::path::{Path, PathBuf};
    use std::process::ExitCode;

    use anyhow::Context;
    use serde::Serialize;

    use g2sd::env::locomotion::Task;
    use g2sd::rl::{
        LocomotionTask, Policy, RunEvent, RunFiles, RunSchedule, Td3Config, Trainer, TrainingState,
        beside, evaluate, run_to, stream_rng, streams,
    };

    use super::{EvalArgs, TrainArgs, emit, progress_bar};

    fn task_env(task: Task) -> anyhow::Result<LocomotionTask> {
        Ok(LocomotionTask::new(task)?)
    }

    fn runs_path(out: &Path, suffix: &str) -> PathBuf {
        let stem = out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "policy".into());
        PathBuf::from("runs").join(format!("{stem}.{suffix}"))
    }

    pub fn train(a: TrainArgs) -> anyhow::Result<ExitCode> {
        let schedule = RunSchedule {
            steps: a.steps,
            save_at: a.save_at.clone(),
            state_every: a.state_every,
            medium_score: a.medium_score,
            medium_done: false,
        };
        schedule.validate()?;
        let task = Task::parse(&a.env)?;
        let files = RunFiles {
            policy: a.out.clone(),
            state: a
                .state
                .clone()
                .unwrap_or_else(|| runs_path(&a.out, "state.safetensors")),
            log: a.log.clone().unwrap_or_else(|| runs_path(&a.out, "log")),
            medium: beside(&a.out, "medium.safetensors"),
        };
        let mut trainer = if a.resume {
            let state = TrainingState::load(&files.state)?;
            eprintln!("resuming {} at step {}", state.env(), state.step());
            Trainer::resume(state, task_env(task)?, task_env(task)?)?
        } else {
            let config = Td3Config {
                seed: a.seed,
                start_steps: a.start_steps,
                ..Td3Config::default()
            };
            Trainer::new(
                config,
                task_env(task)?,
                task_env(task)?,
                a.eval_every,
                a.eval_episodes,
            )?
        };
        let schedule = RunSchedule {
            medium_done: files.medium.exists() && a.resume,
            ..schedule
        };
        let bar = progress_bar(a.steps as u64, "steps");
        let hash = run_to(&mut trainer, &schedule, &files, |e| match e {
            RunEvent::Step(step) => bar.set_position(step as u64),
            RunEvent::Snapshot(path) => bar.println(format!("wrote {}", path.display())),
            RunEvent::Evaluated(p) => bar.println(format!(
                "step {}: return {:.1}, normalised score {:.3} [{:.3}, {:.3}]",
                p.step, p.mean_return, p.mean_score, p.score_interval.0, p.score_interval.1
            )),
            RunEvent::Medium {
                path,
                score,
                threshold,
            } => bar.println(format!(
                "wrote {} (score {score:.3} ≥ {threshold})",
                path.display()
            )),
        })?;
        bar.finish_and_clear();
        eprintln!(
            "wrote {} ({} steps, content hash {hash})",
            a.out.display(),
            trainer.step()
        );
        let last = trainer.curve().last().copied();
        emit(a.json, &last, || match last {
            Some(p) => format!(
                "last evaluation at step {}: return {:.1}, normalised score {:.3} [{:.3}, {:.3}]",
                p.step, p.mean_return, p.mean_score, p.score_interval.0, p.score_interval.1
            ),
            None => "no evaluation was due".into(),
        })
    }

    /// Outcome of `rl eval`.
    #[derive(Debug, Serialize)]
    struct EvalReport {
        env: String,
        policy_hash: String,
        policy_step: usize,
        episodes: usize,
        mean_return: f64,
        mean_score: f64,
        score_interval: (f64, f64),
        mean_length: f64,
    }

    pub fn eval(a: EvalArgs) -> anyhow::Result<ExitCode> {
        let (policy, hash) = Policy::load(&a.policy)?;
        let task = Task::parse(&policy.env).with_context(|| {
            format!(
                "{} was not trained on a locomotion task",
                a.policy.display()
            )
        })?;
        let mut env = task_env(task)?;
        let mut rng = stream_rng(a.seed, streams::EVALUATION);
        let s = evaluate(&mut env, a.episodes, &mut rng, |o| policy.act(o))?;
        let report = EvalReport {
            env: policy.env.clone(),
            policy_hash: hash,
            policy_step: policy.step,
            episodes: s.episodes,
            mean_return: s.mean_return,
            mean_score: s.mean_score,
            score_interval: s.score_interval,
            mean_length: s.lengths.iter().sum::<usize>() as f64 / s.episodes as f64,
        };
        emit(a.json, &report, || {
            format!(
                "{} over {} episodes: return {:.1}, normalised score {:.3}, 95 % interval [{:.3}, {:.3}]",
                report.env,
                report.episodes,
                report.mean_return,
                report.mean_score,
                report.score_interval.0,
                report.score_interval.1
            )
        })
    }
}
