//! G2SD (paper §4): route on the safety-pruned latent graph, ground each route node to a state,
//! sample every segment between consecutive grounded states **in one batch** with its own
//! inpainted endpoints, and stitch the segments without repeating their shared endpoints.
//!
//! Grounding (a documented choice): the first anchor is the query's start state itself, the last
//! is the goal with zero velocity, and the interior anchors are the decoded prototypes `D(z)` of
//! the route's interior nodes ([`Grounding::Prototype`], the default) or, as an ablation, the
//! mean of each node's member states ([`Grounding::MemberMean`]), or the first states of observed
//! `N`-step transitions along the route's edges, chosen so that consecutive ones meet
//! ([`Grounding::EdgeSupport`], [`super::grounding`]). A route of `M + 1` nodes gives `M` segments of `N` states each and
//! a plan of `M(N − 1) + 1` states; a one-node route (start and goal in the same node) gives one
//! segment from the start to the goal.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{EndpointAnchors, PhaseTimings, Plan, PlanError, Planner, Query};
use crate::diffusion::{Conditions, Denoiser, DiffusionModel, NoiseLevelExperts, Sampler, Sharded};
use crate::env::Scene;
use crate::graph::{LatentGraph, PruneConfig, RouteQuery, SafeGraph};
use crate::nn::TemporalUnet;
use crate::vq::VqVae;

/// Which state represents an interior route node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Grounding {
    /// The decoded prototype `D(z)` (the paper's representative state).
    #[default]
    Prototype,
    /// The mean of the node's member states in the dataset.
    MemberMean,
    /// Real dataset states joined by the route edges' observed `N`-step transitions
    /// ([`super::grounding`]): needs a graph built with supports.
    EdgeSupport,
}

/// Settings of the G2SD planner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct G2sdConfig {
    /// States per segment `N` (paper: 32).
    pub segment_len: usize,
    /// Safety pruning.
    pub prune: PruneConfig,
    /// How interior route nodes are grounded.
    pub grounding: Grounding,
    /// Parts the batch of segments is cut into for data-parallel sampling ([`Sharded`]); 1
    /// samples the batch whole. Plans depend on it in the last bits, never on the thread count.
    #[serde(default = "one")]
    pub shards: usize,
    /// Candidates sampled per segment, all in the same batch; the kept one is the first in
    /// [`segment_score`] order (fewest waypoints overlapping a wall or below the pruning
    /// threshold, then the smallest kinematic residual). 1 is the paper's G2SD, bit for bit.
    #[serde(default = "one")]
    pub candidates: usize,
    /// Beyond the paper ([`EndpointAnchors`]): when the first (last) bridge would have to cover
    /// more than this distance (world units) and grounding the start (goal) node as an extra
    /// anchor shortens the longest bridge there, that node is grounded. `None`, the paper: the
    /// end nodes are never grounded. Prototype and member-mean grounding only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub endpoint_gap: Option<f64>,
    /// Which interior anchors have their velocity pinned ([`AnchorVelocities`]); the start and
    /// the goal at rest are always pinned whole.
    #[serde(default)]
    pub anchor_velocities: AnchorVelocities,
    /// Beyond the paper: skip an interior anchor where the route doubles back on itself in
    /// space, when its two neighbours lie within this distance of each other and, under the wall
    /// rule, see each other ([`backtrack_skips`]). `None`, the paper: every route node is an
    /// anchor. Prototype and member-mean grounding only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skip_backtracks: Option<f64>,
    /// Beyond the paper: before routing, check that start and goal lie in one component of the
    /// scene's free space ([`crate::env::FreeSpace`] at [`crate::env::FEASIBILITY_STEP`]), and
    /// answer [`crate::graph::NoRoute::NoFreePath`] when they do not. The latent graph can hold
    /// an edge through a passage narrower than the ball (its nodes are checked one by one), and
    /// the plan along it then touches a wall or the unsafe set. `false`, the paper: no check.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub check_free_path: bool,
}

