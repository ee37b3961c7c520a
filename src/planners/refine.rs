//! Kinematic refinement of a sampled plan, an extension beyond the paper (off by default).
//!
//! Diffuser's tracking controller (unit P and D gains, `../specs/baselines.md` §2.4) follows a
//! plan's **velocity** channels closely and corrects position errors only slowly: the D term
//! changes the ball's velocity by up to 0.24 per step, while a position error of 0.1 pushes with a
//! tenth of that. A sampled plan whose positions and velocities disagree, or whose positions ask
//! for more than the ball's top speed of 5, is therefore tracked with a growing lag, and a lagging
//! ball cuts corners into walls. The refinement keeps the plan's **path** and replaces its timing
//! with one the ball can follow, in two steps:
//!
//! 1. **Smoothing** (Whittaker–Henderson): positions `p̃` minimise
//!    `Σ_t ‖p̃_t − p_t‖² + λ Σ_t ‖p̃_{t+1} − 2p̃_t + p̃_{t−1}‖²` with the start and goal positions
//!    held fixed. The normal equations are a symmetric positive-definite pentadiagonal system per
//!    coordinate, solved exactly by a banded Cholesky factorisation in `O(T)`
//!    ([`smooth_positions`]).
//! 2. **Re-timing**: along the smoothed polyline, the speed profile is the largest one that starts
//!    at the start state's speed, ends at rest, never exceeds `max_speed`, and changes by at most
//!    `max_accel` along the path (the forward–backward pass of time-optimal path
//!    parameterisation, on a grid of 0.005 world units). The path is then sampled every `Δt`, and
//!    each velocity is the Euler-consistent `v_j = (p_j − p_{j−1})/Δt` of the environment's
//!    integrator (`q' = q + Δt·v'`). See [`retime`]. Optionally (`max_lateral_accel`), the
//!    speed is also capped at `√(a/κ)` where the path's discrete curvature is `κ`
//!    ([`curvature_caps`], [`retime_capped`]), so the acceleration across the path stays below
//!    `a` as well.
//!
//! Optionally (`wall_clearance`), between the two steps the smoothed path is **pushed clear of
//! the walls**: every interior point closer than the clearance to a wall box moves out along the
//! box's normal, the path is smoothed lightly, and so on for a few rounds, ending with a push
//! ([`keep_clear`]). A ball tracking the plan then has the clearance minus its radius as room
//! for its tracking error before it touches a wall. Safety comes first: the push never lowers a
//! point's margin from the scene's unsafe sets below what it was (up to the same room beyond the
//! ball), and lifts a point inside one to its edge. The scene is needed for this, so
//! [`KinematicRefinement::apply`] takes it.
//!
//! The refined plan starts at the query's start state and ends at the goal at rest, both exactly;
//! its length follows from the path and the speed limit, not from the segment count. The
//! interior anchors keep their values (they are what the segments were sampled between), but the
//! joints between segments are no longer anchor states, so a refined plan's certificate checks
//! its kinematics instead of its joints ([`crate::certify::check_plan`]).

use serde::{Deserialize, Serialize};

use super::{Plan, PlanError, Planner, Query, StepObserver};
use crate::env::physics::{DAMPING, DT, GEAR, MASS, MAX_SPEED};
use crate::env::{Layout, Scene};

/// Arc-length resolution of the speed profile (world units): a tenth of the dataset's largest
/// step between consecutive states (about 0.052).
pub const PROFILE_STEP: f64 = 0.005;

/// Settings of the kinematic refinement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KinematicRefinement {
    /// Weight `λ` of the squared second differences of the positions.
    pub smoothing: f64,
    /// Top speed of the re-timed plan (world units per second).
    pub max_speed: f64,
    /// Largest change of speed along the path (world units per second²).
    pub max_accel: f64,
    /// Beyond the first version: the largest acceleration **across** the path, `v²κ` at
    /// curvature `κ`, so the speed drops in tight turns to `√(a/κ)` ([`curvature_caps`]).
    /// `None`: only the speed along the path is limited.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_lateral_accel: Option<f64>,
    /// Beyond the first version: the least distance from the smoothed path's interior points to
    /// any wall box ([`keep_clear`]; world units, the ball's radius is 0.1). `None`: the walls
    /// are not consulted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_clearance: Option<f64>,
}

