//! The latent graph, safety pruning, routing and route certificates, on a graph built from a
//! generated dataset with a known discretisation (code = maze cell), so the tests do not depend
//! on a trained VQ-VAE. Independent oracles: petgraph's Bellman–Ford for Dijkstra and its A* for
//! the routes on a pruned graph, brute-force enumeration for Yen, and the checker for the planner's certificates (with single-field mutations it must
//! reject).

use crate::common;

use std::sync::OnceLock;

use g2sd::certify::{RouteCertificate, check_route};
use g2sd::dataset::{Dataset, GeneratorConfig, generate};
use g2sd::env::{Layout, LayoutName, Scene};
use g2sd::graph::route::{dijkstra, yen_k_shortest};
use g2sd::graph::{
    GraphConfig, LatentGraph, NoRoute, PruneConfig, PrunePolicy, RouteQuery, SafeGraph,
};
use proptest::prelude::*;

struct Fixture {
    data: Dataset,
    codes: Vec<u32>,
    graph: LatentGraph,
}

fn cell_code(layout: &Layout, p: [f64; 2]) -> u32 {
    let (r, c) = layout.cell_at(p).expect("dataset states lie in the maze");
    (r * layout.cols() + c) as u32
}

/// One prototype per maze cell: its centre, at rest.
fn prototypes() -> Vec<[f64; 4]> {
    let layout = Layout::named(LayoutName::Large);
    (0..layout.rows() * layout.cols())
        .map(|k| {
            let (r, c) = (k / layout.cols(), k % layout.cols());
            [r as f64 - 0.2, c as f64 - 0.2, 0.0, 0.0]
        })
        .collect()
}

/// A 60k-row dataset discretised by maze cell, annotated for the shipped scenes.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let layout = Layout::named(LayoutName::Large);
        let config = GeneratorConfig {
            steps: 60_000,
            seed: 99,
            ..GeneratorConfig::default()
        };
        let data = generate(&config, |_| {}).unwrap();
        let codes: Vec<u32> = (0..data.len())
            .map(|i| {
                let o = data.observation(i);
                cell_code(&layout, [o[0] as f64, o[1] as f64])
            })
            .collect();
        let mut graph = LatentGraph::build(
            &data,
            &codes,
            &prototypes(),
            GraphConfig::default(),
            "cells",
        )
        .unwrap();
        for name in ["paper", "paper-transposed", "free"] {
            graph
                .annotate(&data, &codes, &Scene::load(name).unwrap())
                .unwrap();
        }
        graph.content_hash = graph.compute_hash();
        Fixture { data, codes, graph }
    })
}

fn query(graph: &LatentGraph, start: [f64; 2], goal: [f64; 2]) -> RouteQuery {
    let layout = Layout::named(LayoutName::Large);
    let _ = graph;
    RouteQuery {
        start,
        start_code: cell_code(&layout, start),
        goal,
        goal_code: cell_code(&layout, goal),
    }
}

#[test]
fn graph_statistics_are_consistent() {
    let f = fixture();
    let g = &f.graph;
    assert_eq!(g.num_codes, 108);
    assert_eq!(
        g.valid_nodes(),
        46,
        "every free cell is visited, no wall cell"
    );
    let members: u64 = g.nodes.iter().map(|n| n.count).sum();
    assert_eq!(members as usize, f.data.len());
    for n in g.nodes.iter().filter(|n| n.count > 0) {
        let out: Vec<_> = g.edges.iter().filter(|e| e.from == n.code).collect();
        let total: f64 = out.iter().map(|e| e.prob).sum();
        // Probabilities of one node's out-edges sum to 1 up to rounding of ≤ 50 terms.
        assert!((total - 1.0).abs() < 1e-12, "node {}: {total}", n.code);
    }
    // A horizon-32 pair moves the ball at most 32 × 0.0523 = 1.67 in each axis: no edge joins
    // cells more than 2 apart in a coordinate.
    for e in &g.edges {
        let (a, b) = (
            &g.nodes[e.from as usize].prototype,
            &g.nodes[e.to as usize].prototype,
        );
        // 1e-9: prototypes are cell centres r − 0.2, whose differences round off by an ulp.
        assert!(
            (a[0] - b[0]).abs() <= 2.0 + 1e-9 && (a[1] - b[1]).abs() <= 2.0 + 1e-9,
            "{e:?}"
        );
    }
    assert!(g.frac_rows_covered > 0.8 && g.frac_rows_covered < 1.0);
}

