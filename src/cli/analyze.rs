//! `g2sd analyze`: empirical checks of the theory on the shipped models.
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use g2sd::analysis::{EpisodeRupture, RuptureSummary, measure_rupture};
use g2sd::diffusion::{DiffusionModel, WindowSampler};
use g2sd::env::Scene;
use g2sd::eval::make_episodes;
use g2sd::planners::{DIFFUSER_HORIZON, DiffuserPlanner, SafetyMethod};

use super::print_json;

/// `analyze` subcommands.
#[derive(Debug, Subcommand)]
pub enum AnalyzeCmd {
    /// Rupture dominance: the safety force against the learned score at every constraint-active
    /// state of guided sampling (Truncated, CG, SafeDiffuser) on the evaluation episodes.
    Rupture(RuptureArgs),
    /// Bridge diagnostics: repeated samples of consecutive G2SD segments on graph edges, tested
    /// against the Brownian-bridge assumptions of Theorem 2.
    Bridges(BridgesArgs),
    /// Theorem 2 on the planner: tube-violation frequency of anchored plans against the bound and
    /// the exact model probability, for several segment lengths on the same queries.
    Segments(SegmentsArgs),
    /// Distance of plans to the data: kinematic residual and nearest-training-window distance,
    /// per method, with the held-out data as baseline.
    Manifold(Box<ManifoldArgs>),
}

/// Arguments of `analyze manifold`.
#[derive(Debug, Args)]
pub struct ManifoldArgs {
    /// Comma-separated planners, or `all`.
    #[arg(long, default_value = "all")]
    methods: String,
    /// Episodes (the evaluation's).
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Seed of the episodes and the window sample.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Dataset the model was trained on (its training windows are the reference).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Window length L.
    #[arg(long, default_value_t = 16)]
    window: usize,
    /// Training windows in the reference sample.
    #[arg(long, default_value_t = 20_000)]
    bank: usize,
    #[command(flatten)]
    models: super::args::ModelArgs,
    /// Write the statistics here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn manifold(a: ManifoldArgs) -> anyhow::Result<ExitCode> {
    use g2sd::analysis::{WindowBank, manifold_stats};
    use g2sd::diffusion::Split;
    if a.episodes == 0 || a.window < 2 || a.bank == 0 {
        bail!("need --episodes ≥ 1, --window ≥ 2 and --bank ≥ 1");
    }
    let data = g2sd::dataset::Dataset::load(&a.dataset).with_context(|| {
        format!(
            "{} is needed as the reference; make it with `g2sd dataset generate --out {}`",
            a.dataset.display(),
            a.dataset.display()
        )
    })?;
    let model = DiffusionModel::load(&a.models.model_path())?;
    let norm = model.normalizer;
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let bank = WindowBank::sample(&data, norm, Split::Train, a.window, a.bank, &mut rng)?;
    // Baseline: held-out dataset stretches of Diffuser's horizon, as if they were plans.
    let held = WindowSampler::new(&data, Split::HeldOut, 1)?;
    let starts = held.starts(DIFFUSER_HORIZON, 50, &mut rng)?;
    let data_plans: Vec<Vec<[f64; 4]>> = starts
        .iter()
        .map(|&s| {
            (s..s + DIFFUSER_HORIZON)
                .map(|i| {
                    let o = &data.observations[4 * i..4 * i + 4];
                    [o[0], o[1], o[2], o[3]].map(f64::from)
                })
                .collect()
        })
        .collect();
    let mut rows = vec![(
        "held-out data".to_string(),
        manifold_stats(&data_plans, &bank),
    )];
    let scene = Scene::load(&a.scene)?;
    let episodes = make_episodes(&scene, a.episodes, a.seed);
    let abar_prev = model.schedule()?.alphas_cumprod_prev().to_vec();
    let steps = iterate_steps(abar_prev.len());
    let mut iterates: Vec<(String, Vec<(usize, f64)>)> = Vec::new();
    for method in g2sd::planners::method_list(&a.methods)? {
        let mut planner = a.models.clone().resolved().planner(&method, &scene)?;
        let mut plans = Vec::new();
        let mut observer = g2sd::analysis::IterateDistances::new(
            &bank,
            &abar_prev,
            &steps,
            g2sd::diffusion::ACTION_DIM,
        );
        let mut observed = false;
        g2sd::eval::for_each_plan(
            planner.as_mut(),
            &episodes,
            |p, query, rng| p.plan_observed(query, rng, &mut observer),
            |_, planned| {
                if let Some((p, seen)) = planned {
                    plans.push(p.states);
                    observed |= seen;
                }
            },
        )?;
        if observed {
            iterates.push((method.clone(), observer.medians()));
        }
        rows.push((method, manifold_stats(&plans, &bank)));
    }
    let out = serde_json::json!({
        "format": "g2sd-manifold/1",
        "scene": scene.name,
        "seed": a.seed,
        "window": a.window,
        "bank": a.bank,
        "model_step": model.step,
        "rows": rows,
        "iterates": {
            "definition": "median RMS-per-state distance of every non-overlapping window of the \
                           iterate x_{t-1} (after the safety operation, before inpainting) to the \
                           nearest bank window scaled by sqrt(alpha_bar_{t-1}), normalised units",
            "methods": iterates,
        },
    });
    save_and_show(&out, a.out.as_deref(), a.json, || {
        println!(
            "| plans from | plans | kinematic residual mean (max) | nearest-window distance median (mean, p90) |\n|---|---|---|---|"
        );
        for (name, s) in &rows {
            println!(
                "| {name} | {} | {:.4} ({:.3}) | {:.4} ({:.4}, {:.4}) |",
                s.plans,
                s.kinematic_residual_mean,
                s.kinematic_residual_max,
                s.window_distance_median,
                s.window_distance_mean,
                s.window_distance_p90
            );
        }
        if let Some((_, first)) = iterates.first() {
            let header: Vec<String> = first.iter().map(|(t, _)| format!("t = {t}")).collect();
            println!(
                "\nIntermediate iterates, median distance to the scaled data windows:\n\n| method | {} |\n|---|{}",
                header.join(" | "),
                "---|".repeat(header.len())
            );
            for (name, m) in &iterates {
                let cells: Vec<String> = m.iter().map(|(_, d)| format!("{d:.3}")).collect();
                println!("| {name} | {} |", cells.join(" | "));
            }
        }
    })?;
    Ok(ExitCode::SUCCESS)
}

