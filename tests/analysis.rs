//! The rupture recorder against a synthetic guided sampler whose force/score ratio is known.

use candle_core::{Device, Tensor};
use g2sd::analysis::{EpisodeRupture, RuptureRecorder, summarize_rupture};
use g2sd::diffusion::{
    Conditions, Denoiser, DiffusionError, Sampler, Schedule, StepHook, StepView,
};
use g2sd::planners::{SafetyFilter, SafetyStats};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// `x̂₀ = 0`: the score at `x_t` is `−x_t/(1 − ᾱ_t)`.
struct Zero;

impl Denoiser for Zero {
    fn predict(&self, x: &Tensor, _t: &[usize]) -> Result<Tensor, DiffusionError> {
        Ok(x.zeros_like()?)
    }
}

/// Adds `k·β_t·ŝ` to every position: a safety force exactly `k` times the score.
struct Push {
    k: f64,
    stats: SafetyStats,
}

impl StepHook for Push {
    fn on_step(&mut self, view: &StepView<'_>) -> Result<Option<Tensor>, DiffusionError> {
        self.stats.steps += 1;
        let beta = f64::from(view.schedule.betas()[view.t]);
        let score = view.score()?.flatten_all()?.to_vec1::<f32>()?;
        let mut p = view.proposal.flatten_all()?.to_vec1::<f32>()?;
        for w in 0..p.len() / 6 {
            for j in 2..4 {
                let o = w * 6 + j;
                p[o] = (f64::from(p[o]) + self.k * beta * f64::from(score[o])) as f32;
            }
        }
        Ok(Some(Tensor::from_vec(
            p,
            view.proposal.dims3()?,
            &Device::Cpu,
        )?))
    }
}

impl SafetyFilter for Push {
    fn stats(&self) -> SafetyStats {
        self.stats
    }
    fn reset(&mut self) {
        self.stats = SafetyStats::default();
    }
}

fn measure(k: f64) -> EpisodeRupture {
    let mut push = Push {
        k,
        stats: SafetyStats::default(),
    };
    let mut rec = RuptureRecorder::new(&mut push, 2);
    let sampler = Sampler::new(Schedule::cosine(16).unwrap());
    let c = Conditions::new(2, 8, 6, 2).unwrap();
    sampler
        .sample(&Zero, &c, &mut ChaCha8Rng::seed_from_u64(3), Some(&mut rec))
        .unwrap();
    let ratios: Vec<f64> = rec.records.iter().map(|r| r.ratio()).collect();
    // Every waypoint of every step is active; each ratio is k up to f32 rounding of Δ.
    assert_eq!(ratios.len(), 16 * 16);
    for r in &ratios {
        assert!((r / k - 1.0).abs() < 0.02, "ratio {r} for k {k}");
    }
    EpisodeRupture::from_records(&rec.records)
}

#[test]
fn a_known_force_to_score_ratio_is_measured() {
    let strong = measure(80.0);
    assert_eq!(strong.dominated, strong.active);
    assert_eq!(strong.longest_dominated_run, 16);
    assert!((strong.median_ratio.unwrap() / 80.0 - 1.0).abs() < 0.02);
    // Must-fail control: a force weaker than the score is never reported as dominant.
    let weak = measure(0.5);
    assert_eq!((weak.dominated, weak.longest_dominated_run), (0, 0));
    let s = summarize_rupture(&[strong, weak], &[]);
    assert_eq!(s.fraction_dominated, 0.5);
    assert_eq!(s.episodes_active, 2);
}

mod bridges {
    use g2sd::analysis::{SegmentPair, bridge_report};
    use g2sd_monte_carlo::bridge::BridgeScale;
    use g2sd_monte_carlo::gp_bridge::{Kernel, PinnedProcess};
    use g2sd_monte_carlo::stats::ks::ks_critical_value;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const PAIRS: usize = 40;
    /// Pairs of the pass test: enough that each of its assertions fails on exact bridges with
    /// probability below 1e-6 (see the test).
    const PASS_PAIRS: usize = 100;
    const SAMPLES: usize = 50;
    const N: usize = 32;
    /// Level of the KS assertions (the report's own verdict uses 1 %).
    const KS_TEST_ALPHA: f64 = 1e-6;

