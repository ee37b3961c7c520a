//! The SafeDiffuser-family baselines: the per-step safety operations on a synthetic denoiser whose
//! clean estimate runs straight through an unsafe set (so every effect is visible and fast), the
//! two QP solvers against each other and against an active-set enumeration, and the planners on
//! the shipped checkpoint.

use crate::common;

use std::path::Path;

use candle_core::{Device, Tensor};
use g2sd::diffusion::{
    Conditions, Denoiser, DiffusionError, DiffusionModel, Sampler, Schedule, StepHook, StepView,
    TrajectoryNormalizer,
};
use g2sd::env::{Scene, State, UnsafeSet};
use g2sd::planners::guidance::GuidanceFilter;
use g2sd::planners::safediffuser::{CLARABEL_TOLERANCE, QpSolution, ROBUST_MARGIN};
use g2sd::planners::truncated::TruncatedFilter;
use g2sd::planners::{
    DiffuserPlanner, Invariance, InvarianceFilter, NormalizedBarrier, PlanError, Planner,
    ProjectionQp, QpFailure, QpSolver, SafetyFilter, SafetyMethod, scene_barriers,
};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const H: usize = 48;

fn normalizer() -> TrajectoryNormalizer {
    TrajectoryNormalizer {
        obs_mins: [0.4, 0.4, -5.2, -5.2],
        obs_maxs: [7.6, 10.6, 5.2, 5.2],
        act_mins: [-1.0, -1.0],
        act_maxs: [1.0, 1.0],
    }
}

/// A denoiser whose clean estimate is always the straight line from `a` to `b` (normalised
/// positions), velocities and actions zero.
struct Line {
    a: [f32; 2],
    b: [f32; 2],
}

impl Denoiser for Line {
    fn predict(&self, x_t: &Tensor, _t: &[usize]) -> Result<Tensor, DiffusionError> {
        let (batch, h, d) = x_t.dims3()?;
        let mut v = vec![0f32; batch * h * d];
        for i in 0..batch {
            for k in 0..h {
                let s = k as f32 / (h - 1) as f32;
                let o = (i * h + k) * d;
                v[o + 2] = self.a[0] + s * (self.b[0] - self.a[0]);
                v[o + 3] = self.a[1] + s * (self.b[1] - self.a[1]);
            }
        }
        Ok(Tensor::from_vec(v, (batch, h, d), &Device::Cpu)?)
    }
}

/// A disc in the middle of the line's path, and a superellipse beside it.
fn sets() -> Vec<UnsafeSet> {
    vec![
        UnsafeSet::Disc {
            centre: [4.0, 5.4],
            radius: 1.0,
        },
        UnsafeSet::Superellipse {
            centre: [2.2, 3.0],
            half_axes: [0.8, 0.8],
            power: 4.0,
        },
    ]
}

fn barriers(sets: &[UnsafeSet]) -> Vec<NormalizedBarrier> {
    sets.iter()
        .map(|s| NormalizedBarrier::new(s, &normalizer()))
        .collect()
}

/// The line from (1, 1) to (7, 9.8) in qpos, passing through both sets.
fn line() -> Line {
    let n = normalizer();
    let a = n.normalize_obs([1.0, 1.0, 0.0, 0.0]);
    let b = n.normalize_obs([7.0, 9.8, 0.0, 0.0]);
    Line {
        a: [a[0] as f32, a[1] as f32],
        b: [b[0] as f32, b[1] as f32],
    }
}

fn conditions(l: &Line) -> Conditions {
    let mut c = Conditions::new(1, H, 6, 2).unwrap();
    c.pin(0, 0, &[l.a[0], l.a[1], 0.0, 0.0]).unwrap();
    c.pin(0, H - 1, &[l.b[0], l.b[1], 0.0, 0.0]).unwrap();
    c
}

