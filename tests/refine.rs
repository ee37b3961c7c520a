//! The kinematic refinement (`planners::refine`): the banded smoother against a dense solve of
//! the same least-squares problem, the re-timed path's limits, refined plans tracked in the
//! physics, and certificates of refined plans, with the tampered ones the checker must reject.

use crate::common;

use g2sd::certify::{PlanCertificate, check_plan};
use g2sd::env::physics::DT;
use g2sd::env::{Layout, LayoutName, Scene, State};
use g2sd::eval::{Episode, Outcome, rollout};
use g2sd::planners::AnchorGrounding;
use g2sd::planners::refine::{KinematicRefinement, retime, smooth_positions};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::plans;
use plans::{expert_plan, plan_of};

/// Dense Gaussian elimination with partial pivoting: the oracle's linear solver.
fn dense_solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for col in 0..n {
        let piv = (col..n)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap();
        a.swap(col, piv);
        b.swap(col, piv);
        let (top, rest) = a.split_at_mut(col + 1);
        let pivot = &top[col];
        for (row, r) in rest.iter_mut().enumerate() {
            let f = r[col] / pivot[col];
            for (x, &p) in r[col..].iter_mut().zip(&pivot[col..]) {
                *x -= f * p;
            }
            b[col + 1 + row] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let s: f64 = (i + 1..n).map(|k| a[i][k] * x[k]).sum();
        x[i] = (b[i] - s) / a[i][i];
    }
    x
}

/// The smoother's problem solved densely and independently: the second-difference matrix `D`
/// written out, the fixed ends eliminated, and the normal equations
/// `(I + λ·D_iᵀD_i)·x = p_i − λ·D_iᵀ·D_e·p_e` solved by Gaussian elimination.
fn dense_smooth(p: &[[f64; 2]], lambda: f64) -> Vec<[f64; 2]> {
    let t = p.len();
    let mut d = vec![vec![0.0; t]; t - 2];
    for (i, row) in d.iter_mut().enumerate() {
        row[i] = 1.0;
        row[i + 1] = -2.0;
        row[i + 2] = 1.0;
    }
    let n = t - 2;
    // H = I + λ·Σ_r d_r,i d_r,j over interior columns i, j (1..t−1).
    let mut h = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..n {
            let dd: f64 = d.iter().map(|r| r[i + 1] * r[j + 1]).sum();
            h[i][j] = lambda * dd + if i == j { 1.0 } else { 0.0 };
        }
    }
    let mut out = p.to_vec();
    for c in 0..2 {
        let rhs: Vec<f64> = (0..n)
            .map(|i| {
                let ends: f64 = d
                    .iter()
                    .map(|r| r[i + 1] * (r[0] * p[0][c] + r[t - 1] * p[t - 1][c]))
                    .sum();
                p[i + 1][c] - lambda * ends
            })
            .collect();
        for (i, v) in dense_solve(h.clone(), rhs).into_iter().enumerate() {
            out[i + 1][c] = v;
        }
    }
    out
}

fn polyline() -> impl Strategy<Value = Vec<[f64; 2]>> {
    prop::collection::vec((-3.0f64..3.0, -3.0f64..3.0), 3..80)
        .prop_map(|v| v.into_iter().map(|(x, y)| [x, y]).collect())
}

