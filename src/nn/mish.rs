//! Mish, `x · tanh(softplus(x))`, fused into one elementwise op with a stable closed form.
//!
//! With `e = exp(x)` and `n = e·(e + 2)`, `tanh(softplus(x)) = n/(n + 2)` exactly, so neither the
//! softplus nor the tanh is evaluated: nothing overflows for `x ≤ 20`, and above 20 the factor is 1
//! to within `f32` rounding (`2/n < 1e-17`), so `mish(x) = x`; below −87 both Mish and its
//! derivative are under 1.5e−36 and returned as 0. The derivative is
//! `t + x·(1 − t²)·σ(x)` with `t = n/(n + 2)`, `1 − t² = 4(n + 1)/(n + 2)²` and `σ(x) = e/(1 + e)`;
//! it is finite for every finite `x` (1 above 20, and → 0 as `x → −∞`). PyTorch's `Mish` computes
//! the same function; candle's composite version has a NaN gradient above about 88.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::NnError;
use super::cpu::{min_len, storage_slice, tensor_from, widest, with_slice};

/// Above this input, `tanh(softplus(x))` rounds to 1 in `f32` and Mish is the identity.
const LINEAR_ABOVE: f32 = 20.0;

/// Below this input, `|mish(x)| < 87·e⁻⁸⁷ < 1.5e−36` and `|mish'(x)|` is smaller still; both are
/// returned as 0. Above it `eˣ` is a normal `f32`.
const ZERO_BELOW: f32 = -87.0;

/// Elements per rayon task.
const CHUNK: usize = 4096;

/// `exp(x)` for `x ∈ [−87, 20]`: Cody–Waite reduction `x = n·ln 2 + r`, `|r| ≤ ln 2/2`, a degree-6
/// polynomial for `eʳ` (the Cephes `expf` coefficients), and `2ⁿ` built from its bits. The rounding
/// of `n` uses the `1.5·2²³` trick, so the whole function is branch-free plain arithmetic that
/// compiles to SIMD on any x86-64 and gives the same bits everywhere; its error is within 2 ulp
/// (checked against `f64::exp` in the tests below).
#[inline(always)]
fn exp_reduced(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(ZERO_BELOW, LINEAR_ABOVE);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let er = p * r * r + r + 1.0;
    let exponent = (shifted.to_bits() as i32 - ROUND.to_bits() as i32 + 127) as u32;
    er * f32::from_bits(exponent << 23)
}

/// Mish of one value, in the stable form described in the module docs.
#[inline(always)]
pub fn mish_scalar(x: f32) -> f32 {
    let e = exp_reduced(x);
    let n = e * (e + 2.0);
    let y = x * n / (n + 2.0);
    let y = if x > LINEAR_ABOVE { x } else { y };
    if x < ZERO_BELOW { 0.0 } else { y }
}

/// Derivative of Mish at one value.
#[inline(always)]
fn mish_derivative(x: f32) -> f32 {
    let e = exp_reduced(x);
    let n = e * (e + 2.0);
    let d = n + 2.0;
    let t = n / d;
    let sech2 = 4.0 * (n + 1.0) / (d * d);
    let sigmoid = e / (1.0 + e);
    let g = t + x * sech2 * sigmoid;
    let g = if x > LINEAR_ABOVE { 1.0 } else { g };
    if x < ZERO_BELOW { 0.0 } else { g }
}

/// `out[i] = mish(inp[i])`.
#[inline(always)]
fn mish_chunk(out: &mut [f32], inp: &[f32]) {
    for (o, &v) in out.iter_mut().zip(inp) {
        *o = mish_scalar(v);
    }
}

/// `out[i] = g[i]·mish′(inp[i])`.
#[inline(always)]
fn derivative_chunk(out: &mut [f32], inp: &[f32], g: &[f32]) {
    for ((o, &v), &d) in out.iter_mut().zip(inp).zip(g) {
        *o = d * mish_derivative(v);
    }
}