fn sample(hook: Option<&mut dyn StepHook>, seed: u64) -> Vec<[f64; 2]> {
    let l = line();
    let sampler = Sampler::new(Schedule::cosine(64).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x = sampler.sample(&l, &conditions(&l), &mut rng, hook).unwrap();
    let v = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    (0..H)
        .map(|k| [f64::from(v[k * 6 + 2]), f64::from(v[k * 6 + 3])])
        .collect()
}

/// A point inside a set, off both axes: d = (0.4, 0.3).
fn inside(b: &NormalizedBarrier) -> [f64; 2] {
    [
        b.centre[0] + 0.4 * b.half_axes[0],
        b.centre[1] + 0.3 * b.half_axes[1],
    ]
}

fn min_barrier(b: &NormalizedBarrier, path: &[[f64; 2]]) -> f64 {
    // The pinned endpoints lie outside every set; all waypoints count.
    path.iter()
        .map(|&z| b.value(z))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn the_control_line_runs_through_both_sets() {
    let plain = sample(None, 1);
    let b = barriers(&sets());
    assert!(min_barrier(&b[0], &plain) < -0.5, "disc not crossed");
    assert!(
        min_barrier(&b[1], &plain) < -0.5,
        "superellipse not crossed"
    );
}

#[test]
fn with_no_set_in_reach_every_filter_returns_diffusers_sample_bit_for_bit() {
    let plain = sample(None, 3);
    // No sets at all, and a set far outside the maze: nothing is active.
    let far = barriers(&[UnsafeSet::Disc {
        centre: [40.0, 40.0],
        radius: 1.0,
    }]);
    for b in [Vec::new(), far] {
        let mut filters: Vec<Box<dyn SafetyFilter>> = vec![
            Box::new(TruncatedFilter::faithful(&b, 2)),
            Box::new(TruncatedFilter::all_sets(&b, 2)),
            Box::new(GuidanceFilter::new(&b, 2)),
        ];
        for variant in [Invariance::Robust, Invariance::Relaxed] {
            for solver in [QpSolver::ClosedForm, QpSolver::Clarabel] {
                filters.push(Box::new(
                    InvarianceFilter::new(&b, variant, solver, 2).unwrap(),
                ));
            }
        }
        for f in filters.iter_mut() {
            let out = sample(Some(&mut **f as &mut dyn StepHook), 3);
            assert_eq!(out, plain);
            let s = f.stats();
            assert_eq!((s.steps, s.modified, s.active), (64, 0, 0));
        }
    }
}

/// Runs a filter and checks, at every step, that its output keeps every waypoint's robust
/// barrier non-negative.
struct CheckRobust<'a> {
    inner: Option<&'a mut dyn StepHook>,
    barriers: Vec<NormalizedBarrier>,
    worst: f64,
}

impl StepHook for CheckRobust<'_> {
    fn on_step(&mut self, view: &StepView<'_>) -> Result<Option<Tensor>, DiffusionError> {
        let out = match self.inner.as_deref_mut() {
            Some(h) => h.on_step(view)?,
            None => None,
        };
        let x = out.clone().unwrap_or_else(|| view.proposal.clone());
        let v = x.flatten_all()?.to_vec1::<f32>()?;
        for k in 0..H {
            let z = [f64::from(v[k * 6 + 2]), f64::from(v[k * 6 + 3])];
            for b in &self.barriers {
                self.worst = self.worst.min(b.value(z) - ROBUST_MARGIN);
            }
        }
        Ok(out)
    }
}