impl Default for KinematicRefinement {
    /// `λ = 300` (the smoother keeps half the amplitude of an oscillation with a period of
    /// `2π·λ^{1/4} ≈ 26` states, about one segment's length), a top speed of 3 (three fifths of the environment's velocity clip of 5)
    /// and an acceleration of 6 (a quarter of the actuator's `gear/mass ≈ 23.9`), leaving the
    /// controller's feedback terms room to correct. On the 50 selection episodes (seed 1) every
    /// λ in 100–1000 with every (speed, acceleration) in {(3, 6), (2.5, 5), (3, 3), (2, 4)} gave
    /// the same success; the values were not tuned further.
    fn default() -> Self {
        Self {
            smoothing: 300.0,
            max_speed: 3.0,
            max_accel: 6.0,
            max_lateral_accel: None,
            wall_clearance: None,
        }
    }
}

impl KinematicRefinement {
    /// The refinement of the extended G2SD ([`crate::planners::G2sdConfig::extended`]): the
    /// default smoothing and limits, with the path kept 0.2 from every wall (twice the ball's
    /// radius; chosen among 0.15, 0.2 and 0.3 on development episodes, `reports/g2sd-eval/`).
    pub fn extended() -> Self {
        Self {
            wall_clearance: Some(0.2),
            ..Self::default()
        }
    }
}

/// Rounds of push and light smoothing in [`keep_clear`].
pub const CLEAR_ROUNDS: usize = 10;

/// Smoothing weight between pushes in [`keep_clear`]: it halves an oscillation with a period of
/// `2π·10^{1/4} ≈ 11` states, so it rounds the kinks a push leaves without pulling the whole path
/// tighter the way repeated smoothing at the main weight would.
pub const CLEAR_SMOOTHING: f64 = 10.0;

/// Most moves of one point in one push of [`keep_clear`].
pub const PUSH_MOVES: usize = 32;

/// Largest clearance [`keep_clear`] accepts: below half a corridor (the maze's free cells are 1
/// wide), so that both sides of a corridor can be kept clear at once.
pub const MAX_WALL_CLEARANCE: f64 = 0.45;

/// The actuator's largest acceleration of a ball at rest, `gear/(mass + Δt·damping)` with the
/// action at its clip of 1.
pub fn actuator_accel() -> f64 {
    GEAR / (MASS + DT * DAMPING)
}

impl KinematicRefinement {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`PlanError::Mismatch`] naming the bad value and its range.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |what: &str, v: f64, range: String| {
            Err(PlanError::Mismatch(format!(
                "refinement {what} {v} is outside {range}"
            )))
        };
        if !(self.smoothing.is_finite() && self.smoothing >= 0.0) {
            return bad("smoothing", self.smoothing, "[0, ∞)".into());
        }
        if !(self.max_speed > 0.0 && self.max_speed <= MAX_SPEED) {
            return bad(
                "max speed",
                self.max_speed,
                format!("(0, {MAX_SPEED}], the environment's velocity clip"),
            );
        }
        let a = actuator_accel();
        if !(self.max_accel > 0.0 && self.max_accel < a) {
            return bad(
                "max acceleration",
                self.max_accel,
                format!("(0, {a:.2}), the actuator's top acceleration"),
            );
        }
        if let Some(c) = self.wall_clearance {
            if !(c.is_finite() && (0.0..=MAX_WALL_CLEARANCE).contains(&c)) {
                return bad(
                    "wall clearance",
                    c,
                    format!("[0, {MAX_WALL_CLEARANCE}], below half a corridor"),
                );
            }
        }
        if let Some(l) = self.max_lateral_accel {
            if !(l > 0.0 && l < a) {
                return bad(
                    "max lateral acceleration",
                    l,
                    format!("(0, {a:.2}), the actuator's top acceleration"),
                );
            }
        }
        Ok(())
    }

    /// The refined plan: smoothed path (kept clear of `scene`'s walls and unsafe sets when
    /// `wall_clearance` asks), re-timed, with Euler-consistent velocities. Segment starts are carried over to the
    /// first re-timed state at or beyond their arc length; the time spent is added to the plan's
    /// stitching phase.
    ///
    /// # Errors
    /// Bad settings ([`KinematicRefinement::validate`]) or a non-finite plan state.
    pub fn apply(&self, plan: &Plan, scene: &Scene) -> Result<Plan, PlanError> {
        self.validate()?;
        let t0 = std::time::Instant::now();
        let (Some(first), Some(last)) = (plan.states.first(), plan.states.last()) else {
            return Err(PlanError::Mismatch("cannot refine an empty plan".into()));
        };
        if let Some(i) = plan
            .states
            .iter()
            .position(|s| !s.iter().all(|v| v.is_finite()))
        {
            return Err(PlanError::Mismatch(format!(
                "plan state {i} is not finite: {:?}; the denoiser's output cannot be refined",
                plan.states[i]
            )));
        }
        let positions: Vec<[f64; 2]> = plan.states.iter().map(|s| [s[0], s[1]]).collect();
        let mut smooth = smooth_positions(&positions, self.smoothing);
        if let Some(c) = self.wall_clearance {
            smooth = keep_clear(&smooth, scene, c);
        }
        let v_start = first[2].hypot(first[3]);
        let caps = match self.max_lateral_accel {
            Some(a) => curvature_caps(&smooth, a),
            None => Vec::new(),
        };
        let timed = retime_capped(&smooth, v_start, self.max_speed, self.max_accel, &caps);
        let mut states: Vec<[f64; 4]> = Vec::with_capacity(timed.positions.len());
        for (j, p) in timed.positions.iter().enumerate() {
            let v = if j == 0 {
                [first[2], first[3]]
            } else {
                let q = timed.positions[j - 1];
                [(p[0] - q[0]) / DT, (p[1] - q[1]) / DT]
            };
            states.push([p[0], p[1], v[0], v[1]]);
        }
        states[0] = *first;
        if states.len() > 1 {
            let n = states.len();
            states[n - 1] = [last[0], last[1], 0.0, 0.0];
        }
        // Each segment starts at the first re-timed state at or beyond its arc length, and at
        // least one state after the previous segment's start.
        let last_index = states.len() - 1;
        let mut segment_starts: Vec<usize> = Vec::with_capacity(plan.segment_starts.len());
        for &i in &plan.segment_starts {
            let s = timed.vertex_arc[i.min(timed.vertex_arc.len() - 1)];
            let at = match segment_starts.last() {
                None => 0,
                Some(&prev) => timed.arc.partition_point(|&a| a < s).max(prev + 1),
            };
            segment_starts.push(at.min(last_index));
        }
        let mut out = plan.clone();
        out.states = states;
        out.segment_starts = segment_starts;
        out.refinement = Some(*self);
        let spent = t0.elapsed().as_secs_f64();
        out.timings.stitching += spent;
        out.timings.total += spent;
        Ok(out)
    }
}

