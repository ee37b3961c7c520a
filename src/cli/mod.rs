//! The clap command tree. Thin: every command parses its arguments, calls the library and prints.
//!
//! Commands that report numbers take `--json` and then print exactly one JSON object on stdout.
//! Errors print one line on stderr (`error: ...`) and exit with status 1 (2 for usage errors).

mod ablate;
mod analyze;
mod args;
mod dataset;
mod diffusion;
mod env;
mod graph;
mod loco;
mod mc;
mod plan;
mod report;
mod rl;
mod theory;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use serde::Serialize;

/// Graph-Guided Safe Diffuser: safe diffusion planning on Maze2D, with machine-checked theory.
#[derive(Debug, Parser)]
#[command(name = "g2sd", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    noun: Noun,
}

#[derive(Debug, Subcommand)]
enum Noun {
    /// The Maze2D environment: replay MuJoCo traces, check the D4RL planner, render scenes.
    #[command(subcommand)]
    Env(env::EnvCmd),
    /// The offline dataset: generate it as D4RL did, and summarise it.
    #[command(subcommand)]
    Dataset(dataset::DatasetCmd),
    /// Train models: the VQ-VAE, the trajectory denoiser.
    #[command(subcommand)]
    Train(train::TrainCmd),
    /// The trajectory denoiser: check a trained model.
    #[command(subcommand)]
    Diffusion(diffusion::DiffusionCmd),
    /// Locomotion agents: train and evaluate TD3 policies, fit the value estimate of a dataset.
    #[command(subcommand)]
    Rl(rl::RlCmd),
    /// The latent transition graph: build it, annotate scenes.
    #[command(subcommand)]
    Graph(graph::GraphCmd),
    /// Receding-horizon planning on Hopper and Walker2d under a roof (needs `--features mujoco`).
    #[command(subcommand)]
    Loco(loco::LocoCmd),
    /// Plan a safe route on the pruned latent graph, optionally writing its certificate.
    Route(graph::RouteArgs),
    /// Check a route certificate independently (exit 0 valid, 1 rejected).
    Certify(graph::CertifyArgs),
    /// Plan one query with a planner (G2SD or a baseline), track it, and report the outcome.
    Plan(plan::PlanArgs),
    /// The episode benchmark: every method on the same episodes, Table 1's columns.
    Eval(plan::EvalArgs),
    /// Two methods of saved `eval` runs paired by episode: success rates with exact intervals,
    /// gained and lost episodes, the exact McNemar p-value.
    Compare(plan::CompareArgs),
    /// Exact values of the paper's theory: the Kolmogorov distribution, Theorem 2's bound.
    #[command(subcommand)]
    Theory(theory::TheoryCmd),
    /// Monte-Carlo checks of the theory, each against its exact value with an interval.
    #[command(subcommand)]
    Mc(mc::McCmd),
    /// Combine the shard files of one `mc` run (`--shard K/N --out F`) into its result, bit for
    /// bit the one-process run's.
    Merge(mc::MergeArgs),
    /// Empirical checks of the theory on the shipped models (rupture dominance).
    #[command(subcommand)]
    Analyze(analyze::AnalyzeCmd),
    /// Ablations that retrain a model per setting and run the episode benchmark on each (the
    /// usage weight of the paper's Table 3).
    #[command(subcommand)]
    Ablate(ablate::AblateCmd),
    /// Write the report (markdown, PDF, figures) from a results directory.
    Report(report::ReportArgs),
    /// Check the claims a claims file lists and compare each verdict with the one it expects:
    /// exit 0 when all agree, 1 when one does not, 2 on bad input.
    Verify(report::VerifyArgs),
    /// Run every stage from the shipped files (dataset, environment, graph, routes, theory),
    /// then the report.
    Reproduce(report::ReproduceArgs),
}

/// Exit status of a command that could not run: bad input (a missing or malformed file, an
/// argument out of range, inputs that do not belong together), named in a one-line message.
/// A check that ran and failed exits 1; a plan with no safe route exits 3.
pub const EXIT_BAD_INPUT: u8 = 2;

/// Parses the command line, runs the command and turns errors into a one-line message.
pub fn run() -> ExitCode {
    let cli = Cli::parse();
    // The whole command runs on a worker of rayon's pool, so that the kernels' parallel loops
    // split work among the pool's threads instead of each waking the pool from outside it (two
    // context switches per loop, which made a one-thread plan four times slower).
    let result = rayon::scope(|_| match cli.noun {
        Noun::Env(cmd) => env::run(cmd),
        Noun::Dataset(cmd) => dataset::run(cmd),
        Noun::Train(cmd) => train::run(cmd),
        Noun::Diffusion(cmd) => diffusion::run(cmd),
        Noun::Rl(cmd) => rl::run(cmd),
        Noun::Graph(cmd) => graph::run(cmd),
        Noun::Loco(cmd) => loco::run(cmd),
        Noun::Route(args) => graph::route(args),
        Noun::Certify(args) => graph::certify(args),
        Noun::Plan(args) => plan::plan(args),
        Noun::Eval(args) => plan::eval(args),
        Noun::Compare(args) => plan::compare(args),
        Noun::Theory(cmd) => theory::run(cmd),
        Noun::Mc(cmd) => mc::run(cmd),
        Noun::Merge(args) => merge(args),
        Noun::Analyze(cmd) => analyze::run(cmd),
        Noun::Ablate(cmd) => ablate::run(cmd),
        Noun::Report(args) => report::report(args),
        Noun::Reproduce(args) => report::reproduce(args),
        Noun::Verify(args) => report::verify_cmd(args),
    });
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {}", one_line(&err));
            ExitCode::from(EXIT_BAD_INPUT)
        }
    }
}

/// Runs `merge`: the files are `eval` shards or `mc` shards, told apart by the first file's
/// format; each file is read once.
fn merge(a: mc::MergeArgs) -> anyhow::Result<ExitCode> {
    use anyhow::Context;
    let mut values = Vec::with_capacity(a.files.len());
    for path in &a.files {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a JSON file", path.display()))?;
        values.push((path.clone(), v));
    }
    if values[0].1["format"] == "g2sd-eval/1" {
        plan::merge_eval_files(values, a.out.as_deref())
    } else {
        mc::merge_mc(values, a.json, a.assert)
    }
}

/// Joins an error and its causes into one line, outermost first.
fn one_line(err: &anyhow::Error) -> String {
    err.chain()
        .map(|e| e.to_string())
        .collect::<Vec<_>>()
        .join(": ")
}

/// A progress bar on stderr, hidden when stderr is not a terminal.
pub(crate) fn progress_bar(len: u64, unit: &str) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    let template =
        format!("{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {unit} ({{eta}} left)");
    if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// Prints one JSON object on stdout.
pub(crate) fn print_json<T: Serialize>(value: &T) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string(value)?);
    Ok(())
}
