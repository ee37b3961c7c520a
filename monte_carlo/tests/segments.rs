//! Check 13 of the theory spec: Monte Carlo of Theorem 2's event against the exact model
//! probability P_ex(M) = 1 − (1 − Q(a√M))^M, H = 1, σ = 1, with must-fail controls.

use g2sd_monte_carlo::bounds::SegmentModel;
use g2sd_monte_carlo::segments::{count_by_segments, count_full_path};
use g2sd_monte_carlo::stats::McAssertion;

const ALPHA: f64 = 1e-6;

/// (a, M) with P_ex in [0.01, 0.5]: 0.05, 0.30 and 0.19.
const CASES: [(f64, u64); 3] = [(0.6, 8), (0.45, 10), (0.3, 32)];

/// Check 13 with the full pinned path: one Brownian motion, pinned at M + 1 anchors by removing
/// its piecewise-linear interpolant, with the exact between-grid correction. Independence of the
/// segments is not assumed by the simulator; the exact value assumes it.
#[test]
fn check13_full_pinned_path_matches_exact() {
    for (i, (a, m)) in CASES.into_iter().enumerate() {
        let seed = 1300 + i as u64;
        let exact = SegmentModel::from_a(a).unwrap().exact(m);
        assert!((0.01..=0.5).contains(&exact));
        let counts = count_full_path(a, m as usize, 4, 60_000, seed).unwrap();
        McAssertion::proportion("full path", seed, counts, exact, ALPHA)
            .unwrap()
            .assert_pass();
    }
}

/// Check 13 with M exact segment draws.
#[test]
fn check13_segment_draws_match_exact() {
    for (i, (a, m)) in CASES.into_iter().enumerate() {
        let seed = 1310 + i as u64;
        let exact = SegmentModel::from_a(a).unwrap().exact(m);
        let counts = count_by_segments(a, m, 300_000, seed).unwrap();
        McAssertion::proportion("segments", seed, counts, exact, ALPHA)
            .unwrap()
            .assert_pass();
    }
}

/// Must-fail controls: the paper's bound is not the probability (at M = 10, a = 0.45 it is
/// 0.35 against 0.30), and a margin computed with σ off by 5 % is rejected.
#[test]
fn check13_controls_are_rejected() {
    let (a, m) = (0.45, 10);
    let model = SegmentModel::from_a(a).unwrap();
    let counts = count_by_segments(a, m, 300_000, 1320).unwrap();
    McAssertion::proportion("bound as if exact", 1320, counts, model.bound(m), ALPHA)
        .unwrap()
        .assert_fail();
    let off = SegmentModel::from_a(a / 1.05).unwrap().exact(m);
    McAssertion::proportion("sigma off 5%", 1320, counts, off, ALPHA)
        .unwrap()
        .assert_fail();
}

/// Bad input is refused with a message naming the argument.
#[test]
fn segment_counts_reject_bad_input() {
    assert_eq!(
        count_by_segments(0.5, 0, 10, 1).unwrap_err().to_string(),
        "segments = 0 is out of range; it must satisfy segments >= 1"
    );
    assert!(count_full_path(-0.5, 2, 4, 10, 1).is_err());
}

/// Heavy variant: 10⁶ full paths per case, 8 grid steps per segment.
#[test]
#[ignore = "heavy: run with --release -- --ignored"]
fn check13_heavy() {
    for (i, (a, m)) in CASES.into_iter().enumerate() {
        let seed = 1330 + i as u64;
        let exact = SegmentModel::from_a(a).unwrap().exact(m);
        let counts = count_full_path(a, m as usize, 8, 1_000_000, seed).unwrap();
        McAssertion::proportion("full path heavy", seed, counts, exact, ALPHA)
            .unwrap()
            .assert_pass();
    }
}
