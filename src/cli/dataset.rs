//! `g2sd dataset ...`: generate the offline dataset as D4RL did, and summarise it.
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::bail;
use clap::{Args, Subcommand};

use g2sd::dataset::{Dataset, DatasetStats, GeneratorConfig, generate};
use g2sd::env::{ContactModel, LayoutName};

use super::env::emit;
use super::progress_bar;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum DatasetCmd {
    /// Generate a Maze2D dataset with D4RL's planner, PD controller and action noise.
    Generate(GenerateArgs),
    /// Print summary statistics of a dataset file.
    Stats(StatsArgs),
    /// Collect a locomotion dataset (Hopper, Walker2d) with trained policies, e.g. medium-expert.
    Locomotion(super::rl::LocomotionDatasetArgs),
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
        DatasetCmd::Locomotion(a) => super::rl::dataset_locomotion(a),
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
