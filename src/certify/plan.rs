//! Plan certificates: the route certificate extended with the continuous plan.
//!
//! A plan certificate states a planner's whole output: the states it will be tracked along, the
//! index where each segment starts, the anchor states the segments were pinned to, how interior
//! anchors were grounded, every state's safety margin, and (for graph planners) the route
//! certificate. The checker [`check_plan`] verifies, with its own arithmetic:
//! 1. **route**: the embedded route certificate passes [`super::check_route`], and the query's
//!    start and goal are the route's;
//! 2. **anchors**: the first anchor is the query's start, the last is the goal at rest, and each
//!    interior anchor is the graph's grounded state (prototype or member mean) of the matching
//!    interior route node, exactly (the graph file holds the same `f64` values); when the plan
//!    states that the route's end nodes are grounded too
//!    ([`crate::planners::EndpointAnchors`]), the start node's state comes first and the goal
//!    node's last, and the route is the same;
//! 3. **endpoints**: the plan starts at the first anchor, each joint between segments is its
//!    anchor (in position only, for the interior anchors stated as having a free velocity), and the
//!    plan ends at the last, to [`ENDPOINT_TOL`]. For a plan that went through
//!    the kinematic refinement ([`crate::planners::refine`]) the joints are not anchors; the
//!    claim is then its start and end, and **kinematics**: the stated refinement settings are
//!    valid, every velocity after the first is the Euler difference `(p_j − p_{j−1})/Δt` of its
//!    positions, and no speed exceeds the stated top speed;
//! 4. **margins**: each stated margin is the scene's margin at that state's position, and the
//!    stated minimum (Safety-SPEC) is their minimum;
//! 5. **safety**: no plan state has a negative margin;
//! 6. **walls**: no plan position lies within the ball radius of a wall box, by the checker's
//!    own clamp-to-box distance over the layout's wall cells.
//!
//! A certificate that states the truth about an unsafe plan fails at claim 5 or 6: a valid
//! certificate is a proof that the plan is safe, not only that it is described correctly.

use serde::{Deserialize, Serialize};

use super::{RouteCertificate, Verdict, check_route};
use crate::env::layout::{CELL_CENTRE_OFFSET, Cell, WALL_HALF_SIZE};
use crate::env::physics::BALL_RADIUS;
use crate::env::physics::DT;
use crate::env::{Scene, State};
use crate::graph::LatentGraph;
use crate::planners::{AnchorGrounding, EndpointAnchors, KinematicRefinement, Plan};

/// Value of the `format` field of a plan certificate.
pub const PLAN_CERTIFICATE_FORMAT: &str = "g2sd-plan-certificate/1";

/// How far a segment's end may lie from its anchor, in world units. The sampler pins both ends
/// in normalised `f32` coordinates and the plan is unnormalised afterwards: positions span about
/// 7 units mapped onto [−1, 1] and velocities about 10, so the round trip moves a value by at
/// most a few `f32` ulps of 3.5–5 units (≈ 1e-6); 1e-5 leaves room for that and nothing else.
pub const ENDPOINT_TOL: f64 = 1e-5;

/// A plan certificate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanCertificate {
    /// [`PLAN_CERTIFICATE_FORMAT`].
    pub format: String,
    /// The planner.
    pub method: String,
    /// Scene name.
    pub scene: String,
    /// SHA-256 of the scene's canonical JSON.
    pub scene_hash: String,
    /// Query start state `(x, y, vx, vy)`.
    pub start: [f64; 4],
    /// Query goal position.
    pub goal: [f64; 2],
    /// The route certificate, for planners that route on the graph.
    pub route: Option<RouteCertificate>,
    /// How interior anchors were grounded.
    pub grounding: AnchorGrounding,
    /// The anchors, start first and goal last.
    pub anchors: Vec<[f64; 4]>,
    /// Index in `states` of each segment's first own state: 0, then the state after each joint
    /// (stitched segments share their ends, so anchor `k ≥ 1` is the state at
    /// `segment_starts[k] − 1`).
    pub segment_starts: Vec<usize>,
    /// The plan's states.
    pub states: Vec<[f64; 4]>,
    /// The scene's margin at each state's position.
    pub margins: Vec<f64>,
    /// The minimum margin (the plan's Safety-SPEC).
    pub min_margin: f64,
    /// The ball radius wall clearance is checked against.
    pub ball_radius: f64,
    /// The kinematic refinement the plan went through, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refinement: Option<KinematicRefinement>,
    /// Which of the route's end nodes are grounded as anchors too (beyond the paper).
    #[serde(default, skip_serializing_if = "EndpointAnchors::is_none")]
    pub endpoint_anchors: EndpointAnchors,
    /// The interior anchors of which only the position was pinned: their joints are checked in
    /// position only.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub free_velocity_anchors: Vec<usize>,
    /// Positions, among the grounded anchors, of the interior ones skipped where the route
    /// doubled back: the stated anchors are the grounded ones without them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub skipped_anchors: Vec<usize>,
    /// The code version that issued it.
    pub issued_by: String,
}

