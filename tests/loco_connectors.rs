//! The connector ablation's geometric connectors (locomotion specification §8.2, test T19), each
//! against an independent construction, with the must-fail control of a Hermite spline that
//! forgets the segment duration.

use g2sd::locomotion::Connector;

const NQ: usize = 6; // Hopper: observations of 11 values
const DT: f64 = 0.008;

/// An observation with positions `p`, forward velocity `vx` and rates `v`.
fn obs(p: [f64; 5], vx: f64, v: [f64; 5]) -> Vec<f64> {
    p.iter().copied().chain([vx]).chain(v).collect()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn every_connector_meets_its_endpoints_and_linear_its_midpoints() {
    let s0 = obs([1.2, 0.1, -0.3, 0.4, 0.2], 1.5, [0.5, -1.0, 2.0, 0.3, -0.7]);
    let s1 = obs([1.3, -0.2, 0.1, 0.0, 0.5], 2.5, [-0.4, 0.8, -1.5, 1.1, 0.2]);
    for c in Connector::ALL {
        let rows = c.connect(&s0, &s1, 21, NQ, DT);
        assert_eq!(rows.len(), 21);
        let keep = if c == Connector::HermiteZeroVelocity {
            NQ
        } else {
            s0.len()
        };
        assert_eq!(&rows[0][..keep], &s0[..keep], "{}", c.name());
        assert_eq!(&rows[20][..keep], &s1[..keep], "{}", c.name());
        assert_eq!(Connector::parse(c.name()), Ok(c));
    }
    assert!(Connector::parse("spline").is_err());
    let mid = Connector::Linear.connect(&s0, &s1, 3, NQ, DT);
    for j in 0..s0.len() {
        assert!(close(mid[1][j], 0.5 * (s0[j] + s1[j]), 1e-15));
    }
    // The zero-velocity Hermite starts and ends at rest (vx, unobserved as a position, aside).
    let zv = Connector::HermiteZeroVelocity.connect(&s0, &s1, 21, NQ, DT);
    for row in [&zv[0], &zv[20]] {
        assert!(row[NQ..].iter().all(|&v| v == 0.0), "{row:?}");
    }
    // Velocities are clipped as the observation clips them.
    let far = obs([5.0, 0.0, 0.0, 0.0, 0.0], 0.0, [0.0; 5]);
    let rows = Connector::CubicHermite.connect(&s0, &far, 5, NQ, DT);
    assert!(rows.iter().all(|r| r[NQ..].iter().all(|v| v.abs() <= 10.0)));
    assert!(
        rows.iter().any(|r| r[NQ] == 10.0),
        "the case does not reach the clip"
    );
}

#[test]
fn cubic_hermite_reproduces_a_cubic_in_time() {
    // p(t) = a + b t + c t² + d t³ per coordinate, sampled over the segment's duration.
    let n = 17;
    let t_seg = (n - 1) as f64 * DT;
    let coef: Vec<[f64; 4]> = (0..5)
        .map(|j| {
            let j = j as f64;
            [
                0.3 * j - 0.5,
                1.0 - 0.4 * j,
                2.0 * (j - 2.0),
                -30.0 + 9.0 * j,
            ]
        })
        .collect();
    let p = |c: &[f64; 4], t: f64| c[0] + c[1] * t + c[2] * t * t + c[3] * t * t * t;
    let dp = |c: &[f64; 4], t: f64| c[1] + 2.0 * c[2] * t + 3.0 * c[3] * t * t;
    let state = |t: f64| -> Vec<f64> {
        let pos: Vec<f64> = coef.iter().map(|c| p(c, t)).collect();
        let vel: Vec<f64> = coef.iter().map(|c| dp(c, t)).collect();
        pos.into_iter().chain([0.7]).chain(vel).collect()
    };
    let (s0, s1) = (state(0.0), state(t_seg));
    let rows = Connector::CubicHermite.connect(&s0, &s1, n, NQ, DT);
    for (k, row) in rows.iter().enumerate() {
        let want = state(k as f64 * DT);
        for j in 0..s0.len() {
            assert!(
                close(row[j], want[j], 1e-11),
                "row {k} col {j}: {} vs {}",
                row[j],
                want[j]
            );
        }
    }
    // Control: the same basis with the velocities not scaled by the duration misses the cubic.
    let tau = 0.5;
    let h = [
        2.0 * tau * tau * tau - 3.0 * tau * tau + 1.0,
        tau * tau * tau - 2.0 * tau * tau + tau,
    ];
    let h1 = [
        -2.0 * tau * tau * tau + 3.0 * tau * tau,
        tau * tau * tau - tau * tau,
    ];
    let unscaled = h[0] * s0[0] + h[1] * s0[NQ] + h1[0] * s1[0] + h1[1] * s1[NQ];
    let want = state(0.5 * t_seg)[0];
    assert!(
        !close(unscaled, want, 1e-6),
        "the unscaled Hermite matched: {unscaled}"
    );
}

/// Solves `m·x = r` (4 × 4) by Gaussian elimination with partial pivoting.
fn solve4(mut m: [[f64; 4]; 4], mut r: [f64; 4]) -> [f64; 4] {
    for col in 0..4 {
        let piv = (col..4)
            .max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))
            .unwrap();
        m.swap(col, piv);
        r.swap(col, piv);
        let (pivot, rc) = (m[col], r[col]);
        for (row, rr) in m[col + 1..].iter_mut().zip(&mut r[col + 1..]) {
            let f = row[col] / pivot[col];
            for (x, p) in row[col..].iter_mut().zip(&pivot[col..]) {
                *x -= f * p;
            }
            *rr -= f * rc;
        }
    }
    let mut x = [0.0; 4];
    for row in (0..4).rev() {
        let s: f64 = (row + 1..4).map(|k| m[row][k] * x[k]).sum();
        x[row] = (r[row] - s) / m[row][row];
    }
    x
}

