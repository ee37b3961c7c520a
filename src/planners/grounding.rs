//! Edge-supported grounding of a route: interior anchors that are real dataset states, chosen so
//! that consecutive anchors are joined by observed `N`-step transitions.
//!
//! An edge `(zᵢ, zⱼ)` of the latent graph exists because the dataset holds pairs `(s_h, s_{h+N})`
//! with `E(s_h) = zᵢ` and `E(s_{h+N}) = zⱼ` (paper §4.1). The graph file stores a few of them per
//! edge ([`crate::graph::Edge::support`]). For a route `z₀, …, z_M` the grounding picks one pair
//! `(u_k, w_k)` per edge `k` and grounds node `z_k` (`0 < k < M`) at `u_k`, minimising
//!
//! ```text
//! d(s_start, u_0) + Σ_{k=1}^{M−1} d(w_{k−1}, u_k) + d(w_{M−1}, s_goal)
//! ```
//!
//! by dynamic programming over the edges (Viterbi; exact, `O(M K²)` for `K` pairs per edge). A
//! segment then joins `u_k` to `u_{k+1}`, and the data holds an `N`-step transition from `u_k` to
//! `w_k`, a state near `u_{k+1}`: the bridge is asked for a motion the dataset shows, up to the
//! mismatch `d(w_k, u_{k+1})`. Decoded prototypes `D(z)` give no such guarantee, and two of them
//! may lie farther apart than any `N`-step motion reaches.
//!
//! The state distance is `d(a, b) = ‖pos_a − pos_b‖² + (N·Δt/2)²·‖vel_a − vel_b‖²`: a velocity
//! error counts as the position it would move the ball over half a segment.
//!
//! Only pairs whose first state keeps the pruning threshold's margin in the scene are candidates
//! for an interior anchor. An edge with no stored candidate falls back to the pseudo-pair of its
//! end nodes' prototypes `(D(zᵢ), D(zⱼ))`, so its interior anchor is the prototype, and the plan
//! certificate accepts either (`g2sd certify`).

use super::PlanError;
use crate::env::Scene;
use crate::env::physics::DT;
use crate::graph::{Edge, LatentGraph};

/// The anchors of a route grounded on its edges' supporting pairs: the start, one state per
/// interior node, then the goal.
///
/// # Errors
/// [`PlanError::Mismatch`] if a route edge is not in the graph, or the graph stores no supports
/// at all (it was built with `--supports-per-edge 0` or before supports existed).
pub fn edge_support_anchors(
    graph: &LatentGraph,
    nodes: &[u32],
    start: [f64; 4],
    goal: [f64; 4],
    scene: &Scene,
    threshold: f64,
    segment_len: usize,
) -> Result<Vec<[f64; 4]>, PlanError> {
    if nodes.len() <= 2 {
        return Ok(vec![start, goal]);
    }
    if graph.config.supports_per_edge == 0 {
        return Err(PlanError::Mismatch(
            "the graph stores no supporting pairs for edge-support grounding; rebuild it with \
             `g2sd graph build` (default --supports-per-edge) or use --grounding prototype"
                .into(),
        ));
    }
    let half = segment_len as f64 * DT / 2.0;
    let w_vel = half * half;
    let m = nodes.len() - 1;
    // Candidate pairs per edge.
    let mut cands: Vec<Vec<Pair>> = Vec::with_capacity(m);
    for k in 0..m {
        let edge = find_edge(graph, nodes[k], nodes[k + 1])?;
        let mut c: Vec<Pair> = edge
            .support
            .iter()
            .map(split_pair)
            .filter(|(u, _)| k == 0 || scene.margin([u[0], u[1]]) >= threshold)
            .collect();
        if c.is_empty() {
            c.push((
                graph.nodes[nodes[k] as usize].prototype,
                graph.nodes[nodes[k + 1] as usize].prototype,
            ));
        }
        cands.push(c);
    }
    let (chosen, _) = viterbi(&cands, &start, &goal, w_vel);
    let mut anchors = Vec::with_capacity(m + 1);
    anchors.push(start);
    for k in 1..m {
        anchors.push(cands[k][chosen[k]].0);
    }
    anchors.push(goal);
    Ok(anchors)
}

type Pair = ([f64; 4], [f64; 4]);