impl PlanCertificate {
    /// Issues the certificate of `plan` for the query `start → goal` on `scene`, with the
    /// route certificate of graph planners; the anchors' grounding is the plan's own.
    pub fn issue(
        method: &str,
        scene: &Scene,
        start: &State,
        goal: [f64; 2],
        plan: &Plan,
        route: Option<RouteCertificate>,
    ) -> Self {
        let margins: Vec<f64> = plan
            .states
            .iter()
            .map(|s| scene.margin([s[0], s[1]]))
            .collect();
        Self {
            format: PLAN_CERTIFICATE_FORMAT.into(),
            method: method.into(),
            scene: scene.name.clone(),
            scene_hash: crate::graph::scene_hash(scene),
            start: start.to_array(),
            goal,
            route,
            grounding: plan.grounding,
            anchors: plan.anchors.clone(),
            segment_starts: plan.segment_starts.clone(),
            states: plan.states.clone(),
            min_margin: margins.iter().copied().fold(f64::INFINITY, f64::min),
            margins,
            ball_radius: BALL_RADIUS,
            refinement: plan.refinement,
            endpoint_anchors: plan.endpoint_anchors,
            free_velocity_anchors: plan.free_velocity_anchors.clone(),
            skipped_anchors: plan.skipped_anchors.clone(),
            issued_by: crate::io::code_version(),
        }
    }
}

fn ok() -> Verdict {
    Verdict {
        valid: true,
        failed_claim: None,
        detail: None,
    }
}

/// The distance from `p` to the closed square of half-size `h` around `c`, by clamping.
pub(super) fn box_distance(p: [f64; 2], c: [f64; 2], h: f64) -> f64 {
    let qx = p[0].clamp(c[0] - h, c[0] + h);
    let qy = p[1].clamp(c[1] - h, c[1] + h);
    ((p[0] - qx).powi(2) + (p[1] - qy).powi(2)).sqrt()
}

/// The centres of the scene's wall boxes, from the layout's grid of cells.
pub(super) fn wall_centres(scene: &Scene) -> Vec<[f64; 2]> {
    scene
        .layout()
        .cells_of(Cell::Wall)
        .into_iter()
        .map(|(r, c)| [r as f64 - CELL_CENTRE_OFFSET, c as f64 - CELL_CENTRE_OFFSET])
        .collect()
}

