//! Bridge diagnostics: do the denoiser's pinned segments behave like the Brownian bridges that
//! Theorem 2 assumes? (Paper appendix F; the stronger checks of the theory spec §3.4.)
//!
//! The input is, for each of several *segment pairs* (two consecutive graph edges `u → v → w`,
//! sampled in one batch as G2SD samples a route), `S` repeated samples of both segments, one
//! coordinate at a time, as **residuals about the endpoint-conditioned mean** (the sample mean
//! over the `S` samples at each time). Time is in steps: a segment of `N` states spans
//! `Δt = N − 1`, `h = 1`. Per pair and coordinate:
//!
//! - **the paper's checks**: the adjacent-segment Pearson correlation of the residuals (here at
//!   the shared anchor's nearest states, lag 1 on either side, with a permutation baseline: the
//!   same statistic after pairing the right segment's samples in a shuffled order), and the
//!   parabolic variance-profile agreement (correlation of the variance profile with `t(Δt − t)`);
//! - **near-anchor equivalence**: a two one-sided test (TOST) on the Fisher `z` pooled over pairs,
//!   margin `|ρ| < 0.1` at 5 % per side: "equivalent to 0" is a finding, not a failure to reject;
//! - **quadratic variation against the profile**: `σ̂²_QV = mean QV/(Δt(1 − 1/n))` against
//!   `σ̂²_prof`, the least-squares fit of `σ² t(Δt − t)/Δt` to the profile. A Brownian bridge has
//!   ratio 1; a smooth process has a small quadratic variation for its spread, ratio ≪ 1;
//! - **the variance profile against a parametric-bootstrap null**: the statistic
//!   `G = Σ_t (v_t/(σ̂² p_t) − 1)²` over interior times, its p-value from `B` sets of `S` exact
//!   bridges with `σ̂_prof` (the `s_t²` are correlated across `t`, so no closed-form null);
//! - **maxima against Kolmogorov**: for each residual path, one exact draw of the continuous
//!   `sup|B|` given its grid values under the bridge model with `σ̂_QV`
//!   ([`g2sd_monte_carlo::bridge::sample_sup_given_grid`]), normalised by `σ̂_QV√Δt`; pooled over
//!   pairs, a KS test against the Kolmogorov distribution at level 0.01.
//!
//! Subtracting the sample mean scales every residual's covariance by `1 − 1/S`; the estimates of
//! σ² are corrected by `S/(S − 1)`, and the ratio and the tests do not depend on it.

use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use g2sd_monte_carlo::bridge::{BridgeScale, sample_sup_given_grid};
use g2sd_monte_carlo::diagnostics::{parabolic_profile_score, pearson, quadratic_variation};
use g2sd_monte_carlo::kolmogorov;
use g2sd_monte_carlo::stats::ks::{ks_critical_value, ks_statistic};

/// Equivalence margin of the near-anchor correlation test.
pub const EQUIVALENCE_MARGIN: f64 = 0.1;
/// One-sided level of each of the two TOST tests.
pub const TOST_ALPHA: f64 = 0.05;
/// Level of the KS test of the maxima.
pub const KS_ALPHA: f64 = 0.01;

/// `S` samples of two consecutive segments of `N` states, one coordinate.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentPair {
    /// Samples of the segment ending at the shared anchor.
    pub left: Vec<Vec<f64>>,
    /// Samples of the segment starting at it, in the same batch order.
    pub right: Vec<Vec<f64>>,
    /// The sample set the pair was cut from. Pairs of one set (the x and y coordinates of the
    /// same samples) are not independent, so the pooled near-anchor test counts each set once.
    pub sample_set: usize,
}

/// The diagnostics of one pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairDiagnostics {
    /// Pearson `r` of the residuals one step before and one step after the shared anchor.
    pub anchor_correlation: f64,
    /// The same with the right segment's samples shuffled (permutation baseline).
    pub permuted_correlation: f64,
    /// Pearson `r` of the residuals at the middles of the two segments (the paper's pooled
    /// statistic is dominated by such pairs).
    pub mid_correlation: f64,
    /// The paper's parabolic-profile agreement (correlation) of the left segment.
    pub profile_correlation: f64,
    /// `R²` of the best scaled parabola.
    pub profile_r2: f64,
    /// `σ̂²` fitted to the variance profile.
    pub sigma2_profile: f64,
    /// `σ̂²` from the quadratic variation.
    pub sigma2_qv: f64,
    /// Parametric-bootstrap p-value of the profile statistic `G`.
    pub profile_p_value: f64,
}

