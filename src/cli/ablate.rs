//! `g2sd ablate usage`: the usage-weight ablation of the paper's Table 3
//! ([`g2sd::ablation::usage`]).
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};

use g2sd::ablation::{UsageAblation, UsageAblationConfig, UsageProgress};
use g2sd::report::usage::usage_document;

/// Ablations.
#[derive(Debug, Subcommand)]
pub enum AblateCmd {
    /// The VQ-VAE usage weight α_usage (paper Table 3): one VQ-VAE and graph per weight, G2SD
    /// (the paper's rules, and the extended rules) on the same episodes. Resumable: rows of an
    /// earlier --out made with the same settings are kept.
    Usage(UsageArgs),
}

/// Arguments of `ablate usage`.
#[derive(Debug, Args)]
pub struct UsageArgs {
    /// Usage weights, comma-separated, in table order.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8"
    )]
    weights: Vec<f64>,
    /// The VQ-VAE settings every weight shares (its usage_weight is replaced).
    #[arg(long, default_value = "models/vqvae.toml")]
    config: PathBuf,
    /// Dataset.
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the episode set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Diffusion model of G2SD's bridges.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Run only G2SD with the paper's rules (not also the extended G2SD).
    #[arg(long)]
    no_extended: bool,
    /// Result file (JSON); the table goes beside it with the extension .md.
    #[arg(long, default_value = "reports/ablations/usage-weight.json")]
    out: PathBuf,
    /// Directory for every weight's VQ-VAE and graph.
    #[arg(long, default_value = "runs/ablation-usage")]
    models: PathBuf,
    /// Start afresh even where --out holds rows of the same settings.
    #[arg(long)]
    fresh: bool,
    /// Other result files of the same settings (comma-separated) whose rows are taken as they
    /// are, e.g. runs of other weights made in parallel with --out elsewhere.
    #[arg(long, value_delimiter = ',')]
    also: Vec<PathBuf>,
}

/// Runs an `ablate` command.
pub fn run(cmd: AblateCmd) -> Result<ExitCode> {
    match cmd {
        AblateCmd::Usage(a) => usage(a),
    }
}

/// Progress on stderr: a line per weight, a bar over its batches and then its episodes; every
/// finished row saved to the result file at once.
struct Printer {
    bar: Option<indicatif::ProgressBar>,
    out: PathBuf,
    saved: Result<()>,
}

impl Printer {
    fn bar(&mut self, len: usize, unit: &str) -> &indicatif::ProgressBar {
        if self
            .bar
            .as_ref()
            .is_none_or(|b| b.length() != Some(len as u64))
        {
            if let Some(b) = self.bar.take() {
                b.finish_and_clear();
            }
            self.bar = Some(super::progress_bar(len as u64, unit));
        }
        self.bar.as_ref().expect("just set")
    }
}

impl UsageProgress for Printer {
    fn weight_started(&mut self, w: f64, index: usize, of: usize) {
        eprintln!("α_usage = {w} ({} of {of}): training the VQ-VAE", index + 1);
    }

    fn batch(&mut self, epoch: usize, batch: usize, batches: usize) {
        self.bar(batches, "batches").set_position(batch as u64);
        if batch == batches {
            eprintln!("  epoch {epoch} done");
        }
    }

    fn episode(&mut self, _planner: &str, index: usize, of: usize) {
        self.bar(of, "episodes").set_position(index as u64 + 1);
    }

    fn row_done(&mut self, so_far: &UsageAblation) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
        if let Some(r) = so_far.rows.last() {
            eprintln!(
                "  valid nodes {}, G2SD success {:.2}{} ({:.0} s)",
                r.valid_nodes,
                r.paper.summary.success,
                r.extended
                    .as_ref()
                    .map(|e| format!(", extended {:.2}", e.summary.success))
                    .unwrap_or_default(),
                r.seconds
            );
        }
        if self.saved.is_ok() {
            self.saved = save(so_far, &self.out);
        }
    }
}

fn save(a: &UsageAblation, out: &std::path::Path) -> Result<()> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    a.save(out)
        .with_context(|| format!("writing {}", out.display()))?;
    let md = out.with_extension("md");
    let text = usage_document(a, 0.05);
    g2sd::io::write_atomic(&md, text.as_bytes())
        .with_context(|| format!("writing {}", md.display()))
}

fn usage(a: UsageArgs) -> Result<ExitCode> {
    let vqvae = g2sd::vq::VqVaeConfig::read(&a.config)?;
    let scene = g2sd::env::Scene::load(&a.scene)?;
    let data = g2sd::dataset::Dataset::load(&a.dataset)?;
    let mut previous = Vec::new();
    if a.out.exists() && !a.fresh {
        previous.push(UsageAblation::load(&a.out).map_err(anyhow::Error::msg)?);
    }
    for path in &a.also {
        previous.push(UsageAblation::load(path).map_err(anyhow::Error::msg)?);
    }
    let config = UsageAblationConfig {
        weights: a.weights,
        vqvae,
        scene,
        episodes: a.episodes,
        seed: a.seed,
        diffusion: a.model,
        extended: !a.no_extended,
        models: a.models,
    };
    let mut printer = Printer {
        bar: None,
        out: a.out.clone(),
        saved: Ok(()),
    };
    let result = g2sd::ablation::run_usage_ablation(&data, &config, &previous, &mut printer)?;
    printer.saved?;
    save(&result, &a.out)?;
    println!("{}", usage_document(&result, 0.05));
    eprintln!(
        "wrote {} and {}",
        a.out.display(),
        a.out.with_extension("md").display()
    );
    Ok(ExitCode::SUCCESS)
}