proptest! {
    #![proptest_config(common::property_config(64))]

    /// The banded Cholesky solve equals the dense elimination. Tolerance: both solve a system whose
    /// condition number is at most `1 + 16λ` (DᵀD's largest eigenvalue is below 16); at λ ≤ 10⁴
    /// that is 1.6·10⁵, so either solution carries relative errors up to about
    /// 1.6·10⁵ · 2.2·10⁻¹⁶ · n ≈ 3·10⁻⁹ for n = 80; 10⁻⁸ of the data's scale bounds both.
    #[test]
    fn banded_smoother_equals_the_dense_solve(p in polyline(), lambda in 0.0f64..1.0e4) {
        let fast = smooth_positions(&p, lambda);
        let slow = dense_smooth(&p, lambda);
        prop_assert_eq!(fast[0], p[0]);
        prop_assert_eq!(fast[p.len() - 1], p[p.len() - 1]);
        for (a, b) in fast.iter().zip(&slow) {
            for c in 0..2 {
                prop_assert!((a[c] - b[c]).abs() <= 1e-8 * 3.0, "{:?} against {:?}", a, b);
            }
        }
    }

    /// A re-timed path starts and ends where the path does, every sample lies on the path in
    /// order, and the speed along the path stays within the limits: at most `v_max`, and
    /// changing by at most `a_max·Δt` from one step to the next (the profile's slope bound,
    /// averaged over a step; 10⁻⁹ covers rounding).
    #[test]
    fn retimed_paths_keep_their_limits(
        p in polyline(), v_max in 0.5f64..5.0, a_max in 1.0f64..20.0, v0 in 0.0f64..6.0,
    ) {
        let t = retime(&p, v0, v_max, a_max);
        prop_assert_eq!(t.positions[0], p[0]);
        prop_assert_eq!(*t.positions.last().unwrap(), p[p.len() - 1]);
        prop_assert!(t.arc.windows(2).all(|w| w[0] <= w[1]));
        let speeds: Vec<f64> = t.arc.windows(2).map(|w| (w[1] - w[0]) / DT).collect();
        for &v in &speeds {
            prop_assert!(v <= v_max * (1.0 + 1e-9), "speed {} above {}", v, v_max);
        }
        // The last sample sits at the profile's end time, less than Δt after the one before it,
        // so the last speed (a distance over a full Δt) understates the motion; its change is
        // left out.
        for w in speeds.windows(2).take(speeds.len().saturating_sub(2)) {
            prop_assert!((w[1] - w[0]).abs() <= a_max * DT * (1.0 + 1e-9) + 1e-9,
                "speed change {} above {}", (w[1] - w[0]).abs(), a_max * DT);
        }
        // Every sample is on the polyline: its distance to the nearest segment is rounding.
        for q in &t.positions {
            let d = p.windows(2).map(|s| point_segment(*q, s[0], s[1])).fold(f64::INFINITY, f64::min);
            prop_assert!(d < 1e-9, "sample {:?} is {} off the path", q, d);
        }
    }
}