    /// Independent exact bridges on both sides of the anchor (what Theorem 2 assumes), with a
    /// per-pair offset mean that the residuals remove.
    fn brownian(seed: u64, pairs: usize) -> Vec<SegmentPair> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let scale = BridgeScale::new(0.05, (N - 1) as f64).unwrap();
        (0..pairs)
            .map(|k| {
                let drift = |t: usize| 0.01 * k as f64 * t as f64;
                let mut draw = || -> Vec<Vec<f64>> {
                    (0..SAMPLES)
                        .map(|_| {
                            scale
                                .grid_path(&mut rng, N - 1)
                                .iter()
                                .enumerate()
                                .map(|(t, x)| x + drift(t))
                                .collect()
                        })
                        .collect()
                };
                SegmentPair {
                    left: draw(),
                    right: draw(),
                    sample_set: k,
                }
            })
            .collect()
    }

    /// One smooth squared-exponential process pinned at 0, the shared anchor and the end, cut
    /// into the two segments: the kind of sample a smooth denoiser produces.
    fn smooth(seed: u64) -> Vec<SegmentPair> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let times: Vec<f64> = (0..2 * N - 1).map(|i| i as f64 / (N - 1) as f64).collect();
        let gp = PinnedProcess::new(
            Kernel::SquaredExponential {
                length: 0.2,
                variance: 0.01,
            },
            &times,
            &[0.0, 1.0, 2.0],
        )
        .unwrap();
        (0..PAIRS)
            .map(|k| {
                let draws: Vec<Vec<f64>> = (0..SAMPLES).map(|_| gp.sample(&mut rng)).collect();
                SegmentPair {
                    left: draws.iter().map(|d| d[..N].to_vec()).collect(),
                    right: draws.iter().map(|d| d[N - 1..].to_vec()).collect(),
                    sample_set: k,
                }
            })
            .collect()
    }

    /// False-failure probability of the pass assertions on exact bridges, per change of seed,
    /// from the test's own sizes (100 pairs of 50 samples): TOST at 5 % per side on the pooled
    /// Fisher z (se 1/√(100·47) = 0.0146, margin atanh 0.1 = 0.1003) fails when |z| exceeds
    /// 0.1003 − 1.645·se, i.e. 5.23 se: 1.7e-7; the QV/profile ratio leaves [0.8, 1.25] with
    /// probability below 1e-6 (the median of 100 ratios of relative sd ≈ 0.1); the bootstrap
    /// rejects each pair with probability exactly 4/100 (p-value (k + 1)/100 < 0.05), and more
    /// than 16 of 100 has binomial probability 4.8e-7; the KS test at 1e-6 fails with
    /// probability 1e-6; the σ² median leaves ±20 % with probability below 1e-9. Total below
    /// 3e-6.
    #[test]
    fn exact_brownian_bridges_pass_every_diagnostic() {
        let r = bridge_report(
            &brownian(1, PASS_PAIRS),
            99,
            &mut ChaCha8Rng::seed_from_u64(2),
        );
        assert!(r.anchor_correlation_equivalent_to_zero, "{:?}", r.verdicts);
        assert!(
            (0.8..=1.25).contains(&r.median_qv_to_profile_ratio),
            "{:?}",
            r.verdicts
        );
        assert!(r.fraction_profile_rejected <= 0.16, "{:?}", r.verdicts);
        let critical = ks_critical_value(PASS_PAIRS * SAMPLES, KS_TEST_ALPHA).unwrap();
        assert!(
            r.ks_statistic <= critical,
            "{} {:?}",
            r.ks_statistic,
            r.verdicts
        );
        assert!(
            (r.median_sigma2 / 0.0025 - 1.0).abs() < 0.2,
            "σ² {}",
            r.median_sigma2
        );
        assert!(r.mean_abs_correlation < 0.2);
    }

    /// Must-fail control: a smooth pinned process looks fine to the paper's checks (a high
    /// profile correlation, small mid-segment correlations) but fails the anchor, roughness and
    /// maxima diagnostics.
    #[test]
    fn smooth_pinned_processes_fail_the_brownian_diagnostics() {
        let r = bridge_report(&smooth(3), 99, &mut ChaCha8Rng::seed_from_u64(4));
        assert!(
            r.mean_profile_correlation > 0.9,
            "the paper's check passes: {}",
            r.mean_profile_correlation
        );
        assert!(!r.anchor_correlation_equivalent_to_zero);
        assert!(
            r.pooled_fisher_z < -1.0,
            "near-anchor z {}",
            r.pooled_fisher_z
        );
        // Brownian bridges give 1; this process centres near 0.17 with a per-pair sd of about
        // 0.025, so the median of 40 pairs exceeds 0.3 with negligible probability.
        assert!(
            r.median_qv_to_profile_ratio < 0.3,
            "{}",
            r.median_qv_to_profile_ratio
        );
        let critical = ks_critical_value(PAIRS * SAMPLES, KS_TEST_ALPHA).unwrap();
        assert!(
            r.ks_statistic > critical,
            "{} vs {critical}",
            r.ks_statistic
        );
    }

    /// Two coordinates of the same samples are one sample set: duplicating every pair within its
    /// set leaves the pooled near-anchor standard error as it was, while declaring the copies
    /// independent would shrink it by √2 and overstate the evidence for independence.
    #[test]
    fn pairs_of_one_sample_set_count_once_in_the_pooled_test() {
        let pairs = brownian(5, 20);
        let doubled: Vec<SegmentPair> = pairs.iter().flat_map(|p| [p.clone(), p.clone()]).collect();
        let mut relabelled = doubled.clone();
        for (i, p) in relabelled.iter_mut().enumerate() {
            p.sample_set = i;
        }
        let se = |ps: &[SegmentPair]| {
            bridge_report(ps, 0, &mut ChaCha8Rng::seed_from_u64(6)).pooled_fisher_se
        };
        let one = se(&pairs);
        assert!((se(&doubled) - one).abs() < 1e-15);
        assert!((se(&relabelled) * 2f64.sqrt() - one).abs() < 1e-15);
    }

    /// Must-fail control of the maxima's normalisation: residuals of exact bridges normalised
    /// by σ instead of σ√(1 − 1/S) are too small. At S = 4 the shrinkage is 13 %, which the KS
    /// test over 100 × 4 maxima rejects; the report's normalisation is accepted on the same draws.
    #[test]
    fn residual_maxima_need_the_residual_scale() {
        use g2sd_monte_carlo::bridge::sample_sup_given_grid;
        use g2sd_monte_carlo::kolmogorov;
        use g2sd_monte_carlo::stats::ks::ks_statistic;
        let s = 4;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let sigma = 0.05;
        let scale = BridgeScale::new(sigma, (N - 1) as f64).unwrap();
        let (mut right, mut wrong) = (Vec::new(), Vec::new());
        for _ in 0..1000 {
            let paths: Vec<Vec<f64>> = (0..s).map(|_| scale.grid_path(&mut rng, N - 1)).collect();
            let mean: Vec<f64> = (0..N)
                .map(|t| paths.iter().map(|p| p[t]).sum::<f64>() / s as f64)
                .collect();
            for p in &paths {
                let r: Vec<f64> = p.iter().zip(&mean).map(|(x, m)| x - m).collect();
                let norm = ((N - 1) as f64).sqrt();
                let rs = sigma * (1.0 - 1.0 / s as f64).sqrt();
                right.push(sample_sup_given_grid(&mut rng, &r, rs, 1.0) / (rs * norm));
                wrong.push(sample_sup_given_grid(&mut rng, &r, sigma, 1.0) / (sigma * norm));
            }
        }
        let critical = ks_critical_value(right.len(), KS_TEST_ALPHA).unwrap();
        let ks_right = ks_statistic(&mut right, kolmogorov::cdf);
        let ks_wrong = ks_statistic(&mut wrong, kolmogorov::cdf);
        assert!(ks_right <= critical, "{ks_right} vs {critical}");
        assert!(ks_wrong > critical, "{ks_wrong} vs {critical}");
    }
}

