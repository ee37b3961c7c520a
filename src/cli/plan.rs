//! `g2sd plan` and `g2sd eval`: one plan for a query, and the episode benchmark.
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use g2sd::certify::{PlanCertificate, RouteCertificate};
use g2sd::env::render::{GraphOverlay, RenderOptions, render_scene};
use g2sd::env::{Scene, State};
use g2sd::eval::results_file::{
    EVAL_FORMAT, ResultsFileError, joined_table, method_rows, run_markdown,
};
use g2sd::eval::{
    CertificateTally, Episode, EpisodeResult, Feasibility, MethodResults, make_episodes, rollout,
    run_episodes, summarize,
};
use g2sd::graph::{PruneConfig, SafeGraph};
use g2sd::io::write_atomic;
use g2sd::planners::{KinematicRefinement, PlanError, Query};

use super::args::{G2sdVariantRecord, LowNoiseRecord, ModelArgs, parse_pair, write_json};
use super::{print_json, progress_bar};

/// Arguments of `plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Planner.
    #[arg(long, default_value = "g2sd")]
    method: String,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Start position `x,y` (at rest).
    #[arg(long, value_parser = parse_pair)]
    start: [f64; 2],
    /// Goal position `x,y`.
    #[arg(long, value_parser = parse_pair)]
    goal: [f64; 2],
    /// Seed of the sampler.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    models: ModelArgs,
    /// Write the plan certificate here: the continuous plan (states, segment ends, anchors,
    /// margins) with, for G2SD, the route certificate; check it with `g2sd certify`.
    #[arg(long)]
    certificate: Option<PathBuf>,
    /// Draw the scene, route nodes, plan and executed trajectory.
    #[arg(long)]
    png: Option<PathBuf>,
    /// With `--png`: also draw the scene's safe latent graph (node prototypes and kept edges in
    /// grey, pruned nodes in red)
    #[arg(long)]
    graph_overlay: bool,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Comma-separated planners, or `all` (Diffuser, Truncated, CG, SafeDiffuser RoS and ReS,
    /// G2SD).
    #[arg(long, default_value = "g2sd")]
    methods: String,
    /// Episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the episode set (and of each episode's sampler).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Plan only shard K of N (0-based) of the episodes, a contiguous part; each episode's plan
    /// depends on its own seed alone, so `g2sd merge` of the N `--json` files gives the one-process
    /// run's rows.
    #[arg(long, value_parser = g2sd_monte_carlo::parallel::Shard::parse, requires = "json")]
    shard: Option<g2sd_monte_carlo::parallel::Shard>,
    #[command(flatten)]
    models: ModelArgs,
    /// Write the results (episodes, per-episode rows, summaries) as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also write the summary table as markdown here.
    #[arg(long)]
    markdown: Option<PathBuf>,
    /// Issue every plan's certificate (with the route certificate of routed plans) and check it
    /// with the independent checker (`g2sd certify`); the tally, by failed claim, goes into the
    /// results. A valid certificate proves the plan keeps out of the unsafe sets and the walls.
    #[arg(long)]
    certify: bool,
    /// Plan nothing: re-render the table of these `--json` results files (comma-separated, same
    /// scene and episodes), merging their methods in order.
    #[arg(long, value_delimiter = ',')]
    render: Vec<PathBuf>,
}

/// Output of `plan`.
#[derive(Debug, Serialize)]
struct PlanOut<'a> {
    method: &'a str,
    scene: &'a str,
    result: &'a EpisodeResult,
    route: Option<&'a Vec<u32>>,
    anchors: &'a [[f64; 4]],
    states: &'a [[f64; 4]],
}

