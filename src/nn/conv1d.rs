//! One-dimensional convolution with bias, channels last: `y[b, l, o] = bias[o] +
//! Σ_{c, k} w[o, c, k] · x[b, l·stride + k − padding, c]`, PyTorch's `Conv1d` (dilation 1, one
//! group, zero padding) on the transposed activation layout.
//!
//! Forward: the patch matrix of `x` (im2col) times the weight viewed as a `(in·k, out)` matrix, one
//! gemm call. Backward: `∂w = ∂yᵀ · patches` (the forward pass's patch matrix, kept), `∂patches = ∂y · w` folded back onto the signal
//! (col2im), `∂bias = Σ ∂y`. A 1×1 convolution skips the patch matrix.

use std::sync::OnceLock;

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

use super::NnError;
use super::cpu::{
    ConvDims, MatRef, Patches, column_sums, conv_dims, fill_rows, matmul, storage_slice,
    tensor_from, with_slice,
};

/// The convolution as a candle op; the three inputs are `x`, `weight` and `bias`.
struct Conv1d {
    patches: Patches,
    out_channels: usize,
    /// The forward pass's patch matrix, kept for the weight gradient so that the backward pass
    /// does not build it again. candle keeps the op (and so this matrix) only while a gradient
    /// may be asked for: with no tracked input it is dropped right after the forward pass.
    saved: OnceLock<Vec<f32>>,
    /// The weight comes in the packed `(in·k, out)` layout of [`pack_conv1d_weight`]
    /// (forward only) instead of PyTorch's `(out, in, k)`.
    packed: bool,
}

impl Conv1d {
    fn rows(&self) -> usize {
        self.patches.batch * self.patches.len_out
    }

    fn out_dims(&self) -> [usize; 3] {
        [self.patches.batch, self.patches.len_out, self.out_channels]
    }

    fn forward(&self, x: &[f32], w: &[f32], b: &[f32]) -> Result<Vec<f32>> {
        let p = &self.patches;
        let mut y = vec![0f32; self.rows() * self.out_channels];
        fill_rows(&mut y, b);
        if p.is_identity() {
            self.product(&mut y, x, w)?;
        } else {
            let cols = p.gather(x);
            self.product(&mut y, &cols, w)?;
            // Only the first forward pass of an op runs, so the slot is always empty here. A
            // packed op has no backward pass and keeps nothing.
            if !self.packed {
                let _ = self.saved.set(cols);
            }
        }
        Ok(y)
    }

    /// `y += patches · wᵀ`, the weight viewed as an `(out, in·k)` matrix (or, packed, as its
    /// transpose stored row by row).
    fn product(&self, y: &mut [f32], patches: &[f32], w: &[f32]) -> Result<()> {
        let width = self.patches.width();
        let weight = if self.packed {
            MatRef::row_major(w, self.out_channels)
        } else {
            MatRef::transposed(w, width)
        };
        matmul(
            self.rows(),
            self.out_channels,
            width,
            y,
            true,
            MatRef::row_major(patches, width),
            weight,
        )
    }
}

impl CustomOp3 for Conv1d {
    fn name(&self) -> &'static str {
        "g2sd-conv1d"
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
        if self.packed {
            return Err(candle_core::Error::Msg(PACKED_NO_BACKWARD.into()));
        }
        let p = self.patches;
        let (rows, width, outc) = (self.rows(), p.width(), self.out_channels);
        with_slice(grad, |dy| {
            with_slice(x, |xs| {
                with_slice(w, |ws| {
                    let patches = if p.is_identity() {
                        xs
                    } else {
                        // candle records an op only after running its forward pass.
                        self.saved
                            .get()
                            .ok_or_else(|| candle_core::Error::Msg(FORWARD_FIRST.into()))?
                    };
                    // A constant weight (a frozen network's, under an input gradient such as
                    // the value guide's) needs no gradient: skip its product.
                    let dw = if w.track_op() {
                        let mut dw = vec![0f32; outc * width];
                        matmul(
                            outc,
                            width,
                            rows,
                            &mut dw,
                            false,
                            MatRef::transposed(dy, outc),
                            MatRef::row_major(patches, width),
                        )?;
                        Some(dw)
                    } else {
                        None
                    };
                    let dx = signal_grad(&p, dy, ws, outc)?;
                    let db = column_sums(dy, outc);
                    Ok((
                        Some(tensor_from(dx, x, x.dims())?),
                        dw.map(|dw| tensor_from(dw, w, w.dims())).transpose()?,
                        Some(tensor_from(db, b, b.dims())?),
                    ))
                })
            })
        })
    }
}

