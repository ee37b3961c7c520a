//! `g2sd mc ...`: Monte-Carlo estimates of the theory's quantities, each with a confidence
//! interval and the exact value it should match. Same seed, same output, any thread count.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use serde::Serialize;

use g2sd_monte_carlo::bounds::SegmentModel;
use g2sd_monte_carlo::bridge::BridgeScale;
use g2sd_monte_carlo::experiments::{self, SegParams, SequentialParams, TailParams};
use g2sd_monte_carlo::kolmogorov;
use g2sd_monte_carlo::manifold::{
    AnalyticManifold, Circle3, FlatSubspace, NormalForceReading, RuptureInputs, RuptureVerdict,
    Sphere,
};
use g2sd_monte_carlo::parallel::Shard;
use g2sd_monte_carlo::shards::{BlockStat, ShardFile, merge_blocks, merge_run};
use g2sd_monte_carlo::stats::plan_samples;

use super::print_json;

/// Monte-Carlo commands.
#[derive(Debug, Subcommand)]
pub enum McCmd {
    /// Estimate P(sup|B°| > b) for a standard Brownian bridge, against the exact Q(b).
    BridgeTail(BridgeTailArgs),
    /// Estimate Theorem 2's violation probability for M anchored segments, against the exact
    /// model probability and the paper's bound.
    Segments(SegmentsArgs),
    /// One Euler–Maruyama step near an analytic manifold: exact and Monte-Carlo change of
    /// E[d²/2], the first-order prediction, and Theorem 1 evaluated at the point.
    Rupture(RuptureArgs),
    /// How many samples an estimate of a probability needs: Okamoto–Hoeffding, relative
    /// Chernoff, exact Clopper–Pearson and zero-failure sizes for a target half-width.
    PlanSamples(PlanSamplesArgs),
}

/// Arguments of `mc plan-samples`.
#[derive(Debug, Args)]
pub struct PlanSamplesArgs {
    /// The probability expected, 0 < p < 1.
    #[arg(long, allow_hyphen_values = true)]
    p: f64,
    /// The target half-width of the interval (also the p_max of the zero-failure plan).
    #[arg(long, allow_hyphen_values = true)]
    half_width: f64,
    /// Two-sided level.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1e-6)]
    alpha: f64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// How `bridge-tail` estimates the tail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TailMethod {
    /// Exact draws of sup|B| by inversion (unbiased).
    Exact,
    /// Raw maxima of a grid path (biased low: for demonstration).
    Grid,
    /// Grid path plus the exact between-grid no-exit probability (unbiased).
    GridCorrected,
}

impl From<TailMethod> for experiments::TailMethod {
    fn from(m: TailMethod) -> Self {
        match m {
            TailMethod::Exact => Self::Exact,
            TailMethod::Grid => Self::Grid,
            TailMethod::GridCorrected => Self::GridCorrected,
        }
    }
}

