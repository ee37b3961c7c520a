//! The locomotion graph: construction from codes, the telescoping route cost against
//! Bellman–Ford, the density weight, safety pruning and recovery.

use g2sd::locomotion::graph::{GraphInputs, LocoEdge};
use g2sd::locomotion::{CostWeights, LocoGraph, LocoNode, RouteGoal, RouteRule, RouteTable};
use proptest::prelude::*;

/// A graph over codes `0 … n − 1` with the given edge counts and node values.
fn graph(n: usize, edges: &[(u32, u32, usize)], v_rl: &[f64], counts: &[usize]) -> LocoGraph {
    LocoGraph {
        format: "g2sd-loco-graph/1".into(),
        env: "Hopper-v4".into(),
        horizon: 4,
        codebook_size: n,
        dataset_hash: String::new(),
        vq_hash: String::new(),
        value_hash: String::new(),
        nodes: (0..n)
            .map(|c| LocoNode {
                code: c as u32,
                count: counts[c],
                prototype: vec![c as f64],
                member_mean: vec![c as f64],
                member_min: vec![c as f64],
                member_max: vec![c as f64],
                v_rl: v_rl[c],
            })
            .collect(),
        edges: {
            let mut e: Vec<LocoEdge> = edges
                .iter()
                .map(|&(from, to, count)| LocoEdge { from, to, count })
                .collect();
            e.sort_by_key(|e| (e.from, e.to));
            e.dedup_by_key(|e| (e.from, e.to));
            e
        },
    }
}

/// The minimum of `Σ W` over walks of at least one edge from `s` ending at another node, by
/// Bellman–Ford on the raw (signed) weights; no cycle is negative, so `n` rounds suffice.
fn bellman_ford(table: &RouteTable, s: u32) -> Option<f64> {
    let nodes = &table.safe;
    let mut dist: std::collections::BTreeMap<u32, f64> =
        nodes.iter().map(|&c| (c, f64::INFINITY)).collect();
    for &(to, _) in table.out.get(&s).into_iter().flatten() {
        let w = table.edge_cost(s, to).unwrap();
        let d = dist.get_mut(&to).unwrap();
        *d = d.min(w);
    }
    for _ in 0..nodes.len() + 1 {
        for &u in nodes {
            let du = dist[&u];
            if !du.is_finite() {
                continue;
            }
            for &(v, _) in table.out.get(&u).into_iter().flatten() {
                let nd = du + table.edge_cost(u, v).unwrap();
                if nd < dist[&v] {
                    dist.insert(v, nd);
                }
            }
        }
    }
    dist.iter()
        .filter(|(c, d)| **c != s && d.is_finite())
        .map(|(_, d)| *d)
        .min_by(f64::total_cmp)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn route_cost_is_the_bellman_ford_minimum_and_telescopes(
        n in 2usize..8,
        raw_edges in proptest::collection::vec((0u32..8, 0u32..8, 1usize..50), 1..30),
        v_rl in proptest::collection::vec(-50.0f64..400.0, 8),
        counts in proptest::collection::vec(1usize..5000, 8),
        lambda_d in 0.0f64..2.0,
        beta in 0.0f64..60.0,
    ) {
        let edges: Vec<(u32, u32, usize)> = raw_edges
            .into_iter()
            .filter(|&(a, b, _)| (a as usize) < n && (b as usize) < n)
            .collect();
        let g = graph(n, &edges, &v_rl, &counts);
        let weights = CostWeights { lambda_p: 1.0, lambda_d, beta };
        let table = RouteTable::new(&g, &|_| true, weights);
        for &s in &table.safe {
            let route = table.routes[&s].clone();
            let bf = bellman_ford(&table, s);
            match (route, bf) {
                (None, None) => {}
                (Some(r), Some(b)) => {
                    prop_assert!((r.cost - b).abs() <= 1e-9 * (1.0 + b.abs()), "route {} vs Bellman–Ford {b}", r.cost);
                    // The recorded cost is the sum of the edge costs along the route.
                    let along: f64 = r.codes.windows(2).map(|w| table.edge_cost(w[0], w[1]).unwrap()).sum();
                    prop_assert!((along - r.cost).abs() <= 1e-9 * (1.0 + along.abs()));
                    prop_assert_eq!(r.codes[0], s);
                    prop_assert!(r.codes.len() >= 2);
                    prop_assert!(r.codes.windows(2).all(|w| w[0] != w[1]));
                }
                (r, b) => prop_assert!(false, "route {r:?} but Bellman–Ford {b:?}"),
            }
        }
    }
}

