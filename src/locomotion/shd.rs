//! SHD (HD-DA of Chen et al., 2024, "Simple Hierarchical Planning with Diffusion"), Table 2's
//! hierarchical baseline on the locomotion tasks (locomotion specification §§2.4, 6.5). No
//! safety operation acts on its samples.
//!
//! **Models**: four per task. The *high level* is a denoiser over rows of `j` consecutive
//! actions and the state at the first of them (`jump = j`, SHD: 4), `H` rows spanning `jH`
//! environment steps (SHD: 9 rows, 36 steps), conditioned on its first state. The *low level* is
//! the one-action-per-row denoiser on segments of `j + 1` rows conditioned on both ends (SHD
//! trains it start-only and inpaints both ends when planning; here it is trained as it is used,
//! a recorded choice). Each level has its own value guide on its own windows.
//!
//! **One call** (§6.5): sample the high level at batch 1 from the observation, guided by its
//! value; its rows' states are the subgoals `g_0 = s, g_1, …, g_{H−1}`. Then sample **all**
//! `H − 1` low-level segments in one batch, segment `k` pinned to `g_k` at row 0 and `g_{k+1}`
//! at row `j`, guided by the low-level value (the paper's "parallel batch generation of all
//! subsegments"; SHD's own policy samples only the first). The action is segment 0's `a_0`.
//! The plan is segment 0 in full, then rows `1..=j` of every further segment:
//! `(j + 1) + (H − 2)·j` states (33 with SHD's sizes), the states the Safety-SPEC is measured on.
//!
//! **Guidance** (SHD's medium-expert setting): scale `10⁻⁴`, no guidance below step 2, one move
//! per reverse step, gradients scaled by the posterior variance ([`GuideSettings::shd`]).
//!
//! **Generators**: the high level's noise, then the low level's, from the call's stream.

use std::path::Path;
use std::time::Instant;

use candle_core::Tensor;

use super::planner::{
    GuideSettings, LocoPlan, LocoPlanner, check_guide, normalized_obs, plan_from_tensor,
};
use super::results::ModelRef;
use super::{LocoDiffusionModel, ValueGuideModel};
use crate::diffusion::{Conditions, DiffusionError, GradScale, Sampler};
use crate::nn::{ConvKernels, TemporalUnet, ValueNet};

impl GuideSettings {
    /// SHD's guidance for the medium-expert locomotion datasets (its `config/locomotion_hl.py`
    /// and `locomotion_ll.py`): scale `10⁻⁴`, `t_stopgrad` 2, one move per step, gradients
    /// scaled by the posterior variance.
    pub fn shd() -> Self {
        Self {
            scale: 1e-4,
            t_stopgrad: 2,
            n_guide_steps: 1,
            grad_scale: GradScale::Variance,
        }
    }
}

/// SHD's four models of one task.
pub struct ShdModels {
    /// The high-level denoiser (rows of `jump` actions).
    pub high: LocoDiffusionModel,
    /// The low-level denoiser (segments of `jump + 1` rows, both ends pinned).
    pub low: LocoDiffusionModel,
    /// The high level's value guide, if guided.
    pub high_value: Option<ValueGuideModel>,
    /// The low level's value guide, if guided.
    pub low_value: Option<ValueGuideModel>,
    /// The files loaded, with their roles and content hashes (for result files).
    pub files: Vec<ModelRef>,
}

impl ShdModels {
    /// Loads the four files (the guides optional) and checks that they form one SHD planner
    /// ([`ShdModels::check`]).
    ///
    /// # Errors
    /// [`DiffusionError::Checkpoint`] for a bad file; [`DiffusionError::Config`] for models that
    /// do not fit together, naming the mismatch.
    pub fn load(
        high: &Path,
        low: &Path,
        high_value: Option<&Path>,
        low_value: Option<&Path>,
    ) -> Result<Self, DiffusionError> {
        let mut models = Self {
            high: LocoDiffusionModel::load(high)?,
            low: LocoDiffusionModel::load(low)?,
            high_value: high_value.map(ValueGuideModel::load).transpose()?,
            low_value: low_value.map(ValueGuideModel::load).transpose()?,
            files: Vec::new(),
        };
        models.check()?;
        let entry = |role: &str, path: &Path, content_hash: String| ModelRef {
            role: role.into(),
            path: path.display().to_string(),
            content_hash,
        };
        models.files = vec![
            entry("high", high, models.high.content_hash()?),
            entry("low", low, models.low.content_hash()?),
        ];
        if let (Some(p), Some(g)) = (high_value, &models.high_value) {
            models.files.push(entry("high-value", p, g.content_hash()?));
        }
        if let (Some(p), Some(g)) = (low_value, &models.low_value) {
            models.files.push(entry("low-value", p, g.content_hash()?));
        }
        Ok(models)
    }

