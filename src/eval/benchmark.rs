//! The episode benchmark: one loop that plans every episode from its own seed and, for the
//! benchmark proper, tracks each plan in the environment. `g2sd eval`, the planner stage of
//! `g2sd reproduce`, `g2sd analyze manifold` and the rupture measurement all run their episodes
//! through it, so every method sees the same queries and the same random streams.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use serde::Serialize;

use super::{Episode, EpisodeResult, Summary, no_route_result, rollout};
use crate::certify::{PlanCertificate, RouteCertificate};
use crate::env::{FEASIBILITY_STEP, FreeSpace, Scene, State};
use crate::graph::SafeGraph;
use crate::planners::{Plan, PlanError, Planner, Query};

impl Episode {
    /// The planning query of the episode: its start at rest and its goal.
    pub fn query(&self) -> Query {
        Query {
            start: State::new(self.start, [0.0, 0.0]),
            goal: self.goal,
        }
    }

    /// A fresh generator for the episode's planner randomness.
    pub fn rng(&self) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(self.seed)
    }
}

/// A plan that failed for a reason other than "no safe route", with the episode it failed on.
#[derive(Debug, thiserror::Error)]
#[error("{method} episode {episode}: {source}")]
pub struct EpisodeError {
    /// The planner's name.
    pub method: String,
    /// The episode's index.
    pub episode: usize,
    /// What failed.
    #[source]
    pub source: Box<PlanError>,
}

/// Plans every episode with `plan` (given the planner, the episode's query and its generator),
/// in order, and hands each episode with its outcome to `each`: the plan, or `None` where the
/// planner answered "no safe route".
///
/// # Errors
/// The first [`EpisodeError`]: a planner error other than [`PlanError::NoRoute`].
pub fn for_each_plan<P: Planner + ?Sized, T>(
    planner: &mut P,
    episodes: &[Episode],
    mut plan: impl FnMut(&mut P, &Query, &mut ChaCha8Rng) -> Result<T, PlanError>,
    mut each: impl FnMut(&Episode, Option<T>),
) -> Result<(), EpisodeError> {
    for e in episodes {
        let planned = match plan(planner, &e.query(), &mut e.rng()) {
            Ok(p) => Some(p),
            Err(PlanError::NoRoute(_)) => None,
            Err(err) => {
                return Err(EpisodeError {
                    method: planner.name().to_string(),
                    episode: e.index,
                    source: Box::new(err),
                });
            }
        };
        each(e, planned);
    }
    Ok(())
}

/// The benchmark of one planner: every episode planned ([`Planner::plan`]) and tracked in
/// `scene` for at most the scene's episode limit, "no safe route" counted as its outcome.
/// `each` sees every episode with its plan (if any) and its row, e.g. to check certificates,
/// keep plans or advance a progress bar.
///
/// # Errors
/// As [`for_each_plan`].
pub fn run_episodes(
    planner: &mut dyn Planner,
    scene: &Scene,
    episodes: &[Episode],
    mut each: impl FnMut(&Episode, Option<&Plan>, &EpisodeResult),
) -> Result<Vec<EpisodeResult>, EpisodeError> {
    let limit = crate::env::maze_env::episode_constants(scene.layout).0;
    let mut rows = Vec::with_capacity(episodes.len());
    for_each_plan(
        planner,
        episodes,
        |p, query, rng| p.plan(query, rng),
        |e, plan| {
            let row = match &plan {
                Some(plan) => rollout(scene, e, plan, limit, false),
                None => no_route_result(e),
            };
            each(e, plan.as_ref(), &row);
            rows.push(row);
        },
    )?;
    Ok(rows)
}

/// The episodes with no collision-free, safe path between start and goal.
#[derive(Debug, Clone, Serialize)]
pub struct Feasibility {
    /// Grid step of the free-space labels.
    pub step: f64,
    /// Connected components of the scene's free space.
    pub components: usize,
    /// Indices of the episodes whose start and goal lie in different components.
    pub infeasible: Vec<usize>,
}

/// One method's results on an episode set: its summary, every episode's row, and (with
/// certification) the checker's tally.
#[derive(Debug, Serialize)]
pub struct MethodResults {
    /// The summary (Table 1's columns).
    pub summary: Summary,
    /// Every episode's row.
    pub rows: Vec<EpisodeResult>,
    /// With `--certify`: the checker's verdicts on every plan's certificate.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub certificates: Option<CertificateTally>,
}

/// The checker's verdicts on the certificates of one method's plans.
#[derive(Debug, Default, Serialize)]
pub struct CertificateTally {
    /// Certificates issued and checked (one per plan; episodes with no route have none).
    pub checked: usize,
    /// Of those, valid.
    pub valid: usize,
    /// Invalid ones by their first failed claim.
    pub failed_claims: std::collections::BTreeMap<String, usize>,
    /// `(episode, failed claim)` of every invalid one.
    pub failed: Vec<(usize, String)>,
}

impl Feasibility {
    /// The free-space labelling of `scene` at [`FEASIBILITY_STEP`] and the episodes it
    /// declares infeasible.
    pub fn of(scene: &Scene, episodes: &[Episode]) -> Self {
        let free = FreeSpace::new(scene, FEASIBILITY_STEP);
        Self {
            step: free.step(),
            components: free.components(),
            infeasible: episodes
                .iter()
                .filter(|e| !free.connects(e.start, e.goal))
                .map(|e| e.index)
                .collect(),
        }
    }
}

impl CertificateTally {
    /// Issues `plan`'s certificate for episode `e` (with its route's certificate when `safe`
    /// is given) and checks it with the independent checker.
    pub fn check(
        &mut self,
        method: &str,
        scene: &Scene,
        e: &Episode,
        plan: &crate::planners::Plan,
        safe: Option<&SafeGraph<'_>>,
    ) {
        let start = State::new(e.start, [0.0, 0.0]);
        let route = match (&plan.route, safe) {
            (Some(route), Some(safe)) => {
                Some(RouteCertificate::issue(safe, route, e.start, e.goal))
            }
            _ => None,
        };
        let cert = PlanCertificate::issue(method, scene, &start, e.goal, plan, route);
        let verdict = crate::certify::check_plan(&cert, safe.map(|s| s.graph), scene);
        self.checked += 1;
        if verdict.valid {
            self.valid += 1;
        } else {
            let claim = verdict.failed_claim.unwrap_or_default();
            *self.failed_claims.entry(claim.clone()).or_default() += 1;
            self.failed.push((e.index, claim));
        }
    }
}
