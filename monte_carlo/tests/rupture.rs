//! Check 18 of the theory spec: Theorem 1's lower bound in codimension 1 with an adversarial
//! score, and the expected failure of the ‖P_N f‖ misreading in codimension 2.

use g2sd_monte_carlo::manifold::{
    AnalyticManifold, Circle3, FlatSubspace, NormalForceReading, RuptureInputs, RuptureReport,
    RuptureVerdict, Sphere, evaluate_rupture,
};

/// Panics unless the conclusion of Theorem 1 holds, in the limit, wherever its hypotheses do.
fn assert_theorem1(report: &RuptureReport) {
    assert!(
        !report.hypotheses_hold || report.conclusion_holds == Some(true),
        "Theorem 1 fails: hypotheses hold but the limit {} ± {} is not above the claimed {}",
        report.limit.limit,
        report.limit.error,
        report.claimed_increment
    );
}

fn scaled(v: &[f64], a: f64) -> Vec<f64> {
    v.iter().map(|c| a * c).collect()
}

/// Check 18: on a sphere (codimension 1) with s = −C_s n, the exact increment at small η and
/// its limit d(nᵀf − C_s) + ½ Tr ∇²r are at least d(nᵀf − C_s) − R_{ρ'}/2, for points inside
/// and outside, forces with tangential parts, and both signs of the dominance quantity.
#[test]
fn check18_lower_bound_codimension_one() {
    let sphere = Sphere::new(2, 1.0).unwrap();
    let mut confirmed = 0;
    for &norm_x in &[0.7, 0.85, 1.1, 1.25, 1.4] {
        for &c_s in &[0.0, 0.5, 2.0] {
            for &f_normal in &[0.1, 1.0, 5.0, 40.0] {
                for &f_tangent in &[0.0, 3.0] {
                    let x = vec![norm_x * 0.6, norm_x * 0.8, 0.0];
                    let n = sphere.normal(&x).unwrap();
                    let t = [-0.8, 0.6, 0.0];
                    let force: Vec<f64> = n
                        .iter()
                        .zip(&t)
                        .map(|(a, b)| f_normal * a + f_tangent * b)
                        .collect();
                    let inputs = RuptureInputs {
                        point: x.clone(),
                        score: scaled(&n, -c_s),
                        score_bound: c_s,
                        force,
                        eta: 1e-7,
                        tube_radius: 0.5,
                    };
                    let rep =
                        evaluate_rupture(&sphere, &inputs, NormalForceReading::Projection).unwrap();
                    // The limit: ½ Tr ≥ −R/2 by the definition of R over the tube (exact).
                    assert!(rep.first_order_increment >= rep.claimed_increment);
                    // At η = 1e-7 the exact increment is within ~1e-6 of the limit; it clears the
                    // bound whenever the gap R/2 + ½Tr exceeds that, which it does here.
                    assert!(rep.holds_at_eta, "{rep:?}");
                    assert_theorem1(&rep);
                    if rep.verdict == RuptureVerdict::Confirmed {
                        confirmed += 1;
                        assert!(rep.exact_increment > 0.0, "dominance must give an increase");
                    }
                }
            }
        }
    }
    assert!(
        confirmed > 20,
        "the grid must exercise the theorem's hypotheses ({confirmed})"
    );
}

/// R over the full reach is infinite, so the theorem never applies with ρ' = ρ.
#[test]
fn check18_full_reach_makes_r_infinite() {
    let sphere = Sphere::new(2, 1.0).unwrap();
    assert!(sphere.trace_sup(1.0).is_infinite());
    let x = vec![1.2, 0.0, 0.0];
    let inputs = RuptureInputs {
        point: x,
        score: vec![0.0; 3],
        score_bound: 0.0,
        force: vec![100.0, 0.0, 0.0],
        eta: 1e-4,
        tube_radius: 1.0,
    };
    let rep = evaluate_rupture(&sphere, &inputs, NormalForceReading::Projection).unwrap();
    assert_eq!(rep.verdict, RuptureVerdict::NotApplicable);
    assert_eq!(rep.dominance, f64::NEG_INFINITY);
}

/// The counterexample of the theory spec §3.3.4: M = the x₁-axis in ℝ³, τ = (0, 1, 0),
/// s = 0, f = (0, 0.1, 5), η = 1e-3.
fn counterexample() -> (FlatSubspace, RuptureInputs) {
    (
        FlatSubspace::new(3, 1).unwrap(),
        RuptureInputs {
            point: vec![0.0, 1.0, 0.0],
            score: vec![0.0; 3],
            score_bound: 0.0,
            force: vec![0.0, 0.1, 5.0],
            eta: 1e-3,
            tube_radius: 2.0,
        },
    )
}