const FORWARD_FIRST: &str = "conv1d backward pass without its forward pass";

const PACKED_NO_BACKWARD: &str = "a convolution with a packed weight has no backward pass: \
     build the network from tracked parameters (ParamStore::tracked) to train it";

fn shape_error(problem: String) -> NnError {
    NnError::Shape {
        op: "conv1d",
        problem,
    }
}

/// Convolves a `(batch, length, in)` signal with a `(out, in, k)` PyTorch-layout weight and an `(out)`
/// bias, with the given stride and zero padding; returns `(batch, (length + 2·padding − k)/stride + 1,
/// out)`. Differentiable in all three inputs.
///
/// # Errors
/// [`NnError::Shape`] when the ranks or channel counts do not fit, the stride is zero, or the padded
/// signal is shorter than the kernel; [`NnError::Candle`] for a non-`f32` or non-CPU tensor.
pub fn conv1d(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stride: usize,
    padding: usize,
) -> std::result::Result<Tensor, NnError> {
    let op = checked_op(x, weight, bias, stride, padding)?;
    Ok(x.contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)?)
}

/// The op for a checked geometry, with the weight in PyTorch's layout.
fn checked_op(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stride: usize,
    padding: usize,
) -> std::result::Result<Conv1d, NnError> {
    let ConvDims {
        batch,
        len,
        cin,
        cout,
        k,
    } = conv_dims("conv1d", x, weight, bias, false)?;
    if stride == 0 || len + 2 * padding < k || cout == 0 || cin == 0 || k == 0 {
        return Err(shape_error(format!(
            "length {len} with padding {padding} cannot hold kernel {k} at stride {stride}"
        )));
    }
    Ok(Conv1d {
        patches: Patches {
            batch,
            len_in: len,
            len_out: (len + 2 * padding - k) / stride + 1,
            channels: cin,
            kernel: k,
            stride,
            padding,
        },
        out_channels: cout,
        saved: OnceLock::new(),
        packed: false,
    })
}

/// The input gradient of [`conv1d`] alone, for a constant weight: `∂x` from the output gradient
/// `dy` (`(batch, len_out, out)`) of a convolution of a signal of `len_in` rows with `weight`
/// (PyTorch's `(out, in, k)`). The same products, in the same order, as [`conv1d`]'s backward
/// pass, so the same bits; no autograd graph is built.
///
/// # Errors
/// [`NnError::Shape`] when `dy` does not have the output shape of that convolution.
pub(crate) fn conv1d_input_grad(
    dy: &Tensor,
    weight: &Tensor,
    len_in: usize,
    stride: usize,
    padding: usize,
) -> std::result::Result<Tensor, NnError> {
    let (out, cin, k) = weight.dims3().map_err(|_| {
        shape_error(format!(
            "weight must be (out, in, k), got {:?}",
            weight.dims()
        ))
    })?;
    let (batch, len_out, dy_out) = dy
        .dims3()
        .map_err(|_| shape_error(format!("gradient must be rank 3, got {:?}", dy.dims())))?;
    if stride == 0
        || len_in + 2 * padding < k
        || (len_in + 2 * padding - k) / stride + 1 != len_out
        || dy_out != out
    {
        return Err(shape_error(format!(
            "gradient {:?} is not the output of a ({out}, {cin}, {k}) convolution of {len_in} rows \
             at stride {stride}, padding {padding}",
            dy.dims()
        )));
    }
    let p = Patches {
        batch,
        len_in,
        len_out,
        channels: cin,
        kernel: k,
        stride,
        padding,
    };
    let dy = dy.contiguous()?;
    let weight = weight.contiguous()?;
    let dx = with_slice(&dy, |g| {
        with_slice(&weight, |ws| {
            tensor_from(signal_grad(&p, g, ws, out)?, &dy, &[batch, len_in, cin])
        })
    })?;
    Ok(dx)
}