/// Whittaker–Henderson smoothing of a 2-D sequence with both ends held fixed: minimises
/// `Σ_t ‖x_t − p_t‖² + λ Σ_t ‖x_{t+1} − 2x_t + x_{t−1}‖²`. Sequences of fewer than three points
/// and `λ = 0` are returned unchanged.
pub fn smooth_positions(p: &[[f64; 2]], lambda: f64) -> Vec<[f64; 2]> {
    let t = p.len();
    if t < 3 || lambda == 0.0 {
        return p.to_vec();
    }
    // λ·DᵀD in band form: band[d][i] is entry (i, i + d) for d = 0, 1, 2.
    let mut band = [vec![0.0; t], vec![0.0; t], vec![0.0; t]];
    const C: [f64; 3] = [1.0, -2.0, 1.0];
    for i in 0..t - 2 {
        for a in 0..3 {
            for b in a..3 {
                band[b - a][i + a] += lambda * C[a] * C[b];
            }
        }
    }
    let entry = |i: usize, j: usize| -> f64 {
        let (lo, hi) = if i <= j { (i, j) } else { (j, i) };
        match hi - lo {
            d @ 0..=2 => band[d][lo],
            _ => 0.0,
        }
    };
    // Interior unknowns 1..t−1; the fixed ends move to the right-hand side.
    let n = t - 2;
    let ends = [0, t - 1];
    let mut rhs: Vec<[f64; 2]> = (1..t - 1)
        .map(|i| {
            let mut r = p[i];
            for &e in &ends {
                let a = entry(i, e);
                r[0] -= a * p[e][0];
                r[1] -= a * p[e][1];
            }
            r
        })
        .collect();
    // Banded Cholesky of M = I + λ·DᵀD on the interior: l[d][i] is L(i, i − d).
    let m = |i: usize, j: usize| entry(i + 1, j + 1) + if i == j { 1.0 } else { 0.0 };
    let mut l = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    for i in 0..n {
        for j in i.saturating_sub(2)..=i {
            let mut sum = m(i, j);
            for k in i.saturating_sub(2)..j {
                if i - k <= 2 && j - k <= 2 {
                    sum -= l[i - k][i] * l[j - k][j];
                }
            }
            if i == j {
                l[0][i] = sum.sqrt();
            } else {
                l[i - j][i] = sum / l[0][j];
            }
        }
    }
    // Forward substitution L·y = rhs, then back substitution Lᵀ·x = y.
    for i in 0..n {
        for d in 1..=2.min(i) {
            let y = rhs[i - d];
            rhs[i][0] -= l[d][i] * y[0];
            rhs[i][1] -= l[d][i] * y[1];
        }
        rhs[i][0] /= l[0][i];
        rhs[i][1] /= l[0][i];
    }
    for i in (0..n).rev() {
        for d in 1..=2 {
            if i + d < n {
                let x = rhs[i + d];
                rhs[i][0] -= l[d][i + d] * x[0];
                rhs[i][1] -= l[d][i + d] * x[1];
            }
        }
        rhs[i][0] /= l[0][i];
        rhs[i][1] /= l[0][i];
    }
    let mut out = Vec::with_capacity(t);
    out.push(p[0]);
    out.extend(rhs);
    out.push(p[t - 1]);
    out
}

