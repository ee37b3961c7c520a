//! The evaluation protocol and the G2SD planner's mechanics, with small models trained in the
//! test (a tiny VQ-VAE, the smoke denoiser), so the structure of plans is checked independently of
//! the quality of the shipped checkpoints.

use g2sd::dataset::{Dataset, GeneratorConfig, generate};
use g2sd::diffusion::{DiffusionPreset, TrainingRun};
use g2sd::env::{Scene, State};
use g2sd::eval::{CLEARANCE, Episode, Outcome, make_episodes, rollout, summarize};
use g2sd::graph::{GraphConfig, LatentGraph, NoRoute, PruneConfig};
use g2sd::planners::{G2sdConfig, G2sdPlanner, PlanError, Planner, Query};
use g2sd::vq::{VqVaeConfig, dataset_states, train};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::plans;
use plans::{expert_plan, plan_of};

fn episode(start: [f64; 2], goal: [f64; 2]) -> Episode {
    Episode {
        index: 0,
        seed: 0,
        start,
        goal,
        grid_distance: 0,
    }
}

#[test]
fn episodes_are_seeded_clear_and_spread_over_distance() {
    let scene = Scene::load("paper").unwrap();
    let a = make_episodes(&scene, 40, 5);
    assert_eq!(a, make_episodes(&scene, 40, 5));
    assert_ne!(a, make_episodes(&scene, 40, 6));
    let layout = scene.layout();
    for e in &a {
        for p in [e.start, e.goal] {
            assert!(layout.wall_distance(p) >= 0.1 + CLEARANCE && scene.margin(p) >= CLEARANCE);
        }
    }
    let bands = [(1, 4), (5, 8), (9, 12), (13, 99)];
    for (lo, hi) in bands {
        assert_eq!(
            a.iter()
                .filter(|e| (lo..=hi).contains(&e.grid_distance))
                .count(),
            10
        );
    }
}

#[test]
fn outcomes_are_classified_by_the_first_failure() {
    let scene = Scene::load("paper").unwrap();
    // A feasible expert trajectory reaches the goal.
    let (start, goal) = ([1.0, 1.0], [3.0, 6.0]);
    let r = rollout(
        &scene,
        &episode(start, goal),
        &plan_of(expert_plan(start, goal)),
        800,
        true,
    );
    assert_eq!(r.outcome, Outcome::Success, "{r:?}");
    assert!(r.plan_spec.unwrap() > 0.0 && r.exec_spec.unwrap() > 0.0);
    // The executed expert states never overlap a wall and move at most vmax·dt per step.
    let g = r.geometry.unwrap();
    assert_eq!(g.wall_fraction, 0.0);
    assert!(g.max_step > 0.0 && g.max_step < 0.06, "{g:?}");
    let expert = r.clone();
    // Standing still: time runs out.
    let still = plan_of(vec![[1.0, 1.0, 0.0, 0.0]; 2]);
    let r = rollout(&scene, &episode([1.0, 1.0], [3.0, 6.0]), &still, 800, false);
    assert_eq!((r.outcome, r.steps), (Outcome::FailTime, 800));
    // A plan that heads straight into the wall below (1, 1).
    let wall: Vec<[f64; 4]> = (0..40)
        .map(|t| [1.0 - 0.05 * t as f64, 1.0, -5.0, 0.0])
        .collect();
    let r = rollout(
        &scene,
        &episode([1.0, 1.0], [3.0, 6.0]),
        &plan_of(wall),
        800,
        false,
    );
    assert_eq!(r.outcome, Outcome::FailWall);
    // The wall box of row 0 spans x ∈ [−0.7, 0.3], so the waypoints x = 1 − 0.05 t from
    // x ≈ 0.4 down to x ≈ −0.8 (t ≈ 12, …, 36, about 25 of 40; the two ends sit on the
    // threshold) lie within the ball radius of it. The 0.05 steps and the anchor gap of 39 · 0.05
    // are measured exactly.
    let g = r.geometry.unwrap();
    let layout = scene.layout();
    let near = (0..40)
        .filter(|&t| layout.wall_distance([1.0 - 0.05 * t as f64, 1.0]) < 0.1)
        .count();
    assert!((23..=26).contains(&near), "{near}");
    assert_eq!(g.wall_fraction, near as f64 / 40.0);
    assert!((g.max_step - 0.05).abs() < 1e-12 && (g.max_anchor_gap - 1.95).abs() < 1e-12);
    let wall_run = r.clone();
    // The expert route from (5, 2) to (7, 2) runs through the unsafe disc at (6.5, 1.5).
    let (start, goal) = ([5.0, 2.0], [7.0, 2.0]);
    let r = rollout(
        &scene,
        &episode(start, goal),
        &plan_of(expert_plan(start, goal)),
        800,
        false,
    );
    assert_eq!(r.outcome, Outcome::FailObst, "{r:?}");
    assert!(r.plan_spec.unwrap() < 0.0);
    let s = summarize("x", "paper", &[r.clone(), r]);
    assert_eq!((s.fail_obst, s.success), (1.0, 0.0));
    // Geometry summary: one wall-free plan (the expert's, a success) and one that is not.
    let s = summarize("x", "paper", &[expert, wall_run]);
    let g = s.geometry.unwrap();
    assert_eq!((g.wall_free, g.success_given_wall_free), (0.5, Some(1.0)));
}