#[test]
fn stored_supports_are_real_pairs_of_their_edges() {
    let f = fixture();
    let k = 5;
    let config = GraphConfig {
        supports_per_edge: k,
        ..GraphConfig::default()
    };
    let g = LatentGraph::build(&f.data, &f.codes, &prototypes(), config, "cells").unwrap();
    // The default graph stores none and writes neither field, so graphs from before supports
    // keep their content hash.
    let json = serde_json::to_string(&f.graph).unwrap();
    assert!(
        !json.contains("\"support\"") && !json.contains("supports_per_edge"),
        "default graphs write no support fields"
    );
    assert_eq!(g.nodes, f.graph.nodes);
    // Every dataset pair (s_h, s_{h+N}) of a stretch, by edge: the oracle.
    let n = config.horizon;
    let mut pairs: std::collections::HashMap<(u32, u32), Vec<[f32; 8]>> = Default::default();
    for stretch in f.data.segments() {
        for h in stretch.start..stretch.end.saturating_sub(n) {
            let (a, b) = (f.data.observation(h), f.data.observation(h + n));
            let mut p = [0f32; 8];
            p[..4].copy_from_slice(&a);
            p[4..].copy_from_slice(&b);
            pairs
                .entry((f.codes[h], f.codes[h + n]))
                .or_default()
                .push(p);
        }
    }
    for (e, plain) in g.edges.iter().zip(&f.graph.edges) {
        assert_eq!((e.from, e.to, e.count), (plain.from, plain.to, plain.count));
        let all = &pairs[&(e.from, e.to)];
        assert_eq!(all.len() as u64, e.count);
        assert_eq!(e.support.len(), k.min(all.len()), "{e:?}");
        // The stored pairs are the occurrences numbered ⌊(i + ½)·count / K⌋, in dataset order.
        for (i, p) in e.support.iter().enumerate() {
            let idx = if all.len() <= k {
                i
            } else {
                (2 * i + 1) * all.len() / (2 * k)
            };
            assert_eq!(*p, all[idx], "edge {} → {}, support {i}", e.from, e.to);
            let layout = Layout::named(LayoutName::Large);
            assert_eq!(
                cell_code(&layout, [f64::from(p[0]), f64::from(p[1])]),
                e.from
            );
            assert_eq!(cell_code(&layout, [f64::from(p[4]), f64::from(p[5])]), e.to);
        }
    }
}

#[test]
fn graph_files_round_trip_and_tampering_is_detected() {
    let mut g = fixture().graph.clone();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.json");
    g.save(&path).unwrap();
    assert_eq!(LatentGraph::load(&path).unwrap(), g);
    let text = std::fs::read_to_string(&path).unwrap();
    let tampered = text.replacen("\"count\": ", "\"count\": 1", 1);
    std::fs::write(&path, tampered).unwrap();
    let err = LatentGraph::load(&path).unwrap_err().to_string();
    assert!(err.contains("content hash"), "{err}");
    std::fs::write(&path, &text[..text.len() / 2]).unwrap();
    let err = LatentGraph::load(&path).unwrap_err().to_string();
    assert!(err.contains("not a readable g2sd graph"), "{err}");
}

#[test]
fn pruning_removes_the_disc_and_edge_pruning_the_jumps() {
    let g = &fixture().graph;
    let scene = Scene::load("paper").unwrap();
    let proto = SafeGraph::new(
        g,
        &scene,
        PruneConfig {
            prune_edges: false,
            ..PruneConfig::default()
        },
    )
    .unwrap();
    // Worked by hand: the cell centres (r − 0.2, c − 0.2) within 1.1 (radius + ball) of the disc
    // centre (6.5, 1.5) are those of (6, 2) at 0.76, (7, 1) at 0.76 and (7, 2) at 0.42; the next
    // nearest, (5, 2) and (5, 1), are 1.73 and 1.84 away.
    let pruned: Vec<usize> = (0..108)
        .filter(|&i| g.nodes[i].count > 0 && !proto.node_safe[i])
        .collect();
    assert_eq!(pruned, vec![6 * 12 + 2, 7 * 12 + 1, 7 * 12 + 2]);
    let members = SafeGraph::new(
        g,
        &scene,
        PruneConfig {
            policy: PrunePolicy::Members,
            prune_edges: false,
            threshold: 0.0,
            max_prototype_gap: None,
            wall_clearance: None,
        },
    )
    .unwrap();
    // No member state of another cell reaches within 1.1 of the disc centre (walls keep the ball
    // at least 1.2 away), so here the member rule agrees with the prototype rule.
    assert_eq!(members.node_safe, proto.node_safe);
    let edges = SafeGraph::new(g, &scene, PruneConfig::default()).unwrap();
    // Edge pruning only removes edges (its power is shown on the hand-made scene below).
    assert!(edges.kept_edges() <= proto.kept_edges());
    assert!(
        edges
            .edge_kept
            .iter()
            .zip(&proto.edge_kept)
            .all(|(e, p)| !e || *p)
    );
    let free = SafeGraph::new(g, &Scene::load("free").unwrap(), PruneConfig::default()).unwrap();
    assert_eq!(free.safe_nodes(), 46);
    assert_eq!(free.kept_edges(), g.edges.len());
    let err = SafeGraph::new(
        g,
        &Scene::load("safediffuser").unwrap(),
        PruneConfig::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("graph annotate"), "{err}");
}