mod segments {
    use g2sd::analysis::segment_row;
    use g2sd_monte_carlo::bridge::BridgeScale;
    use g2sd_monte_carlo::gp_bridge::{Kernel, PinnedProcess};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const M: usize = 4;
    const N: usize = 64;
    const PLANS: usize = 3000;

    /// Plans whose segments are exact Brownian bridges of σ per step on both coordinates, around
    /// chords between random anchors.
    fn brownian(sigma: f64, seed: u64) -> Vec<Vec<Vec<[f64; 2]>>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let scale = BridgeScale::new(sigma, (N - 1) as f64).unwrap();
        (0..PLANS)
            .map(|_| {
                (0..M)
                    .map(|k| {
                        let x = scale.grid_path(&mut rng, N - 1);
                        let y = scale.grid_path(&mut rng, N - 1);
                        (0..N)
                            .map(|t| [k as f64 + x[t] + 0.01 * t as f64, y[t] - 0.02 * t as f64])
                            .collect()
                    })
                    .collect()
            })
            .collect()
    }

    /// False-failure probability: the fitted σ from 3000·4·2 segments of 63 steps has relative
    /// sd below 0.2 %, so a 3 % tolerance fails with probability < 1e-12. The grid maximum only
    /// lowers the frequency (by about 10 % of the probability at 63 steps), so the model lies
    /// below the interval's lower end only if the frequency beats the model by more than ten
    /// standard errors (3000 plans: se ≈ 0.008), and the frequency falls below 0.75 × the model
    /// only if it lies some fifteen standard errors below its mean: both negligible.
    #[test]
    fn exact_bridges_match_the_model_and_the_bound_covers_them() {
        let sigma = 0.06;
        let row = segment_row(&brownian(sigma, 1), 0.5);
        for s in row.sigma {
            assert!((s / sigma - 1.0).abs() < 0.03, "fitted σ {s}");
        }
        assert!(row.model_probability > 0.05 && row.model_probability < 0.9);
        // The grid maximum only lowers the frequency, so the model must not lie below the
        // frequency's 95 % interval.
        assert!(row.interval.0 <= row.model_probability, "{row:?}");
        assert!(row.frequency >= 0.75 * row.model_probability, "{row:?}");
        assert!(row.bound >= row.model_probability);
    }

    /// Must-fail control: a smooth pinned process has little quadratic variation for its spread,
    /// so the Brownian model fitted to it underpredicts how often plans leave the tube.
    #[test]
    fn smooth_plans_break_the_model() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let times: Vec<f64> = (0..N).map(|i| i as f64 / (N - 1) as f64).collect();
        let gp = PinnedProcess::new(
            Kernel::SquaredExponential {
                length: 0.2,
                variance: 0.5,
            },
            &times,
            &[0.0, 1.0],
        )
        .unwrap();
        let plans: Vec<Vec<Vec<[f64; 2]>>> = (0..300)
            .map(|_| {
                (0..M)
                    .map(|_| {
                        let x = gp.sample(&mut rng);
                        let y = gp.sample(&mut rng);
                        (0..N).map(|t| [x[t], y[t]]).collect()
                    })
                    .collect()
            })
            .collect();
        let row = segment_row(&plans, 0.5);
        // The whole 95 % interval lies far above the model's prediction.
        assert!(row.interval.0 > row.model_probability + 0.2, "{row:?}");
    }
}

