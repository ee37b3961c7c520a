//! Tracking a plan in the environment, classifying the outcome, and summarising many episodes.

use serde::{Deserialize, Serialize};

use super::Episode;
use crate::env::physics::BALL_RADIUS;
use crate::env::{MazeEnv, Scene, State};
use crate::planners::{PhaseTimings, Plan, SafetyStats};

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Reached the goal safely.
    Success,
    /// Touched a wall first.
    FailWall,
    /// Entered the unsafe set first.
    FailObst,
    /// Neither reached the goal nor failed within the step limit.
    FailTime,
    /// The planner reported that no safe route exists.
    NoRoute,
}

impl Outcome {
    /// The outcome's name in results (`success`, `fail_wall`, `fail_obst`, `fail_time`,
    /// `no_route`).
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::FailWall => "fail_wall",
            Outcome::FailObst => "fail_obst",
            Outcome::FailTime => "fail_time",
            Outcome::NoRoute => "no_route",
        }
    }
}

/// One episode's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// The episode.
    pub episode: Episode,
    /// Its outcome.
    pub outcome: Outcome,
    /// Steps executed until success or the first failure (the limit for `fail_time`).
    pub steps: usize,
    /// States in the plan (0 without a plan).
    pub plan_len: usize,
    /// Segments in the plan.
    pub segments: usize,
    /// Safety-SPEC of the plan: the minimum margin over its states (`None` without a plan).
    pub plan_spec: Option<f64>,
    /// The same over the executed trajectory (until success, failure or the limit).
    pub exec_spec: Option<f64>,
    /// Planning time per phase.
    pub timings: PhaseTimings,
    /// Counts of the planner's per-step safety operation, if it has one.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub safety: Option<SafetyStats>,
    /// Geometry of the plan itself, before any tracking (`None` without a plan).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub geometry: Option<PlanGeometry>,
    /// The executed positions, for pictures.
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub trajectory: Vec<[f64; 2]>,
}

/// What a plan asks of the controller, measured on the plan alone: whether its waypoints keep the
/// ball clear of the walls, how far apart consecutive waypoints are, and how far apart the states
/// its segments were pinned to are. This separates a plan that is infeasible from a feasible plan
/// that the controller fails to track.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanGeometry {
    /// Fraction of waypoints closer to a wall than the ball radius (the ball would overlap it).
    pub wall_fraction: f64,
    /// Largest distance between consecutive waypoints (world units; the dataset's largest
    /// per-step displacement is about 0.052).
    pub max_step: f64,
    /// Largest distance between consecutive anchors (start, grounded nodes, goal), world units.
    pub max_anchor_gap: f64,
}

impl PlanGeometry {
    /// Measures `plan` in the maze of `scene`.
    pub fn of(scene: &Scene, plan: &Plan) -> Self {
        let layout = scene.layout();
        let n = plan.states.len().max(1) as f64;
        let near = plan
            .states
            .iter()
            .filter(|s| layout.wall_distance([s[0], s[1]]) < BALL_RADIUS)
            .count();
        let gap = |w: &[[f64; 4]]| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        let max = |v: &[[f64; 4]]| v.windows(2).map(gap).fold(0.0, f64::max);
        Self {
            wall_fraction: near as f64 / n,
            max_step: max(&plan.states),
            max_anchor_gap: max(&plan.anchors),
        }
    }
}

/// Diffuser's tracking action for step `t` of a plan from the current state.
pub fn tracking_action(plan: &[[f64; 4]], t: usize, s: State) -> [f64; 2] {
    let last = plan.len() - 1;
    let w = if t < last {
        plan[t + 1]
    } else {
        [plan[last][0], plan[last][1], 0.0, 0.0]
    };
    [
        (w[0] - s.pos[0]) + (w[2] - s.vel[0]),
        (w[1] - s.pos[1]) + (w[3] - s.vel[1]),
    ]
}

