//! The shipped VQ-VAE and latent graph (`models/`): they belong together, and on the default
//! scenes random valid queries get safe routes whose certificates the independent checker accepts.

use std::path::PathBuf;
use std::process::Command;

use g2sd::certify::{
    AnchorGrounding, PLAN_CERTIFICATE_FORMAT, PlanCertificate, RouteCertificate, check_plan,
    check_route,
};
use g2sd::env::Scene;
use g2sd::eval::make_episodes;
use g2sd::graph::{LatentGraph, NoRoute, PruneConfig, RouteQuery, SafeGraph};
use g2sd::vq::VqVae;

fn model(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name)
}

/// A file name in the temporary folder `dir`, as a string argument.
fn temp_path(dir: &tempfile::TempDir, name: &str) -> String {
    dir.path().join(name).to_str().unwrap().to_string()
}

/// Checks the certificate file `cert` with `g2sd certify`, which must accept it; its JSON.
fn certified(cert: &str) -> serde_json::Value {
    let out = g2sd(&["certify", cert]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    serde_json::from_str(&std::fs::read_to_string(cert).unwrap()).unwrap()
}

/// Runs the binary with `args`.
fn g2sd(args: &[&str]) -> std::process::Output {
    g2sd_with(&[], args)
}

/// Runs the binary with `args` and the environment variables `vars` set.
fn g2sd_with(vars: &[(&str, &str)], args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_g2sd"))
        .envs(vars.iter().copied())
        .args(args)
        .output()
        .expect("the g2sd binary runs")
}

/// The map rules with the reach rule and the refinement: the best G2SD of the "Walls in the
/// graph" report section.
const MAP_RULES: [&str; 9] = [
    "--refine",
    "--max-prototype-gap",
    "1.6",
    "--endpoint-gap",
    "1.6",
    "--wall-clearance",
    "0.1",
    "--anchor-velocities",
    "opposed",
];

/// Episode 9's query of the 100-episode evaluation (to four decimals), whose G2SD plan at seed
/// 9 is wall-free and keeps a margin of 3.3 from the disc.
const START: &str = "3.6048,9.7235";
const GOAL: &str = "3.6769,5.7732";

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

/// `g2sd plan` with the shipped models: one G2SD plan (episode 9's query of the evaluation, a
/// wall-free plan), its JSON, a plan certificate the checker accepts, and a picture; the graph
/// overlay draws something (the overlaid picture differs from the plain one, which is otherwise
/// the same plan bit for bit).
#[test]
fn plan_command_writes_its_json_certificate_and_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let path = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let (plain, overlay, cert) = (path("plain.png"), path("overlay.png"), path("c.json"));
    let run = |png: &str, extra: &[&str]| {
        let mut args = vec![
            "plan", "--start", START, "--goal", GOAL, "--seed", "9", "--json", "--png", png,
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
    assert_eq!(states[0][0], 3.6048);
    assert_eq!(states.last().unwrap()[1], 5.7732);
    assert!(a["route"].as_array().unwrap().len() >= 2);
    assert!(a["result"]["geometry"]["max_step"].as_f64().unwrap() > 0.0);
    assert_eq!(a["result"]["geometry"]["wall_fraction"], 0.0);
    let certified = g2sd(&["certify", &cert]);
    assert!(
        certified.status.success(),
        "{}",
        String::from_utf8_lossy(&certified.stdout)
    );
    let text = std::fs::read_to_string(&cert).unwrap();
    let c: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(c["format"], PLAN_CERTIFICATE_FORMAT);
    assert_eq!(c["states"], a["states"]);
    // The control: a state moved into a wall fails the walls claim, with exit 1.
    let mut bad = c.clone();
    bad["states"][40][0] = serde_json::json!(1.8);
    bad["states"][40][1] = serde_json::json!(1.8);
    bad["margins"][40] = serde_json::json!(Scene::load("paper").unwrap().margin([1.8, 1.8]));
    std::fs::write(&cert, serde_json::to_string(&bad).unwrap()).unwrap();
    let rejected = g2sd(&["certify", &cert]);
    assert_eq!(rejected.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&rejected.stdout).unwrap();
    assert_eq!(v["failed_claim"], "walls", "{v}");
    let (p, o) = (
        std::fs::read(&plain).unwrap(),
        std::fs::read(&overlay).unwrap(),
    );
    assert_eq!(&p[..4], b"\x89PNG");
    assert_eq!(&o[..4], b"\x89PNG");
    assert_ne!(p, o, "the overlay drew nothing");
}

/// A G2SD plan certificate on the shipped models: the honest certificate of a wall-free plan is
/// valid, and each single tampering is rejected at its own claim.
#[test]
fn plan_certificates_are_checked_claim_by_claim() {
    use g2sd::diffusion::DiffusionModel;
    use g2sd::env::State;
    use g2sd::planners::{G2sdConfig, G2sdPlanner, Planner, Query};
    use rand::SeedableRng;

    let (graph, vq) = load();
    let scene = Scene::load("paper").unwrap();
    let model = DiffusionModel::load(&model("diffusion.safetensors")).unwrap();
    let mut planner = G2sdPlanner::new(
        graph.clone(),
        vq,
        model,
        scene.clone(),
        G2sdConfig::default(),
    )
    .unwrap();
    let (start, goal) = ([3.6048, 9.7235], [3.6769, 5.7732]);
    let query = Query {
        start: State::new(start, [0.0, 0.0]),
        goal,
    };
    let plan = planner
        .plan(&query, &mut rand_chacha::ChaCha8Rng::seed_from_u64(9))
        .unwrap();
    let safe = SafeGraph::new(&graph, &scene, PruneConfig::default()).unwrap();
    let route = RouteCertificate::issue(&safe, plan.route.as_ref().unwrap(), start, goal);
    let cert = PlanCertificate::issue("g2sd", &scene, &query.start, goal, &plan, Some(route));
    assert!(
        cert.anchors.len() > 2,
        "a routed plan with interior anchors"
    );
    let v = check_plan(&cert, Some(&graph), &scene);
    assert!(v.valid, "{v:?}");
    let round = serde_json::from_str(&serde_json::to_string(&cert).unwrap()).unwrap();
    assert!(check_plan(&round, Some(&graph), &scene).valid);

    let joint = cert.segment_starts[1] - 1;
    let inside_disc = {
        // A point of the unsafe disc, found by search, away from walls.
        let mut best = ([0.0, 0.0], f64::INFINITY);
        for i in 0..200 {
            for j in 0..200 {
                let p = [i as f64 * 0.05, j as f64 * 0.05];
                let m = scene.margin(p);
                if m < best.1 {
                    best = (p, m);
                }
            }
        }
        assert!(best.1 < 0.0);
        best.0
    };
    type Tamper<'a> = Box<dyn Fn(&mut PlanCertificate) + 'a>;
    let honest_margin = |c: &mut PlanCertificate, i: usize, p: [f64; 2]| {
        c.states[i][0] = p[0];
        c.states[i][1] = p[1];
        c.margins[i] = scene.margin(p);
        c.min_margin = c.margins.iter().copied().fold(f64::INFINITY, f64::min);
    };
    let cases: Vec<(&str, Tamper)> = vec![
        (
            "format",
            Box::new(|c| c.format = "g2sd-plan-certificate/0".into()),
        ),
        (
            "route.edges",
            Box::new(|c| {
                let r = c.route.as_mut().unwrap();
                r.edges[0].weight += 0.5;
            }),
        ),
        (
            "route",
            Box::new(|c| c.route.as_mut().unwrap().goal[0] += 0.5),
        ),
        ("anchors", Box::new(|c| c.anchors[1][0] += 1e-3)),
        (
            "anchors",
            Box::new(|c| c.grounding = AnchorGrounding::MemberMean),
        ),
        ("anchors", Box::new(|c| c.anchors[0][2] = 0.5)),
        ("endpoints", Box::new(move |c| c.states[joint][1] += 1e-3)),
        (
            "endpoints",
            Box::new(|c| c.segment_starts.pop().map(|_| ()).unwrap()),
        ),
        ("margins", Box::new(|c| c.margins[5] += 1e-6)),
        ("margins", Box::new(|c| c.min_margin += 1e-6)),
        (
            "safety",
            Box::new(move |c| honest_margin(c, 20, inside_disc)),
        ),
        ("walls", Box::new(move |c| honest_margin(c, 20, [1.8, 1.8]))),
        ("walls", Box::new(|c| c.ball_radius = 0.05)),
    ];
    for (claim, tamper) in &cases {
        let mut bad = cert.clone();
        tamper(&mut bad);
        let v = check_plan(&bad, Some(&graph), &scene);
        assert!(!v.valid, "{claim}: accepted");
        assert_eq!(v.failed_claim.as_deref(), Some(*claim), "{v:?}");
    }
    // Without the graph a routed certificate cannot be checked; against another scene it fails.
    assert_eq!(
        check_plan(&cert, None, &scene).failed_claim.as_deref(),
        Some("route")
    );
    let other = Scene::load("paper-transposed").unwrap();
    assert_eq!(
        check_plan(&cert, Some(&graph), &other)
            .failed_claim
            .as_deref(),
        Some("hashes")
    );
    // A plan pinned at its start and goal only (Diffuser's kind) needs no graph; interior
    // anchors without a route are refused.
    let mut flat = plan.clone();
    flat.anchors = vec![plan.anchors[0], *plan.anchors.last().unwrap()];
    flat.segment_starts = vec![0];
    flat.route = None;
    flat.grounding = AnchorGrounding::None;
    let single = PlanCertificate::issue("diffuser", &scene, &query.start, goal, &flat, None);
    let v = check_plan(&single, None, &scene);
    assert!(v.valid, "{v:?}");
    let mut bad = single.clone();
    bad.anchors.insert(1, plan.anchors[1]);
    bad.segment_starts.push(plan.segment_starts[1]);
    assert_eq!(
        check_plan(&bad, None, &scene).failed_claim.as_deref(),
        Some("anchors")
    );
}

#[test]
fn low_noise_expert_flags_are_checked() {
    let expert = model("diffusion.safetensors");
    let expert = expert.to_str().unwrap();
    let base = ["plan", "--start", START, "--goal", GOAL, "--json"];
    // Only G2SD takes a low-noise expert.
    let out = g2sd(
        &[
            &base[..],
            &["--method", "diffuser", "--low-noise-model", expert],
        ]
        .concat(),
    );
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("applies to G2SD only"), "{err}");
    // A switch step outside 1..T is refused, naming the flag's file and the range.
    let out = g2sd(
        &[
            &base[..],
            &["--low-noise-model", expert, "--low-noise-below", "0"],
        ]
        .concat(),
    );
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--low-noise-model") && err.contains("switch step"),
        "{err}"
    );
    // The shipped model as its own expert gives the plan without one, bit for bit.
    let plain = g2sd(&[&base[..], &["--seed", "9"]].concat());
    let same = g2sd(&[&base[..], &["--seed", "9", "--low-noise-model", expert]].concat());
    assert!(plain.status.success() && same.status.success());
    let states = |o: &std::process::Output| -> serde_json::Value {
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()["states"].clone()
    };
    assert_eq!(states(&plain), states(&same));
}