/// Arguments of `mc bridge-tail`.
#[derive(Debug, Args)]
pub struct BridgeTailArgs {
    /// Threshold b (in units of σ√Δt), b > 0.
    #[arg(long, allow_hyphen_values = true)]
    b: f64,
    /// Number of paths.
    #[arg(long, default_value_t = 1_000_000)]
    samples: u64,
    /// Seed of the random streams.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Estimator.
    #[arg(long, value_enum, default_value_t = TailMethod::Exact)]
    method: TailMethod,
    /// Grid steps for the grid methods.
    #[arg(long, default_value_t = 64)]
    grid_steps: usize,
    #[command(flatten)]
    sequential: SequentialArgs,
    #[command(flatten)]
    shard: ShardArgs,
    /// Two-sided level of the interval.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1e-6)]
    alpha: f64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Exit 1 when the check fails (the exact value outside the interval; for `rupture`, the
    /// verdict `Refuted`), so that a script can gate on it.
    #[arg(long)]
    assert: bool,
}

/// Arguments of `mc segments`.
#[derive(Debug, Args)]
pub struct SegmentsArgs {
    /// a = δ/(σ√H) > 0.
    #[arg(long, allow_hyphen_values = true)]
    a: f64,
    /// Number of segments M ≥ 1.
    #[arg(long)]
    segments: u64,
    #[command(flatten)]
    sequential: SequentialArgs,
    #[command(flatten)]
    shard: ShardArgs,
    /// Number of paths.
    #[arg(long, default_value_t = 1_000_000)]
    samples: u64,
    /// Seed of the random streams.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Two-sided level of the interval.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1e-6)]
    alpha: f64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Exit 1 when the check fails (the exact value outside the interval; for `rupture`, the
    /// verdict `Refuted`), so that a script can gate on it.
    #[arg(long)]
    assert: bool,
}

/// One shard of a run split over processes.
#[derive(Debug, Args)]
pub struct ShardArgs {
    /// Draw only shard K of N (0-based K, e.g. `$SLURM_ARRAY_TASK_ID/N`): a contiguous range of
    /// the run's random blocks; `g2sd merge` combines the N shard files into the one-process
    /// result, bit for bit.
    #[arg(long, value_parser = Shard::parse, requires = "out")]
    shard: Option<Shard>,
    /// The shard file to write (with --shard).
    #[arg(long, requires = "shard")]
    out: Option<PathBuf>,
}

impl ShardArgs {
    /// The blocks this process draws: the shard's, or all of them.
    fn blocks(&self, samples: u64) -> std::ops::Range<u64> {
        self.shard.map_or(0..u64::MAX, |s| s.blocks(samples))
    }
}

/// With `--shard`, writes the blocks drawn to the shard file; else merges them and reports the
/// run with `finish`.
fn shard_or_finish<P: Serialize>(
    a: &ShardArgs,
    command: &str,
    params: &P,
    samples: u64,
    blocks: Vec<(u64, BlockStat)>,
    finish: impl FnOnce(&BlockStat) -> Result<bool>,
) -> Result<bool> {
    let Some(shard) = a.shard else {
        return finish(&merge_blocks(&blocks)?);
    };
    let params = serde_json::to_value(params)?;
    let path = a.out.as_deref().expect("clap requires --out with --shard");
    let range = shard.blocks(samples);
    let file = ShardFile::new(command, params, samples, shard, blocks);
    g2sd::io::write_atomic(path, serde_json::to_string(&file)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "wrote shard {}/{} (blocks {}..{}) to {}",
        shard.index,
        shard.count,
        range.start,
        range.end,
        path.display()
    );
    Ok(true)
}

/// Arguments of `merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The shard files (`mc bridge-tail` or `mc segments` with --shard, or `eval --shard
    /// --json`), in any order.
    #[arg(required = true)]
    pub(crate) files: Vec<PathBuf>,
    /// For `eval` shards: write the merged results file here (and print its table).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub(crate) json: bool,
    /// Exit 1 when the exact value falls outside the merged interval.
    #[arg(long)]
    pub(crate) assert: bool,
}

/// Checks that `mc` shard files are the shards of one run, each block once, and reports the
/// run as one process would.
pub(crate) fn merge_mc(
    values: Vec<(PathBuf, serde_json::Value)>,
    json: bool,
    assert: bool,
) -> Result<ExitCode> {
    let mut files = Vec::new();
    for (path, v) in values {
        let f: ShardFile<serde_json::Value> = serde_json::from_value(v)
            .with_context(|| format!("{} is not a shard file", path.display()))?;
        files.push((path.display().to_string(), f));
    }
    let stat = merge_run(&files)?;
    let first = &files[0].1;
    let passed = match first.command.as_str() {
        "bridge-tail" => finish_tail(&serde_json::from_value(first.params.clone())?, &stat, json)?,
        "segments" => finish_segments(&serde_json::from_value(first.params.clone())?, &stat, json)?,
        other => bail!("shards of an unknown command {other:?}"),
    };
    Ok(if assert && !passed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// A sequential decision instead of a fixed sample size.
#[derive(Debug, Args)]
pub struct SequentialArgs {
    /// Decide sequentially whether p lies below θ − δ or above θ + δ (Wald's SPRT with error
    /// rates --alpha and --beta, indifference region (θ − δ, θ + δ)), drawing batches until it
    /// decides or --samples are spent.
    #[arg(long, requires = "theta")]
    sequential: bool,
    /// θ, the centre of the indifference region.
    #[arg(long, allow_hyphen_values = true)]
    theta: Option<f64>,
    /// δ, the half-width of the indifference region.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.01)]
    delta: f64,
    /// The SPRT's probability of accepting p ≤ θ − δ when p ≥ θ + δ.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1e-6)]
    beta: f64,
    /// Samples per batch (batch k draws from the stream of seed + k·0x9E3779B97F4A7C15).
    #[arg(long, default_value_t = 10_000)]
    batch: u64,
}

/// Runs the SPRT on batches of `event` draws, prints it against `exact`, and says whether the
/// two agree.
fn sequential_run<F>(
    s: &SequentialArgs,
    alpha: f64,
    max_trials: u64,
    seed: u64,
    exact: f64,
    json: bool,
    event: F,
) -> Result<bool>
where
    F: Fn(&mut rand_chacha::ChaCha8Rng) -> bool + Sync,
{
    let params = SequentialParams {
        theta: s.theta.unwrap_or(f64::NAN),
        delta: s.delta,
        alpha,
        beta: s.beta,
        batch: s.batch,
        max_trials,
        seed,
    };
    let out = experiments::sequential(&params, exact, event)?;
    show(&out, json, || out.summary())?;
    Ok(out.consistent)
}

/// Prints `out` as one JSON object with `json`, else its plain-text summary.
fn show<T: Serialize>(out: &T, json: bool, summary: impl FnOnce() -> String) -> Result<()> {
    if json {
        print_json(out)
    } else {
        print!("{}", summary());
        Ok(())
    }
}

/// Which analytic manifold `mc rupture` uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ManifoldKind {
    /// The span of the first k coordinate axes of R^n (n = length of --point).
    Flat,
    /// The sphere of radius --radius centred at 0 in R^n (n = length of --point).
    Sphere,
    /// The circle of radius --radius in the x1x2-plane of R^3 (codimension 2).
    Circle3,
}

/// How to read ‖f⊥‖ in Theorem 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Reading {
    /// The paper's definition f⊥ = (nᵀf) n.
    Projection,
    /// The misreading ‖P_N f‖ (false in codimension ≥ 2).
    NormalSpace,
}

/// Arguments of `mc rupture`.
#[derive(Debug, Args)]
pub struct RuptureArgs {
    /// The manifold.
    #[arg(long, value_enum)]
    manifold: ManifoldKind,
    /// Dimension k of the flat subspace.
    #[arg(long, default_value_t = 1)]
    k: usize,
    /// Radius of the sphere or circle.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1.0)]
    radius: f64,
    /// The point τ, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    point: Vec<f64>,
    /// The score s(τ), comma-separated (default 0).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    score: Vec<f64>,
    /// The bound C_s ≥ ‖s‖ (default ‖s‖).
    #[arg(long, allow_hyphen_values = true)]
    score_bound: Option<f64>,
    /// The safety force f(τ), comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    force: Vec<f64>,
    /// Step size η > 0.
    #[arg(long, allow_hyphen_values = true, default_value_t = 1e-3)]
    eta: f64,
    /// Tube radius ρ' over which R is taken (must be below the reach for R to be finite).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.5)]
    tube_radius: f64,
    /// Reading of ‖f⊥‖.
    #[arg(long, value_enum, default_value_t = Reading::Projection)]
    reading: Reading,
    /// Number of Monte-Carlo steps.
    #[arg(long, default_value_t = 1_000_000)]
    samples: u64,
    /// Seed of the random streams.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Exit 1 when the check fails (the exact value outside the interval; for `rupture`, the
    /// verdict `Refuted`), so that a script can gate on it.
    #[arg(long)]
    assert: bool,
}

/// Runs a Monte-Carlo command.
pub fn run(cmd: McCmd) -> Result<ExitCode> {
    let (passed, assert) = match cmd {
        McCmd::BridgeTail(args) => (bridge_tail(&args)?, args.assert),
        McCmd::Segments(args) => (segments(&args)?, args.assert),
        McCmd::Rupture(args) => (rupture(&args)?, args.assert),
        McCmd::PlanSamples(args) => {
            plan_samples_cmd(&args)?;
            return Ok(ExitCode::SUCCESS);
        }
    };
    Ok(if assert && !passed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn check_samples(samples: u64) -> Result<()> {
    if samples < 2 {
        bail!("--samples = {samples} is too small; pass at least 2");
    }
    Ok(())
}

fn bridge_tail(args: &BridgeTailArgs) -> Result<bool> {
    if !(args.b.is_finite() && args.b > 0.0) {
        bail!("--b = {} is out of range; pass a finite b > 0", args.b);
    }
    check_samples(args.samples)?;
    if args.grid_steps == 0 {
        bail!("--grid-steps must be at least 1");
    }
    let b = args.b;
    if args.sequential.sequential {
        if args.method != TailMethod::Exact {
            bail!("--sequential draws exact suprema; use it with --method exact");
        }
        let bridge = BridgeScale::new(1.0, 1.0)?;
        return sequential_run(
            &args.sequential,
            args.alpha,
            args.samples,
            args.seed,
            kolmogorov::sf(b),
            args.json,
            |rng| bridge.sample_sup_abs(rng) > b,
        );
    }
    let params = TailParams {
        b,
        method: args.method.into(),
        grid_steps: args.grid_steps,
        alpha: args.alpha,
        samples: args.samples,
        seed: args.seed,
    };
    let parts = experiments::tail_blocks(&params, args.shard.blocks(args.samples))?;
    shard_or_finish(
        &args.shard,
        "bridge-tail",
        &params,
        args.samples,
        parts,
        |stat| finish_tail(&params, stat, args.json),
    )
}

fn finish_tail(p: &TailParams, stat: &BlockStat, json: bool) -> Result<bool> {
    let out = experiments::finish_tail(p, stat)?;
    show(&out, json, || out.summary(p.b))?;
    Ok(out.consistent)
}

fn segments(args: &SegmentsArgs) -> Result<bool> {
    check_samples(args.samples)?;
    let model = SegmentModel::from_a(args.a)?;
    let report = model.report(args.segments)?;
    if args.sequential.sequential {
        let (a, m) = (args.a, args.segments);
        return sequential_run(
            &args.sequential,
            args.alpha,
            args.samples,
            args.seed,
            report.exact,
            args.json,
            |rng| g2sd_monte_carlo::segments::violates_by_segments(rng, a, m),
        );
    }
    let params = SegParams {
        a: args.a,
        segments: args.segments,
        alpha: args.alpha,
        samples: args.samples,
        seed: args.seed,
    };
    let parts = experiments::segment_blocks(&params, args.shard.blocks(args.samples))?;
    shard_or_finish(
        &args.shard,
        "segments",
        &params,
        args.samples,
        parts,
        |stat| finish_segments(&params, stat, args.json),
    )
}

fn finish_segments(p: &SegParams, stat: &BlockStat, json: bool) -> Result<bool> {
    let out = experiments::finish_segments(p, stat)?;
    show(&out, json, || out.summary(p.a))?;
    Ok(out.consistent)
}

fn rupture(args: &RuptureArgs) -> Result<bool> {
    check_samples(args.samples)?;
    let n = args.point.len();
    match args.manifold {
        ManifoldKind::Flat => rupture_on(&FlatSubspace::new(n, args.k)?, "flat", args),
        ManifoldKind::Sphere => {
            if n < 2 {
                bail!("--point must have at least 2 coordinates for a sphere");
            }
            rupture_on(&Sphere::new(n - 1, args.radius)?, "sphere", args)
        }
        ManifoldKind::Circle3 => rupture_on(&Circle3::new(args.radius)?, "circle3", args),
    }
}

fn rupture_on<M: AnalyticManifold>(m: &M, name: &'static str, args: &RuptureArgs) -> Result<bool> {
    let n = m.ambient_dim();
    let score = if args.score.is_empty() {
        vec![0.0; n]
    } else {
        args.score.clone()
    };
    let score_norm = score.iter().map(|c| c * c).sum::<f64>().sqrt();
    let inputs = RuptureInputs {
        point: args.point.clone(),
        score: score.clone(),
        score_bound: args.score_bound.unwrap_or(score_norm),
        force: args.force.clone(),
        eta: args.eta,
        tube_radius: args.tube_radius,
    };
    let reading = match args.reading {
        Reading::Projection => NormalForceReading::Projection,
        Reading::NormalSpace => NormalForceReading::NormalSpaceNorm,
    };
    let out = experiments::rupture(m, name, &inputs, reading, args.samples, args.seed)?;
    show(&out, args.json, || out.summary())?;
    Ok(out.verdict != RuptureVerdict::Refuted)
}

fn plan_samples_cmd(args: &PlanSamplesArgs) -> Result<()> {
    let plan = plan_samples(args.p, args.half_width, args.alpha)?;
    show(&plan, args.json, || plan.summary())
}