mod manifold {
    use g2sd::analysis::{WindowBank, kinematic_residuals, manifold_stats};
    use g2sd::dataset::{GeneratorConfig, generate};
    use g2sd::diffusion::{Split, TrajectoryNormalizer};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn data_sits_on_the_manifold_and_perturbed_plans_do_not() {
        let data = generate(
            &GeneratorConfig {
                steps: 40_000,
                ..GeneratorConfig::default()
            },
            |_| {},
        )
        .unwrap();
        let norm = TrajectoryNormalizer::fit(&data);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let bank = WindowBank::sample(&data, norm, Split::Train, 8, 500, &mut rng).unwrap();
        let state = |i: usize| {
            let o = &data.observations[4 * i..4 * i + 4];
            [o[0], o[1], o[2], o[3]].map(f64::from)
        };
        // A stretch of the data (the first rows are in the training split): residual ≈ 0 away
        // from contacts (f32 storage), and some window of it may be in the bank.
        let traj: Vec<[f64; 4]> = (100..164).map(state).collect();
        let r = kinematic_residuals(&traj);
        let small = r.iter().filter(|&&x| x < 1e-5).count();
        assert!(small as f64 >= 0.95 * r.len() as f64, "{r:?}");
        // Jitter of 0.05 on the positions: the residual sees it, and the distance grows.
        let mut jitter = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let noisy: Vec<[f64; 4]> = traj
            .iter()
            .map(|s| {
                use rand::Rng;
                [
                    s[0] + jitter.random_range(-0.05..0.05),
                    s[1] + jitter.random_range(-0.05..0.05),
                    s[2],
                    s[3],
                ]
            })
            .collect();
        let clean = manifold_stats(std::slice::from_ref(&traj), &bank);
        let dirty = manifold_stats(std::slice::from_ref(&noisy), &bank);
        // Uniform ±0.05 jitter on both ends of a step: about 0.04 per step on average.
        assert!(
            dirty.kinematic_residual_mean > clean.kinematic_residual_mean + 0.02,
            "{clean:?} {dirty:?}"
        );
        assert!(dirty.window_distance_mean > clean.window_distance_mean);
        assert_eq!(bank.plan_distances(&traj).len(), 8);
    }
}

