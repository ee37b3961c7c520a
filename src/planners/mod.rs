//! Planners: one trait for G2SD and every baseline, so that all run through the same episodes,
//! tracking controller and metrics.
//!
//! A planner maps a [`Query`] (a start state and a goal position) to a [`Plan`]: a sequence of
//! states `(x, y, vx, vy)` in qpos, its segment boundaries, the graph route when there is one, and
//! the time spent in each phase. "No safe route" is reported as [`PlanError::NoRoute`], which the
//! evaluation counts separately from failures.

pub mod barrier;
pub mod diffuser;
pub mod g2sd;
pub mod grounding;
pub mod guidance;
pub mod hierarchical;
pub mod methods;
pub mod refine;
pub mod safediffuser;
pub mod safety;
pub mod truncated;

use serde::{Deserialize, Serialize};

use crate::env::State;
use crate::graph::{NoRoute, Route};

pub use barrier::{BarrierShape, NormalizedBarrier, scene_barriers};
pub use diffuser::{DIFFUSER_HORIZON, DiffuserPlanner, SafetyMethod, SampleWith};
pub use g2sd::{
    AnchorVelocities, G2SD_EXTENDED, G2sdConfig, G2sdPlanner, Grounding, backtrack_skips,
    choose_endpoint_anchors,
};
pub use hierarchical::HierarchicalPlanner;
pub use methods::{
    METHODS, MethodError, ModelFiles, PlannerOptions, TABLE1_METHODS, build, build_g2sd,
    build_graph, load_graph_and_vqvae, method_list,
};
pub use refine::{KinematicRefinement, Refined};
pub use safediffuser::{
    Invariance, InvarianceFilter, ProjectionQp, QpFailure, QpSolution, QpSolver,
};
pub use safety::{SafetyFilter, SafetyStats};

/// A planning query.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Query {
    /// The state the plan starts from.
    pub start: State,
    /// The goal position; plans end there with zero velocity.
    pub goal: [f64; 2],
}

/// Seconds spent in each phase of one plan.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PhaseTimings {
    /// Mapping the query onto the graph and searching it.
    pub routing: f64,
    /// Reverse diffusion.
    pub sampling: f64,
    /// Joining segments and unnormalising (and the optional kinematic refinement,
    /// [`refine`]).
    pub stitching: f64,
    /// Everything, end to end.
    pub total: f64,
}

/// A synthesised plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// States `(x, y, vx, vy)`, starting at the query's start.
    pub states: Vec<[f64; 4]>,
    /// Index in `states` where each segment starts (the first is 0).
    pub segment_starts: Vec<usize>,
    /// The states every segment was pinned to (start, grounded route nodes, goal).
    pub anchors: Vec<[f64; 4]>,
    /// The graph route, for graph-based planners.
    pub route: Option<Route>,
    /// Time per phase.
    pub timings: PhaseTimings,
    /// Counts of the per-step safety operation, for planners that have one.
    pub safety: Option<SafetyStats>,
    /// How the interior anchors were chosen.
    pub grounding: AnchorGrounding,
    /// The kinematic refinement the plan went through, if any ([`refine`]); a refined plan's
    /// joints are not its anchors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refinement: Option<KinematicRefinement>,
    /// Which of the route's end nodes were grounded as anchors too ([`EndpointAnchors`]).
    #[serde(default, skip_serializing_if = "EndpointAnchors::is_none")]
    pub endpoint_anchors: EndpointAnchors,
    /// The interior anchors (indices into `anchors`) of which only the position was pinned
    /// (beyond the paper): their joints meet them in position and carry the bridges' own
    /// velocities.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub free_velocity_anchors: Vec<usize>,
    /// Positions, in the list of grounded anchors (start, grounded nodes, goal), of the interior
    /// anchors skipped because the route doubled back there (beyond the paper); `anchors` holds
    /// the rest.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub skipped_anchors: Vec<usize>,
}

/// Beyond the paper: whether a routed plan also grounds its route's **end** nodes.
///
/// The paper pins a route's first bridge to the query's start and the next node's grounded state,
/// and its last bridge to the previous node's grounded state and the goal; the start and goal
/// nodes themselves are not grounded. A bound on the gap between route nodes (the reach rule,
/// [`crate::graph::PruneConfig::max_prototype_gap`]) then leaves these two bridges unbounded: the
/// start lies anywhere in its node's cell. With `start` set, the start node's grounded state is
/// the first interior anchor, so the first bridge joins the start to its own node and the second
/// follows a graph edge; `goal` does the same at the other end. The route is unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct EndpointAnchors {
    /// The route's first node is grounded, right after the start.
    pub start: bool,
    /// The route's last node is grounded, right before the goal.
    pub goal: bool,
}

impl EndpointAnchors {
    /// Neither end node is grounded (the paper).
    pub fn is_none(&self) -> bool {
        !self.start && !self.goal
    }

    /// The route nodes whose grounded states are the plan's interior anchors, in order: the
    /// route's interior nodes, with its first node before them when `start` is set and its last
    /// node after them when `goal` is set (a one-node route's node counts as both).
    pub fn grounded_nodes(&self, route: &[u32]) -> Vec<u32> {
        let n = route.len();
        let mut out = Vec::with_capacity(n);
        if self.start && n > 0 {
            out.push(route[0]);
        }
        if n > 2 {
            out.extend_from_slice(&route[1..n - 1]);
        }
        if self.goal && n > 0 {
            out.push(route[n - 1]);
        }
        out
    }
}

