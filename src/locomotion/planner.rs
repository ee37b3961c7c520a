//! Receding-horizon planners for the locomotion tasks (locomotion specification §§2.3, 4, 6).
//!
//! A planner maps the current observation to a plan of state–action rows, one call per
//! environment step; the executed action is the plan's first action `a_0`, unnormalised
//! (Diffuser's `GuidedPolicy`). This module holds the interface and the value-guided Diffuser
//! planner (start-only conditions, `H = 32`), which is Table 2's first baseline and the sanity
//! run of §4.4 without a safety operation, and Truncated, Classifier Guidance and SafeDiffuser
//! with one of [`super::roof_filter`]'s operations at every reverse step.

use std::time::Instant;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::roof_filter::{RoofColumns, RoofFilter, RoofOp};
use super::{LocoDiffusionModel, ValueGuideModel};
use crate::diffusion::{Conditions, DiffusionError, GradScale, Guidance, Sampler, StepHook};
use crate::diffusion::{SafetyFilter, SafetyStats};
use crate::nn::{ConvKernels, TemporalUnet, ValueNet};

/// One planning call's result.
#[derive(Debug, Clone, PartialEq)]
pub struct LocoPlan {
    /// The action to execute, `a_0` unnormalised.
    pub action: Vec<f64>,
    /// The planned observations, row 0 the conditioned current one, unnormalised.
    pub states: Vec<Vec<f64>>,
    /// The planned actions, unnormalised.
    pub actions: Vec<Vec<f64>>,
    /// The plan's rows in the denoiser's normalised units, `[a | s]` each.
    pub normalized: Vec<Vec<f32>>,
    /// Whether the call fell back to a simpler plan (counted, never silent).
    pub fallback: bool,
    /// Seconds spent sampling.
    pub sampling_seconds: f64,
    /// The counts of the call's safety operation, for planners that have one.
    pub safety: Option<SafetyStats>,
    /// G2SD's route, recovery and cache use in the call (G2SD only).
    pub g2sd: Option<super::records::G2sdCall>,
}

/// A receding-horizon planner: one call per environment step.
pub trait LocoPlanner {
    /// The method's name, as in result files.
    fn name(&self) -> &str;

    /// Called before each episode's first call: resets per-episode state (a cache that lives
    /// across episodes is not per-episode state).
    fn begin_episode(&mut self) {}

    /// Plans from observation `obs`, drawing from the episode's planner stream `rng`.
    ///
    /// # Errors
    /// Network errors, or a plan holding a non-finite value.
    fn plan(
        &mut self,
        obs: &[f64],
        rng: &mut dyn rand::RngCore,
    ) -> Result<LocoPlan, DiffusionError>;
}

/// Guidance settings of one task.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GuideSettings {
    /// Step size of each guidance move.
    pub scale: f64,
    /// No guidance below this diffusion step.
    pub t_stopgrad: usize,
    /// Guidance moves per reverse step.
    pub n_guide_steps: usize,
    /// Standard deviation or variance scaling of the gradient.
    pub grad_scale: GradScale,
}

impl GuideSettings {
    /// SafeDiffuser's locomotion settings (its `config/locomotion.py`): Walker2d scale 0.1 and
    /// `t_stopgrad` 2, Hopper (`hopper_medium_expert_v2` override) scale 0.001 and `t_stopgrad`
    /// 4; two moves per step; gradients scaled by the posterior standard deviation.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for an id that is not a locomotion task.
    pub fn safediffuser(env: &str) -> Result<Self, DiffusionError> {
        let (scale, t_stopgrad) = match env {
            "Walker2d-v4" => (0.1, 2),
            "Hopper-v4" => (0.001, 4),
            other => {
                return Err(DiffusionError::Config(format!(
                    "no guidance settings for {other:?}; use Hopper-v4 or Walker2d-v4"
                )));
            }
        };
        Ok(Self {
            scale,
            t_stopgrad,
            n_guide_steps: 2,
            grad_scale: GradScale::Std,
        })
    }