#[test]
fn ros_keeps_every_waypoint_robustly_safe_at_every_step_and_plain_sampling_does_not() {
    let b = barriers(&sets());
    // Must-fail control: the same check on the unfiltered sampler.
    let mut control = CheckRobust {
        inner: None,
        barriers: b.clone(),
        worst: f64::INFINITY,
    };
    sample(Some(&mut control), 5);
    assert!(control.worst < -0.5, "control: {}", control.worst);
    for solver in [QpSolver::ClosedForm, QpSolver::Clarabel] {
        let mut ros = InvarianceFilter::new(&b, Invariance::Robust, solver, 2).unwrap();
        let mut check = CheckRobust {
            inner: Some(&mut ros),
            barriers: b.clone(),
            worst: f64::INFINITY,
        };
        let out = sample(Some(&mut check), 5);
        // Convex barriers: the linearised constraint implies h(z + u) ≥ h(z) + ∇h·u ≥ 0.01; the
        // only loss is rounding to f32.
        assert!(check.worst > -1e-5, "{solver:?}: worst {}", check.worst);
        for bi in &b {
            assert!(min_barrier(bi, &out) >= ROBUST_MARGIN - 1e-5);
        }
        let s = ros.stats();
        assert_eq!(s.qps, 64 * H as u64);
        assert!(s.active > 0 && s.active <= s.solver_calls && s.solver_calls <= s.qps);
        assert_eq!(s.reduced_accuracy, 0);
    }
}

#[test]
fn res_is_relaxed_early_and_hard_for_the_last_ten_steps() {
    let b = barriers(&sets());
    let mut res = InvarianceFilter::new(&b, Invariance::Relaxed, QpSolver::ClosedForm, 2).unwrap();
    let out = sample(Some(&mut res), 7);
    for bi in &b {
        assert!(min_barrier(bi, &out) >= ROBUST_MARGIN - 1e-5);
    }
    // Early constraints cost little: the relaxed weight lets r absorb the violation, so
    // intermediate iterates may stay inside.
    let qp = g2sd::planners::safediffuser::waypoint_qp(
        &b[..1],
        Invariance::Relaxed,
        50,
        inside(&b[0]),
        [0.0, 0.0],
    );
    let sol = qp.solve(QpSolver::ClosedForm).unwrap();
    let hard = g2sd::planners::safediffuser::waypoint_qp(
        &b[..1],
        Invariance::Robust,
        50,
        inside(&b[0]),
        [0.0, 0.0],
    );
    let hard_sol = hard.solve(QpSolver::ClosedForm).unwrap();
    let norm2 = |x: &[f64]| x[0].hypot(x[1]);
    assert!(norm2(&sol.x) < 0.01 * norm2(&hard_sol.x));
}

#[test]
fn truncation_fixes_discs_only_unless_asked_for_every_set() {
    let b = barriers(&sets());
    let mut faithful = TruncatedFilter::faithful(&b, 2);
    let out = sample(Some(&mut faithful), 9);
    assert!(min_barrier(&b[0], &out) > -1e-5, "disc truncated");
    assert!(
        min_barrier(&b[1], &out) < -0.5,
        "superellipse left violated, as the original"
    );
    let mut all = TruncatedFilter::all_sets(&b, 2);
    let out = sample(Some(&mut all), 9);
    for bi in &b {
        assert!(min_barrier(bi, &out) > -1e-5);
    }
    assert!(all.stats().modified > faithful.stats().modified);
}

#[test]
fn guidance_moves_by_the_originals_tiny_divided_step() {
    let b = barriers(&sets());
    let plain = sample(None, 11);
    let mut cg = GuidanceFilter::new(&b, 2);
    let out = sample(Some(&mut cg), 11);
    assert_ne!(out, plain);
    assert!(cg.stats().modified > 0);
    // One step at a waypoint: Δz_j = 2e-4/∂h/∂z_j exactly.
    let z = inside(&b[0]);
    let g = b[0].gradient(z);
    let x = Tensor::from_vec(
        vec![0f32, 0.0, z[0] as f32, z[1] as f32, 0.0, 0.0],
        (1, 1, 6),
        &Device::Cpu,
    )
    .unwrap();
    let schedule = Schedule::cosine(4).unwrap();
    let view = StepView {
        t: 0,
        x_in: &x,
        x_t: &x,
        proposal: &x,
        x0_hat: &x,
        schedule: &schedule,
    };
    let mut one = GuidanceFilter::new(&b[..1], 2);
    let r = one.on_step(&view).unwrap().unwrap();
    let v = r.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let zf = [f64::from(z[0] as f32), f64::from(z[1] as f32)];
    for j in 0..2 {
        let expect = zf[j] + 2e-4 / g[j];
        assert!((f64::from(v[2 + j]) - expect).abs() < 1e-6, "{j}");
    }
}

