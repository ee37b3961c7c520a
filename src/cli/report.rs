//! `g2sd report` (results → report) and `g2sd reproduce` (run every stage, then the report).
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;

use g2sd::diffusion::training::TrainingEvent;
use g2sd::locomotion::records::EpisodeRecord;
use g2sd::report::Results;
use g2sd::report::verify::{ClaimsFile, Verification, verify};
use g2sd::reproduce::{Progress, ReproduceConfig};

/// Arguments of `report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Directory holding results.json (written by `g2sd reproduce`).
    #[arg(long)]
    results: PathBuf,
    /// Report directory to write (report.md, report.pdf, figures/).
    #[arg(long)]
    out: PathBuf,
    /// Claims file whose verdicts on these results form the claims table (unless the results
    /// already carry a verification from `reproduce`).
    #[arg(long, default_value = "claims/paper.toml")]
    claims: PathBuf,
    /// Write the built-in claims table instead of running a claims file.
    #[arg(long, conflicts_with = "claims")]
    no_claims: bool,
    /// `loco eval` result files (comma-separated, one task each) for the report's Table 2
    /// section; they replace the results' own.
    #[arg(long, value_delimiter = ',')]
    loco_results: Vec<PathBuf>,
    /// `loco eval` result files of the β and connector ablations on the tight roofs
    /// (comma-separated; G2SD's default run included) for the report's ablation section.
    #[arg(long, value_delimiter = ',')]
    loco_ablation_results: Vec<PathBuf>,
    /// An `ablate usage` result for the report's Table 3 section (replaces the results' own).
    #[arg(long)]
    usage_ablation: Option<PathBuf>,
    /// Files to write (comma-separated): md (report.md), pdf (report.pdf), typst (report.typ,
    /// the tables and figures as Typst source for a paper).
    #[arg(long, value_delimiter = ',', default_value = "md,pdf")]
    format: Vec<g2sd::report::ReportFormat>,
}

/// Arguments of `reproduce`.
#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Random start/goal pairs per scene for the route stage.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Also regenerate the dataset, retrain the VQ-VAE, rebuild the graph and train the
    /// denoisers (presets `default`, `hd-high`, `hd-low`, then `hd-high-d4rl` warm-started from
    /// `hd-high`), all into OUT/models/; the planner and analysis stages then use those models.
    #[arg(long)]
    from_scratch: bool,
    /// With --from-scratch: train each denoiser for at most this many steps instead of its
    /// preset's (30 000, 12 000, 12 000, 12 000), for a quick end-to-end check of the pipeline; the
    /// models are then undertrained and the results say nothing about the methods.
    #[arg(long, requires = "from_scratch")]
    train_steps: Option<usize>,
    /// Results directory (results.json); the report goes to OUT/report/.
    #[arg(long, default_value = "reports/latest")]
    out: PathBuf,
    /// Dataset file (generated with the default generator when absent).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Shipped graph.
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// Shipped VQ-VAE.
    #[arg(long, default_value = "models/vqvae.safetensors")]
    vqvae: PathBuf,
    /// Directory of the reference traces.
    #[arg(long, default_value = "tests/data/maze2d")]
    traces: PathBuf,
    /// Diffusion model for the planner stage (skipped when absent).
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Episodes per scene for the planner stage (every method plans the same episodes).
    #[arg(long, default_value_t = 40)]
    planner_episodes: usize,
    /// Baselines planned beside G2SD (comma-separated; `none` for G2SD alone).
    #[arg(long, default_value = "diffuser,truncated,cg,safediffuser,hd")]
    baselines: String,
    /// Episodes per guided method for the rupture measurement (0 skips the analysis stage).
    #[arg(long, default_value_t = 20)]
    analysis_episodes: usize,
    /// Pairs of consecutive segments for the bridge diagnostics.
    #[arg(long, default_value_t = 20)]
    bridge_pairs: usize,
    /// Samples of each segment for the bridge diagnostics.
    #[arg(long, default_value_t = 50)]
    bridge_samples: usize,
    /// Hierarchical Diffuser's high-level model.
    #[arg(long, default_value = "models/hd-high-d4rl.safetensors")]
    hd_high: PathBuf,
    /// Hierarchical Diffuser's low-level model.
    #[arg(long, default_value = "models/hd-low.safetensors")]
    hd_low: PathBuf,
    /// Seed of the route and theory stages.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Claims file whose verdicts, computed on this run, form the report's claims table.
    #[arg(long, default_value = "claims/paper.toml")]
    claims: PathBuf,
    /// Episodes per method of the short Table 2 (locomotion; needs the `mujoco` feature; 0
    /// skips it). The 50-episode table is `g2sd loco eval --episodes 50` (docs/LOCOMOTION.md).
    #[arg(long, default_value_t = 10)]
    loco_episodes: usize,
    /// Directory of the shipped locomotion models (TASK-diffusion, TASK-value, TASK-vqvae,
    /// TASK-graph, TASK-shd-*); a task without its denoiser and guide is skipped.
    #[arg(long, default_value = "models/loco")]
    loco_models: PathBuf,
    /// A stored `g2sd ablate usage` result for the report's Table 3 section, included when the
    /// file exists (`none` leaves it out).
    #[arg(long, default_value = "reports/ablations/usage-weight.json")]
    usage_ablation: PathBuf,
}

