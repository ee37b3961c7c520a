//! Value-guided sampling, Diffuser's `n_step_guided_p_sample` as SafeDiffuser's locomotion code
//! runs it (locomotion specification §2.3): before each reverse step `t`, the iterate is moved
//! `n_guide_steps` times along the gradient of a guide `J` (a value network), each move
//! `x ← inpaint(x + scale·s_t·∇_x J(x, t))`, where `s_t` is the posterior standard deviation
//! (SafeDiffuser) or variance (Diffuser's main branch and Hierarchical Diffuser) of step `t`,
//! `exp(½·log σ̃²_t)` with the variance clipped below at 10⁻²⁰. Below `t_stopgrad` the gradient
//! is zero, so it is not computed. The network then denoises the moved iterate.

use candle_core::Tensor;

use super::{Conditions, DiffusionError, Schedule};
use crate::nn::ValueNet;

/// A differentiable guide `J(x, t)`.
pub trait Guide {
    /// `∂(Σ_items J(x_i, t))/∂x`, of the shape of `x`.
    ///
    /// # Errors
    /// Errors of the guide's network.
    fn gradient(&self, x: &Tensor, t: usize) -> Result<Tensor, DiffusionError>;
}

impl Guide for ValueNet {
    fn gradient(&self, x: &Tensor, t: usize) -> Result<Tensor, DiffusionError> {
        let batch = x.dim(0)?;
        Ok(ValueNet::gradient(self, x, &vec![t; batch])?.1)
    }
}

/// How the guide gradient is scaled at step `t`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GradScale {
    /// By the posterior standard deviation (SafeDiffuser's `sampling/functions.py`).
    Std,
    /// By the posterior variance (Diffuser's main branch and Hierarchical Diffuser, under a flag
    /// still named `scale_grad_by_std`).
    Variance,
}

/// Guidance settings with their guide.
#[derive(Clone, Copy)]
pub struct Guidance<'a> {
    /// The guide.
    pub guide: &'a dyn Guide,
    /// Step size (SafeDiffuser: Walker2d 0.1, Hopper 0.001).
    pub scale: f64,
    /// Gradient moves per reverse step (2).
    pub n_guide_steps: usize,
    /// No guidance below this step (Walker2d 2, Hopper 4).
    pub t_stopgrad: usize,
    /// Standard deviation or variance scaling.
    pub grad_scale: GradScale,
}

impl Guidance<'_> {
    /// The factor `s_t` of step `t`.
    pub fn step_factor(&self, schedule: &Schedule, t: usize) -> f64 {
        let log_var = f64::from(schedule.posterior_log_variance_clipped()[t]);
        match self.grad_scale {
            GradScale::Std => (0.5 * log_var).exp(),
            GradScale::Variance => log_var.exp(),
        }
    }

    /// The iterate after the guide's moves at step `t` (unchanged below `t_stopgrad`).
    ///
    /// # Errors
    /// Errors of the guide, or a gradient of another shape than `x`.
    pub fn apply(
        &self,
        schedule: &Schedule,
        conditions: &Conditions,
        x: &Tensor,
        t: usize,
    ) -> Result<Tensor, DiffusionError> {
        if t < self.t_stopgrad {
            return Ok(x.clone());
        }
        let step = self.scale * self.step_factor(schedule, t);
        let mut x = x.clone();
        for _ in 0..self.n_guide_steps {
            let g = self.guide.gradient(&x, t)?;
            if g.dims() != x.dims() {
                return Err(DiffusionError::Shape(format!(
                    "the guide returned a {:?} gradient for a {:?} iterate",
                    g.dims(),
                    x.dims()
                )));
            }
            x = conditions.inpaint(&(&x + g.affine(step, 0.0)?)?)?;
        }
        Ok(x)
    }
}