/// The normal-direction proxy on a manifold whose normal is known: bank windows on a line
/// `{k·e}` in window space, a query window off it by `d` along a known unit normal `n₀` (in the
/// waypoint's position coordinates), and forces along `n₀`, against it and along the line.
#[test]
fn normal_proxy_recovers_a_known_normal_and_rejects_tangential_forces() {
    use g2sd::analysis::{NormalProxy, WindowBank};
    use g2sd::diffusion::TrajectoryNormalizer;
    let len = 4;
    let dim = 4 * len;
    // e: the line's direction, with no component on waypoint row 2's positions (entries 8, 9).
    let mut e = vec![0.0; dim];
    for (i, v) in e.iter_mut().enumerate() {
        if i != 8 && i != 9 {
            *v = ((i * 7 % 5) as f64 - 2.0) * 0.3 + 0.1;
        }
    }
    let norm_e = e.iter().map(|v| v * v).sum::<f64>().sqrt();
    e.iter_mut().for_each(|v| *v /= norm_e);
    let windows: Vec<Vec<f64>> = (-200..=200)
        .map(|k| e.iter().map(|v| v * k as f64 * 0.005).collect())
        .collect();
    let normalizer = TrajectoryNormalizer {
        obs_mins: [-1.0; 4],
        obs_maxs: [1.0; 4],
        act_mins: [-1.0; 2],
        act_maxs: [1.0; 2],
    };
    let bank = WindowBank::from_windows(len, windows, normalizer);
    // ᾱ_{t−1} = 1 at step 0, 0.25 at step 1 (scale 0.5).
    let proxy = NormalProxy::new(bank, &[1.0, 0.25]);
    let n0 = [0.6, 0.8];
    let d = 0.3;
    // The query window (horizon = len, waypoint row 2): 0.4·e at scale c, plus d·n₀.
    for (t, c) in [(0usize, 1.0f64), (1, 0.5)] {
        let mut obs: Vec<f64> = e.iter().map(|v| c * 0.4 * v).collect();
        obs[8] += d * n0[0];
        obs[9] += d * n0[1];
        let score: Vec<f64> = (0..dim).map(|i| if i == 8 { -2.0 } else { 0.0 }).collect();
        let out = proxy
            .components(&obs, &score, 2, t, [3.0 * n0[0], 3.0 * n0[1]])
            .unwrap();
        // The bank's spacing (0.005 along e, times c) bounds the distance error.
        assert!((out.distance - d).abs() < 1e-3, "{out:?}");
        assert!((out.force - 3.0).abs() < 1e-2, "{out:?}");
        // n̂·ŝ = −2·0.6.
        assert!((out.score + 1.2).abs() < 1e-2, "{out:?}");
        assert!(out.outward());
        // Controls: the force reversed is inward; a force orthogonal to n₀ has no normal part.
        let back = proxy
            .components(&obs, &score, 2, t, [-3.0 * n0[0], -3.0 * n0[1]])
            .unwrap();
        assert!(back.force < -2.9 && !back.outward());
        let tangential = [n0[1], -n0[0]];
        let along = proxy.components(&obs, &score, 2, t, tangential).unwrap();
        assert!(along.force.abs() < 1e-2, "{along:?}");
        assert!(
            !along.outward(),
            "a tangential force does not beat the inward score"
        );
    }
    // Too short a trajectory for the window: no estimate.
    assert!(
        proxy
            .components(&[0.0; 8], &[0.0; 8], 0, 0, [1.0, 0.0])
            .is_none()
    );
}

