//! `g2sd graph ...`, `g2sd route` and `g2sd certify`: the latent graph, safe routes and their
//! certificates.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde::Serialize;

use g2sd::certify::{
    PLAN_CERTIFICATE_FORMAT, PlanCertificate, RouteCertificate, Verdict, check_plan, check_route,
};
use g2sd::dataset::Dataset;
use g2sd::env::Scene;
use g2sd::graph::{GraphConfig, LatentGraph, Route, RouteQuery, SafeGraph};
use g2sd::io::write_atomic;
use g2sd::vq::{VqVae, dataset_states};

use super::args::{PruneArgs, emit, parse_pair};
use super::print_json;

/// Graph commands.
#[derive(Debug, Subcommand)]
pub enum GraphCmd {
    /// Encode a dataset with the VQ-VAE and build the latent transition graph.
    Build(BuildArgs),
    /// Add a scene's statistics (member and window margins) to a graph.
    Annotate(AnnotateArgs),
    /// Write a scene's safe graph in Graphviz's DOT language (render with `neato -n -Tsvg`):
    /// nodes at their decoded prototypes, pruned nodes marked.
    Export(ExportArgs),
}

/// Arguments of `graph export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Graph (JSON).
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// The VQ-VAE it was built with (checked against the graph's encoder hash).
    #[arg(long, default_value = "models/vqvae.safetensors")]
    vqvae: PathBuf,
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Output DOT file.
    #[arg(long)]
    dot: PathBuf,
    /// Also draw the pruned edges (dashed, grey).
    #[arg(long)]
    all_edges: bool,
    #[command(flatten)]
    prune: PruneArgs,
}