/// The signal's gradient `col2im(∂y · W)` for the output gradient `dy` (`(rows, out)`) and a
/// PyTorch-layout weight `ws`, viewed as the `(out, in·k)` matrix.
fn signal_grad(p: &Patches, dy: &[f32], ws: &[f32], out: usize) -> Result<Vec<f32>> {
    let (rows, width) = (p.batch * p.len_out, p.width());
    let mut dcols = vec![0f32; rows * width];
    matmul(
        rows,
        width,
        out,
        &mut dcols,
        false,
        MatRef::row_major(dy, out),
        MatRef::row_major(ws, width),
    )?;
    Ok(if p.is_identity() {
        dcols
    } else {
        p.scatter(&dcols)
    })
}

/// A PyTorch-layout `(out, in, k)` convolution weight rearranged for [`conv1d_frozen`]: the
/// `(in·k, out)` matrix `wᵀ`, stored row by row. With this layout the matrix product reads the
/// weight with unit stride, so the gemm kernel no longer gathers it element by element on every
/// call; for a frozen network, where the weights never change, that gather was about a fifth of
/// a sampling step at small batches.
///
/// # Errors
/// [`NnError::Shape`] when the weight is not three-dimensional; [`NnError::Candle`] for a
/// tensor failure.
pub fn pack_conv1d_weight(weight: &Tensor) -> std::result::Result<Tensor, NnError> {
    let (out, cin, k) = weight.dims3().map_err(|_| {
        shape_error(format!(
            "weight must be (out, in, k), got {:?}",
            weight.dims()
        ))
    })?;
    Ok(weight.detach().reshape((out, cin * k))?.t()?.contiguous()?)
}

/// [`conv1d`] for a frozen network: `weight` in PyTorch's layout and `packed_weight`, the same
/// weight from [`pack_conv1d_weight`]. Forward only: inputs that record an autograd graph are
/// refused.
/// The output equals [`conv1d`]'s bit for bit (tested over random shapes): the packed layout is
/// used only where the gemm kernel runs its blocked path, whose sums do not depend on how the
/// operands are laid out, and the PyTorch layout elsewhere. (gemm 0.19 computes products of at
/// most 256 entries, or with one row, one column or an inner dimension of at most 2, with kernels
/// chosen by operand strides, and those sum in a layout-dependent order.)
///
/// # Errors
/// As [`conv1d`]; [`NnError::Shape`] when the packed weight is not the `(in·k, out)` matrix of
/// `weight` or an input is tracked for gradients.
pub fn conv1d_frozen(
    x: &Tensor,
    weight: &Tensor,
    packed_weight: &Tensor,
    bias: &Tensor,
    stride: usize,
    padding: usize,
) -> std::result::Result<Tensor, NnError> {
    let mut op = checked_op(x, weight, bias, stride, padding)?;
    if x.track_op() || weight.track_op() || bias.track_op() {
        return Err(shape_error(PACKED_NO_BACKWARD.into()));
    }
    let (width, cout) = (op.patches.width(), op.out_channels);
    if packed_weight.dims() != [width, cout] {
        return Err(shape_error(format!(
            "packed weight must be (in·k, out) = ({width}, {cout}) for weight {:?}, got {:?}",
            weight.dims(),
            packed_weight.dims()
        )));
    }
    let rows = op.rows();
    op.packed = rows * cout > 256 && rows > 1 && cout > 1 && width > 2;
    let w = if op.packed { packed_weight } else { weight };
    Ok(x.contiguous()?
        .apply_op3(&w.contiguous()?, &bias.contiguous()?, op)?)
}