fn point_segment(q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let w = if len2 > 0.0 {
        (((q[0] - a[0]) * dx + (q[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (q[0] - a[0] - w * dx).hypot(q[1] - a[1] - w * dy)
}

/// The D4RL controller's trajectory from `start` to `goal`, ending at the goal at rest.
fn expert_plan_to_rest(start: [f64; 2], goal: [f64; 2]) -> Vec<[f64; 4]> {
    let mut states = expert_plan(start, goal);
    let last = states.len() - 1;
    states[last] = [goal[0], goal[1], 0.0, 0.0];
    states
}

/// The failure the refinement addresses, made on purpose: positions carry white noise of
/// `sigma` and the velocities are scaled by `gain` (the shipped denoiser's plans carry about
/// 0.05 of position noise, and their velocities integrate to about 0.6 of their displacement).
fn corrupted(states: &[[f64; 4]], sigma: f64, gain: f64, seed: u64) -> Vec<[f64; 4]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma).unwrap();
    let n = states.len();
    states
        .iter()
        .enumerate()
        .map(|(i, s)| {
            if i == 0 || i + 1 == n {
                *s
            } else {
                [
                    s[0] + noise.sample(&mut rng),
                    s[1] + noise.sample(&mut rng),
                    s[2] * gain,
                    s[3] * gain,
                ]
            }
        })
        .collect()
}

/// Query `q` as an evaluation episode.
fn episode(q: usize, start: [f64; 2], goal: [f64; 2]) -> Episode {
    Episode {
        index: q,
        seed: 0,
        start,
        goal,
        grid_distance: 0,
    }
}

const QUERIES: [([f64; 2], [f64; 2]); 4] = [
    ([1.0, 1.0], [3.0, 4.0]),
    ([3.0, 1.0], [5.0, 4.0]),
    ([1.0, 10.0], [3.0, 6.0]),
    ([5.0, 6.0], [7.0, 9.0]),
];

#[test]
fn refinement_makes_corrupted_plans_trackable() {
    let scene = Scene::load("paper").unwrap();
    let limit = g2sd::env::maze_env::episode_constants(scene.layout).0;
    let r = KinematicRefinement::default();
    let (mut plain_ok, mut cases) = (0, 0);
    for (q, &(start, goal)) in QUERIES.iter().enumerate() {
        let expert = expert_plan_to_rest(start, goal);
        let episode = episode(q, start, goal);
        // Control: the uncorrupted expert plan is tracked to the goal.
        let clean = rollout(&scene, &episode, &plan_of(expert.clone()), limit, false);
        assert_eq!(
            clean.outcome,
            Outcome::Success,
            "query {q}: the expert plan itself"
        );
        for seed in 0..3 {
            let bad = plan_of(corrupted(&expert, 0.05, 0.6, seed));
            let plain = rollout(&scene, &episode, &bad, limit, false);
            let refined = r.apply(&bad, &scene).unwrap();
            let tracked = rollout(&scene, &episode, &refined, limit, false);
            cases += 1;
            plain_ok += usize::from(plain.outcome == Outcome::Success);
            assert_eq!(
                tracked.outcome,
                Outcome::Success,
                "query {q}, seed {seed}: the refined plan fails ({:?})",
                tracked.outcome
            );
        }
    }
    // Must-fail control: without the refinement most corrupted plans fail.
    assert!(
        plain_ok * 2 < cases,
        "{plain_ok} of {cases} corrupted plans were tracked without refinement: the corruption \
         does not exercise the refinement"
    );
}

#[test]
fn refined_plans_are_certified_and_tampering_is_rejected() {
    let scene = Scene::load("paper").unwrap();
    let (start, goal) = QUERIES[0];
    let bad = plan_of(corrupted(&expert_plan_to_rest(start, goal), 0.05, 0.6, 7));
    let r = KinematicRefinement::default();
    let plan = r.apply(&bad, &scene).unwrap();
    assert_eq!(plan.refinement, Some(r));
    let s0 = State::new(start, [0.0, 0.0]);
    let cert = PlanCertificate::issue("test+refined", &scene, &s0, goal, &plan, None);
    let v = check_plan(&cert, None, &scene);
    assert!(v.valid, "{v:?}");

    // A velocity that is not its positions' Euler difference.
    let mut t = cert.clone();
    t.states[40][2] += 1e-3;
    let v = check_plan(&t, None, &scene);
    assert_eq!(v.failed_claim.as_deref(), Some("kinematics"), "{v:?}");

    // Faster than the stated top speed (the certificate claims a lower one).
    let mut t = cert.clone();
    t.refinement = Some(KinematicRefinement {
        max_speed: 1.0,
        ..r
    });
    let v = check_plan(&t, None, &scene);
    assert_eq!(v.failed_claim.as_deref(), Some("kinematics"), "{v:?}");

    // Settings outside their ranges.
    let mut t = cert.clone();
    t.refinement = Some(KinematicRefinement {
        max_accel: 100.0,
        ..r
    });
    let v = check_plan(&t, None, &scene);
    assert_eq!(v.failed_claim.as_deref(), Some("kinematics"), "{v:?}");

    // Hiding the refinement: stated as unrefined, the plan's joints must be its anchors.
    let expert = expert_plan_to_rest(start, goal);
    let mut two = plan_of(corrupted(&expert, 0.05, 0.6, 8));
    let k = two.states.len() / 2;
    two.segment_starts = vec![0, k];
    two.anchors = vec![
        two.states[0],
        two.states[k - 1],
        *two.states.last().unwrap(),
    ];
    two.grounding = AnchorGrounding::Sampled;
    let refined = r.apply(&two, &scene).unwrap();
    let c2 = PlanCertificate::issue("test+refined", &scene, &s0, goal, &refined, None);
    assert!(check_plan(&c2, None, &scene).valid);
    let mut t = c2;
    t.refinement = None;
    let v = check_plan(&t, None, &scene);
    assert_eq!(v.failed_claim.as_deref(), Some("endpoints"), "{v:?}");

    // Not ending at the goal at rest.
    let mut t = cert;
    let n = t.states.len();
    t.states[n - 1][2] = 0.5;
    let v = check_plan(&t, None, &scene);
    assert_eq!(v.failed_claim.as_deref(), Some("endpoints"), "{v:?}");
}

#[test]
fn bad_settings_and_non_finite_plans_are_refused() {
    let scene = Scene::load("paper").unwrap();
    let plan = plan_of(vec![
        [1.0, 1.0, 0.0, 0.0],
        [1.5, 1.0, 0.0, 0.0],
        [2.0, 1.0, 0.0, 0.0],
    ]);
    for bad in [
        KinematicRefinement {
            smoothing: -1.0,
            ..Default::default()
        },
        KinematicRefinement {
            smoothing: f64::NAN,
            ..Default::default()
        },
        KinematicRefinement {
            max_speed: 6.0,
            ..Default::default()
        },
        KinematicRefinement {
            max_speed: 0.0,
            ..Default::default()
        },
        KinematicRefinement {
            max_accel: 30.0,
            ..Default::default()
        },
        KinematicRefinement {
            max_lateral_accel: Some(0.0),
            ..Default::default()
        },
        KinematicRefinement {
            max_lateral_accel: Some(f64::NAN),
            ..Default::default()
        },
        KinematicRefinement {
            wall_clearance: Some(0.5),
            ..Default::default()
        },
        KinematicRefinement {
            wall_clearance: Some(-0.1),
            ..Default::default()
        },
        KinematicRefinement {
            wall_clearance: Some(f64::INFINITY),
            ..Default::default()
        },
    ] {
        let err = bad.apply(&plan, &scene).unwrap_err().to_string();
        assert!(err.contains("outside"), "{err}");
    }
    let mut nan = plan.clone();
    nan.states[1][0] = f64::NAN;
    let err = KinematicRefinement::default()
        .apply(&nan, &scene)
        .unwrap_err()
        .to_string();
    assert!(err.contains("not finite"), "{err}");
}

/// The curvature caps: on a circle of radius r sampled finely, every interior cap is √(a·r) to
/// within the discretisation, and a re-timed circle keeps its speed at or below it (with the
/// along-path limit too); a straight line has no cap.
#[test]
fn lateral_limits_slow_turns_to_the_curvature_speed() {
    use g2sd::env::physics::DT;
    use g2sd::planners::refine::{curvature_caps, retime_capped};
    let (r, a) = (0.5, 4.0);
    let n = 400;
    let circle: Vec<[f64; 2]> = (0..=n)
        .map(|i| {
            let t = std::f64::consts::PI * i as f64 / n as f64;
            [r * t.cos(), r * t.sin()]
        })
        .collect();
    let caps = curvature_caps(&circle, a);
    let expect = (a * r).sqrt();
    assert!(caps[0].is_infinite() && caps[n].is_infinite());
    for &c in &caps[1..n] {
        // Chord over arc and angle over chord agree with 1/r to O(h²), h = π r / n.
        assert!((c - expect).abs() < 1e-4 * expect, "{c} vs {expect}");
    }
    let line: Vec<[f64; 2]> = (0..=50).map(|i| [i as f64 * 0.02, 0.3]).collect();
    assert!(curvature_caps(&line, a).iter().all(|c| c.is_infinite()));
    let t = retime_capped(&circle, 0.0, 3.0, 6.0, &caps);
    let speeds: Vec<f64> = t
        .positions
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) / DT)
        .collect();
    let top = speeds.iter().copied().fold(0.0, f64::max);
    assert!(
        top <= expect * (1.0 + 1e-6),
        "top speed {top} above the cap {expect}"
    );
    // The must-fail control: without the caps the same circle is run faster than the cap.
    let free = g2sd::planners::refine::retime(&circle, 0.0, 3.0, 6.0);
    let top_free = free
        .positions
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) / DT)
        .fold(0.0, f64::max);
    assert!(top_free > 1.2 * expect, "{top_free}");
}