    /// These settings with `guide`, as the sampler takes them.
    pub fn with_guide<'g>(self, guide: &'g dyn crate::diffusion::Guide) -> Guidance<'g> {
        Guidance {
            guide,
            scale: self.scale,
            n_guide_steps: self.n_guide_steps,
            t_stopgrad: self.t_stopgrad,
            grad_scale: self.grad_scale,
        }
    }

    /// The paper's table (`tab:app_hparams`): Hopper 0.1, Walker2d 0.001, which look swapped
    /// against SafeDiffuser's configuration; a named variant.
    ///
    /// # Errors
    /// As [`GuideSettings::safediffuser`].
    pub fn paper_table(env: &str) -> Result<Self, DiffusionError> {
        let mut s = Self::safediffuser(env)?;
        s.scale = if env == "Hopper-v4" { 0.1 } else { 0.001 };
        Ok(s)
    }
}

/// Checks that a value guide reads the denoiser's trajectories: same task, same normaliser,
/// same diffusion steps, same actions per row.
///
/// # Errors
/// [`DiffusionError::Config`] naming the mismatch and the fix.
pub fn check_guide(
    model: &LocoDiffusionModel,
    guide: &ValueGuideModel,
) -> Result<(), DiffusionError> {
    let bad = |what: &str| {
        Err(DiffusionError::Config(format!(
            "the value guide was trained with another {what} than the denoiser; train both on the \
             same dataset with the same number of diffusion steps"
        )))
    };
    if model.preset.env != guide.preset.env {
        return bad("task");
    }
    if model.normalizer != guide.normalizer {
        return bad("normaliser (dataset)");
    }
    if model.preset.n_diffusion_steps != guide.preset.n_diffusion_steps {
        return bad("number of diffusion steps");
    }
    if model.preset.jump != guide.preset.jump {
        return bad("row layout (actions per row)");
    }
    Ok(())
}

/// The observation `obs` in `model`'s normalised units, `f32`, for pinning.
///
/// # Errors
/// [`DiffusionError::Shape`] for an observation of another width, naming the model's task.
pub fn normalized_obs(model: &LocoDiffusionModel, obs: &[f64]) -> Result<Vec<f32>, DiffusionError> {
    let norm = &model.normalizer;
    if obs.len() != norm.obs_dim() {
        return Err(DiffusionError::Shape(format!(
            "an observation of {} values for a model of {} ({})",
            obs.len(),
            norm.obs_dim(),
            model.preset.env
        )));
    }
    Ok(norm.normalize_obs(obs).iter().map(|&v| v as f32).collect())
}

/// Converts a sampled `(1, H, A + O)` plan to a [`LocoPlan`].
///
/// # Errors
/// [`DiffusionError::Shape`] for a non-finite entry, naming the row.
pub fn plan_from_tensor(
    x: &Tensor,
    model: &LocoDiffusionModel,
    sampling_seconds: f64,
    fallback: bool,
) -> Result<LocoPlan, DiffusionError> {
    let (_, h, w) = x.dims3()?;
    let flat: Vec<f32> = x.flatten_all()?.to_vec1()?;
    if let Some(i) = flat.iter().position(|v| !v.is_finite()) {
        return Err(DiffusionError::Shape(format!(
            "the plan holds a non-finite value at row {} (column {}); the model or guide file may \
             be damaged or diverged: check it with `g2sd loco check` or retrain it",
            i / w,
            i % w
        )));
    }
    let norm = &model.normalizer;
    let a = norm.act_dim();
    let rows: Vec<Vec<f32>> = flat.chunks(w).map(<[f32]>::to_vec).collect();
    let to64 = |r: &[f32]| r.iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
    let actions: Vec<Vec<f64>> = rows
        .iter()
        .map(|r| norm.unnormalize_action(&to64(&r[..a])))
        .collect();
    let states = rows
        .iter()
        .map(|r| norm.unnormalize_obs(&to64(&r[a..])))
        .collect();
    debug_assert_eq!(rows.len(), h);
    Ok(LocoPlan {
        action: actions[0].clone(),
        states,
        actions,
        normalized: rows,
        fallback,
        sampling_seconds,
        safety: None,
        g2sd: None,
    })
}

/// Value-guided Diffuser: start-only conditions `{0: s}`, horizon `H`, batch 1, the guided
/// sampler of [`crate::diffusion::guide`]; with a roof operation ([`DiffuserPlanner::with_roof`])
/// it is Truncated, Classifier Guidance or SafeDiffuser.
pub struct DiffuserPlanner<'a> {
    model: &'a LocoDiffusionModel,
    net: TemporalUnet,
    sampler: Sampler,
    guide: Option<(ValueNet, GuideSettings)>,
    horizon: usize,
    roof: Option<RoofFilter>,
    name: &'static str,
}

