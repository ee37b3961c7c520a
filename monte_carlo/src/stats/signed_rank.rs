//! The Wilcoxon signed-rank test of paired differences, exact.
//!
//! Zero differences are dropped (Wilcoxon's convention); the others are ranked by absolute value
//! with mid-ranks for ties. Under the null hypothesis that the differences are symmetric about
//! zero, every sign pattern of the ranks is equally likely, so the distribution of
//! `W⁺ = Σ_{d_i > 0} rank_i` is the distribution of a sum of the ranks each kept with probability
//! ½. It is computed exactly by dynamic programming over doubled ranks (integers even with
//! mid-ranks), conditional on the observed ranks, so ties need no normal approximation. The
//! two-sided p-value is `min(1, 2·min(P(W⁺ ≤ w), P(W⁺ ≥ w)))`.

use serde::{Deserialize, Serialize};

/// The result of [`signed_rank_test`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SignedRank {
    /// Non-zero differences used.
    pub n: usize,
    /// Zero differences dropped.
    pub zeros: usize,
    /// The sum of the ranks of the positive differences.
    pub w_plus: f64,
    /// The exact two-sided p-value (1 when no difference is non-zero).
    pub p_two_sided: f64,
}

/// The exact Wilcoxon signed-rank test of `diffs` (paired differences `b − a`).
///
/// # Panics
/// If a difference is not finite.
pub fn signed_rank_test(diffs: &[f64]) -> SignedRank {
    assert!(
        diffs.iter().all(|d| d.is_finite()),
        "paired differences must be finite"
    );
    let mut nz: Vec<f64> = diffs.iter().copied().filter(|&d| d != 0.0).collect();
    let zeros = diffs.len() - nz.len();
    let n = nz.len();
    if n == 0 {
        return SignedRank {
            n,
            zeros,
            w_plus: 0.0,
            p_two_sided: 1.0,
        };
    }
    nz.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Doubled mid-ranks: a tie group occupying ranks i+1 … j gets (i + 1 + j) each.
    let mut ranks2 = vec![0usize; n];
    let mut i = 0;
    while i < n {
        let mut j = i + 1;
        while j < n && nz[j].abs() == nz[i].abs() {
            j += 1;
        }
        for r in &mut ranks2[i..j] {
            *r = i + 1 + j;
        }
        i = j;
    }
    let w2: usize = nz
        .iter()
        .zip(&ranks2)
        .filter(|(d, _)| **d > 0.0)
        .map(|(_, r)| r)
        .sum();
    let total: usize = ranks2.iter().sum();
    // dist[s]: probability that the doubled W⁺ equals s.
    let mut dist = vec![0.0f64; total + 1];
    dist[0] = 1.0;
    let mut reach = 0;
    for &r in &ranks2 {
        for s in (0..=reach).rev() {
            let p = dist[s];
            if p != 0.0 {
                dist[s + r] += 0.5 * p;
                dist[s] = 0.5 * p;
            }
        }
        reach += r;
    }
    let lower: f64 = dist[..=w2].iter().sum();
    let upper: f64 = dist[w2..].iter().sum();
    SignedRank {
        n,
        zeros,
        w_plus: w2 as f64 / 2.0,
        p_two_sided: (2.0 * lower.min(upper)).min(1.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_p_values_by_hand() {
        // All five positive: W⁺ = 15 is the largest of 32 equally likely patterns.
        let t = signed_rank_test(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!((t.n, t.w_plus), (5, 15.0));
        assert!((t.p_two_sided - 2.0 / 32.0).abs() < 1e-15);
        // One negative smallest: W⁺ = 14; P(W⁺ ≥ 14) = 2/32.
        let t = signed_rank_test(&[-1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!((t.p_two_sided - 4.0 / 32.0).abs() < 1e-15);
        // Ten positive: 2/1024; zeros are dropped.
        let mut d: Vec<f64> = (1..=10).map(f64::from).collect();
        d.extend([0.0, 0.0]);
        let t = signed_rank_test(&d);
        assert_eq!((t.n, t.zeros), (10, 2));
        assert!((t.p_two_sided - 2.0 / 1024.0).abs() < 1e-15);
        // Ties: |d| = (1, 1, 2) with signs (+, −, +): mid-ranks 1.5, 1.5, 3, W⁺ = 4.5. The eight
        // patterns give W⁺ ∈ {0, 1.5, 1.5, 3, 3, 4.5, 4.5, 6}: P(W⁺ ≥ 4.5) = 3/8, P(≤) = 7/8.
        let t = signed_rank_test(&[1.0, -1.0, 2.0]);
        assert_eq!(t.w_plus, 4.5);
        assert!((t.p_two_sided - 0.75).abs() < 1e-15);
        // Control: the one-sided probability is not what is returned.
        assert!((t.p_two_sided - 3.0 / 8.0).abs() > 0.1);
        assert_eq!(signed_rank_test(&[0.0, 0.0]).p_two_sided, 1.0);
    }

    #[test]
    fn the_distribution_is_symmetric_and_matches_the_normal_limit() {
        // Symmetry: flipping every sign gives the same two-sided p.
        let d: Vec<f64> = (0..30).map(|i| f64::from((i * 7) % 11) - 4.5).collect();
        let flipped: Vec<f64> = d.iter().map(|v| -v).collect();
        let (a, b) = (signed_rank_test(&d), signed_rank_test(&flipped));
        assert!((a.p_two_sided - b.p_two_sided).abs() < 1e-14);
        // Large n without ties: the exact p near the normal approximation with continuity
        // correction (n = 50, W⁺ one standard deviation below the mean).
        let n = 50.0f64;
        let (mean, sd) = (
            n * (n + 1.0) / 4.0,
            (n * (n + 1.0) * (2.0 * n + 1.0) / 24.0).sqrt(),
        );
        // Ranks 1..50; make the negative set's rank sum reach mean + sd.
        let target = (mean + sd).round() as usize;
        let mut neg = [false; 50];
        let mut sum = 0;
        for r in (1..=50).rev() {
            if sum + r <= target {
                neg[r - 1] = true;
                sum += r;
            }
        }
        let d: Vec<f64> = (1..=50)
            .map(|r| if neg[r - 1] { -(r as f64) } else { r as f64 })
            .collect();
        let t = signed_rank_test(&d);
        let z = (t.w_plus - mean + 0.5) / sd;
        let normal = 2.0 * crate::special::normal_sf(z.abs());
        assert!(
            (t.p_two_sided - normal).abs() < 0.005,
            "{} against {normal}",
            t.p_two_sided
        );
    }
}