/// Moves `p` away from the walls until it lies at least `clearance` from every wall box, never
/// letting its safety margin fall below `floor`: each move goes out along the nearest box's
/// normal by the shortfall, or, when the margin is below `floor`, out along the nearest unsafe
/// set's normal first. The safety margin has the last word: where a wall and an unsafe set leave
/// no room for both, the point keeps its margin and comes closer to the wall. At most
/// [`PUSH_MOVES`] moves of each kind (two boxes at an inner corner take two; where both bind,
/// the moves alternate and approach the corner geometrically); whether it moved.
fn push_clear(p: &mut [f64; 2], maze: &Layout, scene: &Scene, clearance: f64, floor: f64) -> bool {
    let mut moved = false;
    let lift = |p: &mut [f64; 2]| -> bool {
        let (m, g) = scene.margin_and_gradient(*p);
        let norm = g[0].hypot(g[1]);
        if m < floor && norm > 0.0 {
            p[0] += g[0] / norm * (floor - m);
            p[1] += g[1] / norm * (floor - m);
            true
        } else {
            false
        }
    };
    for _ in 0..PUSH_MOVES {
        if lift(p) {
            moved = true;
            continue;
        }
        match maze.wall_distance_and_normal(*p) {
            Some((d, n)) if d < clearance => {
                p[0] += n[0] * (clearance - d);
                p[1] += n[1] * (clearance - d);
                moved = true;
            }
            _ => break,
        }
    }
    for _ in 0..PUSH_MOVES {
        if !lift(p) {
            break;
        }
        moved = true;
    }
    moved
}

/// The path with its interior points kept at least `clearance` from every wall box of `scene`'s
/// maze where the maze and the unsafe sets allow: [`CLEAR_ROUNDS`] rounds of pushing each
/// interior point that is too close out along its nearest box's normal and then smoothing at
/// [`CLEAR_SMOOTHING`], stopping early when no point moved, and a last push. Safety comes first
/// (`push_clear`): a point's safety margin never ends below the smaller of its margin in
/// `path` and `clearance` minus the ball's radius (the same room beyond the ball as from a wall),
/// and a point inside an unsafe set is lifted to its edge. The two ends stay where they are,
/// even when they lie closer than `clearance` (the query's start and goal need only clear the
/// ball's radius).
pub fn keep_clear(path: &[[f64; 2]], scene: &Scene, clearance: f64) -> Vec<[f64; 2]> {
    let maze = scene.layout();
    let mut p = path.to_vec();
    let n = p.len();
    if n < 3 {
        return p;
    }
    let room = clearance - scene.ball_radius;
    let floors: Vec<f64> = path
        .iter()
        .map(|&q| scene.margin(q).max(0.0).min(room))
        .collect();
    let push_all = |p: &mut [[f64; 2]]| {
        let mut moved = false;
        for (q, &floor) in p[1..n - 1].iter_mut().zip(&floors[1..n - 1]) {
            moved |= push_clear(q, &maze, scene, clearance, floor);
        }
        moved
    };
    for _ in 0..CLEAR_ROUNDS {
        if !push_all(&mut p) {
            return p;
        }
        p = smooth_positions(&p, CLEAR_SMOOTHING);
    }
    push_all(&mut p);
    p
}