/// The denoising steps whose iterates are measured: T − 1, then halving down to 0.
fn iterate_steps(n_steps: usize) -> Vec<usize> {
    let mut steps = vec![n_steps - 1];
    let mut t = n_steps / 2;
    while t > 0 {
        steps.push(t - 1);
        t /= 2;
    }
    steps.push(0);
    steps.dedup();
    steps
}

/// Arguments of `analyze segments`.
#[derive(Debug, Args)]
pub struct SegmentsArgs {
    /// Queries (the evaluation's episodes on the `free` scene).
    #[arg(long, default_value_t = 25)]
    queries: usize,
    /// Plans per query and segment length.
    #[arg(long, default_value_t = 4)]
    samples: usize,
    /// Segment lengths N (states); M = 256 / N.
    #[arg(long, value_delimiter = ',', default_value = "8,16,32,64")]
    lens: Vec<usize>,
    /// Tube half-width δ (world units, per coordinate).
    #[arg(long, default_value_t = 0.5)]
    delta: f64,
    /// Seed of the queries and the sampler.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Diffusion model.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Write the rows here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

fn segments(a: SegmentsArgs) -> anyhow::Result<ExitCode> {
    use g2sd::analysis::{expert_reference, sample_anchored_plans, segment_row};
    if a.queries == 0 || a.samples == 0 || a.lens.is_empty() {
        bail!("need --queries ≥ 1, --samples ≥ 1 and at least one --lens value");
    }
    if !(a.delta.is_finite() && a.delta > 0.0) {
        bail!("--delta must be positive, got {}", a.delta);
    }
    const STATES: usize = 256;
    let model = DiffusionModel::load(&a.model)?;
    let scene = Scene::load("free")?;
    let layout = scene.layout();
    let episodes = make_episodes(&scene, a.queries, a.seed);
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let references = episodes
        .iter()
        .map(|e| expert_reference(&layout, e.start, e.goal, STATES, &mut rng))
        .collect::<Result<Vec<_>, _>>()?;
    let mut rows = Vec::new();
    for &n in &a.lens {
        let mut plans = Vec::new();
        for r in &references {
            plans.extend(sample_anchored_plans(&model, r, n, a.samples, &mut rng)?);
        }
        rows.push(segment_row(&plans, a.delta));
    }
    let out = serde_json::json!({
        "format": "g2sd-segments/1",
        "seed": a.seed,
        "delta": a.delta,
        "states": STATES,
        "model_step": model.step,
        "rows": rows,
    });
    save_and_show(&out, a.out.as_deref(), a.json, || {
        println!(
            "| N | M | H | plans | violations | frequency (95 % CI) | fitted σ (x, y) | model P_ex | bound | vacuous |\n|---|---|---|---|---|---|---|---|---|---|"
        );
        for r in &rows {
            println!(
                "| {} | {} | {} | {} | {} | {:.3} ({:.3}–{:.3}) | {:.3}, {:.3} | {:.3e} | {:.3e} | {} |",
                r.segment_len,
                r.segments,
                r.horizon,
                r.plans,
                r.violations,
                r.frequency,
                r.interval.0,
                r.interval.1,
                r.sigma[0],
                r.sigma[1],
                r.model_probability,
                r.bound,
                r.vacuous
            );
        }
    })?;
    Ok(ExitCode::SUCCESS)
}

/// Arguments of `analyze bridges`.
#[derive(Debug, Args)]
pub struct BridgesArgs {
    /// Pairs of consecutive graph edges `u → v → w`.
    #[arg(long, default_value_t = 50)]
    pairs: usize,
    /// Samples of each segment.
    #[arg(long, default_value_t = 50)]
    samples: usize,
    /// States per segment.
    #[arg(long, default_value_t = 32)]
    segment_len: usize,
    /// Parametric-bootstrap sets per pair for the variance-profile test.
    #[arg(long, default_value_t = 199)]
    bootstrap: usize,
    /// Seed of the pair choice, the sampler and the tests.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Latent graph (its decoded prototypes are the anchors).
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// Diffusion model.
    #[arg(long, default_value = "models/diffusion.safetensors")]
    model: PathBuf,
    /// Write the report here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Serialize)]
struct BridgesOut {
    format: &'static str,
    seed: u64,
    model_step: usize,
    paper: serde_json::Value,
    triples: Vec<[u32; 3]>,
    report: g2sd::analysis::BridgeReport,
}

fn bridges(a: BridgesArgs) -> anyhow::Result<ExitCode> {
    use g2sd::analysis::{bridge_report, sample_segment_pairs};
    let graph = g2sd::graph::LatentGraph::load(&a.graph)?;
    let model = DiffusionModel::load(&a.model)?;
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let (chosen, pairs) =
        sample_segment_pairs(&graph, &model, a.pairs, a.samples, a.segment_len, &mut rng)?;
    let report = bridge_report(&pairs, a.bootstrap, &mut rng);
    let out = BridgesOut {
        format: "g2sd-bridges/1",
        seed: a.seed,
        model_step: model.step,
        paper: serde_json::json!({
            "mean_correlation": -0.010,
            "mean_abs_correlation": 0.054,
            "fraction_below_0_1": 0.839,
            "mean_profile_correlation": 0.890,
            "fraction_profile_above_0_8": 0.92
        }),
        triples: chosen,
        report,
    };
    save_and_show(&out, a.out.as_deref(), a.json, || {
        let r = &out.report;
        println!(
            "{} segment pairs × {} samples × {} states (both coordinates)",
            r.pairs, r.samples, r.segment_len
        );
        println!(
            "adjacent-segment r: mean {:.3} (paper −0.010), mean |r| {:.3} (paper 0.054; permuted {:.3}), |r| < 0.1: {:.1} % (paper 83.9 %)",
            r.mean_correlation,
            r.mean_abs_correlation,
            r.permuted_mean_abs_correlation,
            100.0 * r.fraction_below_0_1
        );
        println!(
            "parabolic profile agreement: mean {:.3} (paper 0.890), above 0.8: {:.0} % (paper 92 %)",
            r.mean_profile_correlation,
            100.0 * r.fraction_profile_above_0_8
        );
        for v in &r.verdicts {
            println!("- {v}");
        }
    })?;
    Ok(ExitCode::SUCCESS)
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
    /// Dataset of the normal-direction proxy's training windows (skipped when absent).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// Proxy window length L (states around the waypoint); 0 skips the proxy.
    #[arg(long, default_value_t = 8)]
    proxy_window: usize,
    /// Training windows in the proxy's bank.
    #[arg(long, default_value_t = 4096)]
    proxy_bank: usize,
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
        AnalyzeCmd::Bridges(a) => bridges(a),
        AnalyzeCmd::Segments(a) => segments(a),
        AnalyzeCmd::Manifold(a) => manifold(*a),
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
    let proxy = if a.proxy_window == 0 {
        None
    } else if !a.dataset.is_file() {
        eprintln!(
            "note: no normal-direction proxy ({} missing; make it with `g2sd dataset generate`)",
            a.dataset.display()
        );
        None
    } else {
        let data = g2sd::dataset::Dataset::load(&a.dataset)?;
        let model = DiffusionModel::load(&a.model)?;
        let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
        Some(g2sd::analysis::NormalProxy::from_data(
            &data,
            &model,
            a.proxy_window,
            a.proxy_bank,
            &mut rng,
        )?)
    };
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
        let (per_episode, summary) = measure_rupture(&mut planner, &episodes, proxy.as_ref())?;
        methods.push(MethodRupture {
            method: name.to_string(),
            summary,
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
    save_and_show(&out, a.out.as_deref(), a.json, || {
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
        let opt3 = |x: Option<f64>| x.map_or("—".to_string(), |v| format!("{v:.3}"));
        if out.methods.iter().any(|m| m.summary.proxy.is_some()) {
            println!(
                "\nNormal-direction proxy (nearest training window, n̂ = (u − √ᾱ b*)/d̂):\n\n| method | steps | states | n̂·f > 0 | n̂·(f + ŝ) > 0 | median n̂·f / (−n̂·ŝ) | median d̂ |\n|---|---|---|---|---|---|---|"
            );
            for m in &out.methods {
                let Some(p) = &m.summary.proxy else { continue };
                for (label, st) in [
                    ("all".to_string(), &p.all),
                    (format!("t < {}", p.low_noise_below), &p.low_noise),
                ] {
                    println!(
                        "| {} | {label} | {} | {:.3} | {:.3} | {} | {} |",
                        m.method,
                        st.states,
                        st.force_outward,
                        st.net_outward,
                        opt3(st.median_normal_ratio),
                        opt3(st.median_distance)
                    );
                }
            }
        }
    })?;
    Ok(ExitCode::SUCCESS)
}

/// Writes an analysis result to `path` (when given) and prints it: as one JSON object with
/// `json`, else as `table` prints it.
fn save_and_show<T: Serialize>(
    out: &T,
    path: Option<&Path>,
    json: bool,
    table: impl FnOnce(),
) -> anyhow::Result<()> {
    if let Some(path) = path {
        super::args::write_json(path, out)?;
        eprintln!("wrote {}", path.display());
    }
    if json {
        print_json(out)?;
    } else {
        table();
    }
    Ok(())
}
