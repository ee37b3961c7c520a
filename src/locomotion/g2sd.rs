//! G2SD on the locomotion tasks: hybrid diffusion stitching on the pruned latent graph
//! (locomotion specification §5; paper App. C).
//!
//! Each call maps the observation to its code, routes from it on the precomputed
//! [`RouteTable`] (or recovers when the code is unsafe), samples one **online bridge** from the
//! observation to the route's first subgoal, and appends the **cached tail**: one bridge per
//! further route edge, each sampled once per planner from the edge's own stream
//! `stream_rng(cache_seed, 0x3_0000_0000 + z_k·Z + z_{k+1})`, so an edge's bridge does not
//! depend on when or in which episode it is first needed. The action is the online bridge's
//! `a_0`. Safety comes from the route alone: no safety operation acts on the samples.
//!
//! With no safe node reachable the call falls back to a start-only guided Diffuser plan and says
//! so ([`LocoPlan::fallback`], [`G2sdStats::fallbacks`]).
//!
//! **Connector ablation** ([`G2sdPlanner::with_connector`]; specification §8.2): every bridge,
//! online and cached, is replaced by a geometric [`Connector`] between the same endpoints, and
//! each row's action comes from an [`ActionSource`] (inverse dynamics of the row and the next,
//! which needs the simulator and is supplied by the caller); the last row repeats the action
//! before it. Route, grounding and recovery are unchanged.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::edge_cache::{CacheKey, EdgeCache};
use super::planner::{DiffuserPlanner, LocoPlan, LocoPlanner, plan_from_tensor};
use super::records::{G2sdCall, Recovery};
use super::{Connector, LocoDiffusionModel, LocoGraph, LocoVqVae, RouteTable};
use crate::diffusion::DiffusionError;

/// Stream offset of the cached edge bridges.
pub const EDGE_STREAM: u64 = 0x3_0000_0000;

/// The state a subgoal code stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Grounding {
    /// The decoded prototype `D(z)` (the paper's "representative physical state").
    Prototype,
    /// The mean of the code's member states.
    MemberMean,
}

/// Counters of a planner's calls.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct G2sdStats {
    /// Calls that fell back to a start-only plan.
    pub fallbacks: usize,
    /// Calls from an unsafe code recovered through a safe out-neighbour.
    pub recoveries_neighbour: usize,
    /// Calls from an unsafe code recovered through the nearest safe code.
    pub recoveries_nearest: usize,
    /// Tail bridges found in the cache.
    pub cache_hits: usize,
    /// Tail bridges sampled and stored.
    pub cache_misses: usize,
}

/// The action of one planned step from its observation and the next (unnormalised).
pub type ActionSource<'a> = Box<dyn FnMut(&[f64], &[f64]) -> Result<Vec<f64>, DiffusionError> + 'a>;

/// G2SD's locomotion planner.
pub struct G2sdPlanner<'a> {
    model: &'a LocoDiffusionModel,
    sampler: DiffuserPlanner<'a>,
    vq: &'a LocoVqVae,
    graph: &'a LocoGraph,
    table: &'a RouteTable,
    grounding: Grounding,
    segment: usize,
    fallback_horizon: usize,
    cache_seed: u64,
    cache: HashMap<(u32, u32), Tensor>,
    preloaded: Option<&'a EdgeCache>,
    stats: G2sdStats,
    connector: Option<(Connector, f64, ActionSource<'a>)>,
}