widest!(mish_wide, mish_chunk, (out: &mut [f32], inp: &[f32]));
widest!(derivative_wide, derivative_chunk, (out: &mut [f32], inp: &[f32], g: &[f32]));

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
            .with_min_len(min_len(x.len().div_ceil(CHUNK), x.len()))
            .for_each(|(out, inp)| mish_wide(out, inp));
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        with_slice(x, |xs| {
            with_slice(grad, |dy| {
                let mut dx = vec![0f32; xs.len()];
                dx.par_chunks_mut(CHUNK)
                    .zip(xs.par_chunks(CHUNK).zip(dy.par_chunks(CHUNK)))
                    .with_min_len(min_len(xs.len().div_ceil(CHUNK), xs.len()))
                    .for_each(|(out, (inp, g))| derivative_wide(out, inp, g));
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

/// `dy · mish′(x)` elementwise: [`mish`]'s backward pass without an autograd graph (the same
/// bits).
///
/// # Errors
/// [`NnError::Shape`] when the shapes differ; [`NnError::Candle`] for a non-`f32` or non-CPU
/// tensor.
pub(crate) fn mish_input_grad(x: &Tensor, dy: &Tensor) -> std::result::Result<Tensor, NnError> {
    if x.dims() != dy.dims() {
        return Err(NnError::Shape {
            op: "mish",
            problem: format!("gradient {:?} for an input {:?}", dy.dims(), x.dims()),
        });
    }
    let (x, dy) = (x.contiguous()?, dy.contiguous()?);
    Mish.bwd(&x, &x, &dy)?.ok_or_else(|| NnError::Shape {
        op: "mish",
        problem: "no gradient".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::{derivative_chunk, derivative_wide, exp_reduced, mish_chunk, mish_wide};

    /// Every 9973rd `f32` bit pattern of the finite values (both signs, about 430 000 values,
    /// through the zero, linear and exponential regimes), plus the boundaries and infinities.
    fn sweep() -> Vec<f32> {
        let mut v: Vec<f32> = (0..=u32::MAX)
            .step_by(9973)
            .map(f32::from_bits)
            .filter(|x| !x.is_nan())
            .collect();
        v.extend([
            0.0,
            -0.0,
            20.0,
            -87.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN,
        ]);
        v
    }

    #[test]
    fn wide_loops_give_the_bits_of_the_baseline_loops() {
        let x = sweep();
        let g: Vec<f32> = x
            .iter()
            .map(|v| (v.to_bits() % 1000) as f32 / 250.0 - 2.0)
            .collect();
        let (mut wide, mut base) = (vec![0f32; x.len()], vec![0f32; x.len()]);
        mish_wide(&mut wide, &x);
        mish_chunk(&mut base, &x);
        let bits = |v: &[f32]| v.iter().map(|y| y.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&wide), bits(&base), "Mish forward");
        derivative_wide(&mut wide, &x, &g);
        derivative_chunk(&mut base, &x, &g);
        assert_eq!(bits(&wide), bits(&base), "Mish derivative");
    }

    #[test]
    fn exp_is_within_two_ulp_on_its_range() {
        // Every 97th f32 between −87 and 20 (about 2e7 values), against f64 exp rounded to f32.
        let (lo, hi) = ((-87f32).to_bits(), 20f32.to_bits());
        let negatives = ((-0f32).to_bits()..=lo).step_by(97).map(f32::from_bits);
        let positives = (0..=hi).step_by(97).map(f32::from_bits);
        let mut worst = 0i64;
        for x in negatives.chain(positives) {
            let exact = (f64::from(x)).exp() as f32;
            let got = exp_reduced(x);
            let ulps = (i64::from(got.to_bits()) - i64::from(exact.to_bits())).abs();
            worst = worst.max(ulps);
        }
        assert!(worst <= 2, "worst error {worst} ulp");
    }
}