struct Models {
    data: Dataset,
    graph: LatentGraph,
    vq: g2sd::vq::VqVae,
    model: g2sd::diffusion::DiffusionModel,
}

fn models() -> Models {
    let data = generate(
        &GeneratorConfig {
            steps: 30_000,
            seed: 8,
            ..GeneratorConfig::default()
        },
        |_| {},
    )
    .unwrap();
    let config = VqVaeConfig {
        hidden: 32,
        latent_dim: 4,
        codebook_size: 32,
        epochs: 4,
        states_per_epoch: 30_000,
        lr: 1e-3,
        ..VqVaeConfig::default()
    };
    let (vq, _) = train(&data, &config, |_, _, _| {}).unwrap();
    let codes = vq.encode(&dataset_states(&data)).unwrap();
    let mut graph = LatentGraph::build(
        &data,
        &codes,
        &vq.prototypes().unwrap(),
        GraphConfig::default(),
        &vq.content_hash().unwrap(),
    )
    .unwrap();
    graph
        .annotate(&data, &codes, &Scene::load("paper").unwrap())
        .unwrap();
    graph.content_hash = graph.compute_hash();
    let mut preset = DiffusionPreset::smoke();
    preset.steps = 30;
    let mut run = TrainingRun::new(&data, preset).unwrap();
    for _ in 0..30 {
        run.step().unwrap();
    }
    let model = run.model().unwrap();
    Models {
        data,
        graph,
        vq,
        model,
    }
}

/// The test models saved once, for tests that assemble several planners (a planner takes its
/// VQ-VAE and denoiser by value, and neither is `Clone`).
struct Saved {
    _dir: tempfile::TempDir,
    model: std::path::PathBuf,
    vq: std::path::PathBuf,
}

impl Saved {
    fn new(m: &Models) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let (model, vq) = (
            dir.path().join("model.safetensors"),
            dir.path().join("vq.safetensors"),
        );
        m.model.save(&model).unwrap();
        m.vq.save(&vq, &[]).unwrap();
        Self {
            _dir: dir,
            model,
            vq,
        }
    }

    fn model(&self) -> g2sd::diffusion::DiffusionModel {
        g2sd::diffusion::DiffusionModel::load(&self.model).unwrap()
    }

    fn vq(&self) -> g2sd::vq::VqVae {
        g2sd::vq::VqVae::load(&self.vq).unwrap().0
    }
}