/// Checks a plan certificate against the scene it names and, for a routed plan, the graph.
pub fn check_plan(cert: &PlanCertificate, graph: Option<&LatentGraph>, scene: &Scene) -> Verdict {
    if cert.format != PLAN_CERTIFICATE_FORMAT {
        return Verdict::fail(
            "format",
            format!(
                "format {:?} is not {PLAN_CERTIFICATE_FORMAT:?}",
                cert.format
            ),
        );
    }
    if cert.scene != scene.name || cert.scene_hash != crate::graph::scene_hash(scene) {
        return Verdict::fail(
            "hashes",
            format!(
                "the certificate is for scene {:?} (hash {}), not the given {:?}",
                cert.scene, cert.scene_hash, scene.name
            ),
        );
    }
    let n = cert.states.len();
    if n == 0 || cert.margins.len() != n {
        return Verdict::fail(
            "format",
            format!("{n} states with {} margins", cert.margins.len()),
        );
    }
    if let Some(v) = check_route_part(cert, graph, scene) {
        return v;
    }
    if let Some(v) = check_anchors(cert, graph) {
        return v;
    }
    let endpoints = match &cert.refinement {
        None => check_endpoints(cert),
        Some(r) => check_refined(cert, r),
    };
    if let Some(v) = endpoints {
        return v;
    }
    for (i, (s, &m)) in cert.states.iter().zip(&cert.margins).enumerate() {
        let own = scene.margin([s[0], s[1]]);
        if !(own == m || (own - m).abs() <= 1e-12 * (1.0 + own.abs())) {
            return Verdict::fail(
                "margins",
                format!("state {i}: stated margin {m}, recomputed {own}"),
            );
        }
    }
    let min = cert.margins.iter().copied().fold(f64::INFINITY, f64::min);
    if min != cert.min_margin {
        return Verdict::fail(
            "margins",
            format!(
                "stated minimum margin {}, recomputed {min}",
                cert.min_margin
            ),
        );
    }
    if let Some(i) = cert.margins.iter().position(|&m| m.is_nan() || m < 0.0) {
        return Verdict::fail(
            "safety",
            format!(
                "state {i} at ({:.4}, {:.4}) has margin {} < 0: it overlaps an unsafe set",
                cert.states[i][0], cert.states[i][1], cert.margins[i]
            ),
        );
    }
    if cert.ball_radius.is_nan() || cert.ball_radius < BALL_RADIUS {
        return Verdict::fail(
            "walls",
            format!(
                "wall clearance stated for radius {}, below the ball's {BALL_RADIUS}",
                cert.ball_radius
            ),
        );
    }
    let walls = wall_centres(scene);
    for (i, s) in cert.states.iter().enumerate() {
        let p = [s[0], s[1]];
        if let Some(w) = walls
            .iter()
            .find(|&&w| box_distance(p, w, WALL_HALF_SIZE) < cert.ball_radius)
        {
            return Verdict::fail(
                "walls",
                format!(
                    "state {i} at ({:.4}, {:.4}) is within {} of the wall box centred at \
                     ({:.1}, {:.1})",
                    p[0], p[1], cert.ball_radius, w[0], w[1]
                ),
            );
        }
    }
    ok()
}

fn check_route_part(
    cert: &PlanCertificate,
    graph: Option<&LatentGraph>,
    scene: &Scene,
) -> Option<Verdict> {
    let route = cert.route.as_ref()?;
    let Some(graph) = graph else {
        return Some(Verdict::fail(
            "route",
            "the plan has a route certificate but no graph was given to check it".into(),
        ));
    };
    let v = check_route(route, graph, scene);
    if !v.valid {
        return Some(Verdict::fail(
            &format!("route.{}", v.failed_claim.unwrap_or_default()),
            v.detail.unwrap_or_default(),
        ));
    }
    if route.start != [cert.start[0], cert.start[1]] || route.goal != cert.goal {
        return Some(Verdict::fail(
            "route",
            format!(
                "the route answers {:?} → {:?}, the plan {:?} → {:?}",
                route.start, route.goal, cert.start, cert.goal
            ),
        ));
    }
    None
}