impl<'a> G2sdPlanner<'a> {
    /// A planner with bridges of `segment` rows (the graph's `N`) sampled by `sampler`.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a graph of another task or segment length, or a VQ-VAE
    /// the graph was not built with.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        model: &'a LocoDiffusionModel,
        sampler: DiffuserPlanner<'a>,
        vq: &'a LocoVqVae,
        graph: &'a LocoGraph,
        table: &'a RouteTable,
        grounding: Grounding,
        fallback_horizon: usize,
        cache_seed: u64,
    ) -> Result<Self, DiffusionError> {
        let bad = |s: String| Err(DiffusionError::Config(s));
        if graph.env != model.preset.env || vq.env != model.preset.env {
            return bad(format!(
                "graph ({}), VQ-VAE ({}) and denoiser ({}) must be of one task",
                graph.env, vq.env, model.preset.env
            ));
        }
        let vq_hash = vq
            .content_hash()
            .map_err(|e| DiffusionError::Config(e.to_string()))?;
        if graph.vq_hash != vq_hash {
            return bad(format!(
                "the graph was built with VQ-VAE {:?}, not with this one ({vq_hash:?}); rebuild it",
                graph.vq_hash
            ));
        }
        if graph.dataset_hash != model.dataset_hash {
            return bad(format!(
                "the graph was built on dataset {:?}, the denoiser trained on {:?}; use one dataset",
                graph.dataset_hash, model.dataset_hash
            ));
        }
        model.preset.unet()?.check_horizon(graph.horizon).map_err(|e| {
            DiffusionError::Config(format!(
                "the graph's segment length N = {}: {e}; build the graph with an N the network takes",
                graph.horizon
            ))
        })?;
        Ok(Self {
            model,
            sampler,
            vq,
            graph,
            table,
            grounding,
            segment: graph.horizon,
            fallback_horizon,
            cache_seed,
            cache: HashMap::new(),
            preloaded: None,
            stats: G2sdStats::default(),
            connector: None,
        })
    }

    /// The same planner with every bridge replaced by `connector` over rows `dt` seconds apart,
    /// its actions from `actions` (the connector ablation); cached diffusion bridges, stored or
    /// given, are dropped.
    pub fn with_connector(
        mut self,
        connector: Connector,
        dt: f64,
        actions: ActionSource<'a>,
    ) -> Self {
        self.connector = Some((connector, dt, actions));
        self.cache.clear();
        self.preloaded = None;
        self
    }

    /// The same planner starting from the bridges of `cache` (built by `g2sd loco cache build`),
    /// whose key must be `key`, this planner's ([`crate::locomotion::methods`] computes it from
    /// the files and options). Cached bridges count as hits; edges the file lacks are filled
    /// lazily as without it, so plans are the same bits with or without the file.
    ///
    /// # Errors
    /// [`DiffusionError::Config`] for a cache of another key (the message names the field that
    /// differs), or with a connector (which draws no diffusion bridge).
    pub fn with_cache(
        mut self,
        cache: &'a EdgeCache,
        key: &CacheKey,
    ) -> Result<Self, DiffusionError> {
        if self.connector.is_some() {
            return Err(DiffusionError::Config(
                "an edge cache holds diffusion bridges, but the connector ablation draws none; \
                 drop --cache or --connector"
                    .into(),
            ));
        }
        if let Some(m) = cache.key.mismatch(key) {
            return Err(DiffusionError::Config(m));
        }
        self.preloaded = Some(cache);
        Ok(self)
    }

    /// The bridges this planner sampled itself (not those of a cache it was given), by edge.
    pub fn into_bridges(self) -> std::collections::BTreeMap<(u32, u32), Tensor> {
        self.cache.into_iter().collect()
    }

    /// A bridge of `segment` rows from observation `from` to `to`: diffusion (conditioned at
    /// both ends, drawn from `rng`) or the connector.
    fn bridge(
        &mut self,
        from: &[f64],
        to: &[f64],
        rng: &mut dyn rand::RngCore,
    ) -> Result<Tensor, DiffusionError> {
        let Some((connector, dt, actions)) = self.connector.as_mut() else {
            return self.sampler.sample(from, Some(to), self.segment, rng);
        };
        let nq = self.model.preset.task()?.nq;
        let rows = connector.connect(from, to, self.segment, nq, *dt);
        let norm = &self.model.normalizer;
        let mut flat = Vec::with_capacity(rows.len() * norm.transition_dim());
        let mut last = vec![0.0; norm.act_dim()];
        for (k, row) in rows.iter().enumerate() {
            if k + 1 < rows.len() {
                last = actions(row, &rows[k + 1])?;
            }
            flat.extend(norm.normalize_action(&last).iter().map(|&v| v as f32));
            flat.extend(norm.normalize_obs(row).iter().map(|&v| v as f32));
        }
        Ok(Tensor::from_vec(
            flat,
            (1, rows.len(), norm.transition_dim()),
            &candle_core::Device::Cpu,
        )?)
    }

    /// The counters so far.
    pub fn stats(&self) -> G2sdStats {
        self.stats
    }

    /// Tail bridges this planner sampled and stored (a cache it was given not counted).
    pub fn cache_len(&self) -> usize {
        self.cache.len()
    }

    /// The grounded state of a code.
    pub fn ground(&self, code: u32) -> Result<Vec<f64>, DiffusionError> {
        let node = self.graph.node(code).ok_or_else(|| {
            DiffusionError::Config(format!("code {code} is not a node of the graph"))
        })?;
        Ok(match self.grounding {
            Grounding::Prototype => node.prototype.clone(),
            Grounding::MemberMean => node.member_mean.clone(),
        })
    }

    /// The bridge of edge `(a, b)`: from the cache, or sampled from the edge's stream and stored.
    ///
    /// # Errors
    /// Sampling errors.
    pub fn edge_bridge(&mut self, a: u32, b: u32) -> Result<Tensor, DiffusionError> {
        let stored = self
            .cache
            .get(&(a, b))
            .or_else(|| self.preloaded.and_then(|c| c.bridges.get(&(a, b))));
        if let Some(t) = stored {
            self.stats.cache_hits += 1;
            return Ok(t.clone());
        }
        let stream = EDGE_STREAM + u64::from(a) * self.graph.codebook_size as u64 + u64::from(b);
        let mut rng = crate::rl::stream_rng(self.cache_seed, stream);
        let (ga, gb) = (self.ground(a)?, self.ground(b)?);
        let t = self.bridge(&ga, &gb, &mut rng)?;
        self.stats.cache_misses += 1;
        self.cache.insert((a, b), t.clone());
        Ok(t)
    }

    /// The leg of a call from observation `obs`: its code, route, recovery, online target and
    /// tail edges (none for a fallback: no safe node reachable).
    fn route(&mut self, obs: &[f64]) -> Result<Leg, DiffusionError> {
        let (codes, dists) = self
            .vq
            .encode_with_distances(&[obs.to_vec()])
            .map_err(|e| DiffusionError::Config(e.to_string()))?;
        let code = codes[0];
        let mut leg = Leg {
            code,
            route: Vec::new(),
            recovery: None,
            target: None,
            tail: Vec::new(),
        };
        if self.table.safe.binary_search(&code).is_ok() {
            let Some(route) = self.table.routes.get(&code).cloned().flatten() else {
                return Ok(leg);
            };
            leg.tail = route.codes[1..].windows(2).map(|w| (w[0], w[1])).collect();
            leg.target = Some(route.codes[1]);
            leg.route = route.codes;
            return Ok(leg);
        }
        let start = match self.table.recovery_neighbour(self.graph, code) {
            Some(z) => {
                self.stats.recoveries_neighbour += 1;
                leg.recovery = Some(Recovery::Neighbour);
                z
            }
            None => {
                let Some(&z) = self
                    .table
                    .safe
                    .iter()
                    .min_by(|a, b| dists[**a as usize].total_cmp(&dists[**b as usize]))
                else {
                    return Ok(leg);
                };
                self.stats.recoveries_nearest += 1;
                leg.recovery = Some(Recovery::Nearest);
                z
            }
        };
        leg.target = Some(start);
        match self.table.routes.get(&start).cloned().flatten() {
            Some(r) => {
                leg.tail = r.codes.windows(2).map(|w| (w[0], w[1])).collect();
                leg.route = r.codes;
            }
            None => leg.route = vec![start],
        }
        Ok(leg)
    }
}