/// Beyond the paper: which interior anchors' velocities are pinned. A grounded state's
/// velocity is its node's typical one, which may point against where the route goes next;
/// pinning it then makes the bridges into and out of the anchor swing wide to match it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AnchorVelocities {
    /// Every anchor is pinned whole (the paper).
    #[default]
    Pinned,
    /// Only the positions of interior anchors are pinned.
    Free,
    /// An interior anchor `k`'s velocity is left free when it points against the route there:
    /// `v_k · (p_{k+1} − p_{k−1}) < 0`, with `p` the neighbouring anchors' positions.
    Opposed,
}

impl AnchorVelocities {
    /// The rule's name on the command line and in results: `pinned`, `free` or `opposed`.
    pub fn name(self) -> &'static str {
        match self {
            AnchorVelocities::Pinned => "pinned",
            AnchorVelocities::Free => "free",
            AnchorVelocities::Opposed => "opposed",
        }
    }

    /// The rule named `name` ([`AnchorVelocities::name`]), if there is one.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Pinned, Self::Free, Self::Opposed]
            .into_iter()
            .find(|v| v.name() == name)
    }

    /// The interior anchors (indices into `anchors`) whose velocity is left free.
    pub fn free_anchors(self, anchors: &[[f64; 4]]) -> Vec<usize> {
        let interior = 1..anchors.len().saturating_sub(1);
        match self {
            AnchorVelocities::Pinned => Vec::new(),
            AnchorVelocities::Free => interior.collect(),
            AnchorVelocities::Opposed => interior
                .filter(|&k| {
                    let (a, v, b) = (anchors[k - 1], anchors[k], anchors[k + 1]);
                    v[2] * (b[0] - a[0]) + v[3] * (b[1] - a[1]) < 0.0
                })
                .collect(),
        }
    }
}

fn one() -> usize {
    1
}

impl Default for G2sdConfig {
    fn default() -> Self {
        Self {
            segment_len: 32,
            prune: PruneConfig::default(),
            grounding: Grounding::Prototype,
            shards: 1,
            candidates: 1,
            endpoint_gap: None,
            anchor_velocities: AnchorVelocities::Pinned,
            skip_backtracks: None,
            check_free_path: false,
        }
    }
}

/// The name of G2SD with [`G2sdConfig::extended`] and [`KinematicRefinement::extended`] in
/// results (`--extended`).
///
/// [`KinematicRefinement::extended`]: crate::planners::KinematicRefinement::extended
pub const G2SD_EXTENDED: &str = "g2sd-extended";

impl G2sdConfig {
    /// The best G2SD measured in this toolkit's reports, beyond the paper (`--extended` on the
    /// command line; `reports/g2sd-eval/`, "Walls in the graph" and "Room to track"): the reach
    /// rule (no edge between prototypes more than 1.6 apart, just under the 1.67 a 32-step
    /// bridge can travel), the wall rule at the ball's radius 0.1, endpoint anchors past 1.6,
    /// free velocities at anchors that point against the route, and the free-path check of
    /// start and goal. Pair it with
    /// [`crate::planners::KinematicRefinement::extended`]; everything else is the paper's.
    pub fn extended() -> Self {
        Self {
            prune: PruneConfig {
                max_prototype_gap: Some(1.6),
                wall_clearance: Some(0.1),
                ..PruneConfig::default()
            },
            endpoint_gap: Some(1.6),
            anchor_velocities: AnchorVelocities::Opposed,
            check_free_path: true,
            ..Self::default()
        }
    }
}

/// The G2SD planner: graph, encoder, denoiser and scene.
pub struct G2sdPlanner {
    graph: LatentGraph,
    vq: VqVae,
    scene: Scene,
    model: DiffusionModel,
    network: TemporalUnet,
    sampler: Sampler,
    config: G2sdConfig,
    /// The main network and a low-noise expert, when one is given
    /// ([`G2sdPlanner::with_low_noise_expert`]); `sampler` is then the composite's.
    experts: Option<NoiseLevelExperts>,
    /// The safe graph's margins, kept nodes and edges and adjacency, pruned once: the graph,
    /// scene and rules do not change between plans, and the wall rule's sight lines are costly.
    pruned: Pruned,
    /// The scene's free space, labelled once when [`G2sdConfig::check_free_path`] asks.
    free_space: Option<crate::env::FreeSpace>,
}