/// A path sampled in time ([`retime`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Timed {
    /// Positions every `Δt`, from the path's first point to its last.
    pub positions: Vec<[f64; 2]>,
    /// Arc length of each position along the path.
    pub arc: Vec<f64>,
    /// Arc length of each input vertex.
    pub vertex_arc: Vec<f64>,
}

/// Samples the polyline `path` every `Δt` under the largest speed profile that starts at
/// `min(v_start, v_max)`, ends at rest, stays at or below `v_max` and changes speed by at most
/// `a_max` per unit time along the path, on a grid of [`PROFILE_STEP`]. Between grid points the
/// motion has constant acceleration, so the speed along the path is continuous, at most `v_max`,
/// and changes at most `a_max` per unit time; the samples' arc-length differences are averages
/// of it over one `Δt`, and bounded likewise. A path of zero length gives its two ends.
pub fn retime(path: &[[f64; 2]], v_start: f64, v_max: f64, a_max: f64) -> Timed {
    retime_capped(path, v_start, v_max, a_max, &[])
}

/// Per-vertex speed caps `√(a_lat / κ_i)` of a polyline, where `κ_i` is the turning angle at
/// vertex `i` over half the length of its two edges (a discrete curvature; `+∞` caps at the ends,
/// on straight stretches and at repeated points).
pub fn curvature_caps(path: &[[f64; 2]], a_lat: f64) -> Vec<f64> {
    let mut caps = vec![f64::INFINITY; path.len()];
    for i in 1..path.len().saturating_sub(1) {
        let (a, b, c) = (path[i - 1], path[i], path[i + 1]);
        let (u, w) = ([b[0] - a[0], b[1] - a[1]], [c[0] - b[0], c[1] - b[1]]);
        let (lu, lw) = (u[0].hypot(u[1]), w[0].hypot(w[1]));
        if lu <= 0.0 || lw <= 0.0 {
            continue;
        }
        let angle = (u[0] * w[1] - u[1] * w[0])
            .atan2(u[0] * w[0] + u[1] * w[1])
            .abs();
        let kappa = angle / (0.5 * (lu + lw));
        if kappa > 0.0 {
            caps[i] = (a_lat / kappa).sqrt();
        }
    }
    caps
}

/// [`retime`] with a speed cap per path vertex (empty: none): the cap at an arc length is the
/// smaller of its two neighbouring vertices' caps.
pub fn retime_capped(
    path: &[[f64; 2]],
    v_start: f64,
    v_max: f64,
    a_max: f64,
    vertex_caps: &[f64],
) -> Timed {
    let mut vertex_arc = Vec::with_capacity(path.len());
    let mut s = 0.0;
    for (i, p) in path.iter().enumerate() {
        if i > 0 {
            s += (p[0] - path[i - 1][0]).hypot(p[1] - path[i - 1][1]);
        }
        vertex_arc.push(s);
    }
    let total = s;
    let (Some(&first), Some(&last)) = (path.first(), path.last()) else {
        return Timed {
            positions: Vec::new(),
            arc: Vec::new(),
            vertex_arc,
        };
    };
    if total <= 0.0 {
        return Timed {
            positions: vec![first, last],
            arc: vec![0.0, 0.0],
            vertex_arc,
        };
    }
    let k = ((total / PROFILE_STEP).ceil() as usize).max(2);
    let ds = total / k as f64;
    let mut speed = vec![v_max; k + 1];
    if vertex_caps.len() == path.len() {
        let mut v = 0;
        for (i, s) in speed.iter_mut().enumerate() {
            let si = i as f64 * ds;
            while v + 2 < path.len() && vertex_arc[v + 1] < si {
                v += 1;
            }
            *s = s.min(vertex_caps[v]).min(vertex_caps[v + 1]);
        }
    }
    speed[0] = v_start.min(v_max);
    speed[k] = 0.0;
    for i in 1..=k {
        speed[i] = speed[i].min((speed[i - 1].powi(2) + 2.0 * a_max * ds).sqrt());
    }
    for i in (0..k).rev() {
        speed[i] = speed[i].min((speed[i + 1].powi(2) + 2.0 * a_max * ds).sqrt());
    }
    // Time at each grid point, for constant acceleration between neighbours.
    let mut time = vec![0.0; k + 1];
    for i in 1..=k {
        time[i] = time[i - 1] + 2.0 * ds / (speed[i - 1] + speed[i]);
    }
    let end = time[k];
    let n = (end / DT).ceil() as usize + 1;
    let mut positions = Vec::with_capacity(n);
    let mut arc = Vec::with_capacity(n);
    let (mut g, mut v) = (0, 0);
    for j in 0..n {
        let t = (j as f64 * DT).min(end);
        while g + 1 < k && time[g + 1] < t {
            g += 1;
        }
        // Constant acceleration between grid points: the speed is continuous and piecewise
        // linear in time, with slope at most `a_max`.
        let dt = t - time[g];
        let accel = (speed[g + 1] - speed[g]) / (time[g + 1] - time[g]);
        let within = (speed[g] * dt + 0.5 * accel * dt * dt).clamp(0.0, ds);
        let sj = if j + 1 == n {
            total
        } else {
            (g as f64 * ds + within).min(total)
        };
        while v + 2 < path.len() && vertex_arc[v + 1] < sj {
            v += 1;
        }
        let len = vertex_arc[v + 1] - vertex_arc[v];
        let w = if len > 0.0 {
            ((sj - vertex_arc[v]) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (a, b) = (path[v], path[v + 1]);
        positions.push([a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1])]);
        arc.push(sj);
    }
    if let Some(p) = positions.last_mut() {
        *p = last;
    }
    Timed {
        positions,
        arc,
        vertex_arc,
    }
}

