//! Hierarchical Diffuser (HD, Chen et al. 2024; baselines spec §4): a high-level model samples
//! `K + 1` subgoal states `jump` rows apart from the start to the goal (Maze2D-large: 26 states,
//! 15 apart), then a low-level model fills every gap between consecutive subgoals with a
//! `jump + 1`-state segment (16 states), all `K` segments **in one batch**, each inpainted at both
//! ends with its subgoals (positions and velocities). The segments share their endpoints, so the
//! stitched plan has `K·jump + 1` states (376), covering env steps 0…375.
//!
//! Both levels are the project's own checkpoints, trained with the project's trainer on the same
//! dataset (`g2sd train diffusion --preset hd-high` and `--preset hd-low`). The plan is tracked by
//! the evaluation's single controller (waypoint `plan[t + 1]`); the original HD script tracks
//! `plan[t]`, a one-step lag that the project's one protocol does not reproduce.
//!
//! Timings: `routing` is the high-level sampling (the subgoal "route"), `sampling` the low-level
//! batch, `stitching` the join.

use std::time::Instant;

use candle_core::IndexOp;

use super::{PhaseTimings, Plan, PlanError, Planner, Query};
use crate::diffusion::{Conditions, DiffusionError, DiffusionModel, Sampler, Sharded};
use crate::nn::{ConvKernels, TemporalUnet};

/// Hierarchical Diffuser on its two checkpoints.
pub struct HierarchicalPlanner {
    high: DiffusionModel,
    low: DiffusionModel,
    high_net: TemporalUnet,
    low_net: TemporalUnet,
    high_sampler: Sampler,
    low_sampler: Sampler,
    subgoals: usize,
    shards: usize,
}

impl HierarchicalPlanner {
    /// Assembles the planner from a high-level (states-only, `jump > 1`) and a low-level
    /// (with actions, `jump = 1`) checkpoint.
    ///
    /// # Errors
    /// [`PlanError::Mismatch`] when the checkpoints are not such a pair: levels swapped, trained on
    /// different datasets, or a low level that cannot take segments of `jump + 1` states.
    pub fn new(high: DiffusionModel, low: DiffusionModel) -> Result<Self, PlanError> {
        let bad = |m: String| Err(PlanError::Mismatch(m));
        if !high.preset.states_only || high.preset.jump < 2 {
            return bad(format!(
                "the high-level checkpoint (preset {:?}) must be states-only with a jump above 1; \
                 train it with `g2sd train diffusion --preset hd-high`",
                high.preset.name
            ));
        }
        if low.preset.states_only || low.preset.jump != 1 {
            return bad(format!(
                "the low-level checkpoint (preset {:?}) must model actions with jump 1; train it \
                 with `g2sd train diffusion --preset hd-low`",
                low.preset.name
            ));
        }
        if high.dataset_hash != low.dataset_hash || high.normalizer != low.normalizer {
            return bad(format!(
                "the two levels were trained on different datasets ({} and {}); train both on \
                 the same one",
                high.dataset_hash, low.dataset_hash
            ));
        }
        let subgoals = high.preset.horizons.first().map(|h| h.horizon).unwrap_or(0);
        if subgoals < 2 {
            return bad("the high level needs a horizon of at least 2 subgoals".into());
        }
        high.unet()
            .check_horizon(subgoals)
            .map_err(|e| PlanError::Mismatch(format!("high level: {e}")))?;
        low.unet()
            .check_horizon(high.preset.jump + 1)
            .map_err(|e| PlanError::Mismatch(format!("low level: {e}")))?;
        let kernels =
            ConvKernels::from_env(ConvKernels::WinogradAll).map_err(DiffusionError::from)?;
        Ok(Self {
            // Both levels sample short windows (26 subgoals; 25 segments of 16 states in one
            // batch), where Winograd pays at every length (BENCHMARKS.md).
            high_net: high.network_with(kernels)?,
            low_net: low.network_with(kernels)?,
            high_sampler: high.sampler()?,
            low_sampler: low.sampler()?,
            high,
            low,
            subgoals,
            shards: 1,
        })
    }

    /// Samples the low level's batch of segments in `shards` data-parallel parts ([`Sharded`]);
    /// 1 (the default) samples it whole. Plans depend on it in the last bits, never on the
    /// thread count.
    pub fn with_shards(mut self, shards: usize) -> Self {
        self.shards = shards.max(1);
        self
    }

    /// States of a plan: `(subgoals − 1)·jump + 1`.
    pub fn plan_len(&self) -> usize {
        (self.subgoals - 1) * self.high.preset.jump + 1
    }
}

impl Planner for HierarchicalPlanner {
    fn name(&self) -> &str {
        "hd"
    }

    fn plan(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        let s = query.start.to_array();
        let goal = [query.goal[0], query.goal[1], 0.0, 0.0];
        let norm = &self.high.normalizer;
        let k = self.subgoals;
        let mut high = Conditions::new(1, k, 4, 0)?;
        high.pin(0, 0, &norm.normalize_obs(s).map(|v| v as f32))?;
        high.pin(0, k - 1, &norm.normalize_obs(goal).map(|v| v as f32))?;
        let g = self.high_sampler.sample(&self.high_net, &high, rng, None)?;
        let g: Vec<Vec<f32>> = g
            .i(0)
            .map_err(DiffusionError::from)?
            .to_vec2()
            .map_err(DiffusionError::from)?;
        let mut anchors: Vec<[f64; 4]> = g
            .iter()
            .map(|r| norm.unnormalize_obs([r[0], r[1], r[2], r[3]].map(f64::from)))
            .collect();
        anchors[0] = s;
        anchors[k - 1] = goal;
        let routing = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let n = self.high.preset.jump + 1;
        let m = k - 1;
        let mut low = Conditions::new(m, n, 6, 2)?;
        for i in 0..m {
            // The subgoals as sampled (normalised; the first and last are the inpainted start and
            // goal exactly), so that consecutive segments meet exactly.
            low.pin(i, 0, &g[i])?;
            low.pin(i, n - 1, &g[i + 1])?;
        }
        // One shard passes the batch through whole.
        let low_net = Sharded::new(&self.low_net, self.shards);
        let x = self.low_sampler.sample(&low_net, &low, rng, None)?;
        let sampling = t1.elapsed().as_secs_f64();

        let t2 = Instant::now();
        let (states, segment_starts) = super::stitch_segments(&x, &self.low.normalizer, s, goal)?;
        let stitching = t2.elapsed().as_secs_f64();
        Ok(Plan {
            states,
            segment_starts,
            anchors,
            grounding: super::AnchorGrounding::Sampled,
            route: None,
            timings: PhaseTimings {
                routing,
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