#[test]
fn member_rule_catches_a_disc_between_prototypes() {
    // A hand-made scene: a small disc on the border between cells (3, 6) and (4, 6). Both
    // prototypes, (2.8, 5.8) and (3.8, 5.8), are 0.5 from its centre, outside radius + ball = 0.4,
    // but the corridor's member states pass through it.
    let f = fixture();
    let scene = Scene::from_toml(
        "name = 'border'\n[[unsafe]]\nkind = 'disc'\ncentre = [3.3, 5.8]\nradius = 0.3",
    )
    .unwrap();
    let mut g = f.graph.clone();
    g.annotate(&f.data, &f.codes, &scene).unwrap();
    let no_edges = |policy| PruneConfig {
        policy,
        prune_edges: false,
        threshold: 0.0,
        max_prototype_gap: None,
        wall_clearance: None,
    };
    let proto = SafeGraph::new(&g, &scene, no_edges(PrunePolicy::Prototype)).unwrap();
    let members = SafeGraph::new(&g, &scene, no_edges(PrunePolicy::Members)).unwrap();
    let (a, b) = (3 * 12 + 6, 4 * 12 + 6);
    assert!(proto.node_safe[a] && proto.node_safe[b]);
    assert!(!members.node_safe[a] && !members.node_safe[b]);
    // Edge pruning alone (prototype rule) already removes the edges whose windows cross it.
    let edges = SafeGraph::new(&g, &scene, PruneConfig::default()).unwrap();
    let crossing = g
        .edges
        .iter()
        .position(|e| (e.from, e.to) == (a as u32, b as u32))
        .unwrap();
    assert!(proto.edge_kept[crossing] && !edges.edge_kept[crossing]);
}

#[test]
fn the_reach_rule_drops_long_edges_and_the_checker_enforces_it() {
    let f = fixture();
    let scene = Scene::load("paper").unwrap();
    // Cell-centre prototypes lie 1, √2, 2, √5, … apart; 1.5 keeps the first two.
    let gap = 1.5;
    let plain = SafeGraph::new(&f.graph, &scene, PruneConfig::default()).unwrap();
    let config = PruneConfig {
        max_prototype_gap: Some(gap),
        ..PruneConfig::default()
    };
    let reach = SafeGraph::new(&f.graph, &scene, config).unwrap();
    let mut dropped = 0;
    for (i, e) in f.graph.edges.iter().enumerate() {
        let (a, b) = (
            f.graph.nodes[e.from as usize].prototype,
            f.graph.nodes[e.to as usize].prototype,
        );
        let d = (a[0] - b[0]).hypot(a[1] - b[1]);
        assert_eq!(reach.edge_kept[i], plain.edge_kept[i] && d <= gap, "{e:?}");
        dropped += usize::from(plain.edge_kept[i] && !reach.edge_kept[i]);
    }
    assert!(dropped > 0, "the fixture has edges longer than the gap");
    // Find a query whose plain route uses a long edge: under the rule its route avoids them and
    // certifies, and the plain route, claimed under the rule, is rejected.
    let mut controls = 0;
    for (start, goal) in [
        ([1.0, 1.0], [7.0, 9.0]),
        ([7.0, 4.0], [3.0, 1.0]),
        ([1.0, 10.0], [7.0, 5.0]),
    ] {
        let q = query(&f.graph, start, goal);
        let route = reach.route(&q).unwrap();
        for w in route.nodes.windows(2) {
            let (a, b) = (
                f.graph.nodes[w[0] as usize].prototype,
                f.graph.nodes[w[1] as usize].prototype,
            );
            assert!((a[0] - b[0]).hypot(a[1] - b[1]) <= gap);
        }
        let cert = RouteCertificate::issue(&reach, &route, start, goal);
        let v = check_route(&cert, &f.graph, &scene);
        assert!(v.valid, "{v:?}");
        let long = plain.route(&q).unwrap();
        let uses_long = long.nodes.windows(2).any(|w| {
            let (a, b) = (
                f.graph.nodes[w[0] as usize].prototype,
                f.graph.nodes[w[1] as usize].prototype,
            );
            (a[0] - b[0]).hypot(a[1] - b[1]) > gap
        });
        if uses_long {
            let mut claimed = RouteCertificate::issue(&plain, &long, start, goal);
            claimed.prune.max_prototype_gap = Some(gap);
            let v = check_route(&claimed, &f.graph, &scene);
            assert!(!v.valid);
            assert_eq!(v.failed_claim.as_deref(), Some("edges"), "{v:?}");
            controls += 1;
        }
    }
    assert!(controls > 0, "no query's plain route used a long edge");
}