/// The wall normal is the gradient of the signed box distance: central differences agree away
/// from the box's medial axis and its corners' kinks, inside and outside the box.
#[test]
fn wall_normals_are_the_distance_gradient() {
    let maze = Layout::named(LayoutName::Large);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (lo, hi) = maze.extent();
    let h = 1e-6;
    let mut checked = 0;
    for _ in 0..4000 {
        let p = [
            rand::Rng::random_range(&mut rng, lo[0]..hi[0]),
            rand::Rng::random_range(&mut rng, lo[1]..hi[1]),
        ];
        for w in maze.walls() {
            let (d, n) = w.signed_distance_and_normal(p);
            assert!((d - w.signed_distance(p)).abs() < 1e-12);
            assert!((n[0].hypot(n[1]) - 1.0).abs() < 1e-12, "{n:?}");
            let fd = |e: [f64; 2]| {
                (w.signed_distance([p[0] + h * e[0], p[1] + h * e[1]])
                    - w.signed_distance([p[0] - h * e[0], p[1] - h * e[1]]))
                    / (2.0 * h)
            };
            let g = [fd([1.0, 0.0]), fd([0.0, 1.0])];
            // Inside, the distance is not differentiable on the diagonals (where two faces tie).
            let q = [(p[0] - w.centre[0]).abs(), (p[1] - w.centre[1]).abs()];
            if d < 0.0 && (q[0] - q[1]).abs() < 1e-3 {
                continue;
            }
            assert!(
                (g[0] - n[0]).abs() < 1e-5 && (g[1] - n[1]).abs() < 1e-5,
                "at {p:?}, box {:?}: normal {n:?}, finite differences {g:?}",
                w.centre
            );
            checked += 1;
        }
    }
    assert!(checked > 200_000);
}