/// Expected failure, as a value: under the ‖P_N f‖ reading the hypotheses hold (dominance
/// 4.001) but the exact increment is 1.1125. Under the paper's own definition the theorem does
/// not apply, and its inequality still holds.
#[test]
fn check18_codimension_two_misreading_is_refuted() {
    let (m, inputs) = counterexample();
    let wrong = evaluate_rupture(&m, &inputs, NormalForceReading::NormalSpaceNorm).unwrap();
    // Closed forms: d‖P_N f‖ − R/2 = √(0.01 + 25) − 1; increment dε + 1 + η(ε² + F²)/2.
    // 1e-12: a handful of roundings on O(1) numbers.
    assert!((wrong.claimed_increment - (25.01_f64.sqrt() - 1.0)).abs() < 1e-12);
    assert!((wrong.exact_increment - (0.1 + 1.0 + 1e-3 * 25.01 / 2.0)).abs() < 1e-9);
    assert!(wrong.hypotheses_hold);
    assert_eq!(wrong.verdict, RuptureVerdict::Refuted);
    let right = evaluate_rupture(&m, &inputs, NormalForceReading::Projection).unwrap();
    assert_eq!(right.verdict, RuptureVerdict::NotApplicable);
    assert_eq!(right.conclusion_holds, Some(true));
    assert!((right.f_perp_norm - 0.1).abs() < 1e-15);
}

/// Expected failure, as a failing assertion of the misread theorem.
#[test]
#[should_panic(expected = "Theorem 1 fails")]
fn check18_misread_theorem_fails_in_codimension_two() {
    let (m, inputs) = counterexample();
    assert_theorem1(&evaluate_rupture(&m, &inputs, NormalForceReading::NormalSpaceNorm).unwrap());
}

/// The same misreading on a curved codimension-2 manifold (a circle in ℝ³): a force mostly along
/// the second normal direction e₃ satisfies the misread dominance but not the conclusion.
#[test]
fn check18_codimension_two_circle_misreading_is_refuted() {
    let m = Circle3::new(1.0).unwrap();
    let inputs = RuptureInputs {
        point: vec![1.3, 0.0, 0.0],
        score: vec![0.0; 3],
        score_bound: 0.0,
        force: vec![0.1, 0.0, 20.0],
        eta: 1e-4,
        tube_radius: 0.5,
    };
    let wrong = evaluate_rupture(&m, &inputs, NormalForceReading::NormalSpaceNorm).unwrap();
    assert_eq!(wrong.verdict, RuptureVerdict::Refuted, "{wrong:?}");
    let right = evaluate_rupture(&m, &inputs, NormalForceReading::Projection).unwrap();
    assert_eq!(right.conclusion_holds, Some(true));
}

/// In codimension 1 the two readings agree when nᵀf > 0.
#[test]
fn readings_agree_in_codimension_one() {
    let sphere = Sphere::new(3, 2.0).unwrap();
    let x = vec![1.2, 1.2, 1.2, 1.2];
    let inputs = RuptureInputs {
        point: x,
        score: vec![0.1, 0.0, 0.0, 0.0],
        score_bound: 0.2,
        force: vec![3.0, 1.0, -2.0, 0.5],
        eta: 1e-5,
        tube_radius: 1.0,
    };
    let a = evaluate_rupture(&sphere, &inputs, NormalForceReading::Projection).unwrap();
    let b = evaluate_rupture(&sphere, &inputs, NormalForceReading::NormalSpaceNorm).unwrap();
    // 1e-12: the same number computed as |nᵀf| and as ‖f − tangent part‖.
    assert!((a.f_perp_norm - b.f_perp_norm).abs() < 1e-12);
}

/// The sphere example of the verdict review: S² of radius 1, τ = (0.4001, 0, 0) inside the
/// sphere, f = (−3, 0, 0) (outward from M), s = 0, ρ' = 0.6. Every hypothesis holds and the limit
/// exceeds the bound by 6·10⁻⁴, but at η = 10⁻³ the O(η) term is larger than that: a finite-η
/// rule refutes a true statement, the limit rule confirms it.
#[test]
fn theorem1_is_judged_in_the_limit_not_at_the_given_eta() {
    let sphere = Sphere::new(2, 1.0).unwrap();
    let inputs = RuptureInputs {
        point: vec![0.4001, 0.0, 0.0],
        score: vec![0.0; 3],
        score_bound: 0.0,
        force: vec![-3.0, 0.0, 0.0],
        eta: 1e-3,
        tube_radius: 0.6,
    };
    let rep = evaluate_rupture(&sphere, &inputs, NormalForceReading::Projection).unwrap();
    assert!(rep.hypotheses_hold, "{rep:?}");
    assert!(
        !rep.holds_at_eta,
        "the finite-η comparison fails here: {rep:?}"
    );
    // Closed forms: limit d nᵀf + ½(3 − 2/|τ|), bound d·nᵀf − R/2 with R = |3 − 2/0.4| = 2.
    let d = 1.0 - 0.4001;
    let limit = 3.0 * d + 0.5 * (3.0 - 2.0 / 0.4001);
    assert!((rep.first_order_increment - limit).abs() < 1e-12);
    assert!((rep.claimed_increment - (3.0 * d - 1.0)).abs() < 1e-12);
    // The extrapolation, which does not use the closed-form limit, recovers it within its error
    // estimate, and that error is far below the margin of 6e-4.
    assert!(
        (rep.limit.limit - limit).abs() <= rep.limit.error,
        "{:?}",
        rep.limit
    );
    assert!(rep.limit.error < 1e-6, "{:?}", rep.limit);
    assert_eq!(rep.conclusion_holds, Some(true));
    assert_eq!(rep.verdict, RuptureVerdict::Confirmed);
}