/// Arguments of `verify`.
#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// The claims file (TOML, format g2sd-claims/1).
    #[arg(default_value = "claims/paper.toml")]
    claims: PathBuf,
    /// Results directory for the claims that read a `g2sd reproduce` run (overrides the file's
    /// `results`).
    #[arg(long)]
    results: Option<PathBuf>,
    /// Write the verdicts as one JSON object to this file (`-`: stdout, instead of the table).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs `report`.
pub fn report(a: ReportArgs) -> Result<ExitCode> {
    let mut results = Results::load(&a.results)?;
    if !a.loco_results.is_empty() {
        let files = g2sd::locomotion::results::LocoEvalFile::load_all(&a.loco_results)
            .map_err(anyhow::Error::msg)?;
        results.locomotion = Some(files.iter().map(|f| f.without_traces()).collect());
    }
    if !a.loco_ablation_results.is_empty() {
        let files = g2sd::locomotion::results::LocoEvalFile::load_all(&a.loco_ablation_results)
            .map_err(anyhow::Error::msg)?;
        for kind in [
            g2sd::eval::loco_ablations::LocoAblation::Beta,
            g2sd::eval::loco_ablations::LocoAblation::Connector,
        ] {
            if let Err(e) = g2sd::eval::loco_ablations::ablation_rows(kind, &files) {
                eprintln!("note: no {} table: {e}", kind.name());
            }
        }
        results.loco_ablations = Some(files.iter().map(|f| f.without_traces()).collect());
    }
    if let Some(path) = &a.usage_ablation {
        let file = g2sd::ablation::UsageAblation::load(path).map_err(anyhow::Error::msg)?;
        results.usage_ablation = Some(file);
    }
    if a.no_claims {
        results.verification = None;
    } else if results.verification.is_none() {
        let claims = ClaimsFile::load(&a.claims)?;
        results.verification = Some(verify(&claims, Some(&results), Path::new("."))?);
    }
    let summary = g2sd::report::write_report_as(&results, &a.out, &a.format)?;
    println!(
        "wrote {} ({} PDF pages, {} figures)",
        summary.dir.display(),
        summary.pages,
        summary.figures.len()
    );
    Ok(ExitCode::SUCCESS)
}

/// The command line's view of the pipeline: stage times, notes, a bar per training run.
#[derive(Default)]
struct Printer {
    bar: std::sync::Mutex<Option<indicatif::ProgressBar>>,
}

impl Printer {
    fn finish_bar(&self) {
        if let Some(b) = self.bar.lock().expect("bar lock").take() {
            b.finish_and_clear();
        }
    }
}

impl Progress for Printer {
    fn stage(&self, name: &str) {
        eprintln!("{name} ...");
    }

    fn stage_done(&self, name: &str, seconds: f64) {
        self.finish_bar();
        eprintln!("{name}: {seconds:.1} s");
    }

    fn note(&self, text: &str) {
        eprintln!("note: {text}");
    }

    fn training_started(&self, preset: &str, from: usize, steps: usize) {
        self.finish_bar();
        eprintln!("training preset {preset:?}: steps {from} → {steps}");
        *self.bar.lock().expect("bar lock") = Some(super::progress_bar(
            steps.saturating_sub(from) as u64,
            "steps",
        ));
    }