#[test]
fn g2sd_variant_options_refuse_bad_values() {
    let graph = model("graph.json");
    let vq = model("vqvae.safetensors");
    let diffusion = model("diffusion.safetensors");
    let plan = |extra: &[&str]| {
        let mut args = vec![
            "plan",
            "--scene",
            "paper",
            "--start",
            "1,1",
            "--goal",
            "7,9",
            "--graph",
            graph.to_str().unwrap(),
            "--vqvae",
            vq.to_str().unwrap(),
            "--model",
            diffusion.to_str().unwrap(),
        ];
        args.extend(extra);
        g2sd(&args)
    };
    for (extra, needle) in [
        (&["--candidates", "0"][..], "at least one candidate"),
        (
            &["--max-prototype-gap", "0"][..],
            "must be a positive number",
        ),
        (
            &["--max-prototype-gap", "NaN"][..],
            "must be a positive number",
        ),
        // The shipped graph stores no supporting pairs: the fix is named.
        (&["--grounding", "edge-support"][..], "--supports-per-edge"),
        (&["--grounding", "nearest"][..], "unknown grounding"),
        (&["--endpoint-gap", "0"][..], "positive distance"),
        (&["--wall-clearance", "0"][..], "positive distance"),
        (&["--skip-backtracks", "0"][..], "positive distance"),
        (
            &["--method", "hd", "--skip-backtracks", "1.6"][..],
            "applies to G2SD only",
        ),
        (
            &["--anchor-velocities", "loose"][..],
            "unknown --anchor-velocities",
        ),
        (&["--endpoint-gap=-1.6"][..], "positive distance"),
        (
            &["--method", "diffuser", "--endpoint-gap", "1.6"][..],
            "applies to G2SD only",
        ),
        (
            &["--method", "diffuser", "--anchor-velocities", "free"][..],
            "applies to G2SD only",
        ),
        (
            &["--method", "diffuser", "--candidates", "2"][..],
            "applies to G2SD only",
        ),
    ] {
        let out = plan(extra);
        assert_eq!(out.status.code(), Some(2), "{extra:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{extra:?}: {err}");
    }
}

