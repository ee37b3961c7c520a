//! Check 5 of the theory spec: the exact sampler of K = sup|B°| (inversion), with its must-fail
//! controls (raw grid maxima; a sampler with σ off by 5 %).

use g2sd_monte_carlo::bridge::{BridgeScale, grid_max_abs};
use g2sd_monte_carlo::kolmogorov::{self, cdf, inverse_cdf, inverse_sf, sf};
use g2sd_monte_carlo::parallel;
use g2sd_monte_carlo::sampler::KolmogorovSampler;
use g2sd_monte_carlo::stats::{McAssertion, ks_critical_value, ks_statistic};

const ALPHA: f64 = 1e-6;

fn draws(seed: u64, n: u64, scale: f64) -> Vec<f64> {
    let sampler = KolmogorovSampler::global();
    let blocks: Vec<Vec<f64>> = (0..n.div_ceil(parallel::BLOCK))
        .map(|j| {
            let mut rng = parallel::block_rng(seed, j);
            let m = parallel::BLOCK.min(n - j * parallel::BLOCK);
            (0..m).map(|_| scale * sampler.sample(&mut rng)).collect()
        })
        .collect();
    blocks.concat()
}

/// The table-plus-Newton quantile equals the full bracketed inversion to rounding level.
#[test]
fn sampler_quantile_equals_full_inversion() {
    let s = KolmogorovSampler::global();
    for i in 1..100_000 {
        let u = f64::from(i) / 100_000.0;
        let full = if u <= 0.5 {
            inverse_cdf(u).unwrap()
        } else {
            inverse_sf(1.0 - u).unwrap()
        };
        // 1e-13: the Newton steps from the table start leave ~1e-16 (worst seen 7.5e-16), plus the value's own
        // conditioning F/(b f) ≲ 30 near the ends of the table.
        assert!(((s.quantile(u) - full) / full).abs() <= 1e-13, "u = {u}");
    }
    assert_eq!(s.quantile(0.0), 0.0);
    // Outside the table the full inversion is used.
    let u = 1.0 - 2f64.powi(-40);
    assert!((sf(s.quantile(u)) / 2f64.powi(-40) - 1.0).abs() < 1e-9);
}

/// Check 5: KS of 10⁶ draws against F, and P̂(K > b) against Q(b) by Clopper–Pearson.
#[test]
fn check05_exact_sampler_law() {
    let n = 1_000_000;
    let seed = 20_240_601;
    let mut x = draws(seed, n, 1.0);
    for b in [0.6, 1.0, 1.5] {
        let hits = x.iter().filter(|&&k| k > b).count() as u64;
        let counts = parallel::Counts { hits, trials: n };
        McAssertion::proportion("P(K>b)", seed, counts, sf(b), ALPHA)
            .unwrap()
            .assert_pass();
    }
    let d = ks_statistic(&mut x, cdf);
    let crit = ks_critical_value(n as usize, ALPHA).unwrap();
    // Spec: D < Q⁻¹(1e-6)/√N = 2.69/√N.
    assert!((crit * (n as f64).sqrt() - 2.693_386_134_452_709_7).abs() < 1e-12);
    assert!(d < crit, "KS D = {d} ≥ {crit}");
}

/// Must-fail control: a sampler with σ off by 5 % is rejected by both the KS test and CP.
#[test]
fn check05_control_sigma_off_by_five_percent_is_rejected() {
    let n = 1_000_000;
    let seed = 7;
    let mut x = draws(seed, n, 1.05);
    let hits = x.iter().filter(|&&k| k > 1.0).count() as u64;
    McAssertion::proportion(
        "P(1.05K>1) vs Q(1)",
        seed,
        parallel::Counts { hits, trials: n },
        sf(1.0),
        ALPHA,
    )
    .unwrap()
    .assert_fail();
    let d = ks_statistic(&mut x, cdf);
    assert!(
        d > ks_critical_value(n as usize, ALPHA).unwrap(),
        "KS missed a 5% scale error"
    );
}

/// Must-fail control: raw n = 16 grid maxima, used as an estimate of Q(1), are rejected
/// (they estimate about Q(1 + 0.5826/4) = 0.145, not 0.270).
#[test]
fn check05_control_raw_grid_maxima_are_rejected() {
    let bridge = BridgeScale::new(1.0, 1.0).unwrap();
    let seed = 11;
    let counts = parallel::count_events(seed, 100_000, |rng| {
        grid_max_abs(&bridge.grid_path(rng, 16)) > 1.0
    });
    McAssertion::proportion(
        "raw grid n=16 vs Q(1)",
        seed,
        counts,
        kolmogorov::sf(1.0),
        ALPHA,
    )
    .unwrap()
    .assert_fail();
}

/// Heavy variant of check 5: 3·10⁷ draws (240 MB to sort), KS and CP at four thresholds.
#[test]
#[ignore = "heavy: run with --release -- --ignored"]
fn check05_heavy_exact_sampler_law() {
    let n = 30_000_000;
    let seed = 99;
    let mut x = draws(seed, n, 1.0);
    for b in [0.6, 1.0, 1.5, 2.5] {
        let hits = x.iter().filter(|&&k| k > b).count() as u64;
        McAssertion::proportion(
            "P(K>b) heavy",
            seed,
            parallel::Counts { hits, trials: n },
            sf(b),
            ALPHA,
        )
        .unwrap()
        .assert_pass();
    }
    let d = ks_statistic(&mut x, cdf);
    assert!(d < ks_critical_value(n as usize, ALPHA).unwrap());
}