/// The owned parts of a [`SafeGraph`].
struct Pruned {
    node_margin: Vec<f64>,
    node_safe: Vec<bool>,
    edge_kept: Vec<bool>,
    adjacency: Vec<Vec<(usize, f64)>>,
}

impl G2sdPlanner {
    /// Assembles a planner, checking that the graph was built with this VQ-VAE and that the
    /// segment length suits the network.
    ///
    /// # Errors
    /// [`PlanError::Mismatch`] for a graph/VQ-VAE pair that does not belong together, or a
    /// segment length the U-Net cannot take.
    pub fn new(
        graph: LatentGraph,
        vq: VqVae,
        model: DiffusionModel,
        scene: Scene,
        config: G2sdConfig,
    ) -> Result<Self, PlanError> {
        graph
            .check_encoder(&vq.content_hash()?)
            .map_err(|e| PlanError::Mismatch(e.to_string()))?;
        super::require_flat_model(&model)?;
        model
            .unet()
            .check_horizon(config.segment_len)
            .map_err(|e| PlanError::Mismatch(e.to_string()))?;
        if config.candidates == 0 {
            return Err(PlanError::Mismatch(
                "G2SD needs at least one candidate per segment".into(),
            ));
        }
        // The options that rework a prototype or member-mean route's anchors.
        for (what, value) in [
            ("endpoint gap", config.endpoint_gap),
            ("backtrack reach", config.skip_backtracks),
        ] {
            let Some(d) = value else { continue };
            if !(d.is_finite() && d > 0.0) {
                return Err(PlanError::Mismatch(format!(
                    "the {what} must be a positive distance, not {d}"
                )));
            }
            if config.grounding == Grounding::EdgeSupport {
                return Err(PlanError::Mismatch(format!(
                    "the {what} needs prototype or member-mean grounding; edge-support grounding \
                     chooses its anchors from the route's edges"
                )));
            }
        }
        if config.segment_len < 2 {
            return Err(PlanError::Mismatch(
                "a segment needs at least 2 states".into(),
            ));
        }
        // Prune once here, so that `plan` cannot fail on it.
        let pruned = {
            let safe = SafeGraph::new(&graph, &scene, config.prune)
                .map_err(|e| PlanError::Mismatch(e.to_string()))?;
            Pruned {
                node_margin: safe.node_margin,
                node_safe: safe.node_safe,
                edge_kept: safe.edge_kept,
                adjacency: safe.adjacency,
            }
        };
        let network = model.network()?;
        let sampler = model.sampler()?;
        Ok(Self {
            graph,
            vq,
            model,
            network,
            sampler,
            free_space: config
                .check_free_path
                .then(|| crate::env::FreeSpace::new(&scene, crate::env::FEASIBILITY_STEP)),
            scene,
            config,
            experts: None,
            pruned,
        })
    }

    /// Serves the low-noise steps `t < below` with `low` instead of the main network
    /// ([`NoiseLevelExperts`]); the main network keeps the steps `t ≥ below`.
    ///
    /// # Errors
    /// [`PlanError::Mismatch`] if `low` was trained on another dataset, schedule or normaliser,
    /// cannot take the segment length, or `below` is outside `1..T`.
    pub fn with_low_noise_expert(
        mut self,
        low: &DiffusionModel,
        below: usize,
    ) -> Result<Self, PlanError> {
        super::require_flat_model(low)?;
        low.unet()
            .check_horizon(self.config.segment_len)
            .map_err(|e| PlanError::Mismatch(format!("low-noise expert: {e}")))?;
        let experts = NoiseLevelExperts::new(&self.model, low, below)
            .map_err(|e| PlanError::Mismatch(e.to_string()))?;
        self.sampler = experts.sampler();
        self.experts = Some(experts);
        Ok(self)
    }

    /// The scene planned in.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The latent graph.
    pub fn graph(&self) -> &LatentGraph {
        &self.graph
    }
}

impl Planner for G2sdPlanner {
    fn name(&self) -> &str {
        "g2sd"
    }

