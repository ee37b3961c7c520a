//! Check 18 of the theory spec: Theorem 1's lower bound in codimension 1 with an adversarial
//! score, and the expected failure of the ‖P_N f‖ misreading in codimension 2.

use g2sd_monte_carlo::manifold::{
    AnalyticManifold, Circle3, FlatSubspace, NormalForceReading, RuptureInputs, RuptureReport,
    RuptureVerdict, Sphere, evaluate_rupture,
};

/// Panics unless the conclusion of Theorem 1 holds wherever its hypotheses do.
fn assert_theorem1(report: &RuptureReport) {
    assert!(
        !report.hypotheses_hold || report.conclusion_holds,
        "Theorem 1 fails: hypotheses hold but the increment {} is below the claimed {}",
        report.exact_increment,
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
                    assert!(rep.conclusion_holds, "{rep:?}");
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
    assert!(right.conclusion_holds);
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
    assert!(right.conclusion_holds);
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