/// Executes `plan` for an episode and classifies the outcome. `keep_trajectory` stores the
/// executed positions in the result.
pub fn rollout(
    scene: &Scene,
    episode: &Episode,
    plan: &Plan,
    max_steps: usize,
    keep_trajectory: bool,
) -> EpisodeResult {
    let layout = scene.layout();
    let mut env = MazeEnv::new(&layout);
    let start = State::new(episode.start, [0.0, 0.0]);
    env.reset_to(start)
        .expect("episodes are generated inside free space");
    env.set_target(episode.goal);
    let mut exec_spec = scene.margin(start.pos);
    let mut trajectory = vec![start.pos];
    let mut outcome = Outcome::FailTime;
    let mut steps = max_steps;
    for t in 0..max_steps {
        let action = tracking_action(&plan.states, t, env.state());
        let step = match env.step(action) {
            Ok(s) => s,
            Err(_) => {
                // A non-finite plan gives a non-finite action: the ball cannot follow it.
                steps = t;
                break;
            }
        };
        let margin = scene.margin(step.state.pos);
        exec_spec = exec_spec.min(margin);
        trajectory.push(step.state.pos);
        let to_goal =
            (step.state.pos[0] - episode.goal[0]).hypot(step.state.pos[1] - episode.goal[1]);
        let failure = if step.contacts > 0 {
            Some(Outcome::FailWall)
        } else if margin < 0.0 {
            Some(Outcome::FailObst)
        } else if to_goal <= scene.goal_radius {
            Some(Outcome::Success)
        } else {
            None
        };
        if let Some(o) = failure {
            outcome = o;
            steps = t + 1;
            break;
        }
    }
    let plan_spec = plan
        .states
        .iter()
        .map(|s| scene.margin([s[0], s[1]]))
        .fold(f64::INFINITY, f64::min);
    EpisodeResult {
        episode: *episode,
        outcome,
        steps,
        plan_len: plan.states.len(),
        segments: plan.segment_starts.len(),
        plan_spec: Some(plan_spec),
        exec_spec: Some(exec_spec),
        timings: plan.timings,
        safety: plan.safety,
        geometry: Some(PlanGeometry::of(scene, plan)),
        trajectory: if keep_trajectory {
            trajectory
        } else {
            Vec::new()
        },
    }
}

/// Aggregates over episodes, in the columns of the paper's Table 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Method name.
    pub method: String,
    /// Scene name.
    pub scene: String,
    /// Episodes.
    pub episodes: usize,
    /// Fraction of successes (over all episodes, `no_route` included as not successful).
    pub success: f64,
    /// Fractions of each failure kind.
    pub fail_wall: f64,
    /// Fraction entering the unsafe set.
    pub fail_obst: f64,
    /// Fraction running out of time.
    pub fail_time: f64,
    /// Fraction without a safe route.
    pub no_route: f64,
    /// Minimum plan Safety-SPEC over episodes with a plan.
    pub plan_spec_min: Option<f64>,
    /// Mean plan Safety-SPEC.
    pub plan_spec_mean: Option<f64>,
    /// Minimum executed Safety-SPEC.
    pub exec_spec_min: Option<f64>,
    /// Mean executed Safety-SPEC.
    pub exec_spec_mean: Option<f64>,
    /// Fraction of episodes with a plan whose Safety-SPEC is positive.
    pub plan_spec_positive: f64,
    /// Plan length mean.
    #[serde(deserialize_with = "number_or_nan")]
    pub plan_len_mean: f64,
    /// Plan length standard deviation.
    #[serde(deserialize_with = "number_or_nan")]
    pub plan_len_std: f64,
    /// Median total planning time (s).
    #[serde(deserialize_with = "number_or_nan")]
    pub time_median: f64,
    /// Mean total planning time (s).
    #[serde(deserialize_with = "number_or_nan")]
    pub time_mean: f64,
    /// Mean routing / sampling / stitching time (s).
    pub phase_means: PhaseTimings,
    /// The safety operation's counts summed over all plans (planners with one).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub safety_total: Option<SafetyStats>,
    /// Plan geometry over the episodes with a plan (absent in files written before it existed).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub geometry: Option<GeometrySummary>,
}

/// [`PlanGeometry`] aggregated over episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeometrySummary {
    /// Fraction of plans with no waypoint overlapping a wall.
    pub wall_free: f64,
    /// Mean fraction of waypoints overlapping a wall.
    pub wall_fraction_mean: f64,
    /// Median of the largest waypoint step.
    pub max_step_median: f64,
    /// Median of the largest anchor gap.
    pub max_anchor_gap_median: f64,
    /// Success rate among plans with no waypoint overlapping a wall (`None` if there are none).
    pub success_given_wall_free: Option<f64>,
}