/// `keep_clear` leaves every interior point at least the clearance from every wall, keeps both
/// ends, and moves points only as far as the walls need; the control shows the smoothed paths
/// it is given do come closer than the clearance.
#[test]
fn kept_clear_paths_hold_their_wall_clearance() {
    use g2sd::planners::refine::keep_clear;
    let free = Scene::load("free").unwrap();
    let maze = free.layout();
    let clearances = [0.3, 0.35, 0.4];
    let mut too_close = [0usize; 3];
    for (q, &(start, goal)) in QUERIES.iter().enumerate() {
        for seed in 0..3 {
            let bad = corrupted(&expert_plan_to_rest(start, goal), 0.05, 0.6, 100 + seed);
            let p: Vec<[f64; 2]> = bad.iter().map(|s| [s[0], s[1]]).collect();
            let smooth = smooth_positions(&p, 300.0);
            for (k, &c) in clearances.iter().enumerate() {
                too_close[k] += smooth[1..smooth.len() - 1]
                    .iter()
                    .filter(|&&x| maze.wall_distance(x) < c)
                    .count();
                let clear = keep_clear(&smooth, &free, c);
                assert_eq!(clear.len(), smooth.len());
                assert_eq!(clear[0], smooth[0]);
                assert_eq!(clear.last(), smooth.last());
                for (i, x) in clear[1..clear.len() - 1].iter().enumerate() {
                    let d = maze.wall_distance(*x);
                    assert!(
                        d >= c - 1e-9,
                        "query {q}, seed {seed}, clearance {c}: point {} at {x:?} is {d} from a wall",
                        i + 1
                    );
                }
                // Far from the walls nothing moves: the path changes only near them.
                for (a, b) in smooth.iter().zip(&clear) {
                    if maze.wall_distance(*a) > c + 0.3 {
                        assert!((a[0] - b[0]).hypot(a[1] - b[1]) < 0.05, "{a:?} → {b:?}");
                    }
                }
            }
        }
    }
    // The control: at every clearance, some smoothed points start too close (the expert
    // plans take corners tightly, so each count is in the tens at least).
    for (k, &c) in clearances.iter().enumerate() {
        assert!(
            too_close[k] >= 10,
            "only {} smoothed points were closer than {c}: nothing to keep clear",
            too_close[k]
        );
    }
}

/// Straight lines between diagonal neighbour cells that cut a wall's corner (they touch the box)
/// are bent around it: every interior point ends at least the clearance from every wall.
#[test]
fn corner_cutting_lines_are_bent_around_the_corner() {
    use g2sd::planners::refine::keep_clear;
    let free = Scene::load("free").unwrap();
    let maze = free.layout();
    let centre = |r: i64, c: i64| [r as f64 - 0.2, c as f64 - 0.2];
    let mut lines = 0;
    for r in 0..maze.rows() as i64 - 1 {
        for c in 0..maze.cols() as i64 - 1 {
            // Free (r, c) and (r + 1, c + 1), with exactly one of the two cells beside the
            // shared corner a wall.
            if maze.is_wall(r, c) || maze.is_wall(r + 1, c + 1) {
                continue;
            }
            if maze.is_wall(r + 1, c) == maze.is_wall(r, c + 1) {
                continue;
            }
            let (a, b) = (centre(r, c), centre(r + 1, c + 1));
            let n = 71;
            let line: Vec<[f64; 2]> = (0..=n)
                .map(|i| {
                    let w = i as f64 / n as f64;
                    [a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1])]
                })
                .collect();
            let closest = line
                .iter()
                .map(|&x| maze.wall_distance(x))
                .fold(f64::INFINITY, f64::min);
            assert!(closest < 0.02, "the control: the line touches the corner");
            let clear = keep_clear(&line, &free, 0.2);
            for x in &clear[1..n] {
                assert!(
                    maze.wall_distance(*x) >= 0.2 - 1e-9,
                    "cell ({r}, {c}): {x:?}"
                );
            }
            lines += 1;
        }
    }
    assert!(lines >= 4, "{lines} corner-cutting lines in the maze");
}

