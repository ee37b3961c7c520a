//! `g2sd dataset ...`: generate the offline dataset as D4RL did, and summarise it.
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::bail;
use clap::{Args, Subcommand};

use g2sd::dataset::{Dataset, DatasetStats, GeneratorConfig, generate};
use g2sd::env::{ContactModel, LayoutName};

use super::args::emit;
use super::progress_bar;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum DatasetCmd {
    /// Generate a Maze2D dataset with D4RL's planner, PD controller and action noise.
    Generate(GenerateArgs),
    /// Print summary statistics of a dataset file.
    Stats(StatsArgs),
    /// Collect a locomotion dataset (Hopper, Walker2d) with trained policies, e.g. medium-expert.
    Locomotion(LocomotionDatasetArgs),
}

/// Arguments of `dataset generate`.
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// Output file (safetensors).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    out: PathBuf,
    /// Rows to generate (D4RL's maze2d-large-v1 has 4,000,000).
    #[arg(long, default_value_t = 4_000_000)]
    steps: usize,
    /// Seed of every random stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Standard deviation of the Gaussian action noise (D4RL's v1 data: 0.5).
    #[arg(long, default_value_t = 0.5)]
    noise: f64,
    /// Layout: large, medium or umaze.
    #[arg(long, default_value = "large")]
    layout: String,
    /// Refresh the observation after each goal switch instead of repeating the stale one.
    #[arg(long)]
    no_stale_observation: bool,
    /// Print the statistics of the new file as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `dataset stats`.
#[derive(Debug, Args)]
pub struct StatsArgs {
    /// Dataset file (safetensors).
    file: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

fn layout_name(s: &str) -> anyhow::Result<LayoutName> {
    Ok(match s {
        "large" => LayoutName::Large,
        "medium" => LayoutName::Medium,
        "umaze" => LayoutName::Umaze,
        other => bail!("unknown layout {other:?}; use large, medium or umaze"),
    })
}

/// Runs a dataset command.
pub fn run(cmd: DatasetCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        DatasetCmd::Generate(a) => {
            let config = GeneratorConfig {
                steps: a.steps,
                seed: a.seed,
                action_noise: a.noise,
                layout: layout_name(&a.layout)?,
                stale_observation: !a.no_stale_observation,
                contact_model: ContactModel::MUJOCO_2,
            };
            let bar = progress_bar(a.steps as u64, "rows");
            let start = Instant::now();
            let data = generate(&config, |done| bar.set_position(done as u64))?;
            bar.finish_and_clear();
            let elapsed = start.elapsed().as_secs_f64();
            data.save(&a.out)?;
            eprintln!(
                "wrote {} ({} rows in {elapsed:.2} s)",
                a.out.display(),
                data.len()
            );
            let stats = DatasetStats::of(&data);
            emit(a.json, &stats, || format_stats(&stats))
        }
        DatasetCmd::Locomotion(a) => locomotion::dataset(a),
        DatasetCmd::Stats(a) => {
            let data = Dataset::load(&a.file)?;
            let stats = DatasetStats::of(&data);
            emit(a.json, &stats, || format_stats(&stats))
        }
    }
}

fn format_stats(s: &DatasetStats) -> String {
    format!(
        "rows {}\ngoal segments {} (mean length {:.1}, max {}, {} timed out)\nactions at ±1 {:.4}\nsteps in wall contact {:.5}\nmean speed {:.3}, max |v| {:.4}\nrows within 0.5 of the goal {:.4}\nrepeated observations {}\nseed {}, noise {}, hash {}",
        s.rows,
        s.goal_segments,
        s.mean_segment_length,
        s.max_segment_length,
        s.timed_out_segments,
        s.frac_actions_saturated,
        s.frac_contact_steps,
        s.mean_speed,
        s.max_abs_velocity,
        s.frac_near_goal,
        s.repeated_observations,
        s.seed,
        s.action_noise,
        s.content_hash
    )
}

/// Arguments of `dataset locomotion`.
#[derive(Debug, Args)]
pub struct LocomotionDatasetArgs {
    /// Policy files in row order, comma-separated (medium, then expert); each file's stem labels
    /// its rows.
    #[arg(long, value_delimiter = ',', required = true)]
    policies: Vec<PathBuf>,
    /// Rows collected with each policy.
    #[arg(long, default_value_t = 1_000_000)]
    transitions: usize,
    /// Output file (safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Standard deviation of the Gaussian noise on the policies' actions.
    #[arg(long, default_value_t = 0.1)]
    action_noise: f64,
    /// Seed of the reset and noise streams.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the dataset's summary as one JSON object.
    #[arg(long)]
    json: bool,
}

/// `dataset locomotion` without MuJoCo: it fails with the steps that enable it.
#[cfg(not(feature = "mujoco"))]
mod locomotion {
    use std::process::ExitCode;

    use super::super::args::NEEDS_MUJOCO;
    use super::LocomotionDatasetArgs;

    pub(super) fn dataset(_: LocomotionDatasetArgs) -> anyhow::Result<ExitCode> {
        anyhow::bail!("{NEEDS_MUJOCO}")
    }
}

/// `dataset locomotion`: collection with trained policies on MuJoCo.
#[cfg(feature = "mujoco")]
mod locomotion {
    use std::process::ExitCode;

    use g2sd::env::locomotion::Task;
    use g2sd::rl::{CollectConfig, Policy, collect_medium_expert};

    use super::super::args::emit;
    use super::super::progress_bar;
    use super::LocomotionDatasetArgs;

    pub(super) fn dataset(a: LocomotionDatasetArgs) -> anyhow::Result<ExitCode> {
        let mut policies = Vec::new();
        for path in &a.policies {
            let (policy, hash) = Policy::load(path)?;
            let label = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            policies.push((label, policy, hash));
        }
        let task = Task::parse(&policies[0].1.env)?;
        let config = CollectConfig {
            transitions: a.transitions,
            action_noise: a.action_noise,
            seed: a.seed,
        };
        let bar = progress_bar((a.transitions * policies.len()) as u64, "rows");
        let mut data =
            collect_medium_expert(task, &policies, &config, |n| bar.set_position(n as u64))?;
        bar.finish_and_clear();
        data.save(&a.out)?;
        eprintln!("wrote {} ({} rows)", a.out.display(), data.len());
        let meta = data.meta.clone();
        emit(a.json, &meta, || {
            let mut lines = vec![format!(
                "{}: {} rows, content hash {}",
                meta.env,
                data.len(),
                meta.content_hash
            )];
            for p in &meta.policies {
                lines.push(match (p.mean_score, p.score_interval) {
                    (Some(s), Some((lo, hi))) => format!(
                        "{}: {} rows, {} complete episodes, normalised score {s:.3} [{lo:.3}, {hi:.3}]",
                        p.label, p.rows, p.complete_episodes
                    ),
                    _ => format!("{}: {} rows, no complete episode", p.label, p.rows),
                });
            }
            lines.join("\n")
        })
    }
}
