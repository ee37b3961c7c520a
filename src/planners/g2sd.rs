//! G2SD (paper §4): route on the safety-pruned latent graph, ground each route node to a state,
//! sample every segment between consecutive grounded states **in one batch** with its own
//! inpainted endpoints, and stitch the segments without repeating their shared endpoints.
//!
//! Grounding (a documented choice): the first anchor is the query's start state itself, the last
//! is the goal with zero velocity, and the interior anchors are the decoded prototypes `D(z)` of
//! the route's interior nodes ([`Grounding::Prototype`], the default) or, as an ablation, the
//! mean of each node's member states ([`Grounding::MemberMean`]). A route of `M + 1` nodes gives `M` segments of `N` states each and
//! a plan of `M(N − 1) + 1` states; a one-node route (start and goal in the same node) gives one
//! segment from the start to the goal.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{PhaseTimings, Plan, PlanError, Planner, Query};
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
    #[serde(default = "one_shard")]
    pub shards: usize,
}

fn one_shard() -> usize {
    1
}

impl Default for G2sdConfig {
    fn default() -> Self {
        Self {
            segment_len: 32,
            prune: PruneConfig::default(),
            grounding: Grounding::Prototype,
            shards: 1,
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
        let vq_hash = vq.content_hash()?;
        if graph.encoder_hash != vq_hash {
            return Err(PlanError::Mismatch(format!(
                "the graph was built with VQ-VAE {} but the VQ-VAE given is {vq_hash}; rebuild the graph",
                graph.encoder_hash
            )));
        }
        super::require_flat_model(&model)?;
        model
            .unet()
            .check_horizon(config.segment_len)
            .map_err(|e| PlanError::Mismatch(e.to_string()))?;
        if config.segment_len < 2 {
            return Err(PlanError::Mismatch(
                "a segment needs at least 2 states".into(),
            ));
        }
        // Validate pruning once here so that `plan` cannot fail on it.
        SafeGraph::new(&graph, &scene, config.prune)
            .map_err(|e| PlanError::Mismatch(e.to_string()))?;
        let network = model.network()?;
        let sampler = model.sampler()?;
        Ok(Self {
            graph,
            vq,
            scene,
            model,
            network,
            sampler,
            config,
            experts: None,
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
    fn plan_with(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
        hook: Option<&mut dyn crate::diffusion::StepHook>,
    ) -> Result<Plan, PlanError> {
        let t0 = Instant::now();
        let safe = SafeGraph::new(&self.graph, &self.scene, self.config.prune)
            .map_err(|e| PlanError::Mismatch(e.to_string()))?;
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
        let mut anchors = vec![s];
        let interior = route.nodes.len().saturating_sub(2);
        for &n in route.nodes.iter().skip(1).take(interior) {
            let node = &self.graph.nodes[n as usize];
            anchors.push(match self.config.grounding {
                Grounding::Prototype => node.prototype,
                Grounding::MemberMean => node.mean,
            });
        }
        anchors.push(goal);
        let routing = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let n = self.config.segment_len;
        let m = anchors.len() - 1;
        let norm = &self.model.normalizer;
        let mut conditions = Conditions::new(m, n, 6, 2)?;
        for k in 0..m {
            let a = norm.normalize_obs(anchors[k]).map(|v| v as f32);
            let b = norm.normalize_obs(anchors[k + 1]).map(|v| v as f32);
            conditions.pin(k, 0, &a)?;
            conditions.pin(k, n - 1, &b)?;
        }
        // One shard passes the batch through whole.
        let inner: &(dyn Denoiser + Sync) = match &self.experts {
            Some(experts) => experts,
            None => &self.network,
        };
        let network = Sharded::new(inner, self.config.shards);
        let x = self.sampler.sample(&network, &conditions, rng, hook)?;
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
            },
            route: Some(route),
            timings: PhaseTimings {
                routing,
                sampling,
                stitching,
                total: t0.elapsed().as_secs_f64(),
            },
            safety: None,
        })
    }
}