#[test]
fn minimum_snap_is_the_degree_seven_polynomial_of_its_eight_conditions() {
    let n = 33;
    let t_seg = (n - 1) as f64 * DT;
    let s0 = obs([1.2, 0.1, -0.3, 0.4, 0.2], 1.5, [0.5, -1.0, 2.0, 0.3, -0.7]);
    let s1 = obs([1.3, -0.2, 0.1, 0.0, 0.5], 2.5, [-0.4, 0.8, -1.5, 1.1, 0.2]);
    let rows = Connector::MinimumSnap.connect(&s0, &s1, n, NQ, DT);
    for j in 0..NQ - 1 {
        let (p0, p1, v0, v1) = (s0[j], s1[j], s0[NQ + j], s1[NQ + j]);
        // Independently: c₀ = p₀, c₁ = T v₀, c₂ = c₃ = 0, and c₄ … c₇ from the conditions at
        // τ = 1 on position, velocity, acceleration and jerk (the last two zero).
        let m = [
            [1.0, 1.0, 1.0, 1.0],
            [4.0, 5.0, 6.0, 7.0],
            [12.0, 20.0, 30.0, 42.0],
            [24.0, 60.0, 120.0, 210.0],
        ];
        let c = solve4(m, [p1 - p0 - t_seg * v0, t_seg * (v1 - v0), 0.0, 0.0]);
        let poly = |tau: f64| {
            p0 + t_seg * v0 * tau + (0..4).map(|k| c[k] * tau.powi(k as i32 + 4)).sum::<f64>()
        };
        let dpoly = |tau: f64| {
            t_seg * v0
                + (0..4)
                    .map(|k| (k as f64 + 4.0) * c[k] * tau.powi(k as i32 + 3))
                    .sum::<f64>()
        };
        for (k, row) in rows.iter().enumerate() {
            let tau = k as f64 / (n - 1) as f64;
            assert!(close(row[j], poly(tau), 1e-12), "coordinate {j}, row {k}");
            assert!(
                close(row[NQ + j], dpoly(tau) / t_seg, 1e-10),
                "rate {j}, row {k}"
            );
        }
        // The eight conditions: acceleration and jerk vanish at both ends (second and third
        // differences of the polynomial, h = 1e-3).
        let h = 1e-3;
        for tau in [0.0, 1.0] {
            let side = if tau == 0.0 { 1.0 } else { -1.0 };
            let f = |i: f64| poly(tau + side * i * h);
            let acc = (f(2.0) - 2.0 * f(1.0) + f(0.0)) / (h * h);
            let jerk = (f(3.0) - 3.0 * f(2.0) + 3.0 * f(1.0) - f(0.0)) / (h * h * h);
            let scale = (p1 - p0).abs() + t_seg * (v0.abs() + v1.abs());
            assert!(acc.abs() <= 0.05 * scale, "acceleration {acc} at τ = {tau}");
            assert!(jerk.abs() <= 5.0 * scale, "jerk {jerk} at τ = {tau}");
        }
    }
}
