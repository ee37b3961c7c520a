//! One-dimensional transposed convolution with bias, channels last: `y[b, l·stride + k − padding, o]
//! += w[c, o, k] · x[b, l, c]`, plus `bias[o]`, with output length `(length − 1)·stride −
//! 2·padding + k`. This is PyTorch's `ConvTranspose1d` (output padding 0, dilation 1, one group)
//! with its `(in, out, k)` weight layout. The U-Net's upsampler is the case k = 4, stride 2,
//! padding 1, which doubles the length.
//!
//! Forward: `x · w` (one gemm, `w` viewed as an `(in, out·k)` matrix) gives every tap's
//! contribution, which col2im adds onto the output positions. Backward is the convolution read the
//! other way: im2col of `∂y`, then `∂x = patches · wᵀ`, `∂w = xᵀ · patches`, `∂bias = Σ ∂y`.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::NnError;
use super::cpu::{
    ConvDims, MatRef, Patches, column_sums, conv_dims, matmul, min_len, storage_slice, tensor_from,
    with_slice,
};

/// The transposed convolution as a candle op; inputs `x`, `weight`, `bias`. The patch geometry
/// describes the *output* signal: `len_in` is the output length and `len_out` the input length.
struct ConvTranspose1d {
    patches: Patches,
    in_channels: usize,
}

impl ConvTranspose1d {
    fn rows(&self) -> usize {
        self.patches.batch * self.patches.len_out
    }

    fn out_dims(&self) -> [usize; 3] {
        let p = &self.patches;
        [p.batch, p.len_in, p.channels]
    }

    fn forward(&self, x: &[f32], w: &[f32], b: &[f32]) -> Result<Vec<f32>> {
        let p = &self.patches;
        let mut taps = vec![0f32; self.rows() * p.width()];
        matmul(
            self.rows(),
            p.width(),
            self.in_channels,
            &mut taps,
            false,
            MatRef::row_major(x, self.in_channels),
            MatRef::row_major(w, p.width()),
        )?;
        let mut y = p.scatter(&taps);
        let work = y.len();
        let block = p.channels * 64;
        y.par_chunks_mut(block)
            .with_min_len(min_len(work.div_ceil(block), work))
            .for_each(|block| {
                for row in block.chunks_mut(p.channels) {
                    for (v, &bias) in row.iter_mut().zip(b) {
                        *v += bias;
                    }
                }
            });
        Ok(y)
    }
}

impl CustomOp3 for ConvTranspose1d {
    fn name(&self) -> &'static str {
        "g2sd-conv-transpose1d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let y = self.forward(
            storage_slice(s1, l1)?,
            storage_slice(s2, l2)?,
            storage_slice(s3, l3)?,
        )?;
        Ok((CpuStorage::F32(y), Shape::from(self.out_dims().to_vec())))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let p = self.patches;
        let (rows, width, cin) = (self.rows(), p.width(), self.in_channels);
        with_slice(grad, |dy| {
            with_slice(x, |xs| {
                with_slice(w, |ws| {
                    let dtaps = p.gather(dy);
                    let mut dx = vec![0f32; rows * cin];
                    matmul(
                        rows,
                        cin,
                        width,
                        &mut dx,
                        false,
                        MatRef::row_major(&dtaps, width),
                        MatRef::transposed(ws, width),
                    )?;
                    let mut dw = vec![0f32; cin * width];
                    matmul(
                        cin,
                        width,
                        rows,
                        &mut dw,
                        false,
                        MatRef::transposed(xs, cin),
                        MatRef::row_major(&dtaps, width),
                    )?;
                    let db = column_sums(dy, p.channels);
                    Ok((
                        Some(tensor_from(dx, x, x.dims())?),
                        Some(tensor_from(dw, w, w.dims())?),
                        Some(tensor_from(db, b, b.dims())?),
                    ))
                })
            })
        })
    }
}

fn shape_error(problem: String) -> NnError {
    NnError::Shape {
        op: "conv_transpose1d",
        problem,
    }
}

/// Transposed convolution of a `(batch, length, in)` signal with an `(in, out, k)` PyTorch-layout
/// weight and an `(out)` bias; returns `(batch, (length − 1)·stride − 2·padding + k, out)`.
/// Differentiable in all three inputs.
///
/// # Errors
/// [`NnError::Shape`] when the ranks or channel counts do not fit, the stride is zero, or the output
/// would be empty; [`NnError::Candle`] for a non-`f32` or non-CPU tensor.
pub fn conv_transpose1d(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stride: usize,
    padding: usize,
) -> std::result::Result<Tensor, NnError> {
    let ConvDims {
        batch,
        len,
        cin,
        cout,
        k,
    } = conv_dims("conv_transpose1d", x, weight, bias, true)?;
    let full = len.saturating_sub(1) * stride + k;
    if stride == 0 || len == 0 || full <= 2 * padding || cout == 0 || cin == 0 {
        return Err(shape_error(format!(
            "length {len}, kernel {k}, stride {stride} and padding {padding} give an empty output"
        )));
    }
    let op = ConvTranspose1d {
        patches: Patches {
            batch,
            len_in: full - 2 * padding,
            len_out: len,
            channels: cout,
            kernel: k,
            stride,
            padding,
        },
        in_channels: cin,
    };
    Ok(x.contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)?)
}