/// The cheapest `Σ W` of every walk of 1 to `k` edges from `s` to another node, by enumerating
/// the walks: an oracle of the bounded route that shares no code with it.
fn cheapest_walk(table: &RouteTable, s: u32, k: usize) -> Option<f64> {
    fn go(table: &RouteTable, at: u32, s: u32, left: usize, sum: f64, best: &mut Option<f64>) {
        if at != s && best.is_none_or(|b| sum < b) {
            *best = Some(sum);
        }
        if left == 0 {
            return;
        }
        for &(to, _) in table.out.get(&at).into_iter().flatten() {
            let w = table.edge_cost(at, to).unwrap();
            go(table, to, s, left - 1, sum + w, best);
        }
    }
    let mut best = None;
    go(table, s, s, k, 0.0, &mut best);
    best
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(120))]
    #[test]
    fn bounded_routes_are_the_cheapest_walks_and_max_utility_ends_at_the_best_node(
        n in 2usize..7,
        raw_edges in proptest::collection::vec((0u32..7, 0u32..7, 1usize..50), 1..20),
        v_rl in proptest::collection::vec(-50.0f64..400.0, 7),
        counts in proptest::collection::vec(1usize..5000, 7),
        lambda_d in 0.0f64..2.0,
        k in 1usize..4,
    ) {
        let edges: Vec<(u32, u32, usize)> = raw_edges
            .into_iter()
            .filter(|&(a, b, _)| (a as usize) < n && (b as usize) < n)
            .collect();
        let g = graph(n, &edges, &v_rl, &counts);
        let weights = CostWeights { lambda_p: 1.0, lambda_d, beta: 0.1 };
        let rule = |goal, max_edges| RouteRule { goal, max_edges };
        let bounded = RouteTable::with_rule(&g, &|_| true, weights, rule(RouteGoal::MinCost, Some(k)));
        let exact = RouteTable::new(&g, &|_| true, weights);
        let long = RouteTable::with_rule(&g, &|_| true, weights, rule(RouteGoal::MinCost, Some(3 * n)));
        let goal = RouteTable::with_rule(&g, &|_| true, weights, rule(RouteGoal::MaxUtility, None));
        for &s in &bounded.safe {
            let oracle = cheapest_walk(&bounded, s, k);
            match (&bounded.routes[&s], oracle) {
                (None, None) => {}
                (Some(r), Some(o)) => {
                    prop_assert!((r.cost - o).abs() <= 1e-9 * (1.0 + o.abs()), "bounded {} vs walks {o}", r.cost);
                    prop_assert!(r.codes.len() - 1 <= k, "{} edges > {k}", r.codes.len() - 1);
                    prop_assert_eq!(r.codes[0], s);
                    let along: f64 = r.codes.windows(2).map(|w| bounded.edge_cost(w[0], w[1]).unwrap()).sum();
                    prop_assert!((along - r.cost).abs() <= 1e-9 * (1.0 + along.abs()));
                }
                (r, o) => prop_assert!(false, "bounded {r:?} but walks {o:?}"),
            }
            // With room for every path the bound changes nothing (the unbounded rule's cost).
            match (&long.routes[&s], &exact.routes[&s]) {
                (Some(a), Some(b)) => prop_assert!((a.cost - b.cost).abs() <= 1e-9 * (1.0 + b.cost.abs())),
                (None, None) => {}
                (a, b) => prop_assert!(false, "{a:?} vs {b:?}"),
            }
            // Max utility: the end is the best reachable node.
            if let Some(r) = &goal.routes[&s] {
                let end = *r.codes.last().unwrap();
                // Breadth-first reachability from s, independent of the router.
                let mut seen = vec![s];
                let mut i = 0;
                while i < seen.len() {
                    for &(to, _) in goal.out.get(&seen[i]).into_iter().flatten() {
                        if !seen.contains(&to) {
                            seen.push(to);
                        }
                    }
                    i += 1;
                }
                let reachable: Vec<u32> = seen.into_iter().filter(|&z| z != s).collect();
                let best = reachable.iter().map(|z| goal.utility[z]).fold(f64::NEG_INFINITY, f64::max);
                prop_assert_eq!(goal.utility[&end], best);
            }
        }
    }
}

