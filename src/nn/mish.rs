//! Mish, `x · tanh(softplus(x))`, fused into one elementwise op with a stable closed form.
//!
//! With `e = exp(x)` and `n = e·(e + 2)`, `tanh(softplus(x)) = n/(n + 2)` exactly, so neither the
//! softplus nor the tanh is evaluated: nothing overflows for `x ≤ 20`, and above 20 the factor is 1
//! to within `f32` rounding (`2/n < 1e-17`), so `mish(x) = x`. The derivative is
//! `t + x·(1 − t²)·σ(x)` with `t = n/(n + 2)`, `1 − t² = 4(n + 1)/(n + 2)²` and `σ(x) = e/(1 + e)`;
//! it is finite for every finite `x` (1 above 20, and → 0 as `x → −∞`). PyTorch's `Mish` computes
//! the same function; candle's composite version has a NaN gradient above about 88.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::NnError;
use super::cpu::{storage_slice, tensor_from, with_slice};

/// Above this input, `tanh(softplus(x))` rounds to 1 in `f32` and Mish is the identity.
const LINEAR_ABOVE: f32 = 20.0;

/// Elements per rayon task.
const CHUNK: usize = 4096;

/// Mish of one value, in the stable form described in the module docs.
pub fn mish_scalar(x: f32) -> f32 {
    if x > LINEAR_ABOVE {
        return x;
    }
    let e = x.exp();
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

/// Derivative of Mish at one value.
fn mish_derivative(x: f32) -> f32 {
    if x > LINEAR_ABOVE {
        return 1.0;
    }
    let e = x.exp();
    let n = e * (e + 2.0);
    let d = n + 2.0;
    let t = n / d;
    let sech2 = 4.0 * (n + 1.0) / (d * d);
    let sigmoid = e / (1.0 + e);
    t + x * sech2 * sigmoid
}

struct Mish;

impl CustomOp1 for Mish {
    fn name(&self) -> &'static str {
        "g2sd-mish"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = storage_slice(storage, layout)?;
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK))
            .for_each(|(out, inp)| {
                for (o, &v) in out.iter_mut().zip(inp) {
                    *o = mish_scalar(v);
                }
            });
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        with_slice(x, |xs| {
            with_slice(grad, |dy| {
                let mut dx = vec![0f32; xs.len()];
                dx.par_chunks_mut(CHUNK)
                    .zip(xs.par_chunks(CHUNK).zip(dy.par_chunks(CHUNK)))
                    .for_each(|(out, (inp, g))| {
                        for ((o, &v), &d) in out.iter_mut().zip(inp).zip(g) {
                            *o = d * mish_derivative(v);
                        }
                    });
                Ok(Some(tensor_from(dx, x, x.dims())?))
            })
        })
    }
}

/// Mish applied elementwise to an `f32` CPU tensor of any shape; differentiable.
///
/// # Errors
/// [`NnError::Candle`] for a non-`f32` or non-CPU tensor.
pub fn mish(x: &Tensor) -> std::result::Result<Tensor, NnError> {
    Ok(x.contiguous()?.apply_op1(Mish)?)
}