/// `plan --refine` on the shipped models: episode 9's plan, refined, starts and ends at the
/// query, keeps within the stated top speed, and its certificate passes the checker; a velocity
/// changed in the certificate is rejected at the kinematics claim. Bad refinement settings, and
/// settings without `--refine`, are refused with the fix named.
#[test]
fn refined_plans_are_certified_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let cert = temp_path(&dir, "refined.json");
    let out = g2sd(&[
        "plan",
        "--start",
        START,
        "--goal",
        GOAL,
        "--seed",
        "9",
        "--json",
        "--refine",
        "--certificate",
        &cert,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let a: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let states = a["states"].as_array().unwrap();
    assert_eq!(states[0][0], 3.6048);
    let last = states.last().unwrap();
    assert_eq!(
        (last[1].as_f64(), last[2].as_f64()),
        (Some(5.7732), Some(0.0))
    );
    for s in &states[1..states.len() - 1] {
        let v = s[2].as_f64().unwrap().hypot(s[3].as_f64().unwrap());
        assert!(v <= 3.0 + 1e-9, "speed {v}");
    }
    let certified = g2sd(&["certify", &cert]);
    assert!(
        certified.status.success(),
        "{}",
        String::from_utf8_lossy(&certified.stdout)
    );
    let mut c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cert).unwrap()).unwrap();
    assert_eq!(c["refinement"]["max_speed"], 3.0);
    let v = c["states"][30][2].as_f64().unwrap();
    c["states"][30][2] = serde_json::json!(v + 1e-3);
    std::fs::write(&cert, serde_json::to_string(&c).unwrap()).unwrap();
    let rejected = g2sd(&["certify", &cert]);
    assert_eq!(rejected.status.code(), Some(1));
    let verdict: serde_json::Value = serde_json::from_slice(&rejected.stdout).unwrap();
    assert_eq!(verdict["failed_claim"], "kinematics", "{verdict}");

    for (extra, needle) in [
        (
            &["--refine", "--refine-max-speed", "7"][..],
            "velocity clip",
        ),
        (
            &["--refine", "--refine-max-accel", "40"][..],
            "top acceleration",
        ),
        (&["--refine", "--refine-smoothing=-1"][..], "smoothing"),
        (&["--refine-max-speed", "2"][..], "need --refine"),
        (&["--refine-max-lateral-accel", "6"][..], "need --refine"),
        (
            &["--refine", "--refine-max-lateral-accel", "30"][..],
            "lateral acceleration",
        ),
    ] {
        let mut args = vec!["plan", "--start", START, "--goal", GOAL];
        args.extend(extra);
        let out = g2sd(&args);
        assert_eq!(out.status.code(), Some(2), "{extra:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{extra:?}: {err}");
    }
}