/// Pushing away from a wall never pushes into an unsafe set. In the corridor of row 1 between
/// columns 2 and 3 (walls at x = 0.3 and 1.3), two small discs: one just off the centre line,
/// which a line along the centre crosses, and one near the upper wall, beside a line that hugs
/// that wall, so that the wall's push alone would bring the line within 0.07 of the disc. Kept
/// 0.2 clear, every interior point keeps a margin of at least the smaller of 0.1 (0.2 minus the
/// ball's radius) and its margin before (points inside the disc are lifted to its edge), and
/// points more than 0.3 beyond the discs end 0.2 from the walls. The control: kept clear of the walls alone
/// (the `free` scene), the first line stays in its disc and the second comes too close.
#[test]
fn kept_clear_paths_stay_out_of_unsafe_sets() {
    use g2sd::planners::refine::keep_clear;
    let discs = [([0.95, 1.9], 0.1), ([0.72, 2.8], 0.05)];
    let scene = Scene::from_toml(&format!(
        r#"
name = "corridor-discs"
description = "two small discs in the row-1 corridor"
layout = "large"
goal_radius = 0.5
ball_radius = 0.1

[[unsafe]]
kind = "disc"
centre = {:?}
radius = {}

[[unsafe]]
kind = "disc"
centre = {:?}
radius = {}
"#,
        discs[0].0, discs[0].1, discs[1].0, discs[1].1
    ))
    .unwrap();
    let free = Scene::load("free").unwrap();
    let maze = scene.layout();
    let line = |a: [f64; 2], b: [f64; 2]| -> Vec<[f64; 2]> {
        let n = 80;
        (0..=n)
            .map(|i| {
                let w = i as f64 / n as f64;
                [a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1])]
            })
            .collect()
    };
    let lines = [line([0.8, 1.5], [0.8, 2.3]), line([0.4, 2.4], [0.4, 3.2])];
    // The control's thresholds: the first line stays inside its disc, the second within 0.07.
    let control = [0.0, 0.08];
    for (k, l) in lines.iter().enumerate() {
        let walls_only = keep_clear(l, &free, 0.2);
        let worst = walls_only
            .iter()
            .map(|&p| scene.margin(p))
            .fold(f64::INFINITY, f64::min);
        assert!(
            worst < control[k],
            "the control: line {k} kept clear of the walls only has margin {worst}"
        );
        let clear = keep_clear(l, &scene, 0.2);
        let mut far_points = 0;
        for (i, p) in clear.iter().enumerate().take(clear.len() - 1).skip(1) {
            let floor = scene.margin(l[i]).clamp(0.0, 0.1);
            // Where a wall and a disc both bind, the push alternates between them and converges
            // geometrically; its moves leave less than 1e-9 of the margin.
            let m = scene.margin(*p);
            assert!(
                m >= floor - 1e-9,
                "line {k}: {p:?} has margin {m} < {floor}"
            );
            let far = discs
                .iter()
                .all(|(c, r)| (p[0] - c[0]).hypot(p[1] - c[1]) > r + 0.3);
            if far {
                far_points += 1;
                assert!(
                    maze.wall_distance(*p) >= 0.2 - 1e-9,
                    "line {k}: {p:?} at a wall"
                );
            }
        }
        // The second line starts at the wall, beyond the disc's reach: the wall rule is tested.
        assert!(
            k == 0 || far_points > 5,
            "line {k}: {far_points} points away from the discs"
        );
    }
}

/// Refined plans kept 0.2 clear of the walls are tracked to the goal, and their certificates
/// hold: the pushed path is re-timed like any other.
#[test]
fn wall_clear_refined_plans_are_tracked_and_certified() {
    let scene = Scene::load("paper").unwrap();
    let limit = g2sd::env::maze_env::episode_constants(scene.layout).0;
    let r = KinematicRefinement {
        wall_clearance: Some(0.2),
        ..Default::default()
    };
    for (q, &(start, goal)) in QUERIES.iter().enumerate() {
        let episode = episode(q, start, goal);
        let bad = plan_of(corrupted(&expert_plan_to_rest(start, goal), 0.05, 0.6, 3));
        let plan = r.apply(&bad, &scene).unwrap();
        assert_eq!(plan.refinement, Some(r));
        let tracked = rollout(&scene, &episode, &plan, limit, false);
        assert_eq!(tracked.outcome, Outcome::Success, "query {q}");
        let s0 = State::new(start, [0.0, 0.0]);
        let cert = PlanCertificate::issue("test+refined", &scene, &s0, goal, &plan, None);
        let v = check_plan(&cert, None, &scene);
        assert!(v.valid, "query {q}: {v:?}");
    }
}