#[test]
fn routes_avoid_the_disc_and_certificates_check() {
    let f = fixture();
    let scene = Scene::load("paper").unwrap();
    let safe = SafeGraph::new(&f.graph, &scene, PruneConfig::default()).unwrap();
    let pairs = [
        ([1.0, 1.0], [7.0, 9.0]),
        ([7.0, 4.0], [3.0, 1.0]),
        ([1.0, 10.0], [7.0, 5.0]),
    ];
    for (start, goal) in pairs {
        let q = query(&f.graph, start, goal);
        let route = safe.route(&q).unwrap();
        for &n in &route.nodes {
            let p = f.graph.nodes[n as usize].prototype;
            assert!(scene.margin([p[0], p[1]]) >= 0.0);
        }
        let cert = RouteCertificate::issue(&safe, &route, start, goal);
        let v = check_route(&cert, &f.graph, &scene);
        assert!(v.valid, "{v:?}");
        let k = safe.k_routes(&q, 4).unwrap();
        assert_eq!(k[0].nodes, route.nodes);
        assert!(k.windows(2).all(|w| w[0].cost <= w[1].cost + 1e-12));
    }
    // With the disc, (7, 1) is cut off from the rest of the maze except through unsafe cells.
    let q = query(&f.graph, [7.0, 1.0], [1.0, 1.0]);
    let outcome = safe.route(&q);
    match outcome {
        Ok(r) => assert_ne!(
            r.start_mapping.code(),
            7 * 12 + 1,
            "an unsafe start is re-attached"
        ),
        Err(NoRoute::Disconnected { .. }) => {}
        Err(other) => panic!("{other}"),
    }
}

/// The petgraph view holds exactly the safe graph's adjacency, and every route's interior is a
/// shortest path between its end nodes by petgraph's A* (zero heuristic) on that view: the
/// routing module's Dijkstra checked by an independent implementation on the real pruned graph.
#[test]
fn routes_are_shortest_by_petgraphs_astar_on_the_view() {
    use petgraph::visit::EdgeRef;
    let f = fixture();
    for scene in ["paper", "paper-transposed", "free"] {
        let scene = Scene::load(scene).unwrap();
        let safe = SafeGraph::new(&f.graph, &scene, PruneConfig::default()).unwrap();
        let view = safe.view(g2sd::graph::EdgeSelection::Kept);
        for (code, list) in safe.adjacency.iter().enumerate() {
            let Some(node) = view.node(code as u32) else {
                assert!(list.is_empty(), "an unused code {code} has edges");
                continue;
            };
            let mut ours: Vec<(u32, u64)> = list
                .iter()
                .map(|&(to, w)| (to as u32, w.to_bits()))
                .collect();
            let mut theirs: Vec<(u32, u64)> = view
                .graph
                .edges(node)
                .map(|e| (view.graph[e.target()].code, e.weight().weight.to_bits()))
                .collect();
            ours.sort_unstable();
            theirs.sort_unstable();
            assert_eq!(ours, theirs, "code {code}");
        }
        let all = safe.view(g2sd::graph::EdgeSelection::All);
        assert_eq!(all.graph.node_count(), view.graph.node_count());
        assert!(all.graph.edge_count() >= view.graph.edge_count());
        let mut checked = 0;
        for (start, goal) in [
            ([1.0, 1.0], [7.0, 9.0]),
            ([7.0, 4.0], [3.0, 1.0]),
            ([1.0, 10.0], [7.0, 5.0]),
            ([5.0, 4.0], [1.0, 7.0]),
        ] {
            let Ok(route) = safe.route(&query(&f.graph, start, goal)) else {
                continue;
            };
            let (a, b) = (route.nodes[0], *route.nodes.last().unwrap());
            let (ia, ib) = (view.node(a).unwrap(), view.node(b).unwrap());
            let (best, path) =
                petgraph::algo::astar(&view.graph, ia, |n| n == ib, |e| e.weight().weight, |_| 0.0)
                    .expect("the route's end nodes are connected in the view");
            let along: f64 = route
                .nodes
                .windows(2)
                .map(|w| {
                    safe.adjacency[w[0] as usize]
                        .iter()
                        .filter(|e| e.0 == w[1] as usize)
                        .map(|e| e.1)
                        .fold(f64::INFINITY, f64::min)
                })
                .sum();
            assert!(
                (along - best).abs() <= 1e-9 * best.max(1.0),
                "{}: route {a} → {b} costs {along}, A* finds {best} along {} nodes",
                scene.name,
                path.len()
            );
            // Must-fail control: a detour through a node off the optimal path costs more than
            // the optimum by far more than the tolerance, so the comparison above rejects it.
            let detour = view
                .graph
                .node_indices()
                .filter(|n| view.graph[*n].safe && !path.contains(n))
                .filter_map(|c| {
                    let cost = |from, to| {
                        petgraph::algo::astar(
                            &view.graph,
                            from,
                            |n| n == to,
                            |e| e.weight().weight,
                            |_| 0.0,
                        )
                        .map(|(d, _)| d)
                    };
                    Some(cost(ia, c)? + cost(c, ib)?)
                })
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(
                detour - best > 1e-3,
                "{}: no detour the comparison would reject ({detour} against {best})",
                scene.name
            );
            checked += 1;
        }
        assert!(checked >= 2, "{}: too few routes checked", scene.name);
        // The DOT export: one pinned node per used code, the pruned ones marked.
        let dot = safe.to_dot(g2sd::graph::EdgeSelection::All);
        assert!(dot.starts_with("digraph safe_graph {"));
        assert_eq!(
            dot.matches("pos=").count(),
            view.graph.node_count(),
            "one pinned position per used node"
        );
        let pruned = safe
            .node_safe
            .iter()
            .zip(&f.graph.nodes)
            .filter(|(s, n)| !**s && n.count > 0)
            .count();
        assert_eq!(
            dot.matches("shape=x").count(),
            pruned,
            "pruned nodes marked"
        );
    }
}