fn check_anchors(cert: &PlanCertificate, graph: Option<&LatentGraph>) -> Option<Verdict> {
    let a = &cert.anchors;
    let goal = [cert.goal[0], cert.goal[1], 0.0, 0.0];
    if a.len() < 2 || a[0] != cert.start || a[a.len() - 1] != goal {
        return Some(Verdict::fail(
            "anchors",
            format!(
                "the anchors must run from the start {:?} to the goal at rest {goal:?}; got {} \
                 anchors from {:?} to {:?}",
                cert.start,
                a.len(),
                a.first(),
                a.last()
            ),
        ));
    }
    let interior = &a[1..a.len() - 1];
    match (&cert.route, cert.grounding) {
        (None, _) if !cert.endpoint_anchors.is_none() => Some(Verdict::fail(
            "anchors",
            "end nodes stated as grounded without a route to ground them on".to_string(),
        )),
        (None, AnchorGrounding::None) if interior.is_empty() => None,
        (None, AnchorGrounding::Sampled) => None,
        (None, g) => Some(Verdict::fail(
            "anchors",
            format!(
                "{} interior anchors grounded as {g:?} without a route to ground them on",
                interior.len()
            ),
        )),
        (Some(route), g) => {
            let nodes = &route.route;
            let ends = cert.endpoint_anchors;
            if !ends.is_none() && g == AnchorGrounding::EdgeSupport {
                return Some(Verdict::fail(
                    "anchors",
                    "end nodes stated as grounded on an edge-support plan, which grounds only \
                     interior nodes"
                        .to_string(),
                ));
            }
            // The checker's own list of grounded nodes, not the planner's.
            let mut grounded: Vec<u32> = Vec::with_capacity(nodes.len());
            if ends.start {
                grounded.extend(nodes.first());
            }
            if nodes.len() > 2 {
                grounded.extend_from_slice(&nodes[1..nodes.len() - 1]);
            }
            if ends.goal {
                grounded.extend(nodes.last());
            }
            // Skipped anchors: positions 1..=grounded.len() among start, grounded, goal.
            let skipped = &cert.skipped_anchors;
            if !skipped.is_empty() {
                let n = grounded.len();
                if g == AnchorGrounding::EdgeSupport
                    || skipped.windows(2).any(|w| w[0] >= w[1])
                    || skipped.iter().any(|&k| k == 0 || k > n)
                {
                    return Some(Verdict::fail(
                        "anchors",
                        format!(
                            "skipped anchors {skipped:?} must be increasing positions among the \
                             {n} grounded interior anchors of a prototype or member-mean plan"
                        ),
                    ));
                }
                grounded = grounded
                    .into_iter()
                    .enumerate()
                    .filter(|(i, _)| skipped.binary_search(&(i + 1)).is_err())
                    .map(|(_, c)| c)
                    .collect();
            }
            if interior.len() != grounded.len() {
                return Some(Verdict::fail(
                    "anchors",
                    format!(
                        "{} anchors for a route of {} nodes with end nodes grounded {:?}: expected {}",
                        a.len(),
                        nodes.len(),
                        ends,
                        grounded.len() + 2
                    ),
                ));
            }
            // `check_route_part` has refused a route without a graph.
            let graph = graph?;
            for (k, (anchor, &code)) in interior.iter().zip(&grounded).enumerate() {
                let Some(node) = graph.nodes.get(code as usize) else {
                    return Some(Verdict::fail(
                        "anchors",
                        format!("route node {code} is not in the graph"),
                    ));
                };
                let expected = match g {
                    AnchorGrounding::Prototype => node.prototype,
                    AnchorGrounding::MemberMean => node.mean,
                    AnchorGrounding::EdgeSupport => {
                        // No end nodes here, so interior anchor k is route node k + 1.
                        let next = nodes[k + 2];
                        // The checker's own lookup (a scan), not the planner's.
                        let supported = graph
                            .edges
                            .iter()
                            .filter(|e| e.from == code && e.to == next)
                            .flat_map(|e| &e.support)
                            .any(|p| (0..4).all(|i| f64::from(p[i]) == anchor[i]));
                        if supported || node.prototype == *anchor {
                            continue;
                        }
                        return Some(Verdict::fail(
                            "anchors",
                            format!(
                                "anchor {} is {anchor:?}, which is neither the first state of a \
                                 stored supporting pair of edge {code} → {next} nor node {code}'s \
                                 prototype",
                                k + 1
                            ),
                        ));
                    }
                    AnchorGrounding::None | AnchorGrounding::Sampled => {
                        return Some(Verdict::fail(
                            "anchors",
                            format!("a routed plan's interior anchors stated as {g:?}"),
                        ));
                    }
                };
                if *anchor != expected {
                    return Some(Verdict::fail(
                        "anchors",
                        format!(
                            "anchor {} is {anchor:?}, but node {code}'s {g:?} state is \
                             {expected:?}",
                            k + 1
                        ),
                    ));
                }
            }
            None
        }
    }
}

/// One segment start per segment, the first 0, strictly increasing, all inside the plan.
fn check_segment_starts(cert: &PlanCertificate) -> Option<Verdict> {
    let (n, starts, m) = (
        cert.states.len(),
        &cert.segment_starts,
        cert.anchors.len() - 1,
    );
    let increasing = starts.windows(2).all(|w| w[0] < w[1]);
    if starts.len() != m || starts.first() != Some(&0) || !increasing || starts[m - 1] >= n {
        return Some(Verdict::fail(
            "endpoints",
            format!(
                "{} segment starts {starts:?} for {m} segments of a {n}-state plan",
                starts.len()
            ),
        ));
    }
    None
}