#[test]
fn one_edge_routes_pay_more_where_the_cheap_end_is_two_edges_away() {
    // 0 → 1 → 2, 0 → 2 rare; node 2 has the highest value: the best route goes through 1.
    let g = graph(
        3,
        &[(0, 1, 50), (1, 2, 50), (0, 2, 1)],
        &[0.0, 10.0, 400.0],
        &[10, 10, 10],
    );
    let w = CostWeights {
        lambda_p: 1.0,
        lambda_d: 0.1,
        beta: 0.1,
    };
    let one = RouteRule {
        goal: RouteGoal::MinCost,
        max_edges: Some(1),
    };
    let table = RouteTable::with_rule(&g, &|_| true, w, one);
    let free = RouteTable::new(&g, &|_| true, w);
    let (r1, r) = (
        table.routes[&0].clone().unwrap(),
        free.routes[&0].clone().unwrap(),
    );
    assert_eq!(r.codes, vec![0, 1, 2]);
    assert_eq!(r1.codes.len(), 2, "{r1:?}");
    assert!(
        r1.cost > r.cost,
        "bounded {} should exceed {}",
        r1.cost,
        r.cost
    );
    assert_eq!(RouteGoal::parse("max-utility"), Ok(RouteGoal::MaxUtility));
    // Runs under a departure from the paper's rules carry it in their name.
    use g2sd::graph::PrunePolicy;
    use g2sd::locomotion::results::{G2sdDepartures, g2sd_run_name};
    assert_eq!(g2sd_run_name(G2sdDepartures::default()), "g2sd");
    let both = RouteRule {
        goal: RouteGoal::MaxUtility,
        max_edges: Some(3),
    };
    assert_eq!(
        g2sd_run_name(G2sdDepartures {
            connector: Some("linear"),
            rule: both,
            prune: PrunePolicy::Members,
            ..G2sdDepartures::default()
        }),
        "g2sd-linear-members-max-utility-k3"
    );
    // The β ablation's rows and a pruning threshold are named too; the paper's β is not.
    let named = |beta: f64, prune_threshold: f64| {
        g2sd_run_name(G2sdDepartures {
            beta,
            prune_threshold,
            ..G2sdDepartures::default()
        })
    };
    assert_eq!(named(0.1, 0.0), "g2sd");
    assert_eq!(named(0.0, 0.0), "g2sd-beta0");
    assert_eq!(named(50.0, 0.05), "g2sd-beta50-threshold0.05");
    assert!(
        RouteGoal::parse("nearest")
            .unwrap_err()
            .contains("min-cost")
    );
}