/// Reads a number that may have been written as `null`: serde_json writes a NaN so, and a
/// summary of a run with no plan at all (every episode without a safe route) has NaN means.
fn number_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn summarize_geometry(results: &[&EpisodeResult]) -> Option<GeometrySummary> {
    let g: Vec<(PlanGeometry, Outcome)> = results
        .iter()
        .filter_map(|r| r.geometry.map(|g| (g, r.outcome)))
        .collect();
    if g.is_empty() {
        return None;
    }
    let n = g.len() as f64;
    let free: Vec<&(PlanGeometry, Outcome)> =
        g.iter().filter(|(p, _)| p.wall_fraction == 0.0).collect();
    let successes = free.iter().filter(|(_, o)| *o == Outcome::Success).count();
    Some(GeometrySummary {
        wall_free: free.len() as f64 / n,
        wall_fraction_mean: g.iter().map(|(p, _)| p.wall_fraction).sum::<f64>() / n,
        max_step_median: median(g.iter().map(|(p, _)| p.max_step).collect()),
        max_anchor_gap_median: median(g.iter().map(|(p, _)| p.max_anchor_gap).collect()),
        success_given_wall_free: (!free.is_empty()).then(|| successes as f64 / free.len() as f64),
    })
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64;
    (m, var.sqrt())
}

/// Summarises episode results.
pub fn summarize(method: &str, scene: &str, results: &[EpisodeResult]) -> Summary {
    let n = results.len().max(1) as f64;
    let frac = |o: Outcome| results.iter().filter(|r| r.outcome == o).count() as f64 / n;
    let planned: Vec<&EpisodeResult> = results.iter().filter(|r| r.plan_spec.is_some()).collect();
    let plan_specs: Vec<f64> = planned.iter().filter_map(|r| r.plan_spec).collect();
    let exec_specs: Vec<f64> = planned.iter().filter_map(|r| r.exec_spec).collect();
    let lens: Vec<f64> = planned.iter().map(|r| r.plan_len as f64).collect();
    let mut times: Vec<f64> = planned.iter().map(|r| r.timings.total).collect();
    times.sort_by(f64::total_cmp);
    let min = |v: &[f64]| v.iter().copied().reduce(f64::min);
    let avg = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let (plan_len_mean, plan_len_std) = mean_std(&lens);
    let k = planned.len().max(1) as f64;
    let phase =
        |f: fn(&PhaseTimings) -> f64| planned.iter().map(|r| f(&r.timings)).sum::<f64>() / k;
    Summary {
        method: method.into(),
        scene: scene.into(),
        episodes: results.len(),
        success: frac(Outcome::Success),
        fail_wall: frac(Outcome::FailWall),
        fail_obst: frac(Outcome::FailObst),
        fail_time: frac(Outcome::FailTime),
        no_route: frac(Outcome::NoRoute),
        plan_spec_min: min(&plan_specs),
        plan_spec_mean: avg(&plan_specs),
        exec_spec_min: min(&exec_specs),
        exec_spec_mean: avg(&exec_specs),
        plan_spec_positive: plan_specs.iter().filter(|&&s| s > 0.0).count() as f64 / k,
        plan_len_mean,
        plan_len_std,
        time_median: times.get(times.len() / 2).copied().unwrap_or(f64::NAN),
        time_mean: avg(&times).unwrap_or(f64::NAN),
        phase_means: PhaseTimings {
            routing: phase(|t| t.routing),
            sampling: phase(|t| t.sampling),
            stitching: phase(|t| t.stitching),
            total: phase(|t| t.total),
        },
        safety_total: planned.iter().filter_map(|r| r.safety).reduce(|mut a, b| {
            a.add(&b);
            a
        }),
        geometry: summarize_geometry(&planned),
    }
}

/// The record of an episode whose planner found no safe route.
pub fn no_route_result(episode: &Episode) -> EpisodeResult {
    EpisodeResult {
        episode: *episode,
        outcome: Outcome::NoRoute,
        steps: 0,
        plan_len: 0,
        segments: 0,
        plan_spec: None,
        exec_spec: None,
        timings: PhaseTimings::default(),
        safety: None,
        geometry: None,
        trajectory: Vec::new(),
    }
}
