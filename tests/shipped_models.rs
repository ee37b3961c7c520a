//! The shipped VQ-VAE and latent graph (`models/`): they belong together, and on the default
//! scenes random valid queries get safe routes whose certificates the independent checker accepts.

use std::path::PathBuf;
use std::process::Command;

use g2sd::certify::{RouteCertificate, check_route};
use g2sd::env::Scene;
use g2sd::eval::make_episodes;
use g2sd::graph::{LatentGraph, NoRoute, PruneConfig, RouteQuery, SafeGraph};
use g2sd::vq::VqVae;

fn model(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name)
}

/// Runs the binary with `args`.
fn g2sd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_g2sd"))
        .args(args)
        .output()
        .expect("the g2sd binary runs")
}

fn load() -> (LatentGraph, VqVae) {
    let graph = LatentGraph::load(&model("graph.json")).expect("models/graph.json is shipped");
    let (vq, _) =
        VqVae::load(&model("vqvae.safetensors")).expect("models/vqvae.safetensors is shipped");
    (graph, vq)
}

#[test]
fn shipped_graph_was_built_with_the_shipped_vqvae() {
    let (graph, vq) = load();
    assert_eq!(graph.encoder_hash, vq.content_hash().unwrap());
    assert_eq!(graph.num_codes, vq.config.codebook_size);
    assert_eq!(graph.dataset_hash, vq.dataset_hash);
    for scene in ["paper", "paper-transposed", "safediffuser", "free"] {
        assert!(
            graph.annotations.contains_key(scene),
            "{scene} not annotated"
        );
    }
}

#[test]
fn random_queries_get_certified_safe_routes() {
    let (graph, vq) = load();
    for name in ["paper", "paper-transposed"] {
        let scene = Scene::load(name).unwrap();
        let safe = SafeGraph::new(&graph, &scene, PruneConfig::default()).unwrap();
        let (mut found, mut disconnected) = (0, 0);
        for e in make_episodes(&scene, 100, 11) {
            let (start, goal) = (e.start, e.goal);
            let codes = vq
                .encode(&[[start[0], start[1], 0.0, 0.0], [goal[0], goal[1], 0.0, 0.0]])
                .unwrap();
            let q = RouteQuery {
                start,
                start_code: codes[0],
                goal,
                goal_code: codes[1],
            };
            match safe.route(&q) {
                Ok(route) => {
                    found += 1;
                    for &n in &route.nodes {
                        let p = graph.nodes[n as usize].prototype;
                        assert!(
                            scene.margin([p[0], p[1]]) >= 0.0,
                            "{name}: node {n} at {p:?} is unsafe"
                        );
                    }
                    let cert = RouteCertificate::issue(&safe, &route, start, goal);
                    let v = check_route(&cert, &graph, &scene);
                    assert!(v.valid, "{name}: {v:?}");
                }
                Err(NoRoute::Disconnected { .. }) => disconnected += 1,
                Err(other) => panic!("{name}: {other}"),
            }
        }
        // Every free cell of the large maze is reachable around the disc in both scenes, so a
        // connected safe graph routes (almost) every query; a few may start in a pocket the disc
        // cuts off.
        assert!(
            found >= 90,
            "{name}: {found} routes, {disconnected} disconnected"
        );
    }
}

#[test]
fn route_and_certify_commands_agree_and_refuse_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let cert_path = dir.path().join("c.json");
    let cert = cert_path.to_str().unwrap();
    let graph = model("graph.json");
    let vq = model("vqvae.safetensors");
    let (graph, vq_path) = (graph.to_str().unwrap(), vq.to_str().unwrap());
    let route = |start: &str, goal: &str, vqvae: &str, extra: &[&str]| {
        let mut args = vec![
            "route", "--scene", "paper", "--start", start, "--goal", goal,
        ];
        args.extend(["--graph", graph, "--vqvae", vqvae]);
        args.extend(extra);
        g2sd(&args)
    };
    let certify = || g2sd(&["certify", cert, "--graph", graph]);
    let json = |out: &std::process::Output| -> serde_json::Value {
        serde_json::from_slice(&out.stdout).unwrap()
    };

    let out = route("1,1", "7,9", vq_path, &["--json", "--certificate", cert]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(json(&out)["found"], true);
    let out = certify();
    assert!(out.status.success());
    assert_eq!(json(&out)["valid"], true);

    // A tampered certificate: exit 1 with the failed claim.
    let mut c: RouteCertificate =
        serde_json::from_str(&std::fs::read_to_string(&cert_path).unwrap()).unwrap();
    c.cost *= 0.5;
    std::fs::write(&cert_path, serde_json::to_string(&c).unwrap()).unwrap();
    let out = certify();
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(json(&out)["valid"], false);
    assert_eq!(json(&out)["failed_claim"], "edges");

    // Start inside a wall, goal in the unsafe disc, goal outside the maze.
    for (start, goal, needle) in [
        ("0,0", "7,9", "inside a wall"),
        ("1,1", "6.5,1.5", "safety margin"),
        ("1,1", "20,9", "outside the maze"),
    ] {
        let out = route(start, goal, vq_path, &[]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{needle}: {err}");
    }

    // A graph and a VQ-VAE that do not belong together.
    let other_path = dir.path().join("other.safetensors");
    let other = other_path.to_str().unwrap();
    let (mut m, _) = VqVae::load(&vq).unwrap();
    m.dataset_hash = "another dataset".into();
    m.config.seed += 1;
    m.save(&other_path, &[]).unwrap();
    let out = route("1,1", "7,9", other, &[]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("rebuild the graph"));

    // A truncated checkpoint.
    let bytes = std::fs::read(&vq).unwrap();
    std::fs::write(&other_path, &bytes[..bytes.len() / 3]).unwrap();
    let out = route("1,1", "7,9", other, &[]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("truncated") || err.contains("damaged"),
        "{err}"
    );
}

/// `g2sd plan` with the shipped models: one G2SD plan from (1, 1) to (7, 9), its JSON, a
/// certificate the checker accepts, and a picture; the graph overlay draws something (the
/// overlaid picture differs from the plain one, which is otherwise the same plan bit for bit).
#[test]
fn plan_command_writes_its_json_certificate_and_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let path = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let (plain, overlay, cert) = (path("plain.png"), path("overlay.png"), path("c.json"));
    let run = |png: &str, extra: &[&str]| {
        let mut args = vec![
            "plan", "--start", "1,1", "--goal", "7,9", "--seed", "3", "--json", "--png", png,
        ];
        args.extend(extra);
        let out = g2sd(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let a = run(&plain, &["--certificate", &cert]);
    let b = run(&overlay, &["--graph-overlay"]);
    assert_eq!(a["states"], b["states"], "same seed, same plan");
    let states = a["states"].as_array().unwrap();
    assert_eq!(states[0][0], 1.0);
    assert_eq!(states.last().unwrap()[1], 9.0);
    assert!(a["route"].as_array().unwrap().len() >= 2);
    assert!(a["result"]["geometry"]["max_step"].as_f64().unwrap() > 0.0);
    let certified = g2sd(&["certify", &cert]);
    assert!(certified.status.success());
    let (p, o) = (
        std::fs::read(&plain).unwrap(),
        std::fs::read(&overlay).unwrap(),
    );
    assert_eq!(&p[..4], b"\x89PNG");
    assert_eq!(&o[..4], b"\x89PNG");
    assert_ne!(p, o, "the overlay drew nothing");
}