/// The map rules through the CLI on the shipped models, on a query whose route doubles back at
/// its start (the 70th episode of seed 2 on `paper`): with `--skip-backtracks` the plan skips
/// anchors, its certificate (end nodes, skipped anchors, free velocities, wall rule) passes
/// `certify`, and the same certificate with the skips dropped, or with one more stated, fails
/// at `anchors`.
#[test]
fn map_rule_plans_are_certified_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let cert = dir.path().join("map.json").to_str().unwrap().to_string();
    let out = g2sd(
        &[
            &[
                "plan",
                "--start",
                "1.0244986044406255,9.753015498312317",
                "--goal",
                "1.8643482498786268,3.9391399880076285",
                "--seed",
                "2000076",
                "--skip-backtracks",
                "1.6",
                "--json",
                "--certificate",
                &cert,
            ][..],
            &MAP_RULES[..],
        ]
        .concat(),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c = certified(&cert);
    let skipped = c["skipped_anchors"]
        .as_array()
        .expect("anchors were skipped");
    assert!(!skipped.is_empty());
    assert_eq!(c["route"]["prune"]["wall_clearance"], 0.1);
    for change in [serde_json::json!([]), serde_json::json!([1, 2, 3])] {
        let mut t = c.clone();
        t["skipped_anchors"] = change.clone();
        std::fs::write(&cert, serde_json::to_string(&t).unwrap()).unwrap();
        let rejected = g2sd(&["certify", &cert]);
        assert_eq!(rejected.status.code(), Some(1), "{change}");
        let verdict: serde_json::Value = serde_json::from_slice(&rejected.stdout).unwrap();
        assert_eq!(verdict["failed_claim"], "anchors", "{change}: {verdict}");
    }
}

