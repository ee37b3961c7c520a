//! `g2sd theory ...`: exact values of the paper's theory (Kolmogorov distribution, Theorem 2's
//! bound), no sampling.
use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::{ArgGroup, Args, Subcommand};
use serde::Serialize;

use g2sd_monte_carlo::bounds::{BoundReport, SegmentModel};
use g2sd_monte_carlo::kolmogorov;

use super::print_json;

/// Theory commands.
#[derive(Debug, Subcommand)]
pub enum TheoryCmd {
    /// The Kolmogorov distribution of sup|B| for a standard Brownian bridge: Q, F, density and
    /// ln Q at a point, or an inverse.
    Kolmogorov(KolmogorovArgs),
    /// Theorem 2 at M segments: exact model probability, union bound, the paper's bound, and
    /// where the bound is vacuous.
    Bound(BoundArgs),
}

/// Arguments of `theory kolmogorov`.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("query").required(true).args(["b", "inverse_sf", "inverse_cdf"])))]
pub struct KolmogorovArgs {
    /// Evaluate at b ≥ 0 (in units of σ√Δt).
    #[arg(long, allow_hyphen_values = true)]
    b: Option<f64>,
    /// Solve Q(b) = P for b, 0 < P ≤ 1.
    #[arg(long, allow_hyphen_values = true, value_name = "P")]
    inverse_sf: Option<f64>,
    /// Solve F(b) = P for b, 0 < P < 1.
    #[arg(long, allow_hyphen_values = true, value_name = "P")]
    inverse_cdf: Option<f64>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `theory bound`: either `--delta --sigma --horizon` or `--c`.
#[derive(Debug, Args)]
pub struct BoundArgs {
    /// Safety margin δ.
    #[arg(long, allow_hyphen_values = true, requires_all = ["sigma", "horizon"], conflicts_with = "c")]
    delta: Option<f64>,
    /// Diffusion coefficient's square root σ.
    #[arg(long, allow_hyphen_values = true, requires = "delta")]
    sigma: Option<f64>,
    /// Horizon H.
    #[arg(long, allow_hyphen_values = true, requires = "delta")]
    horizon: Option<f64>,
    /// The exponent rate c = 2δ²/(σ²H) directly.
    #[arg(long, allow_hyphen_values = true)]
    c: Option<f64>,
    /// Number of segments M ≥ 1.
    #[arg(long)]
    segments: u64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs a theory command.
pub fn run(cmd: TheoryCmd) -> Result<ExitCode> {
    match cmd {
        TheoryCmd::Kolmogorov(args) => run_kolmogorov(&args),
        TheoryCmd::Bound(args) => run_bound(&args),
    }
    .map(|()| ExitCode::SUCCESS)
}

#[derive(Serialize)]
struct Values {
    b: f64,
    sf: f64,
    cdf: f64,
    pdf: f64,
    ln_sf: f64,
}

#[derive(Serialize)]
struct Inverse {
    p: f64,
    b: f64,
}

fn run_kolmogorov(args: &KolmogorovArgs) -> Result<()> {
    if let Some(b) = args.b {
        if !(b.is_finite() && b >= 0.0) {
            bail!("--b = {b} is out of range; pass a finite b >= 0");
        }
        let v = kolmogorov::kolmogorov(b);
        let out = Values {
            b,
            sf: v.sf,
            cdf: v.cdf,
            pdf: v.pdf,
            ln_sf: kolmogorov::ln_sf(b),
        };
        if args.json {
            return print_json(&out);
        }
        println!("Q(b) = P(K > b) = {:e}", out.sf);
        println!("F(b) = P(K <= b) = {:e}", out.cdf);
        println!("density f(b)     = {:e}", out.pdf);
        println!("ln Q(b)          = {}", out.ln_sf);
        return Ok(());
    }
    let (p, b, side) = match (args.inverse_sf, args.inverse_cdf) {
        (Some(p), _) => (p, kolmogorov::inverse_sf(p)?, "Q"),
        (_, Some(p)) => (p, kolmogorov::inverse_cdf(p)?, "F"),
        _ => bail!("pass one of --b, --inverse-sf or --inverse-cdf"),
    };
    if args.json {
        return print_json(&Inverse { p, b });
    }
    println!("{side}(b) = {p:e} at b = {b}");
    Ok(())
}

fn run_bound(args: &BoundArgs) -> Result<()> {
    let model = match (args.c, args.delta, args.sigma, args.horizon) {
        (Some(c), None, None, None) => SegmentModel::from_c(c)?,
        (None, Some(d), Some(s), Some(h)) => SegmentModel::new(d, s, h)?,
        _ => bail!("pass either --c, or all of --delta, --sigma and --horizon"),
    };
    let report = model.report(args.segments)?;
    if args.json {
        return print_json(&report);
    }
    print_bound(&report);
    Ok(())
}

fn print_bound(r: &BoundReport) {
    println!("c = 2 delta^2 / (sigma^2 H) = {}", r.c);
    println!("M = {} segments", r.segments);
    println!(
        "exact model probability 1 - (1 - Q(a sqrt M))^M = {:e}",
        r.exact
    );
    println!(
        "union bound min(1, M Q(a sqrt M))                = {:e}",
        r.union
    );
    let note = if r.vacuous { "  (vacuous)" } else { "" };
    println!(
        "paper's bound min(1, 2M e^(-cM))                 = {:e}{note}",
        r.bound
    );
    println!("maximiser of 2M e^(-cM): M* = 1/c = {}", r.m_star);
    match (r.m_minus, r.m_plus) {
        (Some(lo), Some(hi)) => println!("vacuous (>= 1) for M in [{lo}, {hi}]"),
        _ => println!("never vacuous (c > 2/e)"),
    }
}