/// Textbook Dijkstra (each node settled once) on the signed weights `W`, ending at the node
/// of least distance: what a direct reading of the paper's cost would run.
fn naive_dijkstra(table: &RouteTable, s: u32) -> f64 {
    let mut dist: std::collections::BTreeMap<u32, f64> =
        table.safe.iter().map(|&c| (c, f64::INFINITY)).collect();
    let mut settled = std::collections::BTreeSet::new();
    dist.insert(s, 0.0);
    while let Some((&u, &du)) = dist
        .iter()
        .filter(|(c, d)| !settled.contains(*c) && d.is_finite())
        .min_by(|a, b| a.1.total_cmp(b.1))
    {
        settled.insert(u);
        for &(v, _) in table.out.get(&u).into_iter().flatten() {
            let nd = du + table.edge_cost(u, v).unwrap();
            if !settled.contains(&v) && nd < dist[&v] {
                dist.insert(v, nd);
            }
        }
    }
    dist.iter()
        .filter(|(c, d)| **c != s && d.is_finite())
        .map(|(_, d)| *d)
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn naive_dijkstra_on_the_signed_weights_is_costlier() {
    // Nodes 0, A = 1, B = 2, E = 3. From 0: A with P 0.1, B with P 0.9; B → A and A → E with
    // P 1. Utilities 0, 0, −3, 10; λ_d = 1. W(0, A) = ln 10, W(0, B) = 3 + ln(10/9),
    // W(B, A) = −3, W(A, E) = −10. Settling A at ln 10 before B's negative edge arrives, the
    // textbook search ends at E with ln 10 − 10; the true minimum goes through B:
    // ln(10/9) − 10.
    let g = graph(
        4,
        &[(0, 1, 1), (0, 2, 9), (2, 1, 5), (1, 3, 5)],
        &[0.0, 0.0, -3.0, 10.0],
        &[1, 1, 1, 1],
    );
    let w = CostWeights {
        lambda_p: 1.0,
        lambda_d: 1.0,
        beta: 0.0,
    };
    let table = RouteTable::new(&g, &|_| true, w);
    let best = table.routes[&0].clone().unwrap();
    assert_eq!(best.codes, vec![0, 2, 1, 3]);
    let exact = (10f64 / 9.0).ln() - 10.0;
    assert!((best.cost - exact).abs() < 1e-12, "{}", best.cost);
    assert!((bellman_ford(&table, 0).unwrap() - exact).abs() < 1e-12);
    // Control: the textbook search on W returns a costlier end.
    let naive = naive_dijkstra(&table, 0);
    assert!((naive - (10f64.ln() - 10.0)).abs() < 1e-12, "{naive}");
    assert!(naive > best.cost + 1.0);
}

#[test]
fn beta_moves_the_end_node_between_value_and_density() {
    // From 0 the edges to 1 and 2 are equally likely. Node 1: high value, few members; node 2:
    // low value, many members. With λ_d = 0.1: β = 0 prefers 1 (ΔV = 20 against ln-density
    // gains of 0); β = 50 prefers 2 (50·(ln 10⁵ − ln 2) ≈ 541 against 20).
    let g = graph(
        3,
        &[(0, 1, 10), (0, 2, 10)],
        &[0.0, 20.0, 0.0],
        &[100, 2, 100_000],
    );
    let route = |beta| {
        let w = CostWeights {
            lambda_p: 1.0,
            lambda_d: 0.1,
            beta,
        };
        RouteTable::new(&g, &|_| true, w).routes[&0]
            .clone()
            .unwrap()
            .codes
    };
    assert_eq!(route(0.0), vec![0, 1]);
    assert_eq!(route(50.0), vec![0, 2]);
}

#[test]
fn pruned_nodes_are_never_routed_and_recovery_picks_the_likeliest_safe_neighbour() {
    // 0 → 1 → 2 with 2 the best; node 1 unsafe; a detour 0 → 3 → 2.
    let g = graph(
        4,
        &[
            (0, 1, 9),
            (0, 3, 1),
            (1, 2, 10),
            (3, 2, 10),
            (1, 3, 2),
            (1, 0, 6),
        ],
        &[0.0, 0.0, 300.0, 0.0],
        &[1, 1, 1, 1],
    );
    let w = CostWeights::default();
    let all = RouteTable::new(&g, &|_| true, w);
    assert_eq!(all.routes[&0].clone().unwrap().codes, vec![0, 1, 2]);
    let pruned = RouteTable::new(&g, &|n: &LocoNode| n.code != 1, w);
    assert!(!pruned.safe.contains(&1));
    for r in pruned.routes.values().flatten() {
        assert!(!r.codes.contains(&1), "{r:?}");
    }
    assert_eq!(pruned.routes[&0].clone().unwrap().codes, vec![0, 3, 2]);
    // Recovery from the unsafe node 1: its safe out-neighbours are 2 (P 10/18), 0 (6/18), 3
    // (2/18): the likeliest, 2.
    assert_eq!(pruned.recovery_neighbour(&g, 1), Some(2));
    // A node with no safe out-neighbour has no recovery neighbour (the caller takes the
    // nearest code).
    let only = RouteTable::new(&g, &|n: &LocoNode| n.code == 0, w);
    assert_eq!(only.recovery_neighbour(&g, 1), Some(0));
    assert_eq!(only.routes[&0], None);
    assert_eq!(only.recovery_neighbour(&g, 2), None);
}

#[test]
fn graph_edges_join_states_n_apart_inside_episodes_only() {
    // Two episodes of 6 rows, codes by row; N = 2.
    let codes = [0u32, 1, 2, 0, 1, 2, 3, 3, 0, 1, 2, 3];
    let observations: Vec<f32> = (0..12).map(|i| i as f32).collect();
    let episodes = vec![0..6, 6..12];
    let prototypes: Vec<Vec<f64>> = (0..4).map(|c| vec![c as f64]).collect();
    let inputs = GraphInputs {
        env: "Hopper-v4",
        horizon: 2,
        codebook_size: 4,
        obs_dim: 1,
        observations: &observations,
        episodes: &episodes,
        prototypes: &prototypes,
        prototype_values: &[0.0, 1.0, 2.0, 3.0],
        hashes: ("d", "v", "r"),
    };
    let g = LocoGraph::from_codes(&codes, &inputs);
    // Episode 1 pairs (h, h+2), h = 0..3: (0,2) (1,0) (2,1) (0,2); episode 2: (3,0) (3,1) (0,2)
    // (1,3). None joins rows 4–5 with rows 6–7.
    let expect = [
        ((0, 2), 3),
        ((1, 0), 1),
        ((1, 3), 1),
        ((2, 1), 1),
        ((3, 0), 1),
        ((3, 1), 1),
    ];
    let got: Vec<((u32, u32), usize)> = g.edges.iter().map(|e| ((e.from, e.to), e.count)).collect();
    assert_eq!(got, expect);
    let n0 = g.node(0).unwrap();
    // Code 0 at rows 0, 3 and 8.
    assert_eq!(n0.count, 3);
    assert_eq!(n0.member_mean, vec![(0.0 + 3.0 + 8.0) / 3.0]);
    assert_eq!((n0.member_min[0], n0.member_max[0]), (0.0, 8.0));
    let p = g.transition_probabilities();
    assert!(p.iter().any(|&(a, b, pr)| (a, b) == (1, 0) && pr == 0.5));
}
