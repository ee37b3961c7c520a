//! Neural-network building blocks for the denoiser, on candle's CPU backend.
//!
//! The four operations a Diffuser temporal U-Net needs are implemented here as candle custom ops with
//! their own forward and backward kernels, rather than taken from candle: one-dimensional
//! convolution ([`conv1d()`]), the transposed convolution of the upsampler ([`conv_transpose1d()`]),
//! fused affine group normalisation ([`group_norm()`]) and a numerically stable Mish ([`mish()`]).
//! The stock candle versions of these either have no backward pass or compute it wrongly on the CPU
//! (candle-core 0.11's `conv1d` weight gradients), are slow, or overflow (Mish's gradient).
//!
//! A frozen network (sampling) convolves long signals with Winograd's minimal filtering algorithm
//! instead ([`winograd`]: 2.5 times fewer multiply-adds for the U-Net's five-tap kernels), on a
//! matrix-product kernel that streams its weights from contiguous panels ([`panel`]). Which
//! convolutions use it is chosen per network ([`ConvKernels`]); training always uses im2col,
//! whose backward pass is gradient-checked.
//!
//! # Layout: channels last
//!
//! Activations are `(batch, length, channels)` tensors, the transpose of PyTorch's
//! `(batch, channels, length)`. The U-Net's input, a batch of `(horizon, transition)` trajectories,
//! is already in this layout, so the network never transposes, and a convolution becomes one matrix
//! product between a patch matrix and the weight. Weights keep PyTorch's layouts (`(out, in, k)` for
//! a convolution, `(in, out, k)` for a transposed one), so checkpoints map one to one.
//!
//! # Determinism
//!
//! The kernels use rayon, but every reduction runs in an order that does not depend on the number of
//! threads: work is split over batch items or output tiles, and partial sums per batch item are
//! combined serially. The matrix products go through the `gemm` crate, whose threads split the
//! output into tiles and never the inner dimension. Results are therefore bit-identical for any
//! `RAYON_NUM_THREADS`. A Winograd convolution runs its independent per-point products on the
//! pool's threads, each product whole on one thread, so it too gives the same bits for any thread
//! count; its bits differ from im2col's in rounding only.
//!
//! All kernels are `f32` on the CPU device; other dtypes or devices are rejected with an error.

mod adam;
mod conv1d;
mod conv_transpose1d;
mod cpu;
mod ema;
mod group_norm;
mod mish;
pub mod mlp;
pub mod panel;
mod params;
pub mod temporal_unet;
pub mod value_net;
pub mod winograd;

pub use adam::Adam;
pub use conv_transpose1d::conv_transpose1d;
pub use conv1d::{conv1d, conv1d_frozen, pack_conv1d_weight};
pub use cpu::serial_kernels;
pub use ema::Ema;
pub use group_norm::group_norm;
pub use mish::{mish, mish_scalar};
pub use mlp::Mlp;
pub use params::{ParamInit, ParamSpec, ParamStore};
pub use temporal_unet::{CONV_KERNELS_ENV, ConvKernels, TemporalUnet, UnetConfig};
pub use value_net::{ValueConfig, ValueNet};
pub use winograd::{WINOGRAD_MIN_LEN, WinogradConv1d};

/// Errors of the `nn` module: bad shapes, bad configurations and checkpoint problems.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// An operation received tensors whose shapes do not fit together.
    #[error("{op}: {problem}")]
    Shape {
        /// The operation that rejected its input.
        op: &'static str,
        /// What is wrong and what was expected.
        problem: String,
    },
    /// The U-Net halves the horizon at each level but the last, so it must be divisible by
    /// 2^(levels − 1).
    #[error(
        "horizon {horizon} is not divisible by {divisor}: the U-Net with {levels} levels halves it \
         {halvings} times; use a horizon that is a multiple of {divisor}"
    )]
    Horizon {
        /// The requested horizon.
        horizon: usize,
        /// The number of resolution levels (`dim_mults.len()`).
        levels: usize,
        /// The number of halvings, `levels − 1`.
        halvings: usize,
        /// `2^halvings`.
        divisor: usize,
    },
    /// A configuration value is out of range.
    #[error("invalid U-Net configuration: {0}")]
    Config(String),
    /// A parameter is missing from a checkpoint or has the wrong shape.
    #[error("checkpoint parameter `{name}`: {problem}")]
    Param {
        /// The PyTorch-style parameter name.
        name: String,
        /// What is wrong with it.
        problem: String,
    },
    /// Reading or writing a checkpoint failed.
    #[error("checkpoint file {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        message: String,
    },
    /// An error from candle itself.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