/// The extrapolated limit against the closed-form first-order increment at points of every
/// manifold (inside and outside the sphere, codimension 1 and 2, with tangential forces and a
/// score), from η = 10⁻² down: the expansion's independent check, and the error estimate's.
#[test]
fn extrapolated_limit_matches_the_first_order_expansion() {
    let sphere = Sphere::new(2, 1.0).unwrap();
    let big = Sphere::new(3, 2.0).unwrap();
    let circle = Circle3::new(1.0).unwrap();
    let flat = FlatSubspace::new(3, 1).unwrap();
    let mut reports = Vec::new();
    let run = |x: Vec<f64>, s: Vec<f64>, f: Vec<f64>, eta: f64| RuptureInputs {
        point: x,
        score: s,
        score_bound: 10.0,
        force: f,
        eta,
        tube_radius: 0.5,
    };
    for eta in [1e-2, 1e-3] {
        for x in [[1.3, 0.0, 0.2], [0.7, 0.2, -0.1], [0.3, 0.8, 0.5]] {
            let i = run(x.to_vec(), vec![0.5, -1.0, 0.2], vec![2.0, 1.0, -3.0], eta);
            reports.push(evaluate_rupture(&sphere, &i, NormalForceReading::Projection).unwrap());
            reports.push(evaluate_rupture(&circle, &i, NormalForceReading::Projection).unwrap());
            reports.push(evaluate_rupture(&flat, &i, NormalForceReading::Projection).unwrap());
        }
        let i = run(
            vec![1.2, 1.2, 1.2, 1.2],
            vec![0.1, 0.0, 0.0, 0.0],
            vec![3.0, 1.0, -2.0, 0.5],
            eta,
        );
        reports.push(evaluate_rupture(&big, &i, NormalForceReading::Projection).unwrap());
    }
    for rep in &reports {
        let gap = (rep.limit.limit - rep.first_order_increment).abs();
        assert!(gap <= rep.limit.error, "{gap:e} vs {:?}", rep.limit);
        // The estimate is sharp enough to decide any margin above 1e-5 relative to the terms
        // (the review's sphere example has 6e-4).
        let scale = rep.first_order_increment.abs().max(1.0);
        assert!(rep.limit.error < 1e-5 * scale, "{:?}", rep.limit);
    }
}

/// When the limit equals the bound to within rounding the verdict is `Inconclusive`, not a
/// guess: on S² with s = −C_s n, the margin is ½(Tr ∇²r(τ) + R), which vanishes as τ approaches
/// the inner edge of the tube, where Tr ∇²r = −R. At 10⁻¹³ inside the edge the margin is about
/// 3·10⁻¹³, below the error of any extrapolation from η = 10⁻³.
#[test]
fn a_margin_below_the_error_is_inconclusive() {
    let sphere = Sphere::new(2, 1.0).unwrap();
    let tube = 0.6;
    let x = vec![1.0 - tube + 1e-13, 0.0, 0.0];
    let n = sphere.normal(&x).unwrap();
    let c_s = 0.5;
    let inputs = RuptureInputs {
        point: x,
        score: scaled(&n, -c_s),
        score_bound: c_s,
        force: scaled(&n, 4.0),
        eta: 1e-3,
        tube_radius: tube,
    };
    let rep = evaluate_rupture(&sphere, &inputs, NormalForceReading::Projection).unwrap();
    assert!(rep.hypotheses_hold, "{rep:?}");
    let margin = rep.first_order_increment - rep.claimed_increment;
    assert!(margin.abs() < 1e-11, "{margin:e}");
    assert!(rep.limit.error > margin.abs(), "{:?}", rep.limit);
    assert_eq!(rep.conclusion_holds, None);
    assert_eq!(rep.verdict, RuptureVerdict::Inconclusive);
    // Control: the same configuration 0.05 inside the edge has a decidable margin.
    let x = vec![1.0 - tube + 0.05, 0.0, 0.0];
    let n = sphere.normal(&x).unwrap();
    let inputs = RuptureInputs {
        point: x,
        score: scaled(&n, -c_s),
        force: scaled(&n, 4.0),
        ..inputs
    };
    let rep = evaluate_rupture(&sphere, &inputs, NormalForceReading::Projection).unwrap();
    assert_eq!(rep.verdict, RuptureVerdict::Confirmed, "{rep:?}");
}