    /// Actions per high-level row `j`.
    pub fn jump(&self) -> usize {
        self.high.preset.jump
    }

    /// Rows of the high-level plan `H` (the first horizon the high level was trained on).
    pub fn high_horizon(&self) -> usize {
        self.high.preset.horizons.first().map_or(0, |h| h.horizon)
    }

    /// Rows of one low-level segment, `j + 1`.
    pub fn segment_rows(&self) -> usize {
        self.jump() + 1
    }

    /// States of one call's plan: `(j + 1) + (H − 2)·j`.
    pub fn plan_rows(&self) -> usize {
        self.segment_rows() + (self.high_horizon().saturating_sub(2)) * self.jump()
    }

    /// Checks that the models form one planner: a high level of more than one action per row
    /// and a horizon of at least two rows, a low level of one action per row whose network takes
    /// `j + 1` rows, the same task, dataset and normaliser, and guides that fit their levels.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] naming the first mismatch and the fix.
    pub fn check(&self) -> Result<(), DiffusionError> {
        let bad = |s: String| Err(DiffusionError::Config(s));
        let (high, low) = (&self.high.preset, &self.low.preset);
        if high.jump < 2 {
            return bad(format!(
                "SHD's high level {:?} has one action per row; train it with an SHD high-level \
                 preset (`shd-hl-hopper`, `shd-hl-walker2d`: jump 4)",
                high.name
            ));
        }
        if low.jump != 1 {
            return bad(format!(
                "SHD's low level {:?} has {} actions per row; it must have one (presets \
                 `shd-ll-hopper`, `shd-ll-walker2d`)",
                low.name, low.jump
            ));
        }
        if high.env != low.env {
            return bad(format!(
                "SHD's high level plans {} but its low level {}; train both on one task",
                high.env, low.env
            ));
        }
        if self.high.dataset_hash != self.low.dataset_hash
            || self.high.normalizer != self.low.normalizer
        {
            return bad(
                "SHD's two levels were trained on different datasets (their normalisers differ); \
                 train both on the same dataset"
                    .into(),
            );
        }
        if high.n_diffusion_steps != low.n_diffusion_steps {
            return bad(format!(
                "SHD's levels use {} and {} diffusion steps; use the same number",
                high.n_diffusion_steps, low.n_diffusion_steps
            ));
        }
        if self.high_horizon() < 2 {
            return bad("SHD's high level needs a horizon of at least two rows".into());
        }
        for (what, preset, h) in [
            ("high", high, self.high_horizon()),
            ("low", low, self.segment_rows()),
        ] {
            preset.unet()?.check_horizon(h).map_err(|e| {
                DiffusionError::Config(format!(
                    "SHD's {what} level cannot take {h} rows: {e}; its preset must name \
                     resampling kernels that keep that length (SHD's: 3 and 3)"
                ))
            })?;
        }
        if let Some(g) = &self.high_value {
            check_guide(&self.high, g)?;
        }
        if let Some(g) = &self.low_value {
            check_guide(&self.low, g)?;
        }
        Ok(())
    }
}

/// The SHD planner over borrowed models.
pub struct ShdPlanner<'a> {
    models: &'a ShdModels,
    high: TemporalUnet,
    low: TemporalUnet,
    high_sampler: Sampler,
    low_sampler: Sampler,
    high_guide: Option<ValueNet>,
    low_guide: Option<ValueNet>,
    settings: GuideSettings,
}

impl<'a> ShdPlanner<'a> {
    /// A planner over `models`, each level guided with `settings` where it has a guide.
    ///
    /// # Errors
    /// As [`ShdModels::check`]; network construction errors.
    pub fn new(models: &'a ShdModels, settings: GuideSettings) -> Result<Self, DiffusionError> {
        models.check()?;
        Ok(Self {
            high: models.high.network_with(ConvKernels::Winograd)?,
            low: models.low.network_with(ConvKernels::Winograd)?,
            high_sampler: models.high.sampler()?,
            low_sampler: models.low.sampler()?,
            high_guide: models
                .high_value
                .as_ref()
                .map(ValueGuideModel::network)
                .transpose()?,
            low_guide: models
                .low_value
                .as_ref()
                .map(ValueGuideModel::network)
                .transpose()?,
            models,
            settings,
        })
    }