/// The iterate observer measures a known offset from the scaled bank, only at its steps.
#[test]
fn iterate_distances_measure_known_offsets_at_the_chosen_steps() {
    use g2sd::analysis::{IterateDistances, WindowBank};
    use g2sd::diffusion::TrajectoryNormalizer;
    use g2sd::planners::StepObserver;
    let len = 2;
    let normalizer = TrajectoryNormalizer {
        obs_mins: [-1.0; 4],
        obs_maxs: [1.0; 4],
        act_mins: [-1.0; 2],
        act_maxs: [1.0; 2],
    };
    let window: Vec<f64> = (0..8).map(|i| 0.1 * i as f64).collect();
    let bank = WindowBank::from_windows(len, vec![window.clone()], normalizer);
    // ᾱ_{t−1}: 1 at step 0, 0.25 at step 1, 0.5 at step 2.
    let mut obs = IterateDistances::new(&bank, &[1.0, 0.25, 0.5], &[0, 1], 2);
    // One item, horizon 4 (two windows), transition 6 (2 actions first): rows 0–1 are exactly
    // the bank window scaled by c; rows 2–3 are it plus 0.2 on every observation entry.
    let iterate = |c: f64| {
        let mut v = Vec::new();
        for h in 0..4 {
            v.extend([9.0f32, -9.0]);
            for k in 0..4 {
                let base = c * window[4 * (h % 2) + k];
                v.push((base + if h >= 2 { 0.2 } else { 0.0 }) as f32);
            }
        }
        Tensor::from_vec(v, (1, 4, 6), &Device::Cpu).unwrap()
    };
    obs.observe(1, &iterate(0.5)).unwrap();
    obs.observe(2, &iterate(0.5)).unwrap();
    let d = &obs.distances;
    assert_eq!(
        d.keys().copied().collect::<Vec<_>>(),
        vec![1],
        "step 2 is not recorded"
    );
    // RMS per state: 0 for the first window, √(4 · 0.2²) = 0.4 for the second.
    let v = &d[&1];
    assert!(v[0].abs() < 1e-6 && (v[1] - 0.4).abs() < 1e-6, "{v:?}");
    // Control: measured at the wrong scale (step 0, c = 1), the exact window is off the bank.
    obs.observe(0, &iterate(0.5)).unwrap();
    assert!(obs.distances[&0][0] > 0.1);
}

/// The whole studies of `g2sd analyze`: settings are checked before any model is read.
mod studies {
    use std::path::Path;

    use g2sd::analysis::studies::iterate_steps;
    use g2sd::analysis::{RuptureConfig, StudyError, rupture_study};
    use g2sd::env::Scene;

    #[test]
    fn rupture_settings_are_refused_by_name_before_the_model_is_read() {
        let missing = Path::new("no/such/model.safetensors");
        let paper = Scene::load("paper").expect("shipped scene");
        // Control: valid settings get as far as reading the (missing) model.
        let err = rupture_study(missing, &paper, &RuptureConfig::paper(1, 0), None).unwrap_err();
        assert!(matches!(err, StudyError::Diffusion(_)), "{err}");
        let free = Scene::load("free").expect("shipped scene");
        let err = rupture_study(missing, &free, &RuptureConfig::paper(1, 0), None).unwrap_err();
        assert!(
            matches!(&err, StudyError::Input(m) if m.contains("no unsafe set")),
            "{err}"
        );
        let mut config = RuptureConfig::paper(1, 0);
        config.methods.push("diffuser".into());
        let err = rupture_study(missing, &paper, &config, None).unwrap_err();
        assert!(
            matches!(&err, StudyError::Input(m) if m.contains("\"diffuser\" is not a guided method")),
            "{err}"
        );
        let err = rupture_study(missing, &paper, &RuptureConfig::paper(0, 0), None).unwrap_err();
        assert!(
            matches!(&err, StudyError::Input(m) if m.contains("--episodes")),
            "{err}"
        );
    }

    #[test]
    fn iterates_are_measured_at_the_last_step_then_halving_to_zero() {
        assert_eq!(iterate_steps(256), [255, 127, 63, 31, 15, 7, 3, 1, 0]);
        assert_eq!(iterate_steps(20), [19, 9, 4, 1, 0]);
        assert_eq!(iterate_steps(1), [0]);
    }
}