/// Pooled results and verdicts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BridgeReport {
    /// Segment pairs.
    pub pairs: usize,
    /// Samples per segment.
    pub samples: usize,
    /// States per segment.
    pub segment_len: usize,
    /// Mean adjacent-segment correlation (the paper: −0.010).
    pub mean_correlation: f64,
    /// Mean `|r|` (the paper: 0.054).
    pub mean_abs_correlation: f64,
    /// Fraction with `|r| < 0.1` (the paper: 83.9 %).
    pub fraction_below_0_1: f64,
    /// Mean `|r|` of the permutation baseline.
    pub permuted_mean_abs_correlation: f64,
    /// Mean parabolic-profile agreement (the paper: 0.890).
    pub mean_profile_correlation: f64,
    /// Fraction of pairs with agreement above 0.8 (the paper: 92 %).
    pub fraction_profile_above_0_8: f64,
    /// Pooled Fisher `z` of the near-anchor correlations and its standard error.
    pub pooled_fisher_z: f64,
    /// Standard error of the pooled Fisher `z`.
    pub pooled_fisher_se: f64,
    /// TOST verdict: the near-anchor correlation is within ±0.1 of 0.
    pub anchor_correlation_equivalent_to_zero: bool,
    /// Median of `σ̂²_QV / σ̂²_prof` (1 for Brownian bridges).
    pub median_qv_to_profile_ratio: f64,
    /// Median fitted `σ̂²_prof` (normalised units per step).
    pub median_sigma2: f64,
    /// Fraction of pairs whose profile test rejects at 5 % (≈ 0.05 under the model).
    pub fraction_profile_rejected: f64,
    /// KS statistic of the normalised maxima against Kolmogorov.
    pub ks_statistic: f64,
    /// Its critical value at [`KS_ALPHA`].
    pub ks_critical: f64,
    /// Per-pair numbers.
    pub per_pair: Vec<PairDiagnostics>,
    /// Which assumptions the samples satisfy, in words.
    pub verdicts: Vec<String>,
}

fn residuals(paths: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let s = paths.len() as f64;
    let n = paths[0].len();
    let mean: Vec<f64> = (0..n)
        .map(|t| paths.iter().map(|p| p[t]).sum::<f64>() / s)
        .collect();
    paths
        .iter()
        .map(|p| p.iter().zip(&mean).map(|(x, m)| x - m).collect())
        .collect()
}

fn column(paths: &[Vec<f64>], t: usize) -> Vec<f64> {
    paths.iter().map(|p| p[t]).collect()
}

fn profile(paths: &[Vec<f64>]) -> Vec<f64> {
    let s = paths.len() as f64;
    (0..paths[0].len())
        .map(|t| paths.iter().map(|p| p[t] * p[t]).sum::<f64>() / (s - 1.0))
        .collect()
}

/// `p_t = t(Δt − t)/Δt` at the grid times.
fn parabola(n_states: usize) -> Vec<f64> {
    let dt = (n_states - 1) as f64;
    (0..n_states)
        .map(|t| {
            let t = t as f64;
            t * (dt - t) / dt
        })
        .collect()
}

fn fit_sigma2(v: &[f64], p: &[f64]) -> f64 {
    let num: f64 = v.iter().zip(p).map(|(a, b)| a * b).sum();
    let den: f64 = p.iter().map(|b| b * b).sum();
    num / den
}

fn g_statistic(v: &[f64], p: &[f64], sigma2: f64) -> f64 {
    v.iter()
        .zip(p)
        .skip(1)
        .take(p.len() - 2)
        .map(|(a, b)| (a / (sigma2 * b) - 1.0).powi(2))
        .sum()
}