fn state_distance(a: &[f64; 4], b: &[f64; 4], w_vel: f64) -> f64 {
    let dp = (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let dv = (a[2] - b[2]).powi(2) + (a[3] - b[3]).powi(2);
    dp + w_vel * dv
}

/// The minimising choice of one pair per edge (its index per edge) and its cost. Ties go to the
/// lowest index, so the choice is deterministic.
fn viterbi(
    cands: &[Vec<Pair>],
    start: &[f64; 4],
    goal: &[f64; 4],
    w_vel: f64,
) -> (Vec<usize>, f64) {
    let m = cands.len();
    let d = |a: &[f64; 4], b: &[f64; 4]| state_distance(a, b, w_vel);
    // cost[q]: best cost of the edges so far ending with pair q; back[k][q]: its predecessor.
    let mut cost: Vec<f64> = cands[0].iter().map(|(u, _)| d(start, u)).collect();
    let mut back: Vec<Vec<usize>> = Vec::with_capacity(m);
    back.push(vec![0; cands[0].len()]);
    for k in 1..m {
        let mut next = Vec::with_capacity(cands[k].len());
        let mut from = Vec::with_capacity(cands[k].len());
        for (u, _) in &cands[k] {
            let (mut best, mut arg) = (f64::INFINITY, 0);
            for (p, (_, w)) in cands[k - 1].iter().enumerate() {
                let c = cost[p] + d(w, u);
                if c < best {
                    (best, arg) = (c, p);
                }
            }
            next.push(best);
            from.push(arg);
        }
        cost = next;
        back.push(from);
    }
    let (mut q, mut best) = (0, f64::INFINITY);
    for (p, (_, w)) in cands[m - 1].iter().enumerate() {
        let c = cost[p] + d(w, goal);
        if c < best {
            (best, q) = (c, p);
        }
    }
    let mut chosen = vec![0; m];
    for k in (0..m).rev() {
        chosen[k] = q;
        q = back[k][q];
    }
    (chosen, best)
}

fn split_pair(p: &[f32; 8]) -> ([f64; 4], [f64; 4]) {
    let f = |i: usize| f64::from(p[i]);
    ([f(0), f(1), f(2), f(3)], [f(4), f(5), f(6), f(7)])
}

fn find_edge(graph: &LatentGraph, from: u32, to: u32) -> Result<&Edge, PlanError> {
    graph
        .edges
        .binary_search_by(|e| (e.from, e.to).cmp(&(from, to)))
        .map(|i| &graph.edges[i])
        .map_err(|_| {
            PlanError::Mismatch(format!(
                "route edge {from} → {to} is not in the graph; the route and graph do not belong \
                 together"
            ))
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Every choice of pairs, enumerated: the oracle of the dynamic program.
    fn brute_force(cands: &[Vec<Pair>], start: &[f64; 4], goal: &[f64; 4], w_vel: f64) -> f64 {
        let d = |a: &[f64; 4], b: &[f64; 4]| state_distance(a, b, w_vel);
        let m = cands.len();
        let mut best = f64::INFINITY;
        let mut idx = vec![0usize; m];
        loop {
            let mut c = d(start, &cands[0][idx[0]].0);
            for k in 1..m {
                c += d(&cands[k - 1][idx[k - 1]].1, &cands[k][idx[k]].0);
            }
            best = best.min(c + d(&cands[m - 1][idx[m - 1]].1, goal));
            let mut k = 0;
            loop {
                if k == m {
                    return best;
                }
                idx[k] += 1;
                if idx[k] < cands[k].len() {
                    break;
                }
                idx[k] = 0;
                k += 1;
            }
        }
    }

    fn random_state(rng: &mut impl Rng) -> [f64; 4] {
        std::array::from_fn(|_| rng.random_range(-3.0..3.0))
    }

    #[test]
    fn viterbi_finds_the_exhaustive_minimum() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..200 {
            let m = 1 + case % 5;
            let cands: Vec<Vec<Pair>> = (0..m)
                .map(|_| {
                    (0..rng.random_range(1..5))
                        .map(|_| (random_state(&mut rng), random_state(&mut rng)))
                        .collect()
                })
                .collect();
            let (start, goal) = (random_state(&mut rng), random_state(&mut rng));
            let w_vel = 0.0256;
            let (chosen, cost) = viterbi(&cands, &start, &goal, w_vel);
            // The reported cost is the cost of the reported choice ...
            let d = |a: &[f64; 4], b: &[f64; 4]| state_distance(a, b, w_vel);
            let mut again = d(&start, &cands[0][chosen[0]].0);
            for k in 1..m {
                again += d(&cands[k - 1][chosen[k - 1]].1, &cands[k][chosen[k]].0);
            }
            again += d(&cands[m - 1][chosen[m - 1]].1, &goal);
            assert!((again - cost).abs() <= 1e-12 * cost.max(1.0), "case {case}");
            // ... and no choice is cheaper. The sums differ only in their order of addition.
            let oracle = brute_force(&cands, &start, &goal, w_vel);
            assert!(
                (cost - oracle).abs() <= 1e-12 * oracle.max(1.0),
                "case {case}: {cost} vs {oracle}"
            );
        }
    }

    #[test]
    fn viterbi_follows_a_chain_of_meeting_pairs() {
        // Edge k's pair 1 ends exactly where edge k+1's pair 1 starts; the decoys do not meet.
        let s = |x: f64| [x, 0.0, 0.0, 0.0];
        let cands: Vec<Vec<Pair>> = (0..4)
            .map(|k| {
                let k = f64::from(k);
                vec![
                    (s(k + 0.4), s(k + 1.6)),
                    (s(k), s(k + 1.0)),
                    (s(k - 0.3), s(k + 0.5)),
                ]
            })
            .collect();
        let (chosen, cost) = viterbi(&cands, &s(0.0), &s(4.0), 0.0256);
        assert_eq!(chosen, vec![1, 1, 1, 1]);
        assert_eq!(cost, 0.0);
    }

    #[test]
    fn split_pair_keeps_order() {
        let p = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
        assert_eq!(split_pair(&p), ([1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]));
    }
}