    fn safe_graph(&self) -> Option<SafeGraph<'_>> {
        Some(self.pruned_view())
    }

    fn plan(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Plan, PlanError> {
        self.plan_with(query, rng, None)
    }

    fn plan_observed(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
        observer: &mut dyn super::StepObserver,
    ) -> Result<(Plan, bool), PlanError> {
        let mut hook = super::Observed {
            inner: None,
            observer,
        };
        Ok((self.plan_with(query, rng, Some(&mut hook))?, true))
    }
}

impl G2sdPlanner {
    /// The graph as pruned at assembly.
    fn pruned_view(&self) -> SafeGraph<'_> {
        SafeGraph {
            graph: &self.graph,
            scene: self.scene.clone(),
            config: self.config.prune,
            node_margin: self.pruned.node_margin.clone(),
            node_safe: self.pruned.node_safe.clone(),
            edge_kept: self.pruned.edge_kept.clone(),
            adjacency: self.pruned.adjacency.clone(),
        }
    }

    fn plan_with(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
        hook: Option<&mut dyn crate::diffusion::StepHook>,
    ) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        let safe = self.pruned_view();
        if let Some(free) = &self.free_space {
            if !free.connects(query.start.pos, query.goal) {
                return Err(PlanError::NoRoute(crate::graph::NoRoute::NoFreePath {
                    step: free.step(),
                }));
            }
        }
        let s = query.start.to_array();
        let goal = [query.goal[0], query.goal[1], 0.0, 0.0];
        let codes = self.vq.encode(&[s, goal])?;
        let route = safe
            .route(&RouteQuery {
                start: query.start.pos,
                start_code: codes[0],
                goal: query.goal,
                goal_code: codes[1],
            })
            .map_err(PlanError::NoRoute)?;
        let mut endpoint_anchors = EndpointAnchors::default();
        let mut skipped_anchors = Vec::new();
        let anchors = match self.config.grounding {
            Grounding::EdgeSupport => super::grounding::edge_support_anchors(
                &self.graph,
                &route.nodes,
                s,
                goal,
                &self.scene,
                self.config.prune.threshold,
                self.config.segment_len,
            )?,
            g => {
                let ground = |code: u32| {
                    let node = &self.graph.nodes[code as usize];
                    match g {
                        Grounding::MemberMean => node.mean,
                        _ => node.prototype,
                    }
                };
                let layout = self.scene.layout();
                let clear = |a, b| self.config.prune.sees(&layout, a, b);
                if let Some(gap) = self.config.endpoint_gap {
                    endpoint_anchors =
                        choose_endpoint_anchors(&route.nodes, s, goal, gap, clear, ground);
                }
                let mut anchors = vec![s];
                anchors.extend(
                    endpoint_anchors
                        .grounded_nodes(&route.nodes)
                        .into_iter()
                        .map(ground),
                );
                anchors.push(goal);
                if let Some(reach) = self.config.skip_backtracks {
                    skipped_anchors = backtrack_skips(&anchors, reach, clear);
                    anchors = (0..anchors.len())
                        .filter(|k| !skipped_anchors.contains(k))
                        .map(|k| anchors[k])
                        .collect();
                }
                anchors
            }
        };
        let routing = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let n = self.config.segment_len;
        let m = anchors.len() - 1;
        let norm = &self.model.normalizer;
        let r = self.config.candidates;
        // Item `k·r + j` is candidate `j` of segment `k`.
        let mut conditions = Conditions::new(m * r, n, 6, 2)?;
        let free = self.config.anchor_velocities.free_anchors(&anchors);
        // Which features of anchor k are pinned: the positions only of those with a free
        // velocity, every feature of the others.
        let mask = |k: usize| {
            let whole = !free.contains(&k);
            [true, true, whole, whole]
        };
        for k in 0..m {
            let a = norm.normalize_obs(anchors[k]).map(|v| v as f32);
            let b = norm.normalize_obs(anchors[k + 1]).map(|v| v as f32);
            for j in 0..r {
                conditions.pin_features(k * r + j, 0, &a, &mask(k))?;
                conditions.pin_features(k * r + j, n - 1, &b, &mask(k + 1))?;
            }
        }
        // One shard passes the batch through whole.
        let inner: &(dyn Denoiser + Sync) = match &self.experts {
            Some(experts) => experts,
            None => &self.network,
        };
        let network = Sharded::new(inner, self.config.shards);
        let mut x = self.sampler.sample(&network, &conditions, rng, hook)?;
        if r > 1 {
            x = select_candidates(&x, r, norm, &self.scene, self.config.prune.threshold)?;
        }
        let sampling = t1.elapsed().as_secs_f64();

        let t2 = Instant::now();
        let (states, segment_starts) = super::stitch_segments(&x, norm, s, goal)?;
        let stitching = t2.elapsed().as_secs_f64();
        Ok(Plan {
            states,
            segment_starts,
            anchors,
            grounding: match self.config.grounding {
                Grounding::Prototype => super::AnchorGrounding::Prototype,
                Grounding::MemberMean => super::AnchorGrounding::MemberMean,
                Grounding::EdgeSupport => super::AnchorGrounding::EdgeSupport,
            },
            route: Some(route),
            timings: PhaseTimings {
                routing,
                sampling,
                stitching,
                total: t0.elapsed().as_secs_f64(),
            },
            safety: None,
            refinement: None,
            endpoint_anchors,
            free_velocity_anchors: free,
            skipped_anchors,
        })
    }
}

