//! The cosine noise schedule of Nichol & Dhariwal (2021) with Diffuser's derived quantities.
//!
//! `ᾱ(i) = f(i/T)/f(0)` with `f(u) = cos²(((u + s)/(1 + s))·π/2)`, `s = 0.008`, for `i = 0 … T`;
//! `β_t = clip(1 − ᾱ(t+1)/ᾱ(t), 0, 0.999)` for `t = 0 … T−1`, computed in `f64` (the grid `i/T` is
//! formed as NumPy's `linspace(0, T+1, T+1)/(T+1)` is) and rounded to `f32`. Everything else is
//! derived in `f32` as the original does with torch: `α_t = 1 − β_t`, `ᾱ_t = ∏_{s≤t} α_s` (a
//! sequential product), `ᾱ_{−1} = 1`, and the posterior `q(x_{t−1} | x_t, x₀) = N(c1_t·x₀ + c2_t·x_t,
//! σ̃²_t)` with `c1_t = β_t·√ᾱ_{t−1}/(1 − ᾱ_t)`, `c2_t = (1 − ᾱ_{t−1})·√α_t/(1 − ᾱ_t)` and
//! `σ̃²_t = β_t·(1 − ᾱ_{t−1})/(1 − ᾱ_t)`, whose logarithm is clamped at `log(1e−20)`.

use super::DiffusionError;

/// The cosine offset `s`.
pub const COSINE_S: f64 = 0.008;

/// Largest β after clipping.
pub const MAX_BETA: f64 = 0.999;

/// Unclipped `ᾱ(i) = f(i/T)/f(0)` for `i = 0 … T`, in `f64`.
pub fn cosine_alpha_bar_f64(n_steps: usize) -> Vec<f64> {
    let steps = (n_steps + 1) as f64;
    let spacing = steps / n_steps as f64;
    let f = |i: usize| {
        let x = if i == n_steps {
            steps
        } else {
            i as f64 * spacing
        };
        (((x / steps) + COSINE_S) / (1.0 + COSINE_S) * std::f64::consts::PI * 0.5)
            .cos()
            .powi(2)
    };
    let f0 = f(0);
    (0..=n_steps).map(|i| f(i) / f0).collect()
}

/// Clipped cosine betas `β_t`, `t = 0 … T−1`, in `f64`.
pub fn cosine_betas_f64(n_steps: usize) -> Vec<f64> {
    cosine_alpha_bar_f64(n_steps)
        .windows(2)
        .map(|w| (1.0 - w[1] / w[0]).clamp(0.0, MAX_BETA))
        .collect()
}

/// A diffusion schedule with every per-step coefficient the loss and the sampler use.
#[derive(Clone, Debug)]
pub struct Schedule {
    betas: Vec<f32>,
    alphas: Vec<f32>,
    alphas_cumprod: Vec<f32>,
    alphas_cumprod_prev: Vec<f32>,
    sqrt_alphas_cumprod: Vec<f32>,
    sqrt_one_minus_alphas_cumprod: Vec<f32>,
    sqrt_recip_alphas_cumprod: Vec<f32>,
    sqrt_recipm1_alphas_cumprod: Vec<f32>,
    posterior_variance: Vec<f32>,
    posterior_log_variance_clipped: Vec<f32>,
    posterior_mean_coef1: Vec<f32>,
    posterior_mean_coef2: Vec<f32>,
}

impl Schedule {
    /// The cosine schedule with `n_steps` steps (Diffuser's Maze2D: 256).
    ///
    /// # Errors
    /// [`DiffusionError::NoSteps`] for `n_steps = 0`.
    pub fn cosine(n_steps: usize) -> Result<Self, DiffusionError> {
        if n_steps == 0 {
            return Err(DiffusionError::NoSteps(n_steps));
        }
        let betas: Vec<f32> = cosine_betas_f64(n_steps)
            .into_iter()
            .map(|b| b as f32)
            .collect();
        Ok(Self::from_betas(betas))
    }