/// One call's leg: the observation's code, the route from it (or from the recovery start), the
/// recovery, the online bridge's target code (none: fall back) and the tail's edges.
struct Leg {
    code: u32,
    route: Vec<u32>,
    recovery: Option<Recovery>,
    target: Option<u32>,
    tail: Vec<(u32, u32)>,
}

/// Joins an online bridge and tail bridges: all rows of the first, rows `1 …` of the others.
///
/// # Errors
/// Candle errors; bridges of different widths.
pub fn stitch(online: &Tensor, tail: &[Tensor]) -> Result<Tensor, DiffusionError> {
    let mut parts = vec![online.clone()];
    for t in tail {
        let n = t.dim(1)?;
        parts.push(t.narrow(1, 1, n - 1)?);
    }
    Ok(Tensor::cat(&parts, 1)?)
}

impl LocoPlanner for G2sdPlanner<'_> {
    fn name(&self) -> &str {
        match &self.connector {
            None => "g2sd",
            Some((Connector::Linear, ..)) => "g2sd-linear",
            Some((Connector::CubicHermite, ..)) => "g2sd-cubic-hermite",
            Some((Connector::HermiteZeroVelocity, ..)) => "g2sd-hermite-zero-velocity",
            Some((Connector::MinimumSnap, ..)) => "g2sd-minimum-snap",
        }
    }

    fn plan(
        &mut self,
        obs: &[f64],
        rng: &mut dyn rand::RngCore,
    ) -> Result<LocoPlan, DiffusionError> {
        let started = Instant::now();
        let leg = self.route(obs)?;
        let mut call = G2sdCall {
            code: leg.code,
            route: leg.route,
            recovery: leg.recovery,
            cache_hits: 0,
            cache_misses: 0,
        };
        let Some(target) = leg.target else {
            self.stats.fallbacks += 1;
            let x = self.sampler.sample(obs, None, self.fallback_horizon, rng)?;
            let mut plan = plan_from_tensor(&x, self.model, started.elapsed().as_secs_f64(), true)?;
            plan.g2sd = Some(call);
            return Ok(plan);
        };
        let goal = self.ground(target)?;
        let online = self.bridge(obs, &goal, rng)?;
        let before = self.stats;
        let tail = leg
            .tail
            .iter()
            .map(|&(a, b)| self.edge_bridge(a, b))
            .collect::<Result<Vec<_>, _>>()?;
        call.cache_hits = self.stats.cache_hits - before.cache_hits;
        call.cache_misses = self.stats.cache_misses - before.cache_misses;
        let x = stitch(&online, &tail)?;
        let mut plan = plan_from_tensor(&x, self.model, started.elapsed().as_secs_f64(), false)?;
        plan.g2sd = Some(call);
        Ok(plan)
    }
}