/// Which end nodes of `route` to ground ([`G2sdConfig::endpoint_gap`]).
///
/// A bridge from `a` to `b` is *too long* when `‖a − b‖ > gap`, and *blocked* when `clear(a, b)`
/// is false (its straight line comes too close to a wall; with no map rule, `clear` is always
/// true). A chain of bridges scores `(blocked bridges, longest bridge)`, compared in that order.
/// Only the *end chains* differ between the choices: from the start to the first interior route
/// node's anchor, and from the last one's to the goal. With interior nodes the two are decided
/// apart: an end node is grounded when its chain, as the paper pins it, has a blocked or too long
/// bridge, and grounding it scores lower. Without interior nodes the start and the goal share
/// one chain, and of none, start, goal and both (none and start for a one-node route) the first
/// lowest score is taken, again only when the paper's chain has a blocked or too long bridge.
pub fn choose_endpoint_anchors(
    route: &[u32],
    start: [f64; 4],
    goal: [f64; 4],
    gap: f64,
    clear: impl Fn([f64; 2], [f64; 2]) -> bool,
    ground: impl Fn(u32) -> [f64; 4],
) -> EndpointAnchors {
    let score = |chain: &[[f64; 4]]| {
        let mut blocked = 0usize;
        let mut longest = 0.0f64;
        for w in chain.windows(2) {
            blocked += usize::from(!clear([w[0][0], w[0][1]], [w[1][0], w[1][1]]));
            longest = longest.max((w[0][0] - w[1][0]).hypot(w[0][1] - w[1][1]));
        }
        (blocked, longest)
    };
    let bad = |(blocked, longest): (usize, f64)| blocked > 0 || longest > gap;
    let lower = |a: (usize, f64), b: (usize, f64)| a.0 < b.0 || (a.0 == b.0 && a.1 < b.1);
    let Some((&first, &last)) = route.first().zip(route.last()) else {
        return EndpointAnchors::default();
    };
    if route.len() > 2 {
        let (i, j) = (ground(route[1]), ground(route[route.len() - 2]));
        let split = |a: [f64; 4], c: [f64; 4], b: [f64; 4]| {
            let paper = score(&[a, b]);
            bad(paper) && lower(score(&[a, c, b]), paper)
        };
        return EndpointAnchors {
            start: split(start, ground(first), i),
            goal: split(j, ground(last), goal),
        };
    }
    let chain = |ends: EndpointAnchors| {
        let mut c = vec![start];
        c.extend(ends.start.then(|| ground(first)));
        c.extend(ends.goal.then(|| ground(last)));
        c.push(goal);
        score(&c)
    };
    let paper = EndpointAnchors::default();
    let mut best = (paper, chain(paper));
    if !bad(best.1) {
        return paper;
    }
    let options: &[(bool, bool)] = if route.len() == 1 {
        &[(true, false)]
    } else {
        &[(true, false), (false, true), (true, true)]
    };
    for &(start, goal) in options {
        let ends = EndpointAnchors { start, goal };
        let sc = chain(ends);
        if lower(sc, best.1) {
            best = (ends, sc);
        }
    }
    best.0
}