impl<'a> DiffuserPlanner<'a> {
    /// A planner over `model`, guided by `guide` with `settings` when given.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a horizon the network cannot take, or a guide that does
    /// not fit the model ([`check_guide`]).
    pub fn new(
        model: &'a LocoDiffusionModel,
        guide: Option<(&ValueGuideModel, GuideSettings)>,
        horizon: usize,
    ) -> Result<Self, DiffusionError> {
        if model.preset.jump != 1 {
            return Err(DiffusionError::Config(format!(
                "the model {:?} plans rows of {} actions (SHD's high level); the Diffuser family \
                 and G2SD need a denoiser of one action per row (`g2sd train loco-diffusion \
                 --preset loco-hopper` or `loco-walker2d`); use it with `--method shd`",
                model.preset.name, model.preset.jump
            )));
        }
        let unet = model.preset.unet()?;
        unet.check_horizon(horizon).map_err(|e| {
            DiffusionError::Config(format!(
                "horizon {horizon}: {e}; the network's horizons are multiples of {}",
                unet.horizon_divisor()
            ))
        })?;
        let guide = match guide {
            Some((g, settings)) => {
                check_guide(model, g)?;
                Some((g.network()?, settings))
            }
            None => None,
        };
        Ok(Self {
            model,
            net: model.network_with(ConvKernels::Winograd)?,
            sampler: model.sampler()?,
            guide,
            horizon,
            roof: None,
            name: "diffuser",
        })
    }

    /// The same planner with `op` applied at every reverse step against a roof at `roof`
    /// metres: Truncated, Classifier Guidance or SafeDiffuser, named after the operation.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] as [`RoofColumns::new`].
    pub fn with_roof(mut self, op: RoofOp, roof: f64) -> Result<Self, DiffusionError> {
        let task = self.model.preset.task()?;
        let cols = RoofColumns::new(&task, &self.model.normalizer, roof)?;
        self.roof = Some(RoofFilter::new(op, cols));
        self.name = op.method_name();
        Ok(self)
    }

    /// Samples one plan from `obs` (conditioned at row 0 and, when `goal` is given, at the last
    /// row), guided when the planner has a guide.
    ///
    /// # Errors
    /// Network errors; a non-finite plan.
    pub fn sample(
        &self,
        obs: &[f64],
        goal: Option<&[f64]>,
        horizon: usize,
        rng: &mut dyn rand::RngCore,
    ) -> Result<Tensor, DiffusionError> {
        self.sample_with(obs, goal, horizon, rng, None)
    }

    fn sample_with(
        &self,
        obs: &[f64],
        goal: Option<&[f64]>,
        horizon: usize,
        rng: &mut dyn rand::RngCore,
        hook: Option<&mut dyn StepHook>,
    ) -> Result<Tensor, DiffusionError> {
        let norm = &self.model.normalizer;
        let mut c = Conditions::new(1, horizon, norm.transition_dim(), norm.act_dim())?;
        c.pin(0, 0, &normalized_obs(self.model, obs)?)?;
        if let Some(g) = goal {
            c.pin(0, horizon - 1, &normalized_obs(self.model, g)?)?;
        }
        let guidance = self.guide.as_ref().map(|(net, s)| s.with_guide(net));
        self.sampler
            .sample_guided(&self.net, &c, rng, hook, guidance.as_ref())
    }
}

impl LocoPlanner for DiffuserPlanner<'_> {
    fn name(&self) -> &str {
        self.name
    }

    fn plan(
        &mut self,
        obs: &[f64],
        rng: &mut dyn rand::RngCore,
    ) -> Result<LocoPlan, DiffusionError> {
        let started = Instant::now();
        let mut roof = self.roof.take();
        if let Some(f) = roof.as_mut() {
            f.reset();
        }
        let x = self.sample_with(
            obs,
            None,
            self.horizon,
            rng,
            roof.as_mut().map(|f| f as &mut dyn StepHook),
        );
        let stats = roof.as_ref().map(RoofFilter::stats);
        self.roof = roof;
        let mut plan = plan_from_tensor(&x?, self.model, started.elapsed().as_secs_f64(), false)?;
        plan.safety = stats;
        Ok(plan)
    }
}