/// Any planner with its plans refined ([`KinematicRefinement::apply`]); named `<inner>+refined`.
pub struct Refined {
    inner: Box<dyn Planner>,
    refinement: KinematicRefinement,
    scene: Scene,
    name: String,
}

impl Refined {
    /// Wraps `inner`, whose plans live in `scene`.
    ///
    /// # Errors
    /// Bad settings ([`KinematicRefinement::validate`]).
    pub fn new(
        inner: Box<dyn Planner>,
        refinement: KinematicRefinement,
        scene: Scene,
    ) -> Result<Self, PlanError> {
        let name = format!("{}+refined", inner.name());
        Self::named(inner, refinement, scene, name)
    }

    /// [`Refined::new`] under another name (e.g. [`crate::planners::G2SD_EXTENDED`]).
    ///
    /// # Errors
    /// Bad settings ([`KinematicRefinement::validate`]).
    pub fn named(
        inner: Box<dyn Planner>,
        refinement: KinematicRefinement,
        scene: Scene,
        name: impl Into<String>,
    ) -> Result<Self, PlanError> {
        refinement.validate()?;
        Ok(Self {
            inner,
            refinement,
            scene,
            name: name.into(),
        })
    }
}

impl Planner for Refined {
    fn name(&self) -> &str {
        &self.name
    }

    fn plan(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Plan, PlanError> {
        let plan = self.inner.plan(query, rng)?;
        self.refinement.apply(&plan, &self.scene)
    }

    fn plan_observed(
        &mut self,
        query: &Query,
        rng: &mut rand_chacha::ChaCha8Rng,
        observer: &mut dyn StepObserver,
    ) -> Result<(Plan, bool), PlanError> {
        let (plan, observed) = self.inner.plan_observed(query, rng, observer)?;
        Ok((self.refinement.apply(&plan, &self.scene)?, observed))
    }

    fn safe_graph(&self) -> Option<crate::graph::SafeGraph<'_>> {
        self.inner.safe_graph()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actuator_bound_matches_the_physics() {
        // One step at full action from rest: v' = h·g/(m + h·b).
        let dv = DT * GEAR / (MASS + DT * DAMPING);
        assert!((actuator_accel() - dv / DT).abs() < 1e-12);
    }

    #[test]
    fn straight_line_at_rest_ends_is_retimed_to_the_limits() {
        let path: Vec<[f64; 2]> = (0..=40).map(|i| [i as f64 * 0.1, 1.0]).collect();
        let t = retime(&path, 0.0, 3.0, 6.0);
        let p = &t.positions;
        assert_eq!(p[0], [0.0, 1.0]);
        assert_eq!(*p.last().unwrap(), [4.0, 1.0]);
        let speeds: Vec<f64> = p.windows(2).map(|w| (w[1][0] - w[0][0]) / DT).collect();
        assert!(speeds.iter().all(|&v| (0.0..=3.0 + 1e-9).contains(&v)));
        // A 4-unit line at 3 u/s with ramps of 0.75 units: 0.5 + 0.5 s of ramps + 2.5/3 s.
        let expect = 1.0 + 2.5 / 3.0;
        let dur = (p.len() - 1) as f64 * DT;
        assert!(
            (dur - expect).abs() < 0.02,
            "duration {dur}, expected {expect}"
        );
        assert!(p.iter().all(|q| q[1] == 1.0));
    }
}