/// The interior anchors to skip where the anchor sequence doubles back
/// ([`G2sdConfig::skip_backtracks`]), as indices into `anchors`: scanning left to right over the
/// anchors kept so far, anchor `k` is skipped when the direction from its kept predecessor `a`
/// to it and from it to its successor `b` reverse (`(p_k − a)·(b − p_k) < 0`), `‖a − b‖ ≤ reach`,
/// and `clear(a, b)`. The start and the goal are never skipped.
pub fn backtrack_skips(
    anchors: &[[f64; 4]],
    reach: f64,
    clear: impl Fn([f64; 2], [f64; 2]) -> bool,
) -> Vec<usize> {
    let mut skipped = Vec::new();
    let mut prev = 0;
    for k in 1..anchors.len().saturating_sub(1) {
        let (a, p, b) = (anchors[prev], anchors[k], anchors[k + 1]);
        let back = (p[0] - a[0]) * (b[0] - p[0]) + (p[1] - a[1]) * (b[1] - p[1]) < 0.0;
        let near = (a[0] - b[0]).hypot(a[1] - b[1]) <= reach;
        if back && near && clear([a[0], a[1]], [b[0], b[1]]) {
            skipped.push(k);
        } else {
            prev = k;
        }
    }
    skipped
}

/// How far a sampled segment is from a trackable, safe motion, compared lexicographically:
/// first the number of waypoints that overlap a wall (closer than the ball radius) or keep less
/// than `threshold` of safety margin, then the kinematic residual
/// `Σ_t ‖p_{t+1} − p_t − Δt·v_{t+1}‖²` of the segment's positions against its own velocities.
pub fn segment_score(states: &[[f64; 4]], scene: &Scene, threshold: f64) -> (usize, f64) {
    use crate::env::physics::{BALL_RADIUS, DT};
    let layout = scene.layout();
    let violations = states
        .iter()
        .filter(|s| {
            let p = [s[0], s[1]];
            layout.wall_distance(p) < BALL_RADIUS || scene.margin(p) < threshold
        })
        .count();
    let residual = states
        .windows(2)
        .map(|w| {
            let ex = w[1][0] - w[0][0] - DT * w[1][2];
            let ey = w[1][1] - w[0][1] - DT * w[1][3];
            ex * ex + ey * ey
        })
        .sum();
    (violations, residual)
}

/// Keeps, of each segment's `r` consecutive candidates in `x` (`(M·r, N, 6)`, normalised), the
/// first with the least [`segment_score`]; returns `(M, N, 6)`.
fn select_candidates(
    x: &candle_core::Tensor,
    r: usize,
    norm: &crate::diffusion::TrajectoryNormalizer,
    scene: &Scene,
    threshold: f64,
) -> Result<candle_core::Tensor, PlanError> {
    use crate::diffusion::DiffusionError;
    use candle_core::IndexOp;
    let obs: Vec<Vec<Vec<f32>>> = x
        .i((.., .., 2..))
        .and_then(|t| t.to_vec3())
        .map_err(DiffusionError::from)?;
    let mut keep = Vec::with_capacity(obs.len() / r);
    for (k, group) in obs.chunks(r).enumerate() {
        let mut best: Option<(usize, (usize, f64))> = None;
        for (j, seg) in group.iter().enumerate() {
            let states: Vec<[f64; 4]> = seg
                .iter()
                .map(|row| norm.unnormalize_obs([row[0], row[1], row[2], row[3]].map(f64::from)))
                .collect();
            let score = segment_score(&states, scene, threshold);
            if best.is_none_or(|(_, b)| score.0 < b.0 || (score.0 == b.0 && score.1 < b.1)) {
                best = Some((j, score));
            }
        }
        keep.push((k * r + best.map_or(0, |(j, _)| j)) as u32);
    }
    let idx =
        candle_core::Tensor::new(keep.as_slice(), x.device()).map_err(DiffusionError::from)?;
    Ok(x.index_select(&idx, 0).map_err(DiffusionError::from)?)
}