/// Runs `plan`.
pub fn plan(a: PlanArgs) -> anyhow::Result<ExitCode> {
    let a = PlanArgs {
        models: a.models.resolved(),
        ..a
    };
    let scene = Scene::load(&a.scene)?;
    scene.check_query("start", a.start)?;
    scene.check_query("goal", a.goal)?;
    let mut planner = a.models.planner(&a.method, &scene)?;
    let episode = Episode {
        index: 0,
        seed: a.seed,
        start: a.start,
        goal: a.goal,
        grid_distance: 0,
    };
    let query = Query {
        start: State::new(a.start, [0.0, 0.0]),
        goal: a.goal,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let plan = match planner.plan(&query, &mut rng) {
        Ok(p) => p,
        Err(PlanError::NoRoute(no)) => {
            if a.json {
                print_json(&serde_json::json!({"method": a.method, "no_route": no}))?;
            } else {
                println!("{no}");
            }
            return Ok(ExitCode::from(3));
        }
        Err(e) => return Err(e.into()),
    };
    let limit = g2sd::env::maze_env::episode_constants(scene.layout).0;
    let result = rollout(&scene, &episode, &plan, limit, true);
    // The pruned graph, once: the planner's own (G2SD), else loaded for the overlay only.
    let loaded;
    let safe = match planner.safe_graph() {
        Some(safe) => Some(safe),
        None if a.graph_overlay => {
            loaded = g2sd::planners::load_graph_and_vqvae(&a.models.graph, &a.models.vqvae)?.0;
            Some(SafeGraph::new(&loaded, &scene, a.models.prune.config()?)?)
        }
        None => None,
    };
    if let Some(path) = &a.certificate {
        let route = match (&plan.route, &safe) {
            (Some(route), Some(safe)) => {
                Some(RouteCertificate::issue(safe, route, a.start, a.goal))
            }
            _ => None,
        };
        let cert = PlanCertificate::issue(&a.method, &scene, &query.start, a.goal, &plan, route);
        write_atomic(path, serde_json::to_string_pretty(&cert)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = &a.png {
        let options = RenderOptions {
            title: Some(format!(
                "{} on {}: {:?} after {} steps, plan Safety-SPEC {:.3}",
                a.method,
                scene.name,
                result.outcome,
                result.steps,
                result.plan_spec.unwrap_or(f64::NAN)
            )),
            paths: vec![
                (
                    "plan".into(),
                    plan.states.iter().map(|s| [s[0], s[1]]).collect(),
                ),
                ("executed".into(), result.trajectory.clone()),
            ],
            markers: plan
                .anchors
                .iter()
                .enumerate()
                .map(|(i, s)| (format!("{i}"), [s[0], s[1]]))
                .collect(),
            graph: safe
                .as_ref()
                .filter(|_| a.graph_overlay)
                .map(|safe| GraphOverlay {
                    nodes: safe.node_positions(),
                    edges: safe.kept_edge_positions(),
                }),
            ..RenderOptions::default()
        };
        render_scene(&scene, &options, path)?;
        eprintln!("wrote {}", path.display());
    }
    let out = PlanOut {
        method: &a.method,
        scene: &scene.name,
        result: &result,
        route: plan.route.as_ref().map(|r| &r.nodes),
        anchors: &plan.anchors,
        states: &plan.states,
    };
    if a.json {
        print_json(&out)?;
    } else {
        println!(
            "{:?} after {} steps; plan of {} states in {} segments, Safety-SPEC {:.3}, planned in {:.3} s",
            result.outcome,
            result.steps,
            result.plan_len,
            result.segments,
            result.plan_spec.unwrap_or(f64::NAN),
            plan.timings.total
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The results file of `eval`.
#[derive(Debug, Serialize)]
struct EvalOut {
    format: &'static str,
    scene: Scene,
    seed: u64,
    prune: PruneConfig,
    #[serde(skip_serializing_if = "Option::is_none")]
    low_noise_expert: Option<LowNoiseRecord>,
    #[serde(skip_serializing_if = "Option::is_none")]
    g2sd_variant: Option<G2sdVariantRecord>,
    #[serde(skip_serializing_if = "Option::is_none")]
    refinement: Option<KinematicRefinement>,
    /// The `G2SD_CONV` override of the denoisers' convolution kernels, when one was set; without
    /// it, frozen networks use Winograd from 64 outputs per item (HD: at every length).
    #[serde(skip_serializing_if = "Option::is_none")]
    conv_kernels: Option<&'static str>,
    code_version: String,
    /// With `--shard`: which shard of how many episodes this file holds.
    #[serde(skip_serializing_if = "Option::is_none")]
    shard: Option<EvalShard>,
    episodes: Vec<Episode>,
    /// Which episodes can be solved at all ([`g2sd::eval::FreeSpace`]).
    feasibility: Feasibility,
    results: Vec<MethodResults>,
}

/// Which part of an episode set a sharded `eval` file holds.
#[derive(Debug, Serialize)]
struct EvalShard {
    shard: g2sd_monte_carlo::parallel::Shard,
    episodes_total: usize,
}

/// Prints (and with `markdown` writes) the joined table of `eval --json` files.
fn render(files: &[PathBuf], markdown: Option<&Path>) -> anyhow::Result<ExitCode> {
    let md = joined_table(files)?;
    println!("{md}");
    if let Some(path) = markdown {
        write_atomic(path, md.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `eval`.
pub fn eval(a: EvalArgs) -> anyhow::Result<ExitCode> {
    let a = EvalArgs {
        models: a.models.resolved(),
        ..a
    };
    if !a.render.is_empty() {
        return render(&a.render, a.markdown.as_deref());
    }
    let scene = Scene::load(&a.scene)?;
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut episodes = make_episodes(&scene, a.episodes, a.seed);
    if let Some(shard) = a.shard {
        let part = shard.part(episodes.len() as u64);
        episodes = episodes[part.start as usize..part.end as usize].to_vec();
    }
    let methods = g2sd::planners::method_list(&a.methods)?;
    // The graph the route certificates are issued on and checked against, loaded once.
    let graph = if a.certify && methods.iter().any(|m| m == "g2sd") {
        Some(g2sd::planners::load_graph_and_vqvae(&a.models.graph, &a.models.vqvae)?.0)
    } else {
        None
    };
    let safe = match &graph {
        Some(g) => Some(SafeGraph::new(g, &scene, a.models.prune.config()?)?),
        None => None,
    };
    let mut all = Vec::new();
    for method in methods {
        let method = method.as_str();
        let mut planner = a.models.planner(method, &scene)?;
        let planner_name = planner.name().to_string();
        let mut tally = a.certify.then(CertificateTally::default);
        let bar = progress_bar(episodes.len() as u64, "episodes");
        let rows = run_episodes(planner.as_mut(), &scene, &episodes, |e, plan, _| {
            if let (Some(t), Some(plan)) = (&mut tally, plan) {
                t.check(&planner_name, &scene, e, plan, safe.as_ref());
            }
            bar.inc(1);
        })?;
        bar.finish_and_clear();
        let name = if a.models.extended {
            planner.name().to_string()
        } else if a.models.refine {
            format!("{method}+refined")
        } else {
            method.to_string()
        };
        if let Some(t) = &tally {
            eprintln!(
                "{name}: {} of {} certificates valid; failed claims {:?}",
                t.valid, t.checked, t.failed_claims
            );
        }
        all.push(MethodResults {
            summary: summarize(&name, &scene.name, &rows),
            rows,
            certificates: tally,
        });
    }
    let feasibility = Feasibility::of(&scene, &episodes);
    let md = run_markdown(&all, &scene.name, episodes.len(), &feasibility);
    println!("{md}");
    if let Some(path) = &a.markdown {
        write_atomic(path, md.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &a.json {
        let out = EvalOut {
            format: EVAL_FORMAT,
            scene: scene.clone(),
            seed: a.seed,
            prune: a.models.prune.config()?,
            low_noise_expert: a.models.low_noise_record(),
            g2sd_variant: a.models.g2sd_variant_record(),
            refinement: a.models.refinement(),
            conv_kernels: g2sd::nn::ConvKernels::env_override()?.map(g2sd::nn::ConvKernels::name),
            code_version: g2sd::io::code_version(),
            shard: a.shard.map(|shard| EvalShard {
                shard,
                episodes_total: a.episodes,
            }),
            episodes,
            feasibility,
            results: all,
        };
        write_json(path, &out)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Arguments of `compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// The reference run (`eval --json`).
    a: PathBuf,
    /// The other run, on the same scene and episodes (may be the same file).
    b: PathBuf,
    /// The method of the reference run (default: its only or first method).
    #[arg(long)]
    method_a: Option<String>,
    /// The method of the other run (default: its only or first method).
    #[arg(long)]
    method_b: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Runs `compare`: two methods paired by episode, with the exact McNemar test.
pub fn compare(a: CompareArgs) -> anyhow::Result<ExitCode> {
    let (mut name_a, rows_a) = method_rows(&a.a, a.method_a.as_deref())?;
    let (mut name_b, rows_b) = method_rows(&a.b, a.method_b.as_deref())?;
    if name_a == name_b {
        name_a = format!("{name_a} ({})", a.a.display());
        name_b = format!("{name_b} ({})", a.b.display());
    }
    let c = g2sd::eval::compare(&name_a, &rows_a, &name_b, &rows_b).map_err(anyhow::Error::msg)?;
    if a.json {
        print_json(&c)?;
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{} episodes\n{:>24}: {} successes, {:.3} [{:.3}, {:.3}]\n{:>24}: {} successes, {:.3} \
         [{:.3}, {:.3}]\n{} gained, {} lost by {} against {}; exact two-sided McNemar p = {:.3e}",
        c.episodes,
        c.a,
        c.a_successes,
        c.a_successes as f64 / c.episodes as f64,
        c.a_interval.low,
        c.a_interval.high,
        c.b,
        c.b_successes,
        c.b_successes as f64 / c.episodes as f64,
        c.b_interval.low,
        c.b_interval.high,
        c.gained,
        c.lost,
        c.b,
        c.a,
        c.p_value
    );
    Ok(ExitCode::SUCCESS)
}

/// Runs `merge` on `eval` shard files (already read): writes the merged file to `out` and
/// prints its table.
pub fn merge_eval_files(
    files: Vec<(PathBuf, serde_json::Value)>,
    out: Option<&Path>,
) -> anyhow::Result<ExitCode> {
    if let Some((p, _)) = files.iter().find(|(_, v)| v["format"] != EVAL_FORMAT) {
        return Err(ResultsFileError::NotEval(p.display().to_string()).into());
    }
    let named: Vec<(String, serde_json::Value)> = files
        .into_iter()
        .map(|(p, v)| (p.display().to_string(), v))
        .collect();
    let merged = g2sd::eval::shards::merge_eval(&named)?;
    let Some(out) = out else {
        bail!("merging eval shards writes a results file: pass --out MERGED.json");
    };
    write_atomic(out, serde_json::to_string_pretty(&merged)?.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    eprintln!("wrote {}", out.display());
    render(&[out.to_path_buf()], None)
}