/// `--extended` is exactly the measured rules spelled out: the same plan as the explicit flags,
/// certified through the CLI. Seed-0 episode 53 of the evaluation is the control: without the
/// refinement's wall clearance its plan grazes a corner and the ball hits it; with it, the
/// ball reaches the goal. Conflicting flags and other methods are refused.
#[test]
fn extended_flag_is_the_measured_rules() {
    let dir = tempfile::tempdir().unwrap();
    let cert = temp_path(&dir, "extended.json");
    let query = [
        "plan",
        "--start",
        "4.58068709701713,5.848966811719807",
        "--goal",
        "6.083772915338512,3.8310132234085215",
        "--seed",
        "53",
        "--json",
    ];
    let explicit = MAP_RULES;
    let run = |extra: &[&str]| -> serde_json::Value {
        let args: Vec<&str> = query.iter().chain(extra).copied().collect();
        let out = g2sd(&args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let extended = run(&["--extended", "--certificate", &cert]);
    assert_eq!(
        extended["result"]["outcome"], "success",
        "{}",
        extended["result"]
    );
    let spelled: Vec<&str> = explicit
        .iter()
        .copied()
        .chain(["--refine-wall-clearance", "0.2", "--check-free-path"])
        .collect();
    let same = run(&spelled);
    assert_eq!(
        same["result"]["trajectory"],
        extended["result"]["trajectory"]
    );
    // The control: the same rules without the wall clearance.
    let without = run(&explicit);
    assert_eq!(
        without["result"]["outcome"], "fail_wall",
        "{}",
        without["result"]
    );

    let c = certified(&cert);
    assert_eq!(c["refinement"]["wall_clearance"], 0.2);
    assert_eq!(c["route"]["prune"]["wall_clearance"], 0.1);
    assert_eq!(c["route"]["prune"]["max_prototype_gap"], 1.6);

    let clash = g2sd(&[&query[..], &["--extended", "--refine"]].concat());
    assert_eq!(clash.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&clash.stderr).contains("cannot be used with"),
        "{}",
        String::from_utf8_lossy(&clash.stderr)
    );
    let other = g2sd(&[&query[..], &["--extended", "--method", "diffuser"]].concat());
    assert!(!other.status.success());
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(err.contains("--extended applies to G2SD only"), "{err}");

    // Seed-7 episode 49 on paper-transposed starts in the pocket the disc cuts off
    // (`tests/feasibility.rs`): the free-path check answers "no safe route"; without it, the
    // graph's route squeezes past the disc and the plan enters it.
    let pocket = [
        "plan",
        "--scene",
        "paper-transposed",
        "--start",
        "0.7023945225871564,5.513047674614053",
        "--goal",
        "5.542181080464919,7.631810358875636",
        "--seed",
        "7000070",
        "--json",
    ];
    let checked = g2sd(&[&pocket[..], &["--extended"]].concat());
    assert_eq!(checked.status.code(), Some(3), "no route exits with 3");
    let v: serde_json::Value = serde_json::from_slice(&checked.stdout).unwrap();
    assert_eq!(v["no_route"]["reason"], "no_free_path", "{v}");
    let unchecked = g2sd(
        &[
            &pocket[..],
            &explicit[..],
            &["--refine-wall-clearance", "0.2"][..],
        ]
        .concat(),
    );
    assert!(unchecked.status.success());
    let v: serde_json::Value = serde_json::from_slice(&unchecked.stdout).unwrap();
    assert_eq!(
        v["result"]["outcome"], "fail_obst",
        "{}",
        v["result"]["outcome"]
    );
}

/// `eval` flags the infeasible episodes: the first 14 seed-0 episodes on `paper-transposed`
/// include episode 13, which starts in the pocket the disc cuts off (`tests/feasibility.rs`).
/// The extended G2SD answers it with "no safe route", and the markdown says so beside the
/// success on the other 13.
#[test]
fn eval_flags_infeasible_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let (json, md) = (temp_path(&dir, "eval.json"), temp_path(&dir, "eval.md"));
    let out = g2sd(&[
        "eval",
        "--methods",
        "g2sd",
        "--episodes",
        "14",
        "--seed",
        "0",
        "--scene",
        "paper-transposed",
        "--extended",
        "--json",
        &json,
        "--markdown",
        &md,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["feasibility"]["infeasible"], serde_json::json!([13]));
    let rows = v["results"][0]["rows"].as_array().unwrap();
    assert_eq!(rows[13]["outcome"], "no_route");
    assert_eq!(v["results"][0]["summary"]["method"], "g2sd-extended");
    assert!(
        v.get("conv_kernels").is_none(),
        "no G2SD_CONV override, none recorded"
    );
    let text = std::fs::read_to_string(&md).unwrap();
    assert!(text.contains("Infeasible episodes"), "{text}");
    assert!(text.contains("13: no_route"), "{text}");
    assert!(text.contains("success on the 13 feasible ones"), "{text}");
}

/// An unknown `G2SD_CONV` value stops the command before any sampling, naming the variable and
/// the valid values.
#[test]
fn unknown_convolution_kernels_are_named() {
    let diffusion = model("diffusion.safetensors");
    let out = g2sd_with(
        &[("G2SD_CONV", "fft")],
        &[
            "plan",
            "--method",
            "diffuser",
            "--start",
            "1,1",
            "--goal",
            "7,9",
            "--model",
            diffusion.to_str().unwrap(),
            "--json",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && out.stdout.is_empty());
    assert!(
        err.contains("G2SD_CONV=fft") && err.contains("winograd-all") && err.contains("im2col"),
        "{err}"
    );
}

/// An evaluation run under a `G2SD_CONV` override records it in its results file.
#[test]
fn convolution_kernel_override_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let json = temp_path(&dir, "eval.json");
    let out = g2sd_with(
        &[("G2SD_CONV", "im2col")],
        &[
            "eval",
            "--methods",
            "g2sd",
            "--episodes",
            "1",
            "--json",
            &json,
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["conv_kernels"], "im2col");
}