/// Claim 3 for a refined plan: start and end, segment starts in order, valid settings, and
/// kinematics consistent with the environment's Euler step and the stated top speed.
fn check_refined(cert: &PlanCertificate, r: &KinematicRefinement) -> Option<Verdict> {
    if let Err(e) = r.validate() {
        return Some(Verdict::fail("kinematics", e.to_string()));
    }
    if let Some(v) = check_segment_starts(cert) {
        return Some(v);
    }
    let (s, a) = (&cert.states, &cert.anchors);
    let m = a.len() - 1;
    if s[0] != cert.start || s[s.len() - 1] != a[m] {
        return Some(Verdict::fail(
            "endpoints",
            format!(
                "a refined plan must start at the query's start {:?} and end at the goal at rest \
                 {:?}, exactly; it runs from {:?} to {:?}",
                cert.start,
                a[m],
                s[0],
                s[s.len() - 1]
            ),
        ));
    }
    // The last state is the goal held at rest, so the Euler check covers states 1..n−1.
    for j in 1..s.len().saturating_sub(1) {
        let fd = [(s[j][0] - s[j - 1][0]) / DT, (s[j][1] - s[j - 1][1]) / DT];
        // Both sides are computed from the same f64 positions; 1e-9 allows for the checker's
        // own rounding of the division, far below any physical velocity.
        let off = (fd[0] - s[j][2]).abs().max((fd[1] - s[j][3]).abs());
        if off.is_nan() || off > 1e-9 * (1.0 + fd[0].abs().max(fd[1].abs())) {
            return Some(Verdict::fail(
                "kinematics",
                format!(
                    "state {j}: velocity ({}, {}) is not the Euler difference ({}, {}) of its \
                     positions",
                    s[j][2], s[j][3], fd[0], fd[1]
                ),
            ));
        }
        let speed = s[j][2].hypot(s[j][3]);
        if speed.is_nan() || speed > r.max_speed * (1.0 + 1e-9) {
            return Some(Verdict::fail(
                "kinematics",
                format!(
                    "state {j}: speed {speed} exceeds the stated top speed {}",
                    r.max_speed
                ),
            ));
        }
    }
    None
}

fn check_endpoints(cert: &PlanCertificate) -> Option<Verdict> {
    if let Some(v) = check_segment_starts(cert) {
        return Some(v);
    }
    let (s, starts, a) = (&cert.states, &cert.segment_starts, &cert.anchors);
    let m = a.len() - 1;
    let free = &cert.free_velocity_anchors;
    if free.windows(2).any(|w| w[0] >= w[1]) || free.iter().any(|&k| k == 0 || k >= m) {
        return Some(Verdict::fail(
            "endpoints",
            format!("free-velocity anchors {free:?} must be increasing interior anchors of 1..{m}"),
        ));
    }
    let far = |x: &[f64; 4], y: &[f64; 4], features: usize| {
        x.iter()
            .zip(y)
            .take(features)
            .any(|(u, v)| (u - v).abs() > ENDPOINT_TOL)
    };
    // Stitched segments share their ends: segment k ≥ 1 lists its states after the shared
    // joint, so anchor k sits at the state just before `starts[k]`. Interior joints of a plan
    // with free anchor velocities meet their anchors in position only.
    for (k, &i) in starts.iter().enumerate() {
        let joint = if k == 0 { 0 } else { i - 1 };
        let features = if free.binary_search(&k).is_ok() { 2 } else { 4 };
        if far(&s[joint], &a[k], features) {
            return Some(Verdict::fail(
                "endpoints",
                format!(
                    "the state before segment {k} ({joint}) is {:?}, not its anchor {:?}",
                    s[joint], a[k]
                ),
            ));
        }
    }
    if far(&s[s.len() - 1], &a[m], 4) {
        return Some(Verdict::fail(
            "endpoints",
            format!(
                "the plan ends at {:?}, not at the goal {:?}",
                s[s.len() - 1],
                a[m]
            ),
        ));
    }
    None
}
