//! Diffuser (baselines spec §2) and the planners that differ from it only in a per-step safety
//! operation (§3): one open-loop plan of `H` states (Maze2D-large: 384) conditioned by
//! inpainting on the start state and the goal with zero velocity, drawn by the full reverse chain
//! of the shared checkpoint, with an optional [`SafetyFilter`] applied at every denoising step
//! before inpainting.
//!
//! | name | operation |
//! |---|---|
//! | `diffuser` | none |
//! | `truncated` | [`TruncatedFilter::faithful`] (discs only, as the original) |
//! | `truncated-all` | [`TruncatedFilter::all_sets`] (corrected variant, every set) |
//! | `cg` | [`GuidanceFilter`] (the original's divide-by-gradient step) |
//! | `safediffuser` | RoS, closed form (the original's default) |
//! | `safediffuser-qp` | RoS, clarabel |
//! | `safediffuser-res` | ReS, closed form |
//! | `safediffuser-res-qp` | ReS, clarabel |
//!
//! The sampled actions are not used; the plan is the 384 unnormalised states, tracked by the
//! evaluation's controller like every other plan. The plan's `safety` field carries the
//! operation's counts (steps, waypoints changed, QPs posed and active).

use std::time::Instant;

use candle_core::IndexOp;
use serde::{Deserialize, Serialize};

use super::barrier::scene_barriers;
use super::guidance::GuidanceFilter;
use super::safediffuser::{Invariance, InvarianceFilter, QpSolver};
use super::safety::SafetyFilter;
use super::truncated::TruncatedFilter;
use super::{PhaseTimings, Plan, PlanError, Planner, Query};
use crate::diffusion::windows::ACTION_DIM;
use crate::diffusion::{Conditions, DiffusionError, DiffusionModel, Sampler, StepHook};
use crate::env::Scene;
use crate::nn::TemporalUnet;

/// The reverse chain of one plan, run with the step hook it is given (see
/// [`DiffuserPlanner::plan_wrapping_filter`]).
pub type SampleWith<'a> = dyn FnMut(&mut dyn StepHook) -> Result<Plan, PlanError> + 'a;

/// Diffuser's Maze2D-large planning horizon.
pub const DIFFUSER_HORIZON: usize = 384;

/// The safety operation applied at every denoising step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum SafetyMethod {
    /// Plain Diffuser.
    None,
    /// Radial truncation; `all_sets = false` is the original (discs only).
    Truncated {
        /// Also truncate superellipses (the corrected variant).
        all_sets: bool,
    },
    /// The original's classifier-guidance step.
    Guidance,
    /// SafeDiffuser's invariance QP.
    Invariance {
        /// RoS or ReS.
        variant: Invariance,
        /// Closed form or clarabel.
        solver: QpSolver,
    },
}

impl SafetyMethod {
    /// The method name used in result tables.
    pub fn name(&self) -> &'static str {
        match self {
            SafetyMethod::None => "diffuser",
            SafetyMethod::Truncated { all_sets: false } => "truncated",
            SafetyMethod::Truncated { all_sets: true } => "truncated-all",
            SafetyMethod::Guidance => "cg",
            SafetyMethod::Invariance {
                variant: Invariance::Robust,
                solver: QpSolver::ClosedForm,
            } => "safediffuser",
            SafetyMethod::Invariance {
                variant: Invariance::Robust,
                solver: QpSolver::Clarabel,
            } => "safediffuser-qp",
            SafetyMethod::Invariance {
                variant: Invariance::Relaxed,
                solver: QpSolver::ClosedForm,
            } => "safediffuser-res",
            SafetyMethod::Invariance {
                variant: Invariance::Relaxed,
                solver: QpSolver::Clarabel,
            } => "safediffuser-res-qp",
        }
    }

    /// Every method, in table order.
    pub const ALL: [SafetyMethod; 8] = [
        SafetyMethod::None,
        SafetyMethod::Truncated { all_sets: false },
        SafetyMethod::Truncated { all_sets: true },
        SafetyMethod::Guidance,
        SafetyMethod::Invariance {
            variant: Invariance::Robust,
            solver: QpSolver::ClosedForm,
        },
        SafetyMethod::Invariance {
            variant: Invariance::Robust,
            solver: QpSolver::Clarabel,
        },
        SafetyMethod::Invariance {
            variant: Invariance::Relaxed,
            solver: QpSolver::ClosedForm,
        },
        SafetyMethod::Invariance {
            variant: Invariance::Relaxed,
            solver: QpSolver::Clarabel,
        },
    ];

    /// The method of a table name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }
}

/// Diffuser and its per-step safety variants on one scene.
pub struct DiffuserPlanner {
    method: SafetyMethod,
    model: DiffusionModel,
    network: TemporalUnet,
    sampler: Sampler,
    horizon: usize,
    filter: Option<Box<dyn SafetyFilter>>,
}