/// Arguments of `graph build`.
#[derive(Debug, Args)]
pub struct BuildArgs {
    /// Dataset (safetensors).
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// VQ-VAE checkpoint.
    #[arg(long, default_value = "models/vqvae.safetensors")]
    vqvae: PathBuf,
    /// Output graph (JSON).
    #[arg(long, default_value = "models/graph.json")]
    out: PathBuf,
    /// Edge horizon N.
    #[arg(long, default_value_t = 32)]
    horizon: usize,
    /// λ_prob.
    #[arg(long, default_value_t = 1.0)]
    lambda_prob: f64,
    /// λ_dist.
    #[arg(long, default_value_t = 0.2)]
    lambda_dist: f64,
    /// Supporting pairs `(s_h, s_{h+N})` stored per edge, for the `edge-support` grounding of
    /// G2SD (0 stores none).
    #[arg(long, default_value_t = g2sd::graph::DEFAULT_SUPPORTS_PER_EDGE)]
    supports_per_edge: usize,
    /// Scenes to annotate (comma-separated names or TOML paths).
    #[arg(long, default_value = "paper,paper-transposed,safediffuser,free")]
    scenes: String,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `graph annotate`.
#[derive(Debug, Args)]
pub struct AnnotateArgs {
    /// Graph to update in place.
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// The dataset it was built from.
    #[arg(long, default_value = "data/maze2d-large.safetensors")]
    dataset: PathBuf,
    /// The VQ-VAE it was built with.
    #[arg(long, default_value = "models/vqvae.safetensors")]
    vqvae: PathBuf,
    /// Scene name or TOML file.
    #[arg(long)]
    scene: String,
}

/// Arguments of `route`.
#[derive(Debug, Args)]
pub struct RouteArgs {
    /// Scene name or TOML file.
    #[arg(long, default_value = "paper")]
    scene: String,
    /// Start position `x,y` (at rest).
    #[arg(long, value_parser = parse_pair)]
    start: [f64; 2],
    /// Goal position `x,y`.
    #[arg(long, value_parser = parse_pair)]
    goal: [f64; 2],
    /// Number of routes (k shortest loopless).
    #[arg(long, default_value_t = 1)]
    k: usize,
    /// Graph file.
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// VQ-VAE checkpoint the graph was built with.
    #[arg(long, default_value = "models/vqvae.safetensors")]
    vqvae: PathBuf,
    #[command(flatten)]
    prune: PruneArgs,
    /// Write the certificate of the best route here.
    #[arg(long)]
    certificate: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// Arguments of `certify`.
#[derive(Debug, Args)]
pub struct CertifyArgs {
    /// Certificate (JSON).
    certificate: PathBuf,
    /// Graph file (default: models/graph.json).
    #[arg(long, default_value = "models/graph.json")]
    graph: PathBuf,
    /// Scene name or TOML file (default: the certificate's scene).
    #[arg(long)]
    scene: Option<String>,
}

fn scene_list(s: &str) -> anyhow::Result<Vec<Scene>> {
    s.split(',')
        .filter(|n| !n.trim().is_empty())
        .map(|n| Scene::load(n.trim()).map_err(Into::into))
        .collect()
}

/// Says so when `vq` was trained on another dataset than the one it encodes.
fn note_dataset(data: &Dataset, vq: &VqVae) {
    if vq.dataset_hash != data.meta.content_hash {
        eprintln!(
            "note: the VQ-VAE was trained on dataset {}, encoding dataset {}",
            vq.dataset_hash, data.meta.content_hash
        );
    }
}

fn encode_dataset(data: &Dataset, vq: &VqVae) -> anyhow::Result<Vec<u32>> {
    note_dataset(data, vq);
    Ok(vq.encode(&dataset_states(data))?)
}

/// Summary printed by `graph build`.
#[derive(Debug, Serialize)]
struct BuildSummary {
    nodes: usize,
    valid_nodes: usize,
    edges: usize,
    mean_out_degree: f64,
    frac_rows_covered: f64,
    scenes: Vec<String>,
    content_hash: String,
}

/// Runs a graph command.
pub fn run(cmd: GraphCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        GraphCmd::Build(a) => {
            let data = Dataset::load(&a.dataset)?;
            let (vq, _) = VqVae::load(&a.vqvae)?;
            note_dataset(&data, &vq);
            let config = GraphConfig {
                horizon: a.horizon,
                lambda_prob: a.lambda_prob,
                lambda_dist: a.lambda_dist,
                supports_per_edge: a.supports_per_edge,
            };
            let mut g = g2sd::planners::build_graph(&data, &vq, config, &scene_list(&a.scenes)?)?;
            g.save(&a.out)?;
            eprintln!("wrote {}", a.out.display());
            let s = BuildSummary {
                nodes: g.num_codes,
                valid_nodes: g.valid_nodes(),
                edges: g.edges.len(),
                mean_out_degree: g.mean_out_degree(),
                frac_rows_covered: g.frac_rows_covered,
                scenes: g.annotations.keys().cloned().collect(),
                content_hash: g.content_hash.clone(),
            };
            emit(a.json, &s, || {
                format!(
                    "{} codes, {} valid nodes, {} edges (mean out-degree {:.2}), {:.3} of rows covered; scenes {}",
                    s.nodes,
                    s.valid_nodes,
                    s.edges,
                    s.mean_out_degree,
                    s.frac_rows_covered,
                    s.scenes.join(", ")
                )
            })
        }
        GraphCmd::Annotate(a) => {
            let (mut g, vq) = g2sd::planners::load_graph_and_vqvae(&a.graph, &a.vqvae)?;
            let data = Dataset::load(&a.dataset)?;
            let scene = Scene::load(&a.scene)?;
            let codes = encode_dataset(&data, &vq)?;
            g.annotate(&data, &codes, &scene)?;
            g.save(&a.graph)?;
            eprintln!("annotated {} with scene {}", a.graph.display(), scene.name);
            Ok(ExitCode::SUCCESS)
        }
        GraphCmd::Export(a) => {
            let (g, _) = g2sd::planners::load_graph_and_vqvae(&a.graph, &a.vqvae)?;
            let scene = Scene::load(&a.scene)?;
            let safe = SafeGraph::new(&g, &scene, a.prune.config()?)?;
            let edges = if a.all_edges {
                g2sd::graph::EdgeSelection::All
            } else {
                g2sd::graph::EdgeSelection::Kept
            };
            g2sd::io::write_atomic(&a.dot, safe.to_dot(edges).as_bytes())
                .with_context(|| format!("writing {}", a.dot.display()))?;
            eprintln!(
                "wrote {}: {} safe nodes, {} kept edges",
                a.dot.display(),
                safe.safe_nodes(),
                safe.kept_edges()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Output of `route`.
#[derive(Debug, Serialize)]
struct RouteOut {
    scene: String,
    found: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    no_route: Option<g2sd::graph::NoRoute>,
    routes: Vec<RouteWithStates>,
    safe_nodes: usize,
    kept_edges: usize,
}

#[derive(Debug, Serialize)]
struct RouteWithStates {
    #[serde(flatten)]
    route: Route,
    grounded_states: Vec<[f64; 4]>,
}

/// Runs `route`.
pub fn route(a: RouteArgs) -> anyhow::Result<ExitCode> {
    let scene = Scene::load(&a.scene)?;
    scene.check_query("start", a.start)?;
    scene.check_query("goal", a.goal)?;
    let (graph, vq) = g2sd::planners::load_graph_and_vqvae(&a.graph, &a.vqvae)?;
    let safe = SafeGraph::new(&graph, &scene, a.prune.config()?)?;
    let codes = vq.encode(&[
        [a.start[0], a.start[1], 0.0, 0.0],
        [a.goal[0], a.goal[1], 0.0, 0.0],
    ])?;
    let query = RouteQuery {
        start: a.start,
        start_code: codes[0],
        goal: a.goal,
        goal_code: codes[1],
    };
    let mut out = RouteOut {
        scene: scene.name.clone(),
        found: false,
        no_route: None,
        routes: vec![],
        safe_nodes: safe.safe_nodes(),
        kept_edges: safe.kept_edges(),
    };
    match safe.k_routes(&query, a.k) {
        Ok(routes) => {
            out.found = true;
            if let Some(path) = &a.certificate {
                let cert = RouteCertificate::issue(&safe, &routes[0], a.start, a.goal);
                write_atomic(path, serde_json::to_string_pretty(&cert)?.as_bytes())
                    .with_context(|| format!("writing {}", path.display()))?;
                eprintln!("wrote {}", path.display());
            }
            out.routes = routes
                .into_iter()
                .map(|r| RouteWithStates {
                    grounded_states: r
                        .nodes
                        .iter()
                        .map(|&n| graph.nodes[n as usize].prototype)
                        .collect(),
                    route: r,
                })
                .collect();
        }
        Err(no) => out.no_route = Some(no),
    }
    let code = if out.found {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    };
    if a.json {
        print_json(&out)?;
    } else if let Some(no) = &out.no_route {
        println!("{no}");
    } else {
        for r in &out.routes {
            println!("cost {:.4}: {:?}", r.route.cost, r.route.nodes);
        }
    }
    Ok(code)
}

/// Runs `certify`: exit 0 when valid, 1 when a claim fails.
pub fn certify(a: CertifyArgs) -> anyhow::Result<ExitCode> {
    let text = std::fs::read_to_string(&a.certificate)
        .with_context(|| format!("reading {}", a.certificate.display()))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not JSON", a.certificate.display()))?;
    let format = value.get("format").and_then(|f| f.as_str()).unwrap_or("");
    let verdict: Verdict = if format == PLAN_CERTIFICATE_FORMAT {
        let cert: PlanCertificate = serde_json::from_value(value)
            .with_context(|| format!("{}: not a plan certificate", a.certificate.display()))?;
        let scene = Scene::load(a.scene.as_deref().unwrap_or(&cert.scene))?;
        let graph = match &cert.route {
            Some(_) => Some(LatentGraph::load(&a.graph)?),
            None => None,
        };
        check_plan(&cert, graph.as_ref(), &scene)
    } else {
        let cert: RouteCertificate = serde_json::from_value(value).with_context(|| {
            format!(
                "{}: neither a plan certificate ({PLAN_CERTIFICATE_FORMAT}) nor a route \
                 certificate",
                a.certificate.display()
            )
        })?;
        let graph = LatentGraph::load(&a.graph)?;
        let scene = Scene::load(a.scene.as_deref().unwrap_or(&cert.scene))?;
        check_route(&cert, &graph, &scene)
    };
    print_json(&verdict)?;
    Ok(if verdict.valid {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