fn valid_certificate() -> (RouteCertificate, Scene) {
    let f = fixture();
    let scene = Scene::load("paper").unwrap();
    let safe = SafeGraph::new(&f.graph, &scene, PruneConfig::default()).unwrap();
    let route = safe
        .route(&query(&f.graph, [1.0, 1.0], [7.0, 9.0]))
        .unwrap();
    (
        RouteCertificate::issue(&safe, &route, [1.0, 1.0], [7.0, 9.0]),
        scene,
    )
}

/// The single-field mutations of a certificate, each of which the checker must reject.
fn mutate(cert: &RouteCertificate, kind: usize, pick: usize) -> RouteCertificate {
    let g = &fixture().graph;
    let mut m = cert.clone();
    let n = m.route.len();
    let k = pick % n;
    match kind {
        // Replace a route node by a node inside the unsafe disc (cell (6, 2)).
        0 => {
            let code = 6 * 12 + 2;
            m.route[k] = code;
            m.nodes[k].code = code;
            m.nodes[k].prototype = g.nodes[code as usize].prototype;
        }
        // Change an edge weight.
        1 => {
            let e = pick % m.edges.len();
            m.edges[e].weight += 0.01 * (1.0 + m.edges[e].weight.abs());
        }
        // Drop a label.
        2 => {
            let i = pick % m.labels.len();
            m.labels.remove(i);
        }
        // Swap two adjacent route nodes (and their records).
        3 => {
            let i = pick % (n - 1);
            m.route.swap(i, i + 1);
            m.nodes.swap(i, i + 1);
        }
        // Alter a hash.
        4 => {
            let h = [&mut m.scene_hash, &mut m.graph_hash, &mut m.dataset_hash];
            let s = h.into_iter().nth(pick % 3).unwrap();
            let last = s.pop().unwrap();
            s.push(if last == '0' { '1' } else { '0' });
        }
        // Lower the stated cost.
        5 => m.cost *= 0.9,
        // Change a label value.
        6 => {
            let i = pick % m.labels.len();
            m.labels[i].1 += 0.5;
        }
        _ => {
            // Move a node's stated prototype into the disc.
            m.nodes[k].prototype[0] = 6.5;
            m.nodes[k].prototype[1] = 1.5;
        }
    }
    m
}