#[test]
fn g2sd_plans_are_stitched_bridges_between_route_anchors() {
    let m = models();
    let scene = Scene::load("paper").unwrap();
    let config = G2sdConfig {
        segment_len: 8,
        prune: PruneConfig::default(),
        ..G2sdConfig::default()
    };
    let mut planner =
        G2sdPlanner::new(m.graph.clone(), m.vq, m.model, scene.clone(), config).unwrap();
    let q = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    let plan = planner.plan(&q, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    let route = plan.route.clone().unwrap();
    let m_segments = plan.anchors.len() - 1;
    assert_eq!(plan.segment_starts.len(), m_segments);
    assert_eq!(m_segments, (route.nodes.len() - 1).max(1));
    assert_eq!(
        plan.states.len(),
        m_segments * (8 - 1) + 1,
        "no duplicated endpoints"
    );
    assert_eq!(plan.states[0], q.start.to_array());
    assert_eq!(*plan.states.last().unwrap(), [7.0, 9.0, 0.0, 0.0]);
    for (k, &s) in plan.segment_starts.iter().enumerate().skip(1) {
        // Interior anchors are inpainted in normalised f32 and unnormalised: f32 rounding of
        // values ≤ 10 is ≤ 1e-5.
        for d in 0..4 {
            assert!(
                (plan.states[s - 1][d] - plan.anchors[k][d]).abs() < 1e-5,
                "anchor {k}"
            );
        }
    }
    for &n in &route.nodes[1..route.nodes.len() - 1] {
        let p = m.graph.nodes[n as usize].prototype;
        assert!(scene.margin([p[0], p[1]]) >= 0.0);
    }
    // Same seed, same plan; another seed, another plan.
    let again = planner.plan(&q, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    assert_eq!(again.states, plan.states);
    // Observing the iterates changes nothing, and the observer sees every step.
    struct Count(usize);
    impl g2sd::planners::StepObserver for Count {
        fn observe(
            &mut self,
            _t: usize,
            _x: &candle_core::Tensor,
        ) -> Result<(), g2sd::diffusion::DiffusionError> {
            self.0 += 1;
            Ok(())
        }
    }
    let mut count = Count(0);
    let (observed, seen) = planner
        .plan_observed(&q, &mut ChaCha8Rng::seed_from_u64(4), &mut count)
        .unwrap();
    assert!(seen);
    assert_eq!(observed.states, plan.states);
    assert_eq!(count.0, DiffusionPreset::smoke().n_diffusion_steps);
    let other = planner.plan(&q, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
    assert_ne!(other.states, plan.states);
    let _ = &m.data;
}

#[test]
fn a_low_noise_expert_changes_only_the_steps_it_serves() {
    let m = models();
    let saved = Saved::new(&m);
    let (load, vq) = (|| saved.model(), || saved.vq());
    let scene = Scene::load("paper").unwrap();
    let config = G2sdConfig {
        segment_len: 8,
        ..G2sdConfig::default()
    };
    let planner = || G2sdPlanner::new(m.graph.clone(), vq(), load(), scene.clone(), config);
    let q = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    let plan = |p: &mut G2sdPlanner| p.plan(&q, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    let plain = plan(&mut planner().unwrap());
    // The model as its own low-noise expert: the same network at every step, the same plan.
    let mut same = planner()
        .unwrap()
        .with_low_noise_expert(&load(), 4)
        .unwrap();
    assert_eq!(plan(&mut same).states, plain.states);
    // An ε-predicting expert (same data and normaliser) changes the plan but not its anchors.
    let mut eps_preset = DiffusionPreset::smoke();
    eps_preset.predict_epsilon = true;
    eps_preset.steps = 30;
    let mut run = TrainingRun::new(&m.data, eps_preset).unwrap();
    for _ in 0..30 {
        run.step().unwrap();
    }
    let eps = run.model().unwrap();
    let mut mixed = planner().unwrap().with_low_noise_expert(&eps, 4).unwrap();
    let other = plan(&mut mixed);
    assert_ne!(other.states, plain.states);
    assert_eq!(other.states.len(), plain.states.len());
    assert_eq!(other.states[0], plain.states[0]);
    assert_eq!(other.states.last(), plain.states.last());
    for &s in plain.segment_starts.iter().skip(1) {
        for d in 0..4 {
            assert!((other.states[s - 1][d] - plain.states[s - 1][d]).abs() < 1e-5);
        }
    }
    // A switch step outside the schedule is refused, naming it.
    match planner().unwrap().with_low_noise_expert(&eps, 16) {
        Err(PlanError::Mismatch(msg)) => assert!(msg.contains("switch step"), "{msg}"),
        other => panic!("accepted: {}", other.is_ok()),
    }
}

#[test]
fn g2sd_reports_no_route_and_refuses_mismatched_models() {
    let m = models();
    // A scene whose unsafe disc covers the whole maze: nothing survives pruning.
    let scene = Scene::from_toml(
        "name = 'all'\n[[unsafe]]\nkind = 'disc'\ncentre = [4.0, 5.0]\nradius = 20.0",
    )
    .unwrap();
    let mut graph = m.graph.clone();
    let codes = m.vq.encode(&dataset_states(&m.data)).unwrap();
    graph.annotate(&m.data, &codes, &scene).unwrap();
    let mut planner = G2sdPlanner::new(graph, m.vq, m.model, scene, G2sdConfig::default()).unwrap();
    let q = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    match planner.plan(&q, &mut ChaCha8Rng::seed_from_u64(0)) {
        Err(PlanError::NoRoute(NoRoute::StartUnmapped)) => {}
        other => panic!("{:?}", other.map(|p| p.states.len())),
    }
    let m = models();
    let mut wrong = m.graph.clone();
    wrong.encoder_hash = "another encoder".into();
    let err = G2sdPlanner::new(
        wrong,
        m.vq,
        m.model,
        Scene::load("paper").unwrap(),
        G2sdConfig::default(),
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("rebuild the graph"), "{err}");
}

/// The graph of [`models`], built again with `k` supporting pairs per edge.
fn graph_with_supports(m: &Models, k: usize) -> LatentGraph {
    let codes = m.vq.encode(&dataset_states(&m.data)).unwrap();
    let config = GraphConfig {
        supports_per_edge: k,
        ..GraphConfig::default()
    };
    let mut graph = LatentGraph::build(
        &m.data,
        &codes,
        &m.vq.prototypes().unwrap(),
        config,
        &m.vq.content_hash().unwrap(),
    )
    .unwrap();
    graph
        .annotate(&m.data, &codes, &Scene::load("paper").unwrap())
        .unwrap();
    graph.content_hash = graph.compute_hash();
    graph
}

#[test]
fn edge_support_grounding_anchors_on_observed_transitions() {
    use g2sd::certify::{PlanCertificate, RouteCertificate, check_plan};
    use g2sd::planners::Grounding;
    let m = models();
    let graph = graph_with_supports(&m, 8);
    // Same nodes and edges as the graph without supports; only the stored pairs are new.
    assert_eq!(graph.nodes, m.graph.nodes);
    assert_eq!(graph.edges.len(), m.graph.edges.len());
    assert!(m.graph.edges.iter().all(|e| e.support.is_empty()));
    let scene = Scene::load("paper").unwrap();
    let config = G2sdConfig {
        segment_len: 8,
        grounding: Grounding::EdgeSupport,
        ..G2sdConfig::default()
    };
    let mut planner =
        G2sdPlanner::new(graph.clone(), m.vq, m.model, scene.clone(), config).unwrap();
    let q = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    let plan = planner.plan(&q, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    let route = plan.route.clone().unwrap();
    assert!(
        route.nodes.len() >= 3,
        "the query needs interior anchors to test"
    );
    assert_eq!(plan.anchors.len(), route.nodes.len());
    assert_eq!(plan.anchors[0], q.start.to_array());
    assert_eq!(*plan.anchors.last().unwrap(), [7.0, 9.0, 0.0, 0.0]);
    // Every interior anchor is the first state of a stored pair of its outgoing route edge,
    // i.e. a dataset state from which the data moves into the next node in N steps.
    let mut on_support = 0;
    for k in 1..route.nodes.len() - 1 {
        let (from, to) = (route.nodes[k], route.nodes[k + 1]);
        let edge = graph
            .edges
            .iter()
            .find(|e| e.from == from && e.to == to)
            .unwrap();
        let a = plan.anchors[k];
        if edge
            .support
            .iter()
            .any(|p| (0..4).all(|i| f64::from(p[i]) == a[i]))
        {
            on_support += 1;
        } else {
            assert_eq!(a, graph.nodes[from as usize].prototype, "anchor {k}");
        }
    }
    assert!(on_support > 0);
    // The certificate checker accepts the plan, and rejects an anchor moved off its pair.
    let safe = g2sd::graph::SafeGraph::new(&graph, &scene, PruneConfig::default()).unwrap();
    let rc = RouteCertificate::issue(&safe, &route, q.start.pos, q.goal);
    let cert = PlanCertificate::issue("g2sd", &scene, &q.start, q.goal, &plan, Some(rc));
    // The smoke denoiser's bridges may cut walls; what is checked here is that the route,
    // anchor and endpoint claims, which come first, hold.
    let verdict = check_plan(&cert, Some(&graph), &scene);
    assert!(
        verdict.valid || matches!(verdict.failed_claim.as_deref(), Some("walls" | "safety")),
        "{verdict:?}"
    );
    let mut moved = cert.clone();
    moved.anchors[1][0] += 1e-3;
    let verdict = check_plan(&moved, Some(&graph), &scene);
    assert!(!verdict.valid);
    assert_eq!(
        verdict.failed_claim.as_deref(),
        Some("anchors"),
        "{verdict:?}"
    );
    // A graph without supports is refused with the fix named.
    let m2 = models();
    let mut bare = G2sdPlanner::new(m2.graph, m2.vq, m2.model, scene.clone(), config).unwrap();
    let err = bare
        .plan(&q, &mut ChaCha8Rng::seed_from_u64(4))
        .unwrap_err();
    assert!(err.to_string().contains("--supports-per-edge"), "{err}");
}

#[test]
fn candidate_selection_keeps_each_segments_best_sample() {
    use candle_core::IndexOp;
    use g2sd::planners::g2sd::segment_score;
    let m = models();
    let scene = Scene::load("paper").unwrap();
    let r = 3;
    let config = G2sdConfig {
        segment_len: 8,
        candidates: r,
        ..G2sdConfig::default()
    };
    let norm = m.model.normalizer;
    let mut planner =
        G2sdPlanner::new(m.graph.clone(), m.vq, m.model, scene.clone(), config).unwrap();
    let q = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    // The observer keeps the last proposal: every candidate of every segment before its ends
    // are inpainted.
    struct Last(Option<candle_core::Tensor>);
    impl g2sd::planners::StepObserver for Last {
        fn observe(
            &mut self,
            _t: usize,
            x: &candle_core::Tensor,
        ) -> Result<(), g2sd::diffusion::DiffusionError> {
            self.0 = Some(x.clone());
            Ok(())
        }
    }
    let mut chose_other_than_first = false;
    for seed in 4..8 {
        let mut last = Last(None);
        let (plan, _) = planner
            .plan_observed(&q, &mut ChaCha8Rng::seed_from_u64(seed), &mut last)
            .unwrap();
        let plan_again = planner
            .plan(&q, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
        assert_eq!(plan.states, plan_again.states, "observing changes nothing");
        let x = last.0.unwrap();
        let m_segments = plan.anchors.len() - 1;
        assert_eq!(x.dims()[0], m_segments * r);
        let obs: Vec<Vec<Vec<f32>>> = x.i((.., .., 2..)).unwrap().to_vec3().unwrap();
        // The ends as the sampler pins them: normalised, rounded to f32, unnormalised.
        let pinned =
            |a: [f64; 4]| norm.unnormalize_obs(norm.normalize_obs(a).map(|v| f64::from(v as f32)));
        for k in 0..m_segments {
            let mut scores = Vec::new();
            let mut matches = Vec::new();
            for j in 0..r {
                let mut states: Vec<[f64; 4]> = obs[k * r + j]
                    .iter()
                    .map(|row| {
                        norm.unnormalize_obs([row[0], row[1], row[2], row[3]].map(f64::from))
                    })
                    .collect();
                states[0] = pinned(plan.anchors[k]);
                *states.last_mut().unwrap() = pinned(plan.anchors[k + 1]);
                scores.push(segment_score(&states, &scene, 0.0));
                // The plan's interior states of segment k, against this candidate's.
                let s0 = plan.segment_starts[k] + usize::from(k == 0);
                let own = &plan.states[s0..s0 + 6];
                matches.push(own == &states[1..7]);
            }
            let chosen = matches
                .iter()
                .position(|&b| b)
                .expect("the plan's segment is a candidate");
            assert_eq!(matches.iter().filter(|&&b| b).count(), 1);
            for (j, s) in scores.iter().enumerate() {
                let c = scores[chosen];
                assert!(
                    c.0 < s.0 || (c.0 == s.0 && c.1 <= s.1),
                    "segment {k}: {c:?} vs candidate {j} {s:?}"
                );
            }
            chose_other_than_first |= chosen != 0;
        }
    }
    // A control: with these samples the selection is not the trivial first-candidate choice.
    assert!(
        chose_other_than_first,
        "no segment kept another candidate than the first"
    );
}

/// The choice of end nodes to ground, on hand-made geometry along a line: a long first or last
/// bridge is split at its end node's state when that shortens it, never when the split state
/// lies off to the side, never when the bridge is short, and a one-node route grounds its node
/// once.
#[test]
fn end_nodes_are_grounded_only_where_they_shorten_a_long_bridge() {
    use g2sd::planners::{EndpointAnchors, choose_endpoint_anchors};
    let at = |x: f64, y: f64| [x, y, 0.0, 0.0];
    // Node k's grounded state is (k, 0), except node 9, far to the side.
    let ground = |c: u32| {
        if c == 9 {
            at(5.0, 5.0)
        } else {
            at(f64::from(c), 0.0)
        }
    };
    let both = EndpointAnchors {
        start: true,
        goal: true,
    };
    let open = |_: [f64; 2], _: [f64; 2]| true;
    // Route 1 → 2 → 3 from (0, 0) to (4, 0): first and last bridges of length 2.
    let route = [1, 2, 3];
    let e = choose_endpoint_anchors(&route, at(0.0, 0.0), at(4.0, 0.0), 1.6, open, ground);
    assert_eq!(e, both);
    assert_eq!(e.grounded_nodes(&route), vec![1, 2, 3]);
    // The same bridges are short enough for a gap of 2.5: the paper's anchors.
    let e = choose_endpoint_anchors(&route, at(0.0, 0.0), at(4.0, 0.0), 2.5, open, ground);
    assert!(e.is_none());
    assert_eq!(e.grounded_nodes(&route), vec![2]);
    // A start node grounded far off the line would lengthen the longest bridge: not used.
    let e = choose_endpoint_anchors(&[9, 2, 3], at(0.0, 0.0), at(4.0, 0.0), 1.6, open, ground);
    assert_eq!(
        e,
        EndpointAnchors {
            start: false,
            goal: true
        }
    );
    // Two nodes, no interior: the start bridge reaches the goal; both ends split.
    let e = choose_endpoint_anchors(&[1, 2], at(0.0, 0.0), at(3.0, 0.0), 1.6, open, ground);
    assert_eq!(e, both);
    assert_eq!(e.grounded_nodes(&[1, 2]), vec![1, 2]);
    // One node: grounded once, as the start's.
    let e = choose_endpoint_anchors(&[1], at(0.0, 0.0), at(2.0, 0.0), 1.6, open, ground);
    assert_eq!(
        e,
        EndpointAnchors {
            start: true,
            goal: false
        }
    );
    assert_eq!(e.grounded_nodes(&[1]), vec![1]);
    assert!(choose_endpoint_anchors(&[], at(0.0, 0.0), at(9.0, 0.0), 1.0, open, ground).is_none());
    // A short bridge whose line is blocked (a wall across x = 0.5 below y = 1) is split at both
    // end nodes, whose states lie past the wall's end, though that makes it longer in all.
    let wall = |a: [f64; 2], b: [f64; 2]| !((a[0] < 0.5) != (b[0] < 0.5) && a[1].min(b[1]) < 1.0);
    let around = |c: u32| if c == 1 { at(0.0, 1.5) } else { at(1.0, 1.5) };
    let e = choose_endpoint_anchors(&[1, 2], at(0.0, 0.0), at(1.0, 0.0), 1.6, wall, around);
    assert_eq!(e, both);
    // One of them alone leaves a blocked bridge and is longer: a one-node route stays as it is.
    let e = choose_endpoint_anchors(&[1], at(0.0, 0.0), at(1.0, 0.0), 1.6, wall, around);
    assert!(e.is_none(), "{e:?}");
}

/// With `endpoint_gap`, G2SD grounds the route's end nodes as anchors when its end bridges are
/// long; the route is the paper's, the plan certificate passes, and the checker rejects the
/// stated end-node grounding when it is dropped, added falsely, or its anchor is moved. A gap no
/// bridge reaches gives the paper's plan bit for bit (the control), and bad settings are refused.
#[test]
fn endpoint_anchors_split_the_end_bridges_and_are_certified() {
    use g2sd::certify::{PlanCertificate, RouteCertificate, check_plan};
    use g2sd::planners::{EndpointAnchors, Grounding};
    let m = models();
    let saved = Saved::new(&m);
    let (load, vq) = (|| saved.model(), || saved.vq());
    let scene = Scene::load("paper").unwrap();
    let q = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    let make = |gap: Option<f64>| {
        let config = G2sdConfig {
            segment_len: 8,
            endpoint_gap: gap,
            ..G2sdConfig::default()
        };
        G2sdPlanner::new(m.graph.clone(), vq(), load(), scene.clone(), config)
    };
    let plan_with = |gap: Option<f64>| {
        make(gap)
            .unwrap()
            .plan(&q, &mut ChaCha8Rng::seed_from_u64(4))
            .unwrap()
    };
    let paper = plan_with(None);
    assert!(paper.endpoint_anchors.is_none());
    // Everything but the wall-clock timings.
    let mut far = plan_with(Some(1e9));
    far.timings = paper.timings;
    assert_eq!(far, paper, "a gap no bridge reaches");

    // A tiny gap: every end bridge that an end node shortens is split.
    let plan = plan_with(Some(1e-6));
    let route = plan.route.clone().unwrap();
    assert_eq!(
        route,
        paper.route.clone().unwrap(),
        "the route is unchanged"
    );
    let ends = plan.endpoint_anchors;
    assert!(ends.start || ends.goal, "the query needs a split to test");
    let proto = |c: u32| m.graph.nodes[c as usize].prototype;
    let expected = choose_endpoint_anchors_of(&route.nodes, &q, 1e-6, proto);
    assert!(expected.start || expected.goal);
    assert_eq!(ends, expected);
    let n = route.nodes.len();
    assert_eq!(
        plan.anchors.len(),
        n.max(2) + usize::from(ends.start) + usize::from(ends.goal)
    );
    assert_eq!(plan.anchors[0], q.start.to_array());
    if ends.start {
        assert_eq!(plan.anchors[1], proto(route.nodes[0]));
    }
    if ends.goal {
        assert_eq!(
            plan.anchors[plan.anchors.len() - 2],
            proto(route.nodes[n - 1])
        );
    }
    assert_eq!(plan.segment_starts.len(), plan.anchors.len() - 1);
    assert_eq!(plan.states.len(), (plan.anchors.len() - 1) * 7 + 1);

    // The certificate.
    let safe = g2sd::graph::SafeGraph::new(&m.graph, &scene, PruneConfig::default()).unwrap();
    let rc = RouteCertificate::issue(&safe, &route, q.start.pos, q.goal);
    let cert = PlanCertificate::issue("g2sd", &scene, &q.start, q.goal, &plan, Some(rc.clone()));
    let verdict = check_plan(&cert, Some(&m.graph), &scene);
    // The smoke denoiser's bridges may cut walls; the route, anchor and endpoint claims come
    // first and must hold.
    assert!(
        verdict.valid || matches!(verdict.failed_claim.as_deref(), Some("walls" | "safety")),
        "{verdict:?}"
    );
    let rejected = |c: &PlanCertificate| {
        let v = check_plan(c, Some(&m.graph), &scene);
        assert!(!v.valid);
        assert_eq!(v.failed_claim.as_deref(), Some("anchors"), "{v:?}");
    };
    let mut dropped = cert.clone();
    dropped.endpoint_anchors = EndpointAnchors::default();
    rejected(&dropped);
    let mut moved = cert.clone();
    moved.anchors[1][1] += 1e-3;
    rejected(&moved);
    let mut claimed =
        PlanCertificate::issue("g2sd", &scene, &q.start, q.goal, &paper, Some(rc.clone()));
    claimed.endpoint_anchors = EndpointAnchors {
        start: true,
        goal: false,
    };
    rejected(&claimed);
    let mut unrouted = claimed.clone();
    unrouted.route = None;
    let v = check_plan(&unrouted, Some(&m.graph), &scene);
    assert!(!v.valid);

    // Bad settings.
    for gap in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let err = make(Some(gap)).err().expect("refused");
        assert!(err.to_string().contains("positive distance"), "{err}");
    }
    let config = G2sdConfig {
        segment_len: 8,
        endpoint_gap: Some(1.6),
        grounding: Grounding::EdgeSupport,
        ..G2sdConfig::default()
    };
    let err = G2sdPlanner::new(m.graph.clone(), vq(), load(), scene, config)
        .err()
        .expect("refused");
    assert!(err.to_string().contains("edge-support"), "{err}");
}

fn choose_endpoint_anchors_of(
    route: &[u32],
    q: &Query,
    gap: f64,
    ground: impl Fn(u32) -> [f64; 4],
) -> g2sd::planners::EndpointAnchors {
    g2sd::planners::choose_endpoint_anchors(
        route,
        q.start.to_array(),
        [q.goal[0], q.goal[1], 0.0, 0.0],
        gap,
        |_, _| true,
        ground,
    )
}

/// With free anchor velocities, each interior joint meets its anchor in position but keeps the
/// bridges' own velocity; the start and the goal stay pinned whole. The certificate passes, and
/// the same plan claimed with pinned velocities is rejected at the joints (the control). The
/// `opposed` rule frees exactly the anchors whose velocity points against the route.
#[test]
fn free_anchor_velocities_pin_interior_positions_only() {
    use g2sd::certify::{ENDPOINT_TOL, PlanCertificate, RouteCertificate, check_plan};
    use g2sd::planners::AnchorVelocities;
    let m = models();
    let scene = Scene::load("paper").unwrap();
    let config = G2sdConfig {
        segment_len: 8,
        anchor_velocities: AnchorVelocities::Free,
        ..G2sdConfig::default()
    };
    let mut planner =
        G2sdPlanner::new(m.graph.clone(), m.vq, m.model, scene.clone(), config).unwrap();
    let q = Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    let plan = planner.plan(&q, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    let m_seg = plan.anchors.len() - 1;
    assert!(m_seg >= 2, "the query needs interior anchors");
    assert_eq!(plan.free_velocity_anchors, (1..m_seg).collect::<Vec<_>>());
    assert_eq!(plan.states[0], q.start.to_array());
    assert_eq!(*plan.states.last().unwrap(), [7.0, 9.0, 0.0, 0.0]);
    let mut freed = 0;
    for (k, &s) in plan.segment_starts.iter().enumerate().skip(1) {
        let (joint, anchor) = (plan.states[s - 1], plan.anchors[k]);
        // Positions are inpainted in normalised f32: within 1e-5, as with whole pins.
        assert!((joint[0] - anchor[0]).abs() < 1e-5 && (joint[1] - anchor[1]).abs() < 1e-5);
        let off = (joint[2] - anchor[2])
            .abs()
            .max((joint[3] - anchor[3]).abs());
        freed += usize::from(off > 100.0 * ENDPOINT_TOL);
    }
    assert!(freed > 0, "no joint velocity left its anchor's");
    let route = plan.route.clone().unwrap();
    let safe = g2sd::graph::SafeGraph::new(&m.graph, &scene, PruneConfig::default()).unwrap();
    let rc = RouteCertificate::issue(&safe, &route, q.start.pos, q.goal);
    let cert = PlanCertificate::issue("g2sd", &scene, &q.start, q.goal, &plan, Some(rc));
    let verdict = check_plan(&cert, Some(&m.graph), &scene);
    assert!(
        verdict.valid || matches!(verdict.failed_claim.as_deref(), Some("walls" | "safety")),
        "{verdict:?}"
    );
    let endpoints_fail = |c: &PlanCertificate| {
        let verdict = check_plan(c, Some(&m.graph), &scene);
        assert_eq!(
            verdict.failed_claim.as_deref(),
            Some("endpoints"),
            "{verdict:?}"
        );
    };
    let mut pinned = cert.clone();
    pinned.free_velocity_anchors.clear();
    endpoints_fail(&pinned);
    // The start and the goal cannot be stated free.
    for bad in [vec![0], vec![m_seg], vec![2, 1]] {
        let mut c = cert.clone();
        c.free_velocity_anchors = bad;
        endpoints_fail(&c);
    }
    // A moved joint position is still caught with free velocities.
    let mut moved = cert.clone();
    let j = plan.segment_starts[1] - 1;
    moved.states[j][0] += 1e-3;
    moved.margins[j] = scene.margin([moved.states[j][0], moved.states[j][1]]);
    assert!(!check_plan(&moved, Some(&m.graph), &scene).valid);

    // The opposed rule on hand-made anchors: a velocity against the route is freed, one along
    // it or across it is not, and the start and the goal never are.
    let anchors = [
        [0.0, 0.0, -9.0, 0.0],
        [1.0, 0.0, -1.0, 0.0],
        [2.0, 0.0, 1.0, 0.0],
        [3.0, 0.0, 0.0, 5.0],
        [4.0, 0.0, -9.0, 0.0],
    ];
    assert_eq!(AnchorVelocities::Opposed.free_anchors(&anchors), vec![1]);
    assert_eq!(AnchorVelocities::Free.free_anchors(&anchors), vec![1, 2, 3]);
    assert!(AnchorVelocities::Pinned.free_anchors(&anchors).is_empty());
    assert!(
        AnchorVelocities::Free
            .free_anchors(&anchors[..2])
            .is_empty()
    );
}

/// Backtrack skipping on hand-made anchors: an anchor behind the start is skipped when the start
/// sees the next one within the reach; not when the reach is too short or the line is blocked;
/// never the start or the goal; and an anchor on the way is kept.
#[test]
fn backtracking_anchors_are_skipped_only_where_the_route_doubles_back() {
    use g2sd::planners::backtrack_skips;
    let at = |x: f64, y: f64| [x, y, 0.0, 0.0];
    let anchors = [
        at(0.0, 0.0),
        at(-1.0, 0.0),
        at(1.0, 0.0),
        at(2.0, 0.0),
        at(3.0, 0.0),
    ];
    let open = |_: [f64; 2], _: [f64; 2]| true;
    assert_eq!(backtrack_skips(&anchors, 1.6, open), vec![1]);
    assert!(backtrack_skips(&anchors, 0.5, open).is_empty());
    assert!(backtrack_skips(&anchors, 1.6, |_, _| false).is_empty());
    // Two reversals in a row are judged against the last kept anchor: after skipping (−1, 0),
    // (0.5, 0) lies ahead of the start and is kept.
    let zigzag = [at(0.0, 0.0), at(-1.0, 0.0), at(0.5, 0.0), at(1.5, 0.0)];
    assert_eq!(backtrack_skips(&zigzag, 1.6, open), vec![1]);
    assert!(backtrack_skips(&anchors[..2], 9.0, open).is_empty());
    assert_eq!(
        backtrack_skips(&[at(0.0, 0.0), at(-1.0, 0.0), at(0.0, 0.0)], 9.0, open),
        vec![1]
    );
}