    fn training(&self, event: TrainingEvent) {
        let guard = self.bar.lock().expect("bar lock");
        let Some(bar) = guard.as_ref() else { return };
        match event {
            TrainingEvent::Step { .. } => bar.inc(1),
            TrainingEvent::Curve {
                step,
                loss,
                steps_per_second,
            } => bar.suspend(|| {
                eprintln!("step {step:7}: loss {loss:.5} ({steps_per_second:.2} steps/s)");
            }),
            TrainingEvent::Saved { .. } => {}
        }
    }

    fn episode(&self, task: &str, method: &str, r: &EpisodeRecord) {
        eprintln!(
            "  {task} {method} episode {}: score {:.3}",
            r.episode, r.score
        );
    }
}

/// Runs `reproduce`.
pub fn reproduce(a: ReproduceArgs) -> Result<ExitCode> {
    let config = ReproduceConfig {
        episodes: a.episodes,
        from_scratch: a.from_scratch,
        train_steps: a.train_steps,
        out: a.out,
        dataset: a.dataset,
        graph: a.graph,
        vqvae: a.vqvae,
        traces: a.traces,
        model: a.model,
        planner_episodes: a.planner_episodes,
        baselines: a.baselines.split(',').map(str::to_string).collect(),
        analysis_episodes: a.analysis_episodes,
        bridge_pairs: a.bridge_pairs,
        bridge_samples: a.bridge_samples,
        hd_high: a.hd_high,
        hd_low: a.hd_low,
        seed: a.seed,
        claims: a.claims,
        loco_episodes: a.loco_episodes,
        loco_models: a.loco_models,
        usage_ablation: (a.usage_ablation.as_os_str() != "none").then_some(a.usage_ablation),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        workers: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let outcome = g2sd::reproduce::reproduce(&config, &Printer::default())?;
    eprintln!("total {:.1} s", outcome.seconds);
    println!("{}", outcome.report_pdf.display());
    if !outcome.as_expected {
        eprintln!(
            "some verdicts differ from {}'s expectations: see the claims table, or run `g2sd \
             verify --results {}`",
            config.claims.display(),
            config.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `verify`: exit 0 when every verdict is as the claims file expects, 1 when one is not
/// (bad input is an error, exit 2).
pub fn verify_cmd(a: VerifyArgs) -> Result<ExitCode> {
    let file = ClaimsFile::load(&a.claims)?;
    let base = Path::new(".");
    let results = file.load_results(a.results.as_deref(), base)?;
    let v = verify(&file, results.as_ref(), base)?;
    let json = serde_json::to_string_pretty(&v)?;
    match a.json.as_deref() {
        Some(p) if p == Path::new("-") => println!("{json}"),
        other => {
            if let Some(p) = other {
                g2sd::io::write_atomic(p, json.as_bytes())
                    .with_context(|| format!("writing {}", p.display()))?;
            }
            print!("{}", verification_table(&v));
        }
    }
    Ok(if v.all_as_expected {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn verification_table(v: &Verification) -> String {
    let mut out = String::from("| claim | expected | verdict | |\n|---|---|---|---|\n");
    for o in &v.outcomes {
        out.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            o.id,
            o.expected,
            o.verdict,
            if o.as_expected {
                "ok"
            } else {
                "NOT AS EXPECTED"
            }
        ));
    }
    let bad: Vec<&str> = v
        .outcomes
        .iter()
        .filter(|o| !o.as_expected)
        .map(|o| o.id.as_str())
        .collect();
    if bad.is_empty() {
        out.push_str(&format!("all {} verdicts as expected\n", v.outcomes.len()));
    } else {
        for o in v.outcomes.iter().filter(|o| !o.as_expected) {
            out.push_str(&format!(
                "\n{}: expected {}, got {}\n  statement: {}\n  numbers: {}\n",
                o.id, o.expected, o.verdict, o.statement, o.numbers
            ));
        }
        out.push_str(&format!(
            "{} of {} verdicts not as expected: {}\n",
            bad.len(),
            v.outcomes.len(),
            bad.join(", ")
        ));
    }
    out
}