proptest! {
    #![proptest_config(common::property_config(64))]

    #[test]
    fn checker_rejects_every_single_field_mutation(kind in 0usize..8, pick in 0usize..1000) {
        let (cert, scene) = valid_certificate();
        prop_assert!(check_route(&cert, &fixture().graph, &scene).valid);
        let m = mutate(&cert, kind, pick);
        prop_assume!(m != cert);
        let v = check_route(&m, &fixture().graph, &scene);
        prop_assert!(!v.valid, "mutation {kind}/{pick} accepted: {v:?}");
        prop_assert!(v.detail.is_some() && v.failed_claim.is_some());
    }

    #[test]
    fn dijkstra_equals_bellman_ford(n in 2usize..12, edges in prop::collection::vec((0usize..12, 0usize..12, 0.0f64..10.0), 0..40)) {
        let mut adj = vec![Vec::new(); n];
        for &(u, v, w) in &edges {
            if u < n && v < n {
                adj[u].push((v, w));
            }
        }
        let (dist, pred) = dijkstra(&adj, 0);
        // The oracle: petgraph's Bellman–Ford on the same graph (parallel edges and self-loops
        // included; weights are non-negative, so there is no negative cycle).
        let mut g = petgraph::graph::DiGraph::<(), f64>::new();
        let ids: Vec<_> = (0..n).map(|_| g.add_node(())).collect();
        for (u, list) in adj.iter().enumerate() {
            for &(v, w) in list {
                g.add_edge(ids[u], ids[v], w);
            }
        }
        let bf = petgraph::algo::bellman_ford(&g, ids[0]).expect("no negative cycle").distances;
        for v in 0..n {
            // Both sum the same weights along a shortest path, possibly a different one of equal
            // cost: agreement to rounding of ≤ 12 additions.
            prop_assert!(dist[v] == bf[v] || (dist[v] - bf[v]).abs() < 1e-9, "{v}: {} vs {}", dist[v], bf[v]);
            if let (true, Some(p)) = (dist[v].is_finite(), g2sd::graph::route::path_to(&pred, 0, v)) {
                let cost: f64 = p.windows(2).map(|w| adj[w[0]].iter().filter(|e| e.0 == w[1]).map(|e| e.1).fold(f64::INFINITY, f64::min)).sum();
                prop_assert!((cost - dist[v]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn yen_equals_brute_force(n in 3usize..7, edges in prop::collection::vec((0usize..7, 0usize..7, 0.1f64..5.0), 0..20), k in 1usize..6) {
        let mut adj = vec![Vec::new(); n];
        for &(u, v, w) in &edges {
            if u < n && v < n && u != v && !adj[u].iter().any(|e: &(usize, f64)| e.0 == v) {
                adj[u].push((v, w));
            }
        }
        let target = n - 1;
        // Enumerate every simple path by depth-first search.
        let mut all: Vec<(Vec<usize>, f64)> = Vec::new();
        let mut stack = vec![(vec![0usize], 0.0f64)];
        while let Some((path, cost)) = stack.pop() {
            let u = *path.last().unwrap();
            if u == target {
                all.push((path, cost));
                continue;
            }
            for &(v, w) in &adj[u] {
                if !path.contains(&v) {
                    let mut p = path.clone();
                    p.push(v);
                    stack.push((p, cost + w));
                }
            }
        }
        all.sort_by(|a, b| a.1.total_cmp(&b.1));
        let yen = yen_k_shortest(&adj, 0, target, k);
        prop_assert_eq!(yen.len(), all.len().min(k));
        for (i, (_, c)) in yen.iter().enumerate() {
            // Costs of the i-th best path agree (paths may differ only among equal costs).
            prop_assert!((c - all[i].1).abs() < 1e-9, "{i}: {c} vs {}", all[i].1);
        }
        for (p, _) in &yen {
            prop_assert!(all.iter().any(|(q, _)| q == p), "{p:?} is not a simple path");
        }
    }
}

#[test]
fn graph_build_refuses_mismatched_inputs() {
    let f = fixture();
    let err = LatentGraph::build(
        &f.data,
        &f.codes[1..],
        &[[0.0; 4]; 108],
        GraphConfig::default(),
        "x",
    )
    .unwrap_err();
    assert!(err.to_string().contains("codes for"), "{err}");
    let err = LatentGraph::build(
        &f.data,
        &f.codes,
        &[[0.0; 4]; 10],
        GraphConfig::default(),
        "x",
    )
    .unwrap_err();
    assert!(err.to_string().contains("outside the codebook"), "{err}");
    let mut other = f.data.clone();
    other.meta.content_hash = "elsewhere".into();
    let mut g = f.graph.clone();
    let err = g
        .annotate(&other, &f.codes, &Scene::load("paper").unwrap())
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("not the one this graph was built from"),
        "{err}"
    );
}

/// The wall rule on the cell graph, against a grid oracle: with prototypes at cell centres, an
/// edge between side neighbours is always clear, a diagonal one is clear exactly when neither
/// cell beside its corner is a wall, and a two-cell straight one when the cell between is free.
/// Routes under the rule certify; a route that cuts a corner, or starts at a node moved next to
/// a wall, claimed under the rule, is rejected.
#[test]
fn the_wall_rule_drops_corner_cuts_and_nodes_at_walls_and_the_checker_enforces_it() {
    let f = fixture();
    let scene = Scene::load("paper").unwrap();
    let layout = Layout::named(LayoutName::Large);
    let cols = layout.cols() as i64;
    let plain = SafeGraph::new(&f.graph, &scene, PruneConfig::default()).unwrap();
    let rule = PruneConfig {
        wall_clearance: Some(0.1),
        ..PruneConfig::default()
    };
    let walled = SafeGraph::new(&f.graph, &scene, rule).unwrap();
    // Cell centres are 0.5 from every wall: no node is dropped.
    assert_eq!(walled.node_safe, plain.node_safe);
    let (mut corner_cuts, mut checked) = (0, 0);
    for (i, e) in f.graph.edges.iter().enumerate() {
        let (r0, c0) = (i64::from(e.from) / cols, i64::from(e.from) % cols);
        let (dr, dc) = (i64::from(e.to) / cols - r0, i64::from(e.to) % cols - c0);
        let oracle = match (dr.abs(), dc.abs()) {
            (0, 0) | (0, 1) | (1, 0) => Some(true),
            (1, 1) => Some(!layout.is_wall(r0 + dr, c0) && !layout.is_wall(r0, c0 + dc)),
            (2, 0) | (0, 2) => Some(!layout.is_wall(r0 + dr / 2, c0 + dc / 2)),
            _ => None,
        };
        match oracle {
            Some(clear) => {
                assert_eq!(walled.edge_kept[i], plain.edge_kept[i] && clear, "{e:?}");
                checked += 1;
                corner_cuts += usize::from(plain.edge_kept[i] && !clear);
            }
            None => assert!(!walled.edge_kept[i] || plain.edge_kept[i], "{e:?}"),
        }
    }
    assert!(checked > 100, "{checked} edges checked against the grid");
    assert!(corner_cuts > 0, "the fixture has corner-cutting edges");

    for (start, goal) in [
        ([1.0, 1.0], [7.0, 9.0]),
        ([7.0, 4.0], [3.0, 1.0]),
        ([1.0, 10.0], [7.0, 5.0]),
    ] {
        let q = query(&f.graph, start, goal);
        let route = walled.route(&q).unwrap();
        let cert = RouteCertificate::issue(&walled, &route, start, goal);
        let v = check_route(&cert, &f.graph, &scene);
        assert!(v.valid, "{v:?}");
    }
    // The control: a route along a corner-cutting edge. Kept by plain pruning, it fails there
    // only at optimality (going round the corner is cheaper); claimed under the wall rule, the
    // edge claim itself fails.
    let mut controls = 0;
    for (i, e) in f.graph.edges.iter().enumerate() {
        if e.from == e.to || !plain.edge_kept[i] || walled.edge_kept[i] {
            continue;
        }
        let pos = |c: u32| {
            let p = f.graph.nodes[c as usize].prototype;
            [p[0], p[1]]
        };
        let (start, goal) = (pos(e.from), pos(e.to));
        let cut = g2sd::graph::Route {
            nodes: vec![e.from, e.to],
            cost: e.weight,
            start_mapping: g2sd::graph::route::Mapping::Encoded { code: e.from },
            goal_mapping: g2sd::graph::route::Mapping::Encoded { code: e.to },
        };
        let mut claimed = RouteCertificate::issue(&plain, &cut, start, goal);
        let v = check_route(&claimed, &f.graph, &scene);
        assert!(
            v.valid || v.failed_claim.as_deref() == Some("optimality"),
            "{v:?}"
        );
        claimed.prune.wall_clearance = Some(0.1);
        let v = check_route(&claimed, &f.graph, &scene);
        assert!(!v.valid);
        assert_eq!(v.failed_claim.as_deref(), Some("edges"), "{v:?}");
        controls += 1;
    }
    assert_eq!(controls, corner_cuts);

    // A node whose prototype sits 0.05 from a wall: dropped with its edges, and a route from it
    // is rejected under the rule.
    let mut g = f.graph.clone();
    let code = 1 + cols as usize; // cell (1, 1), a free corner cell
    assert!(layout.is_wall(0, 1));
    // Its centre is (0.8, 0.8); the wall cell (0, 1) ends at x = 0.3.
    g.nodes[code].prototype[0] = 0.35;
    let p = g.nodes[code].prototype;
    assert!(
        (layout.wall_distance([p[0], p[1]]) - 0.05).abs() < 1e-12,
        "{p:?}"
    );
    g.content_hash = g.compute_hash();
    let plain = SafeGraph::new(&g, &scene, PruneConfig::default()).unwrap();
    let walled = SafeGraph::new(&g, &scene, rule).unwrap();
    assert!(plain.node_safe[code] && !walled.node_safe[code]);
    assert!(
        g.edges
            .iter()
            .zip(&walled.edge_kept)
            .all(|(e, &k)| !k || (e.from as usize != code && e.to as usize != code))
    );
    let start = [p[0], p[1]];
    let q = RouteQuery {
        start,
        start_code: code as u32,
        goal: [7.0, 9.0],
        goal_code: cell_code(&layout, [7.0, 9.0]),
    };
    let route = plain.route(&q).unwrap();
    assert_eq!(route.nodes[0] as usize, code);
    let mut claimed = RouteCertificate::issue(&plain, &route, start, q.goal);
    claimed.prune.wall_clearance = Some(0.1);
    let v = check_route(&claimed, &g, &scene);
    assert_eq!(v.failed_claim.as_deref(), Some("node_safety"), "{v:?}");
    // Re-attached under the rule, the start's route certifies.
    let route = walled.route(&q).unwrap();
    assert_ne!(route.nodes[0] as usize, code);
    let cert = RouteCertificate::issue(&walled, &route, start, q.goal);
    assert!(check_route(&cert, &g, &scene).valid);
    // Bad clearances are refused.
    for c in [0.0, -0.1, f64::NAN] {
        let bad = PruneConfig {
            wall_clearance: Some(c),
            ..PruneConfig::default()
        };
        let err = SafeGraph::new(&g, &scene, bad).unwrap_err().to_string();
        assert!(err.contains("positive distance"), "{err}");
    }
}

proptest! {
    #![proptest_config(common::property_config(256))]

    /// The sight line's points run from `a` to `b` at most `SIGHT_STEP` apart.
    #[test]
    fn sight_lines_are_sampled_densely(
        a in prop::array::uniform2(-1.0f64..12.0),
        b in prop::array::uniform2(-1.0f64..12.0),
    ) {
        use g2sd::graph::prune::{SIGHT_STEP, line_points};
        let pts: Vec<[f64; 2]> = line_points(a, b).collect();
        prop_assert!(pts.len() >= 2);
        prop_assert_eq!(pts[0], a);
        let last = pts[pts.len() - 1];
        prop_assert!((last[0] - b[0]).abs() < 1e-12 && (last[1] - b[1]).abs() < 1e-12);
        for w in pts.windows(2) {
            prop_assert!((w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) <= SIGHT_STEP * (1.0 + 1e-12));
        }
    }
}

/// With the wall rule, a query point is attached only to nodes in sight: here the node of cell
/// (1, 4) has its prototype moved across the wall cell (1, 5), so a start or goal in cell (1, 4)
/// is re-attached to a neighbour it can see, and the route from there certifies; without the
/// rule the point keeps its own code (the control).
#[test]
fn the_wall_rule_attaches_query_points_to_nodes_in_sight() {
    use g2sd::graph::route::Mapping;
    let f = fixture();
    let scene = Scene::load("paper").unwrap();
    let layout = Layout::named(LayoutName::Large);
    let mut g = f.graph.clone();
    let code = 12 + 4;
    assert!(layout.is_wall(1, 5));
    g.nodes[code].prototype[1] = 5.8;
    g.content_hash = g.compute_hash();
    let plain = SafeGraph::new(&g, &scene, PruneConfig::default()).unwrap();
    let rule = PruneConfig {
        wall_clearance: Some(0.1),
        ..PruneConfig::default()
    };
    let walled = SafeGraph::new(&g, &scene, rule).unwrap();
    assert!(
        walled.node_safe[code],
        "the prototype itself is clear of walls"
    );
    let p = [0.8, 3.8];
    assert_eq!(cell_code(&layout, p) as usize, code);
    assert_eq!(
        plain.map_start(p, code as u32),
        Some(Mapping::Encoded { code: code as u32 })
    );
    assert_eq!(
        plain.map_goal(p, code as u32),
        Some(Mapping::Encoded { code: code as u32 })
    );
    let start = walled.map_start(p, code as u32).unwrap();
    assert!(
        matches!(start, Mapping::Recovered { from, .. } if from as usize == code),
        "{start:?}"
    );
    let goal = walled.map_goal(p, code as u32).unwrap();
    assert!(matches!(goal, Mapping::Nearest { .. }), "{goal:?}");
    for m in [&start, &goal] {
        assert_ne!(m.code() as usize, code);
        assert!(walled.in_sight(&layout, p, m.code()));
    }
    // Cells (1, 3) and (2, 4) are both 1 from the point; ties go to the lower code.
    assert_eq!(goal.code(), 12 + 3);
    let q = RouteQuery {
        start: p,
        start_code: code as u32,
        goal: [7.0, 9.0],
        goal_code: cell_code(&layout, [7.0, 9.0]),
    };
    let route = walled.route(&q).unwrap();
    assert_eq!(route.nodes[0], start.code());
    let cert = RouteCertificate::issue(&walled, &route, p, q.goal);
    let v = check_route(&cert, &g, &scene);
    assert!(v.valid, "{v:?}");
}
