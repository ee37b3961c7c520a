//! Adam (Kingma & Ba, 2015) in the exact form of PyTorch's single-tensor implementation with its
//! defaults (β₁ = 0.9, β₂ = 0.999, ε = 1e−8, no weight decay, no AMSGrad):
//! `m ← m + (1 − β₁)(g − m)`, `v ← β₂·v + (1 − β₂)·g²`,
//! `p ← p − (lr/(1 − β₁ᵗ)) · m / (√v/√(1 − β₂ᵗ) + ε)`.
//! The bias corrections are computed in `f64`, the moment updates elementwise in `f32`, serially,
//! so the update is deterministic.

use candle_core::{Tensor, Var};

use super::NnError;

/// Adam state for a fixed list of parameters.
#[derive(Clone, Debug)]
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// Denominator offset ε.
    pub eps: f64,
    step: u64,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl Adam {
    /// Adam with PyTorch's defaults and learning rate `lr`, for parameters of the given sizes.
    pub fn new(lr: f64, sizes: &[usize]) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// Number of updates taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The first and second moments, flat, in parameter order (for checkpoints).
    pub fn moments(&self) -> (&[Vec<f32>], &[Vec<f32>]) {
        (&self.m, &self.v)
    }

    /// Adam resumed from a checkpoint: learning rate, updates taken and both moments (PyTorch's
    /// defaults for β₁, β₂, ε).
    ///
    /// # Errors
    /// [`NnError::Shape`] when the two moment lists do not have the same sizes.
    pub fn from_state(
        lr: f64,
        step: u64,
        m: Vec<Vec<f32>>,
        v: Vec<Vec<f32>>,
    ) -> Result<Self, NnError> {
        let same = m.len() == v.len() && m.iter().zip(&v).all(|(a, b)| a.len() == b.len());
        if !same {
            return Err(NnError::Shape {
                op: "Adam",
                problem: "first and second moments have different sizes".into(),
            });
        }
        let sizes: Vec<usize> = m.iter().map(Vec::len).collect();
        Ok(Self {
            step,
            m,
            v,
            ..Self::new(lr, &sizes)
        })
    }

    /// Updates `params` in place (flat `f32` values) with the gradients `grads`.
    ///
    /// # Errors
    /// [`NnError::Shape`] when the lists or their sizes do not match the optimiser's.
    pub fn update(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>]) -> Result<(), NnError> {
        let sizes_match = params.len() == self.m.len()
            && grads.len() == self.m.len()
            && params
                .iter()
                .zip(grads)
                .zip(&self.m)
                .all(|((p, g), m)| p.len() == m.len() && g.len() == m.len());
        if !sizes_match {
            return Err(NnError::Shape {
                op: "Adam",
                problem: "parameters and gradients do not match the optimiser's parameter list"
                    .into(),
            });
        }
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        let step_size = (self.lr / bc1) as f32;
        let (b1c, b2, b2c) = (
            (1.0 - self.beta1) as f32,
            self.beta2 as f32,
            (1.0 - self.beta2) as f32,
        );
        let (bc2_sqrt, eps) = (bc2_sqrt as f32, self.eps as f32);
        for (((p, g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            for i in 0..p.len() {
                m[i] += b1c * (g[i] - m[i]);
                v[i] = v[i] * b2 + b2c * g[i] * g[i];
                let denom = v[i].sqrt() / bc2_sqrt + eps;
                p[i] -= step_size * m[i] / denom;
            }
        }
        Ok(())
    }

    /// Reads the variables, applies [`Adam::update`], and writes them back.
    ///
    /// # Errors
    /// As [`Adam::update`], or a candle failure reading or writing a variable.
    pub fn step_vars(&mut self, vars: &[Var], grads: &[Vec<f32>]) -> Result<(), NnError> {
        let mut values = vars
            .iter()
            .map(|v| Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?))
            .collect::<Result<Vec<_>, NnError>>()?;
        self.update(&mut values, grads)?;
        for (var, data) in vars.iter().zip(values) {
            var.set(&Tensor::from_vec(data, var.dims(), var.device())?)?;
        }
        Ok(())
    }
}
