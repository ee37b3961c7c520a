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