    /// Derives every coefficient from the betas, in `f32`.
    fn from_betas(betas: Vec<f32>) -> Self {
        let alphas: Vec<f32> = betas.iter().map(|b| 1.0 - b).collect();
        let alphas_cumprod: Vec<f32> = alphas
            .iter()
            .scan(1f32, |acc, a| {
                *acc *= a;
                Some(*acc)
            })
            .collect();
        let alphas_cumprod_prev: Vec<f32> = std::iter::once(1.0)
            .chain(alphas_cumprod[..alphas_cumprod.len() - 1].iter().copied())
            .collect();
        let map = |f: &dyn Fn(usize) -> f32| (0..betas.len()).map(f).collect::<Vec<f32>>();
        let ab = &alphas_cumprod;
        let abp = &alphas_cumprod_prev;
        let posterior_variance = map(&|t| betas[t] * (1.0 - abp[t]) / (1.0 - ab[t]));
        Self {
            sqrt_alphas_cumprod: map(&|t| ab[t].sqrt()),
            sqrt_one_minus_alphas_cumprod: map(&|t| (1.0 - ab[t]).sqrt()),
            sqrt_recip_alphas_cumprod: map(&|t| (1.0 / ab[t]).sqrt()),
            sqrt_recipm1_alphas_cumprod: map(&|t| (1.0 / ab[t] - 1.0).sqrt()),
            posterior_log_variance_clipped: map(&|t| posterior_variance[t].max(1e-20).ln()),
            posterior_mean_coef1: map(&|t| betas[t] * abp[t].sqrt() / (1.0 - ab[t])),
            posterior_mean_coef2: map(&|t| (1.0 - abp[t]) * alphas[t].sqrt() / (1.0 - ab[t])),
            posterior_variance,
            alphas_cumprod_prev,
            alphas_cumprod,
            alphas,
            betas,
        }
    }

    /// Number of diffusion steps `T`.
    pub fn n_steps(&self) -> usize {
        self.betas.len()
    }

    /// `β_t`.
    pub fn betas(&self) -> &[f32] {
        &self.betas
    }

    /// `α_t = 1 − β_t`.
    pub fn alphas(&self) -> &[f32] {
        &self.alphas
    }

    /// `ᾱ_t = ∏_{s ≤ t} α_s`.
    pub fn alphas_cumprod(&self) -> &[f32] {
        &self.alphas_cumprod
    }

    /// `ᾱ_{t−1}`, with `ᾱ_{−1} = 1`.
    pub fn alphas_cumprod_prev(&self) -> &[f32] {
        &self.alphas_cumprod_prev
    }

    /// `√ᾱ_t`, the signal scale of `q(x_t | x₀)`.
    pub fn sqrt_alphas_cumprod(&self) -> &[f32] {
        &self.sqrt_alphas_cumprod
    }

    /// `√(1 − ᾱ_t)`, the noise scale of `q(x_t | x₀)`.
    pub fn sqrt_one_minus_alphas_cumprod(&self) -> &[f32] {
        &self.sqrt_one_minus_alphas_cumprod
    }

    /// `√(1/ᾱ_t)`, used to recover `x̂₀` from a noise prediction.
    pub fn sqrt_recip_alphas_cumprod(&self) -> &[f32] {
        &self.sqrt_recip_alphas_cumprod
    }

    /// `√(1/ᾱ_t − 1)`, used to recover `x̂₀` from a noise prediction.
    pub fn sqrt_recipm1_alphas_cumprod(&self) -> &[f32] {
        &self.sqrt_recipm1_alphas_cumprod
    }

    /// Posterior variance `σ̃²_t`.
    pub fn posterior_variance(&self) -> &[f32] {
        &self.posterior_variance
    }

    /// `log max(σ̃²_t, 1e−20)`.
    pub fn posterior_log_variance_clipped(&self) -> &[f32] {
        &self.posterior_log_variance_clipped
    }

    /// Posterior mean coefficient `c1_t` of `x₀`.
    pub fn posterior_mean_coef1(&self) -> &[f32] {
        &self.posterior_mean_coef1
    }

    /// Posterior mean coefficient `c2_t` of `x_t`.
    pub fn posterior_mean_coef2(&self) -> &[f32] {
        &self.posterior_mean_coef2
    }

    /// Standard deviation of the noise added by the reverse step at `t`: `exp(½·log σ̃²_t)`, and 0
    /// at `t = 0`.
    pub fn reverse_noise_scale(&self, t: usize) -> f32 {
        if t == 0 {
            0.0
        } else {
            (0.5 * self.posterior_log_variance_clipped[t]).exp()
        }
    }
}