/// Gaussian elimination with partial pivoting; `None` for a (near-)singular system.
fn solve_dense(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let k = b.len();
    for c in 0..k {
        let p = (c..k).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-12 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..k {
            let f = a[r][c] / a[c][c];
            let pivot_row = a[c].clone();
            for (x, p) in a[r].iter_mut().zip(&pivot_row).skip(c) {
                *x -= f * p;
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = vec![0.0; k];
    for c in (0..k).rev() {
        let s: f64 = (c + 1..k).map(|j| a[c][j] * x[j]).sum();
        x[c] = (b[c] - s) / a[c][c];
    }
    Some(x)
}

/// The QP optimum by enumerating active sets: for each subset, the equality-constrained
/// projection, kept when feasible with non-positive multipliers (in `x = x̄ + Σλg` form).
fn enumerate(qp: &ProjectionQp) -> Option<Vec<f64>> {
    let m = qp.rows.len();
    let q = qp.reference_slacks();
    let mut best: Option<(f64, Vec<f64>)> = None;
    for mask in 0u32..(1 << m) {
        let idx: Vec<usize> = (0..m).filter(|i| mask & (1 << i) != 0).collect();
        let gram: Vec<Vec<f64>> = idx
            .iter()
            .map(|&a| idx.iter().map(|&b| dot(&qp.rows[a], &qp.rows[b])).collect())
            .collect();
        let rhs: Vec<f64> = idx.iter().map(|&a| q[a]).collect();
        let Some(lam) = solve_dense(gram, rhs) else {
            continue;
        };
        if lam.iter().any(|&l| l > 1e-12) {
            continue;
        }
        let mut x = qp.reference.clone();
        for (a, &i) in idx.iter().enumerate() {
            for (xi, gi) in x.iter_mut().zip(&qp.rows[i]) {
                *xi += lam[a] * gi;
            }
        }
        let feasible = qp
            .rows
            .iter()
            .zip(&qp.bounds)
            .all(|(g, b)| dot(g, &x) <= b + 1e-10 * (1.0 + norm(g) * norm(&x)));
        if feasible {
            let cost: f64 = x
                .iter()
                .zip(&qp.reference)
                .map(|(a, b)| (a - b).powi(2))
                .sum();
            if best.as_ref().is_none_or(|(c, _)| cost < *c) {
                best = Some((cost, x));
            }
        }
    }
    best.map(|b| b.1)
}

/// Agreement to `tol` relative to the solution's scale: nearly parallel constraint rows put the
/// optimum far out (|x| in the hundreds), where both exact methods round at 1e-16 · |x| · the
/// condition number; an absolute tolerance would then fail on rounding alone.
fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    let scale = 1.0 + b.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol * scale)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The tolerance clarabel stopped at: [`CLARABEL_TOLERANCE`], or its default 1e-8 for an
/// answer flagged as reduced accuracy.
fn clarabel_eps(sol: &QpSolution) -> f64 {
    if sol.reduced_accuracy {
        1e-8
    } else {
        CLARABEL_TOLERANCE
    }
}

/// How far clarabel's answer may sit from the optimum, relative to `1 + max|x*|` (the scale of
/// `close`): with `P = I` the objective is 1-strongly convex, so ½‖x − x*‖² is at most the
/// duality gap ε·(1 + |f*|) ≤ ε·(1 + ‖x*‖)², giving ‖x − x*‖ ≤ √(2ε)·(1 + ‖x*‖); the factor 2
/// covers the feasibility residual, which the gap does not see.
fn clarabel_bound(sol: &QpSolution) -> f64 {
    2.0 * (2.0 * clarabel_eps(sol)).sqrt()
}

/// The 2-norm condition number of the Gram matrix `G_ij = g_i·g_j` of at most two rows.
fn gram_condition(qp: &ProjectionQp) -> f64 {
    match qp.rows.as_slice() {
        [a, b] => {
            let (g11, g12, g22) = (dot(a, a), dot(a, b), dot(b, b));
            let mean = 0.5 * (g11 + g22);
            let radius = (0.25 * (g11 - g22).powi(2) + g12 * g12).sqrt();
            (mean + radius) / (mean - radius)
        }
        _ => 1.0,
    }
}

fn norm(x: &[f64]) -> f64 {
    dot(x, x).sqrt()
}

/// The largest constraint violation `max(g_i·x − b_i, 0)`, in units of ‖g_i‖.
fn max_violation(qp: &ProjectionQp, x: &[f64]) -> f64 {
    qp.rows
        .iter()
        .zip(&qp.bounds)
        .map(|(g, b)| ((dot(g, x) - b) / dot(g, g).sqrt()).max(0.0))
        .fold(0.0, f64::max)
}

prop_compose! {
    fn instance(dims: Vec<usize>, constraints: std::ops::RangeInclusive<usize>)(
        n in prop::sample::select(dims),
        m in constraints,
        seed in any::<u64>(),
    ) -> ProjectionQp {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut u = |lo: f64, hi: f64| rng.random_range(lo..hi);
        // Rows shaped like the SafeDiffuser QPs: a 2-D gradient part, and for n = 4 a relaxation
        // column per constraint; bounds of both signs. Any such system is feasible (a point far
        // along the common descent direction, or the relaxation columns).
        let rows: Vec<Vec<f64>> = (0..m)
            .map(|i| {
                let mut r = vec![u(-3.0, 3.0), u(-3.0, 3.0)];
                if n == 4 {
                    r.extend([0.0, 0.0]);
                    if i < 2 { r[2 + i] = u(0.5, 100.0); }
                }
                r
            })
            .collect();
        let reference: Vec<f64> = (0..n).map(|k| if k < 2 { u(-0.2, 0.2) } else { 0.0 }).collect();
        let bounds: Vec<f64> = (0..m).map(|_| u(-1.0, 0.5)).collect();
        ProjectionQp { reference, rows, bounds }
    }
}

proptest! {
    #![proptest_config(common::property_config(300))]

    #[test]
    fn closed_form_and_clarabel_agree_on_random_instances(qp in instance(vec![2, 4], 1..=2)) {
        // Two rows in 2-D without relaxation can be parallel and opposed (infeasible); keep
        // the instances where the enumeration finds the optimum.
        let n = qp.reference.len();
        prop_assume!(n == 4 || qp.rows.len() == 1 || {
            let (a, b) = (&qp.rows[0], &qp.rows[1]);
            (a[0] * b[1] - a[1] * b[0]).abs() > 1e-3
        });
        let cf = qp.solve(QpSolver::ClosedForm).unwrap();
        let cl = qp.solve(QpSolver::Clarabel).unwrap();
        let oracle = enumerate(&qp).expect("these instances are feasible");
        // Both solve a linear system in the Gram matrix of the rows, so they agree to its
        // condition number times the rounding unit (the factor 100 absorbs the few operations).
        let tol = (100.0 * f64::EPSILON * gram_condition(&qp)).max(1e-12);
        prop_assert!(close(&cf.x, &oracle, tol), "closed form {:?} vs {:?}", cf.x, oracle);
        // Clarabel is an interior-point method stopped at a duality gap ε: within its bound of
        // the optimum (see `clarabel_bound`), not bit-equal. Without strict complementarity (a
        // constraint active with a zero multiplier) the iterates do approach at that
        // square-root rate, so the bound is what to assert.
        let tol = clarabel_bound(&cl);
        prop_assert!(close(&cl.x, &cf.x, tol), "clarabel {:?} vs closed form {:?}", cl.x, cf.x);
        prop_assert!(
            max_violation(&qp, &cl.x) <= 10.0 * clarabel_eps(&cl) * (1.0 + norm(&cl.x)),
            "violation {}", max_violation(&qp, &cl.x)
        );
    }

    #[test]
    fn clarabel_solves_more_constraints_than_the_closed_form(qp in instance(vec![4], 3..=4)) {
        prop_assert!(matches!(qp.solve_closed_form(), Err(QpFailure::Unsupported(_))));
        // 2-D rows beyond the relaxed pair are hard constraints and may conflict or be nearly
        // degenerate. Clarabel never answers wrongly in silence: a solution it returns is the
        // enumeration's optimum (or flagged as reduced accuracy, `AlmostSolved`, which the filter
        // counts), it certifies infeasibility only of infeasible instances, and a stall is
        // reported with its status (which aborts a plan).
        match (qp.solve(QpSolver::Clarabel), enumerate(&qp)) {
            (Ok(sol), Some(oracle)) => prop_assert!(
                close(&sol.x, &oracle, clarabel_bound(&sol)),
                "{:?} vs {:?}", sol.x, oracle
            ),
            (Err(QpFailure::Infeasible(_)), None) | (Err(QpFailure::Solver(_)), _) => {}
            (got, oracle) => prop_assert!(false, "clarabel {got:?}, enumeration {oracle:?}"),
        }
    }
}

#[test]
fn nearly_parallel_rows_with_a_far_optimum_agree_to_relative_precision() {
    // Found by the random search: two rows 0.6° from parallel put the optimum near
    // (−507, −84); the methods differ there by 1e-9 absolutely, 2e-12 relatively.
    let qp = ProjectionQp {
        reference: vec![-0.17088739674340322, -0.19877997331168962],
        rows: vec![
            vec![0.21255050072968462, -1.2702791171906043],
            vec![-0.32248858551807613, 1.9508639522980369],
        ],
        bounds: vec![-0.9160969252717243, -0.5923434782696465],
    };
    let cf = qp.solve(QpSolver::ClosedForm).unwrap();
    let oracle = enumerate(&qp).unwrap();
    assert!(
        oracle[0] < -500.0,
        "the instance keeps its far optimum: {oracle:?}"
    );
    assert!(close(&cf.x, &oracle, 1e-10), "{:?} vs {oracle:?}", cf.x);
    let cl = qp.solve(QpSolver::Clarabel).unwrap();
    assert!(
        close(&cl.x, &cf.x, clarabel_bound(&cl)),
        "{:?} vs {:?}",
        cl.x,
        cf.x
    );
    // The control: a relative tolerance still rejects a wrong optimum.
    let mut wrong = cf.x.clone();
    wrong[0] *= 1.0 + 1e-6;
    assert!(!close(&wrong, &oracle, 1e-10));
}

#[test]
fn infeasible_qps_are_reported_by_both_solvers() {
    // x ≤ −1 and −x ≤ −1.
    let qp = ProjectionQp {
        reference: vec![0.0, 0.0],
        rows: vec![vec![1.0, 0.0], vec![-1.0, 0.0]],
        bounds: vec![-1.0, -1.0],
    };
    assert!(matches!(
        qp.solve(QpSolver::ClosedForm),
        Err(QpFailure::Infeasible(_))
    ));
    assert!(matches!(
        qp.solve(QpSolver::Clarabel),
        Err(QpFailure::Infeasible(_))
    ));
    // A waypoint at a set's exact centre: zero gradient, violated barrier (the "local trap").
    let b = barriers(&sets()[..1]);
    let qp = g2sd::planners::safediffuser::waypoint_qp(
        &b,
        Invariance::Robust,
        3,
        b[0].centre,
        [0.01, 0.0],
    );
    let e = qp.solve(QpSolver::ClosedForm).unwrap_err();
    assert!(e.to_string().contains("zero gradient"), "{e}");
    assert!(qp.solve(QpSolver::Clarabel).is_err());
}

fn shipped() -> DiffusionModel {
    DiffusionModel::load(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models/diffusion.safetensors")
            .as_path(),
    )
    .unwrap()
}

#[test]
fn on_the_shipped_model_every_variant_equals_diffuser_without_unsafe_sets() {
    let free = Scene::load("free").unwrap();
    let query = g2sd::planners::Query {
        start: State::new([1.0, 1.0], [0.0, 0.0]),
        goal: [7.0, 9.0],
    };
    let plan = |method: SafetyMethod| {
        let mut p = DiffuserPlanner::new(shipped(), &free, method, 32).unwrap();
        p.plan(&query, &mut ChaCha8Rng::seed_from_u64(4)).unwrap()
    };
    let base = plan(SafetyMethod::None);
    assert_eq!(base.states.len(), 32);
    assert_eq!(base.states[0], query.start.to_array());
    assert_eq!(base.states[31], [7.0, 9.0, 0.0, 0.0]);
    assert!(base.safety.is_none());
    for m in SafetyMethod::ALL.into_iter().skip(1) {
        let p = plan(m);
        assert_eq!(p.states, base.states, "{}", m.name());
        assert_eq!(p.safety.unwrap().modified, 0);
    }
    // Same seed, same plan; another seed, another plan.
    assert_eq!(plan(SafetyMethod::None).states, base.states);
    let mut p = DiffuserPlanner::new(shipped(), &free, SafetyMethod::None, 32).unwrap();
    assert_ne!(
        p.plan(&query, &mut ChaCha8Rng::seed_from_u64(5))
            .unwrap()
            .states,
        base.states
    );
}

#[test]
fn observing_iterates_leaves_a_filtered_plan_unchanged() {
    // RoS on `paper`, whose disc is in reach of this query: the observer runs after the filter.
    struct Last(Option<Vec<f32>>);
    impl g2sd::planners::StepObserver for Last {
        fn observe(&mut self, t: usize, x: &Tensor) -> Result<(), DiffusionError> {
            if t == 0 {
                self.0 = Some(x.flatten_all()?.to_vec1()?);
            }
            Ok(())
        }
    }
    let scene = Scene::load("paper").unwrap();
    let query = g2sd::planners::Query {
        start: State::new([3.0, 7.0], [0.0, 0.0]),
        goal: [6.0, 9.0],
    };
    let method = SafetyMethod::from_name("safediffuser").unwrap();
    let mut p = DiffuserPlanner::new(shipped(), &scene, method, 32).unwrap();
    let plain = p.plan(&query, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
    let mut last = Last(None);
    let (seen, observed) = p
        .plan_observed(&query, &mut ChaCha8Rng::seed_from_u64(2), &mut last)
        .unwrap();
    assert!(observed);
    assert_eq!(seen.states, plain.states);
    assert_eq!(seen.safety, plain.safety);
    assert_eq!(last.0.map(|v| v.len()), Some(32 * 6));
}

#[test]
fn bad_configurations_are_refused_with_the_fix() {
    let free = Scene::load("free").unwrap();
    let e = DiffuserPlanner::new(shipped(), &free, SafetyMethod::None, 30)
        .err()
        .unwrap();
    assert!(matches!(e, PlanError::Mismatch(_)), "{e}");
    let mut crowded = Scene::load("safediffuser").unwrap();
    crowded.unsafe_sets.push(UnsafeSet::Disc {
        centre: [5.0, 9.0],
        radius: 0.5,
    });
    let cf = SafetyMethod::from_name("safediffuser").unwrap();
    let e = DiffuserPlanner::new(shipped(), &crowded, cf, 32)
        .err()
        .unwrap();
    assert!(e.to_string().contains("clarabel"), "{e}");
    let qp = SafetyMethod::from_name("safediffuser-qp").unwrap();
    assert!(DiffuserPlanner::new(shipped(), &crowded, qp, 32).is_ok());
    assert_eq!(scene_barriers(&crowded, &normalizer()).len(), 3);
}