    /// The high-level plan from `obs`, `(1, H, j·A + O)` in normalised units.
    ///
    /// # Errors
    /// [`DiffusionError::Shape`] for an observation of another width; network errors.
    pub fn high_level(
        &self,
        obs: &[f64],
        rng: &mut dyn rand::RngCore,
    ) -> Result<Tensor, DiffusionError> {
        let s0 = normalized_obs(&self.models.high, obs)?;
        let norm = &self.models.high.normalizer;
        let act_cols = self.models.jump() * norm.act_dim();
        let h = self.models.high_horizon();
        let mut c = Conditions::new(1, h, act_cols + norm.obs_dim(), act_cols)?;
        c.pin(0, 0, &s0)?;
        let guidance = self
            .high_guide
            .as_ref()
            .map(|g| self.settings.with_guide(g));
        self.high_sampler
            .sample_guided(&self.high, &c, rng, None, guidance.as_ref())
    }

    /// The subgoals of a high-level plan: each row's state, normalised.
    ///
    /// # Errors
    /// Candle errors reading the tensor.
    pub fn subgoals(&self, high: &Tensor) -> Result<Vec<Vec<f32>>, DiffusionError> {
        let (_, _, width) = high.dims3()?;
        let act_cols = width - self.models.high.normalizer.obs_dim();
        let flat: Vec<f32> = high.flatten_all()?.to_vec1()?;
        Ok(flat.chunks(width).map(|r| r[act_cols..].to_vec()).collect())
    }

    /// The low-level segments between consecutive `subgoals`, all in one batch:
    /// `(H − 1, j + 1, A + O)`.
    ///
    /// # Errors
    /// Network errors.
    pub fn low_level(
        &self,
        subgoals: &[Vec<f32>],
        rng: &mut dyn rand::RngCore,
    ) -> Result<Tensor, DiffusionError> {
        let norm = &self.models.low.normalizer;
        let rows = self.models.segment_rows();
        let segments = subgoals.len().saturating_sub(1);
        let mut c = Conditions::new(segments, rows, norm.transition_dim(), norm.act_dim())?;
        for (k, pair) in subgoals.windows(2).enumerate() {
            c.pin(k, 0, &pair[0])?;
            c.pin(k, rows - 1, &pair[1])?;
        }
        let guidance = self.low_guide.as_ref().map(|g| self.settings.with_guide(g));
        self.low_sampler
            .sample_guided(&self.low, &c, rng, None, guidance.as_ref())
    }

    /// Joins segments `(M, j + 1, W)` into one plan `(1, (j + 1) + (M − 1)·j, W)`: segment 0 in
    /// full, then rows `1..=j` of each further segment (row 0 repeats the previous end).
    ///
    /// # Errors
    /// Candle errors.
    pub fn join(segments: &Tensor) -> Result<Tensor, DiffusionError> {
        let (m, rows, _) = segments.dims3()?;
        let mut parts = vec![segments.narrow(0, 0, 1)?];
        for k in 1..m {
            parts.push(segments.narrow(0, k, 1)?.narrow(1, 1, rows - 1)?);
        }
        Ok(Tensor::cat(&parts, 1)?)
    }
}

impl LocoPlanner for ShdPlanner<'_> {
    fn name(&self) -> &str {
        "shd"
    }

    fn plan(
        &mut self,
        obs: &[f64],
        rng: &mut dyn rand::RngCore,
    ) -> Result<LocoPlan, DiffusionError> {
        let started = Instant::now();
        let high = self.high_level(obs, rng)?;
        let goals = self.subgoals(&high)?;
        if let Some(k) = goals.iter().position(|g| g.iter().any(|v| !v.is_finite())) {
            return Err(DiffusionError::Shape(format!(
                "SHD's high-level plan holds a non-finite state at row {k}; the high-level model \
                 or guide may be damaged or diverged: retrain it"
            )));
        }
        let segments = self.low_level(&goals, rng)?;
        let plan = Self::join(&segments)?;
        plan_from_tensor(
            &plan,
            &self.models.low,
            started.elapsed().as_secs_f64(),
            false,
        )
    }
}