impl DiffuserPlanner {
    /// A planner of horizon `horizon` (Diffuser: [`DIFFUSER_HORIZON`]) for `scene`.
    ///
    /// # Errors
    /// [`PlanError::Mismatch`] for a horizon the network cannot take, or a closed-form
    /// SafeDiffuser on a scene with more than two unsafe sets.
    pub fn new(
        model: DiffusionModel,
        scene: &Scene,
        method: SafetyMethod,
        horizon: usize,
    ) -> Result<Self, PlanError> {
        super::require_flat_model(&model)?;
        model
            .unet()
            .check_horizon(horizon)
            .map_err(|e| PlanError::Mismatch(e.to_string()))?;
        if horizon < 2 {
            return Err(PlanError::Mismatch("a plan needs at least 2 states".into()));
        }
        let barriers = scene_barriers(scene, &model.normalizer);
        let action_dim = ACTION_DIM;
        let filter: Option<Box<dyn SafetyFilter>> = match method {
            SafetyMethod::None => None,
            SafetyMethod::Truncated { all_sets: false } => {
                Some(Box::new(TruncatedFilter::faithful(&barriers, action_dim)))
            }
            SafetyMethod::Truncated { all_sets: true } => {
                Some(Box::new(TruncatedFilter::all_sets(&barriers, action_dim)))
            }
            SafetyMethod::Guidance => Some(Box::new(GuidanceFilter::new(&barriers, action_dim))),
            SafetyMethod::Invariance { variant, solver } => Some(Box::new(
                InvarianceFilter::new(&barriers, variant, solver, action_dim)
                    .map_err(|e| PlanError::Mismatch(e.to_string()))?,
            )),
        };
        let network = model.network()?;
        let sampler = model.sampler()?;
        Ok(Self {
            method,
            model,
            network,
            sampler,
            horizon,
            filter,
        })
    }

    /// The safety method.
    pub fn method(&self) -> SafetyMethod {
        self.method
    }
}

struct Parts<'a> {
    model: &'a DiffusionModel,
    network: &'a TemporalUnet,
    sampler: &'a Sampler,
    horizon: usize,
}

impl Parts<'_> {
    /// One plan with `hook` at every step.
    fn plan(
        &self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
        hook: Option<&mut dyn StepHook>,
    ) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        let s = query.start.to_array();
        let goal = [query.goal[0], query.goal[1], 0.0, 0.0];
        let norm = &self.model.normalizer;
        let h = self.horizon;
        let mut conditions = Conditions::new(1, h, 6, 2)?;
        conditions.pin(0, 0, &norm.normalize_obs(s).map(|v| v as f32))?;
        conditions.pin(0, h - 1, &norm.normalize_obs(goal).map(|v| v as f32))?;
        let x = self.sampler.sample(self.network, &conditions, rng, hook)?;
        let sampling = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let obs: Vec<Vec<f32>> = x
            .i((0, .., 2..))
            .map_err(DiffusionError::from)?
            .to_vec2()
            .map_err(DiffusionError::from)?;
        let mut states: Vec<[f64; 4]> = obs
            .iter()
            .map(|r| norm.unnormalize_obs([r[0], r[1], r[2], r[3]].map(f64::from)))
            .collect();
        states[0] = s;
        states[h - 1] = goal;
        let stitching = t1.elapsed().as_secs_f64();
        Ok(Plan {
            states,
            segment_starts: vec![0],
            anchors: vec![s, goal],
            grounding: super::AnchorGrounding::None,
            route: None,
            timings: PhaseTimings {
                routing: 0.0,
                sampling,
                stitching,
                total: t0.elapsed().as_secs_f64(),
            },
            safety: None,
            refinement: None,
            endpoint_anchors: Default::default(),
            free_velocity_anchors: Vec::new(),
            skipped_anchors: Vec::new(),
        })
    }
}

impl DiffuserPlanner {
    /// The number of denoising steps of its sampler.
    pub fn n_steps(&self) -> usize {
        self.sampler.schedule.n_steps()
    }

    /// Plans like [`Planner::plan`] (the same plan for the same generator), letting `wrap` put a
    /// step hook of its own around the safety filter. `wrap` receives the (reset) filter and a
    /// `sample` callback that runs the reverse chain with the hook it is given, and returns the
    /// plan with whatever its hook gathered; the filter's counts are then stored in the plan.
    /// Plain Diffuser has no filter: it plans without a hook and returns `R::default()`. This is
    /// how an analysis records the safety operation's forces without the planner knowing of it.
    ///
    /// # Errors
    /// As [`Planner::plan`], and whatever `wrap` returns.
    pub fn plan_wrapping_filter<R: Default>(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
        wrap: impl FnOnce(&mut dyn SafetyFilter, &mut SampleWith<'_>) -> Result<(Plan, R), PlanError>,
    ) -> Result<(Plan, R), PlanError> {
        let parts = Parts {
            model: &self.model,
            network: &self.network,
            sampler: &self.sampler,
            horizon: self.horizon,
        };
        let Some(filter) = self.filter.as_mut() else {
            return Ok((parts.plan(query, rng, None)?, R::default()));
        };
        filter.reset();
        let mut sample = |hook: &mut dyn StepHook| parts.plan(query, rng, Some(hook));
        let (mut plan, gathered) = wrap(&mut **filter, &mut sample)?;
        plan.safety = Some(filter.stats());
        Ok((plan, gathered))
    }
}

impl Planner for DiffuserPlanner {
    fn name(&self) -> &str {
        self.method.name()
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
        Ok((self.plan_with(query, rng, Some(observer))?, true))
    }
}

impl DiffuserPlanner {
    /// One plan with the safety filter at every step, shown to `observer` when given.
    fn plan_with(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
        observer: Option<&mut dyn super::StepObserver>,
    ) -> Result<Plan, PlanError> {
        if let Some(f) = self.filter.as_mut() {
            f.reset();
        }
        let parts = Parts {
            model: &self.model,
            network: &self.network,
            sampler: &self.sampler,
            horizon: self.horizon,
        };
        let inner = self.filter.as_mut().map(|f| &mut **f as &mut dyn StepHook);
        let mut plan = match observer {
            Some(observer) => {
                let mut hook = super::Observed { inner, observer };
                parts.plan(query, rng, Some(&mut hook))?
            }
            None => parts.plan(query, rng, inner)?,
        };
        plan.safety = self.filter.as_ref().map(|f| f.stats());
        Ok(plan)
    }
}