/// How a plan's interior anchors were chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AnchorGrounding {
    /// No interior anchors (a plan pinned at its start and goal only).
    None,
    /// Decoded prototypes of the route nodes.
    Prototype,
    /// Member means of the route nodes.
    MemberMean,
    /// First states of the route edges' stored supporting pairs ([`grounding`]), or a node's
    /// prototype where its edge stores no usable pair.
    EdgeSupport,
    /// Drawn by a higher-level model (Hierarchical Diffuser's subgoals): the checker verifies
    /// that the segments are pinned to them, not where they came from.
    Sampled,
}

/// Joins a `(segments, N, 6)` batch of normalised segments whose ends coincide into one plan of
/// `M(N − 1) + 1` unnormalised states, with the index where each segment starts, and puts the
/// query's own `start` and `goal` back bit for bit (unnormalising rounds the pinned endpoints).
pub(crate) fn stitch_segments(
    x: &candle_core::Tensor,
    norm: &crate::diffusion::TrajectoryNormalizer,
    start: [f64; 4],
    goal: [f64; 4],
) -> Result<(Vec<[f64; 4]>, Vec<usize>), PlanError> {
    use crate::diffusion::DiffusionError;
    use candle_core::IndexOp;
    let obs: Vec<Vec<Vec<f32>>> = x
        .i((.., .., 2..))
        .map_err(DiffusionError::from)?
        .to_vec3()
        .map_err(DiffusionError::from)?;
    let n = obs.first().map_or(0, Vec::len);
    let mut states = Vec::with_capacity(obs.len() * n.saturating_sub(1) + 1);
    let mut segment_starts = Vec::with_capacity(obs.len());
    for (k, seg) in obs.iter().enumerate() {
        segment_starts.push(states.len());
        for row in seg.iter().skip(usize::from(k > 0)) {
            states.push(norm.unnormalize_obs([row[0], row[1], row[2], row[3]].map(f64::from)));
        }
    }
    if let Some(first) = states.first_mut() {
        *first = start;
    }
    if let Some(last) = states.last_mut() {
        *last = goal;
    }
    Ok((states, segment_starts))
}

/// Refuses a hierarchical level's checkpoint where a flat trajectory model is needed.
pub(crate) fn require_flat_model(
    model: &crate::diffusion::DiffusionModel,
) -> Result<(), PlanError> {
    let p = &model.preset;
    if p.states_only || p.jump != 1 {
        return Err(PlanError::Mismatch(format!(
            "checkpoint preset {:?} is a hierarchical level (states only: {}, jump {}); pass the \
             trajectory model, models/diffusion.safetensors",
            p.name, p.states_only, p.jump
        )));
    }
    Ok(())
}

/// Why a planner produced no plan.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The safe graph has no route for this query: an outcome, counted as `no_route`.
    #[error("{0}")]
    NoRoute(NoRoute),
    /// The query itself is invalid (start in a wall, goal in the unsafe set, ...).
    #[error(transparent)]
    Query(#[from] crate::env::EnvError),
    /// The denoiser failed.
    #[error(transparent)]
    Diffusion(#[from] crate::diffusion::DiffusionError),
    /// The VQ-VAE failed.
    #[error(transparent)]
    Vq(#[from] crate::vq::VqError),
    /// Inputs that do not belong together.
    #[error("{0}")]
    Mismatch(String),
}

/// A planner.
pub trait Planner {
    /// Short name used in result tables (`g2sd`, `diffuser`, ...).
    fn name(&self) -> &str;

    /// Plans for a query; all randomness comes from `rng`.
    ///
    /// # Errors
    /// [`PlanError::NoRoute`] as an outcome; other variants for bad input or failures.
    fn plan(&mut self, query: &Query, rng: &mut rand_chacha::ChaCha8Rng)
    -> Result<Plan, PlanError>;

    /// Plans like [`Planner::plan`] (the same plan for the same generator) and shows
    /// `observer` the iterate of every reverse step, where the planner can (returns whether it
    /// did: planners that sample in several stages, such as Hierarchical Diffuser, plan without
    /// observing).
    ///
    /// # Errors
    /// As [`Planner::plan`].
    fn plan_observed(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
        observer: &mut dyn StepObserver,
    ) -> Result<(Plan, bool), PlanError> {
        let _ = observer;
        Ok((self.plan(query, rng)?, false))
    }

    /// The pruned latent graph the planner routes on, for planners that route on one (G2SD),
    /// so that a route certificate or a picture of the graph reads the planner's own pruning
    /// instead of loading and pruning the graph again.
    fn safe_graph(&self) -> Option<crate::graph::SafeGraph<'_>> {
        None
    }
}

/// Sees the iterate of every reverse step of a planner's sampling, after its safety operation
/// and before inpainting, without changing it.
pub trait StepObserver {
    /// Called at step `t` with the iterate `x_{t−1}`, normalised, `(batch, horizon, transition)`.
    ///
    /// # Errors
    /// A tensor failure, which aborts the plan.
    fn observe(
        &mut self,
        t: usize,
        iterate: &candle_core::Tensor,
    ) -> Result<(), crate::diffusion::DiffusionError>;
}

/// A step hook that runs an optional inner hook (a safety operation) and shows the result to an
/// observer.
pub(crate) struct Observed<'a> {
    pub inner: Option<&'a mut dyn crate::diffusion::StepHook>,
    pub observer: &'a mut dyn StepObserver,
}

impl crate::diffusion::StepHook for Observed<'_> {
    fn on_step(
        &mut self,
        view: &crate::diffusion::StepView<'_>,
    ) -> Result<Option<candle_core::Tensor>, crate::diffusion::DiffusionError> {
        let out = match self.inner.as_deref_mut() {
            Some(h) => h.on_step(view)?,
            None => None,
        };
        self.observer
            .observe(view.t, out.as_ref().unwrap_or(view.proposal))?;
        Ok(out)
    }
}
