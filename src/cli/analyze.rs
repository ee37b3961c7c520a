//! `g2sd analyze`: empirical checks of the theory on the shipped models.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use g2sd::analysis::{EpisodeRupture, RuptureSummary, summarize_rupture};
use g2sd::diffusion::DiffusionModel;
use g2sd::env::{Scene, State};
use g2sd::eval::make_episodes;
use g2sd::io::write_atomic;
use g2sd::planners::{DIFFUSER_HORIZON, DiffuserPlanner, Query, SafetyMethod};

use super::{print_json, progress_bar};

/// `analyze` subcommands.
#[derive(Debug, Subcommand)]
pub enum AnalyzeCmd {
    /// Rupture dominance: the safety force against the learned score at every constraint-active
    /// state of guided sampling (Truncated, CG, SafeDiffuser) on the evaluation episodes.
    Rupture(RuptureArgs),
}

/// Arguments of `analyze rupture`.
#[derive(Debug, Args)]
pub struct RuptureArgs {
    /// Comma-separated guided methods.
    #[arg(long, default_value = "truncated,cg,safediffuser")]
    methods: String,
    /// Episodes (the evaluation's, same seed, same queries).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the episode set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Diffusion model.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Plan horizon.
    #[arg(long, default_value_t = DIFFUSER_HORIZON)]
    horizon: usize,
    /// Write the per-episode and overall statistics here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Serialize)]
struct MethodRupture {
    method: String,
    summary: RuptureSummary,
    episodes: Vec<EpisodeRupture>,
}

#[derive(Debug, Serialize)]
struct RuptureOut {
    format: &'static str,
    scene: String,
    seed: u64,
    horizon: usize,
    definition: &'static str,
    paper: PaperRupture,
    methods: Vec<MethodRupture>,
}

#[derive(Debug, Serialize)]
struct PaperRupture {
    fraction_dominated: f64,
    median_ratio: f64,
    max_ratio_above: f64,
}

/// Runs an `analyze` subcommand.
pub fn run(cmd: AnalyzeCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        AnalyzeCmd::Rupture(a) => rupture(a),
    }
}

fn rupture(a: RuptureArgs) -> anyhow::Result<ExitCode> {
    let scene = Scene::load(&a.scene)?;
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if scene.unsafe_sets.is_empty() {
        bail!(
            "scene {:?} has no unsafe set, so no safety operation is ever active; use paper, \
             paper-transposed or safediffuser",
            scene.name
        );
    }
    let episodes = make_episodes(&scene, a.episodes, a.seed);
    let mut methods = Vec::new();
    for name in a
        .methods
        .split(',')
        .map(str::trim)
        .filter(|m| !m.is_empty())
    {
        let method = SafetyMethod::from_name(name)
            .filter(|m| *m != SafetyMethod::None)
            .with_context(|| {
                format!(
                    "{name:?} is not a guided method; use truncated, cg or a safediffuser variant"
                )
            })?;
        let model = DiffusionModel::load(&a.model)?;
        let mut planner = DiffuserPlanner::new(model, &scene, method, a.horizon)?;
        let bar = progress_bar(episodes.len() as u64, "episodes");
        let mut per_episode = Vec::with_capacity(episodes.len());
        let mut all = Vec::new();
        for e in &episodes {
            let query = Query {
                start: State::new(e.start, [0.0, 0.0]),
                goal: e.goal,
            };
            let (_, records) = planner
                .plan_recording_forces(&query, &mut ChaCha8Rng::seed_from_u64(e.seed))
                .with_context(|| format!("episode {}", e.index))?;
            per_episode.push(EpisodeRupture::from_records(&records));
            all.extend(records);
            bar.inc(1);
        }
        bar.finish_and_clear();
        methods.push(MethodRupture {
            method: name.to_string(),
            summary: summarize_rupture(&per_episode, &all),
            episodes: per_episode,
        });
    }
    let out = RuptureOut {
        format: "g2sd-rupture/1",
        scene: scene.name.clone(),
        seed: a.seed,
        horizon: a.horizon,
        definition: "ratio = ||Δ|| / (β_t ||ŝ||) at every waypoint whose normalised position the \
                     safety operation changed at denoising step t; ŝ is the Tweedie score of the \
                     network's x̂₀ on the same two coordinates",
        paper: PaperRupture {
            fraction_dominated: 1.0,
            median_ratio: 78.7,
            max_ratio_above: 4000.0,
        },
        methods,
    };
    if let Some(path) = &a.out {
        write_atomic(path, serde_json::to_string_pretty(&out)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if a.json {
        print_json(&out)?;
    } else {
        let opt = |x: Option<f64>| x.map_or("—".to_string(), |v| format!("{v:.1}"));
        println!(
            "| method | episodes with a dominated state | median ratio | max ratio | dominated share of active states | median longest dominated run (steps) |\n|---|---|---|---|---|---|"
        );
        for m in &out.methods {
            let s = &m.summary;
            println!(
                "| {} | {:.2} | {} | {} | {} | {} |",
                m.method,
                s.fraction_dominated,
                opt(s.median_ratio),
                opt(s.max_ratio),
                s.dominated_state_fraction
                    .map_or("—".into(), |v| format!("{v:.3}")),
                s.median_longest_run.map_or("—".into(), |v| v.to_string())
            );
        }
        println!("| paper | 1.00 | 78.7 | > 4000 | — | — |");
    }
    Ok(ExitCode::SUCCESS)
}