/// The diagnostics of one pair; `bootstrap` sets of exact bridges for the profile null.
///
/// # Panics
/// When the pair has fewer than 4 samples or segments of fewer than 4 states.
pub fn pair_diagnostics<R: Rng + ?Sized>(
    pair: &SegmentPair,
    bootstrap: usize,
    rng: &mut R,
) -> PairDiagnostics {
    let s = pair.left.len();
    let n = pair.left[0].len();
    assert!(
        s >= 4 && n >= 4 && pair.right.len() == s,
        "too few samples or states"
    );
    let left = residuals(&pair.left);
    let right = residuals(&pair.right);
    let a = column(&left, n - 2);
    let b = column(&right, 1);
    let mut shuffled = b.clone();
    shuffled.shuffle(rng);
    let mid = (n - 1) / 2;
    let v = profile(&left);
    let p = parabola(n);
    let (profile_correlation, profile_r2) = parabolic_profile_score(&v);
    let correction = s as f64 / (s as f64 - 1.0);
    let sigma2_profile = fit_sigma2(&v, &p);
    let steps = (n - 1) as f64;
    let qv: f64 = left.iter().map(|r| quadratic_variation(r)).sum::<f64>() / s as f64;
    let sigma2_qv = qv / (steps * (1.0 - 1.0 / steps)) * correction;
    // Parametric bootstrap: S exact bridges of σ̂_prof, centred like the data.
    let g = g_statistic(&v, &p, sigma2_profile);
    let mut exceed = 0usize;
    if sigma2_profile > 0.0 {
        let scale = BridgeScale::new(sigma2_profile.sqrt(), steps).expect("positive");
        for _ in 0..bootstrap {
            let sims: Vec<Vec<f64>> = (0..s).map(|_| scale.grid_path(rng, n - 1)).collect();
            let sv = profile(&residuals(&sims));
            if g_statistic(&sv, &p, fit_sigma2(&sv, &p)) >= g {
                exceed += 1;
            }
        }
    }
    PairDiagnostics {
        anchor_correlation: pearson(&a, &b),
        permuted_correlation: pearson(&a, &shuffled),
        mid_correlation: pearson(&column(&left, mid), &column(&right, mid)),
        profile_correlation,
        profile_r2,
        // `profile` divides by S − 1, so the fit is already unbiased for the residuals' σ²;
        // a second S/(S − 1) would centre it about 1/S high.
        sigma2_profile,
        sigma2_qv,
        profile_p_value: (exceed as f64 + 1.0) / (bootstrap as f64 + 1.0),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs every diagnostic over `pairs` and pools them.
///
/// # Panics
/// For an empty list, or pairs as in [`pair_diagnostics`].
pub fn bridge_report<R: Rng + ?Sized>(
    pairs: &[SegmentPair],
    bootstrap: usize,
    rng: &mut R,
) -> BridgeReport {
    assert!(!pairs.is_empty(), "no segment pair");
    let s = pairs[0].left.len();
    let n = pairs[0].left[0].len();
    let per_pair: Vec<PairDiagnostics> = pairs
        .iter()
        .map(|p| pair_diagnostics(p, bootstrap, rng))
        .collect();
    let k = per_pair.len() as f64;
    let mean = |f: &dyn Fn(&PairDiagnostics) -> f64| per_pair.iter().map(f).sum::<f64>() / k;
    let frac =
        |f: &dyn Fn(&PairDiagnostics) -> bool| per_pair.iter().filter(|d| f(d)).count() as f64 / k;
    // The paper pools correlations over positions of both segments; report both the near-anchor
    // and the mid-segment statistic, the paper's summary numbers on the union.
    let all_r: Vec<f64> = per_pair
        .iter()
        .flat_map(|d| [d.anchor_correlation, d.mid_correlation])
        .collect();
    let mean_correlation = all_r.iter().sum::<f64>() / all_r.len() as f64;
    let mean_abs_correlation = all_r.iter().map(|r| r.abs()).sum::<f64>() / all_r.len() as f64;
    let fraction_below_0_1 =
        all_r.iter().filter(|r| r.abs() < 0.1).count() as f64 / all_r.len() as f64;
    let z: Vec<f64> = per_pair
        .iter()
        .map(|d| d.anchor_correlation.clamp(-0.999_999, 0.999_999).atanh())
        .collect();
    let pooled_fisher_z = z.iter().sum::<f64>() / k;
    // Each z has variance 1/(S − 3) under independence; pairs of one sample set may be
    // correlated, and the mean over k pairs in G sets has variance at most 1/(G(S − 3))
    // whatever that correlation (at least 1/(k(S − 3)) when they are independent), so the
    // conservative G is used.
    let mut sets: Vec<usize> = pairs.iter().map(|p| p.sample_set).collect();
    sets.sort_unstable();
    sets.dedup();
    let pooled_fisher_se = 1.0 / (sets.len() as f64 * (s as f64 - 3.0)).sqrt();
    let zq = 1.644_853_626_951_472_2; // Φ⁻¹(1 − TOST_ALPHA)
    let margin = EQUIVALENCE_MARGIN.atanh();
    let equivalent = (pooled_fisher_z + margin) / pooled_fisher_se > zq
        && (margin - pooled_fisher_z) / pooled_fisher_se > zq;
    let ratios: Vec<f64> = per_pair
        .iter()
        .map(|d| d.sigma2_qv / d.sigma2_profile)
        .collect();
    let median_qv_to_profile_ratio = median(ratios);
    let median_sigma2 = median(per_pair.iter().map(|d| d.sigma2_profile).collect());
    // Maxima: one exact continuous-sup draw per residual path given its grid, with the pair's
    // quadratic-variation σ̂ (the more precise estimate under the model). A residual x − x̄ of S
    // bridges is itself a bridge of scale σ√(1 − 1/S), between the grid points too, so that is
    // the scale of both the draw and the normalisation (σ alone shrinks the maxima by 1/(2S)
    // and rejected 3.5 % of exact bridges at a nominal 1 %).
    let residual_scale = (1.0 - 1.0 / s as f64).sqrt();
    let mut maxima = Vec::with_capacity(pairs.len() * s);
    for (pair, d) in pairs.iter().zip(&per_pair) {
        let sigma = (d.sigma2_qv.max(f64::MIN_POSITIVE)).sqrt() * residual_scale;
        for r in residuals(&pair.left) {
            let sup = sample_sup_given_grid(rng, &r, sigma, 1.0);
            maxima.push(sup / (sigma * ((n - 1) as f64).sqrt()));
        }
    }
    let m = maxima.len();
    let ks = ks_statistic(&mut maxima, kolmogorov::cdf);
    let ks_critical = ks_critical_value(m, KS_ALPHA).unwrap_or(f64::NAN);
    let fraction_profile_rejected = frac(&|d| d.profile_p_value < 0.05);
    let mut verdicts = Vec::new();
    verdicts.push(if equivalent {
        "independence across the shared anchor: satisfied (pooled near-anchor correlation \
         equivalent to 0 within ±0.1, TOST at 5 % per side)"
            .to_string()
    } else {
        format!(
            "independence across the shared anchor: NOT shown (pooled Fisher z {pooled_fisher_z:.3} \
             ± {pooled_fisher_se:.3}; equivalence needs |z| below {:.3})",
            margin - zq * pooled_fisher_se
        )
    });
    let qv_ok = (0.8..=1.25).contains(&median_qv_to_profile_ratio);
    verdicts.push(format!(
        "Brownian roughness (quadratic variation matches the spread): {} (median σ̂²_QV/σ̂²_prof \
         {median_qv_to_profile_ratio:.3}; 1 for a Brownian bridge, ≪ 1 for a smooth process)",
        if qv_ok { "satisfied" } else { "NOT satisfied" }
    ));
    verdicts.push(format!(
        "parabolic variance profile: {} ({:.0} % of pairs rejected at 5 % by the bootstrap test; \
         about 5 % expected under the model)",
        if fraction_profile_rejected <= 0.15 {
            "consistent"
        } else {
            "NOT consistent"
        },
        100.0 * fraction_profile_rejected
    ));
    verdicts.push(format!(
        "Kolmogorov maxima: {} (KS {ks:.4} against critical {ks_critical:.4} at 1 %)",
        if ks <= ks_critical {
            "consistent"
        } else {
            "NOT consistent"
        }
    ));
    BridgeReport {
        pairs: pairs.len(),
        samples: s,
        segment_len: n,
        mean_correlation,
        mean_abs_correlation,
        fraction_below_0_1,
        permuted_mean_abs_correlation: mean(&|d| d.permuted_correlation.abs()),
        mean_profile_correlation: mean(&|d| d.profile_correlation),
        fraction_profile_above_0_8: frac(&|d| d.profile_correlation > 0.8),
        pooled_fisher_z,
        pooled_fisher_se,
        anchor_correlation_equivalent_to_zero: equivalent,
        median_qv_to_profile_ratio,
        median_sigma2,
        fraction_profile_rejected,
        ks_statistic: ks,
        ks_critical,
        per_pair,
        verdicts,
    }
}

/// Chooses `pairs` pairs of consecutive graph edges `u → v → w` between prototypes clear of the
/// walls (uniformly among all such pairs, with replacement) and samples `samples` copies of both
/// segments of `segment_len` states in one batch, anchored at the decoded prototypes, as G2SD
/// samples a route. Returns the node triples and two [`SegmentPair`]s per triple (the two
/// normalised position coordinates).
///
/// # Errors
/// A graph without such a pair, a segment length the network cannot take, or sampler errors.
pub fn sample_segment_pairs<R: Rng + ?Sized>(
    graph: &crate::graph::LatentGraph,
    model: &crate::diffusion::DiffusionModel,
    pairs: usize,
    samples: usize,
    segment_len: usize,
    rng: &mut R,
) -> Result<(Vec<[u32; 3]>, Vec<SegmentPair>), crate::diffusion::DiffusionError> {
    use crate::diffusion::{Conditions, DiffusionError};
    let bad = |m: String| DiffusionError::Config(m);
    if pairs == 0 || samples < 4 || segment_len < 4 {
        return Err(bad(
            "need at least 1 pair, 4 samples and segments of 4 states".into(),
        ));
    }
    model.unet().check_horizon(segment_len)?;
    let layout = crate::env::Layout::named(crate::env::LayoutName::Large);
    let free = |n: u32| {
        let node = &graph.nodes[n as usize];
        node.count > 0 && layout.wall_distance([node.prototype[0], node.prototype[1]]) > 0.1
    };
    let mut triples = Vec::new();
    for e in &graph.edges {
        if e.from == e.to || !free(e.from) || !free(e.to) {
            continue;
        }
        for f in graph.edges.iter().filter(|f| f.from == e.to) {
            if f.to != e.from && f.to != e.to && free(f.to) {
                triples.push([e.from, e.to, f.to]);
            }
        }
    }
    if triples.is_empty() {
        return Err(bad(
            "the graph has no two consecutive edges between free prototypes".into(),
        ));
    }
    let chosen: Vec<[u32; 3]> = (0..pairs)
        .map(|_| triples[rng.random_range(0..triples.len())])
        .collect();
    let network = model.network()?;
    let sampler = model.sampler()?;
    let norm = model.normalizer;
    let (s, n) = (samples, segment_len);
    let mut out = Vec::with_capacity(2 * chosen.len());
    for (set, t) in chosen.iter().enumerate() {
        let anchor = |k: usize| {
            norm.normalize_obs(graph.nodes[t[k] as usize].prototype)
                .map(|v| v as f32)
        };
        let mut c = Conditions::new(2 * s, n, 6, 2)?;
        for i in 0..s {
            c.pin(i, 0, &anchor(0))?;
            c.pin(i, n - 1, &anchor(1))?;
            c.pin(s + i, 0, &anchor(1))?;
            c.pin(s + i, n - 1, &anchor(2))?;
        }
        let x = sampler.sample(&network, &c, rng, None)?;
        let v = x.to_vec3::<f32>()?;
        for j in [2usize, 3] {
            let path = |i: usize| -> Vec<f64> { v[i].iter().map(|r| f64::from(r[j])).collect() };
            out.push(SegmentPair {
                left: (0..s).map(path).collect(),
                right: (s..2 * s).map(path).collect(),
                sample_set: set,
            });
        }
    }
    Ok((chosen, out))
}
