//! Diffuser's value function `J(x_t, t)` (Janner et al., 2022; `models/temporal.py`,
//! `ValueFunction`): the return predicted from a noised trajectory, whose input gradient guides
//! the reverse diffusion.
//!
//! Architecture, channels last: widths `dims = [transition, dim·m₀, dim·m₁, …]`. Each level `i`
//! holds `RTB(dims[i] → dims[i+1])`, `RTB(dims[i+1] → dims[i+1])` and a downsampler `Conv1d(C, C,
//! 3, stride 2, padding 1)`, **on every level, the last included**. Then `RTB(mid → mid/2)`, a
//! downsampler, `RTB(mid/2 → mid/4)`, a downsampler; the result is flattened channel-major (as
//! PyTorch's `view` of its `(batch, channels, length)` layout) and concatenated with the time
//! embedding (not passed through Mish), then `Linear(fc + dim → fc/2) → Mish → Linear(fc/2 → 1)`.
//! The RTBs and the time MLP are the U-Net's ([`super::temporal_unet`]).
//!
//! Departure: `fc` is the channel count times the length the convolutions actually leave
//! (`L ↦ ⌈L/2⌉` per downsampler), where the original computes it from a horizon it halves on
//! every level but the last. The two agree for the original's (1, 2, 4, 8) network at H = 32;
//! for (1, 2, 4) at H = 32 the original's figure (2) does not match its own tensors (1).
//!
//! **Output scale.** The network regresses standardised returns; [`ValueNet::forward`] returns
//! `mean + std·output` in return units, so the guide gradient is that of the return itself.
//!
//! **Input gradient only.** [`ValueNet::gradient`] differentiates with respect to `x` alone, by a
//! hand-written reverse pass: the weights are constants, so no weight gradient is formed and no
//! autograd graph is recorded (measured: about 2.5 forward passes per gradient at batch 1,
//! `BENCHMARKS.md`). Training goes
//! through [`ValueNet::forward_raw`] on tracked parameters and candle's reverse mode.

use std::collections::HashMap;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::mish::mish_input_grad;
use super::temporal_unet::{
    Conv, Linear, Lookup, Rtb, RtbTrace, Specs, check_params, sinusoidal_embedding,
};
use super::{ConvKernels, NnError, ParamSpec, UnetConfig, mish};

/// Shape of a value network.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ValueConfig {
    /// Features per trajectory step (actions then observations).
    pub transition_dim: usize,
    /// Base channel width, also the time-embedding width (32).
    pub dim: usize,
    /// Channel multipliers per level (Diffuser: `[1, 2, 4, 8]`; recommended here `[1, 2, 4]`).
    pub dim_mults: Vec<usize>,
}

impl ValueConfig {
    /// The U-Net configuration whose blocks (kernel 5, GroupNorm 8) the value network shares.
    fn blocks(&self) -> UnetConfig {
        UnetConfig::diffuser(self.transition_dim, self.dim, &self.dim_mults)
    }

    fn widths(&self) -> Vec<usize> {
        std::iter::once(self.transition_dim)
            .chain(self.dim_mults.iter().map(|m| self.dim * m))
            .collect()
    }

    /// The length the convolutions leave from a horizon `h`: `⌈·/2⌉` once per level and twice
    /// more.
    pub fn final_len(&self, h: usize) -> usize {
        (0..self.dim_mults.len() + 2).fold(h, |l, _| l.div_ceil(2))
    }

    /// Input width of the first fully connected layer at horizon `h`, time features excluded.
    pub fn fc_dim(&self, h: usize) -> usize {
        self.widths().last().copied().unwrap_or(0) / 4 * self.final_len(h)
    }

    /// Checks the widths: positive, an even time width of at least 4, and every group norm's
    /// channel count (the levels', `mid/2` and `mid/4`) divisible by 8.
    ///
    /// # Errors
    /// [`NnError::Config`] naming the problem.
    pub fn validate(&self) -> Result<(), NnError> {
        let bad = |s: String| Err(NnError::Config(s));
        if self.transition_dim == 0 || self.dim_mults.is_empty() {
            return bad("a value network needs a transition width and at least one level".into());
        }
        if self.dim < 4 || self.dim % 2 != 0 {
            return bad(format!("dim {} must be even and at least 4", self.dim));
        }
        let mid = self.dim * self.dim_mults.last().copied().unwrap_or(0);
        for c in self.widths()[1..].iter().copied().chain([mid / 2, mid / 4]) {
            if c == 0 || c % 8 != 0 {
                return bad(format!(
                    "a block of {c} channels does not split into GroupNorm's 8 groups; use a \
                     larger dim or multipliers (mid/4 = {} must be a positive multiple of 8)",
                    mid / 4
                ));
            }
        }
        Ok(())
    }

    /// Every parameter with PyTorch's name, shape and default initialisation, in the order of the
    /// original's state dict. The head is sized for horizon `h` (through [`ValueConfig::fc_dim`]).
    pub fn param_specs(&self, h: usize) -> Vec<ParamSpec> {
        let mut s = Specs(Vec::new());
        let dim = self.dim;
        s.linear("time_mlp.1", dim, 4 * dim);
        s.linear("time_mlp.3", 4 * dim, dim);
        let widths = self.widths();
        for i in 0..widths.len() - 1 {
            let (cin, cout) = (widths[i], widths[i + 1]);
            s.rtb(&format!("blocks.{i}.0"), cin, cout, dim, 5);
            s.rtb(&format!("blocks.{i}.1"), cout, cout, dim, 5);
            s.conv(&format!("blocks.{i}.2.conv"), cout, cout, 3);
        }
        let mid = widths[widths.len() - 1];
        s.rtb("mid_block1", mid, mid / 2, dim, 5);
        s.conv("mid_down1.conv", mid / 2, mid / 2, 3);
        s.rtb("mid_block2", mid / 2, mid / 4, dim, 5);
        s.conv("mid_down2.conv", mid / 4, mid / 4, 3);
        let fc = self.fc_dim(h);
        s.linear("final_block.0", fc + dim, fc / 2);
        s.linear("final_block.2", fc / 2, 1);
        s.0
    }

    /// Horizons whose head has the shape of `h`'s (the same final length).
    pub fn same_head(&self, a: usize, b: usize) -> bool {
        self.final_len(a) == self.final_len(b)
    }
}

struct ValueLevel {
    rtb1: Rtb,
    rtb2: Rtb,
    down: Conv,
}

/// A value network over fixed (frozen) weights; see the module docs.
pub struct ValueNet {
    config: ValueConfig,
    time1: Linear,
    time2: Linear,
    levels: Vec<ValueLevel>,
    mid1: Rtb,
    mid_down1: Conv,
    mid2: Rtb,
    mid_down2: Conv,
    fc1: Linear,
    fc2: Linear,
    /// Return-unit output: `mean + std·network`.
    target_mean: f64,
    target_std: f64,
}

impl ValueNet {
    /// Builds the network over `params` (tracked, to train it; detached, to guide with it), for
    /// horizons with the final length of `h`, with outputs mapped to `mean + std·y`.
    ///
    /// # Errors
    /// [`NnError::Config`] for an invalid configuration; [`NnError::Param`] for a missing or
    /// misshapen parameter.
    pub fn new(
        config: &ValueConfig,
        params: &HashMap<String, Tensor>,
        h: usize,
        target: (f64, f64),
    ) -> Result<Self, NnError> {
        config.validate()?;
        check_params(config.param_specs(h), params)?;
        let pack = params.values().all(|t| !t.track_op());
        let p = Lookup {
            params,
            pack,
            kernels: if pack {
                ConvKernels::Winograd
            } else {
                ConvKernels::Im2col
            },
        };
        let blocks = config.blocks();
        let widths = config.widths();
        let mut levels = Vec::new();
        for i in 0..widths.len() - 1 {
            levels.push(ValueLevel {
                rtb1: Rtb::new(
                    &p,
                    &format!("blocks.{i}.0"),
                    &blocks,
                    widths[i] != widths[i + 1],
                )?,
                rtb2: Rtb::new(&p, &format!("blocks.{i}.1"), &blocks, false)?,
                down: Conv::new(&p, &format!("blocks.{i}.2.conv"), 2, 1)?,
            });
        }
        Ok(Self {
            config: config.clone(),
            time1: Linear::new(&p, "time_mlp.1")?,
            time2: Linear::new(&p, "time_mlp.3")?,
            levels,
            mid1: Rtb::new(&p, "mid_block1", &blocks, true)?,
            mid_down1: Conv::new(&p, "mid_down1.conv", 2, 1)?,
            mid2: Rtb::new(&p, "mid_block2", &blocks, true)?,
            mid_down2: Conv::new(&p, "mid_down2.conv", 2, 1)?,
            fc1: Linear::new(&p, "final_block.0")?,
            fc2: Linear::new(&p, "final_block.2")?,
            target_mean: target.0,
            target_std: target.1,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ValueConfig {
        &self.config
    }

    /// Checks the input's rank and width, the step count, and that its horizon leaves the
    /// head's final length; returns the batch size.
    fn check_input(&self, x: &Tensor, t: &[usize]) -> Result<usize, NnError> {
        let (batch, h, width) = x.dims3().map_err(|_| NnError::Shape {
            op: "value_net",
            problem: format!(
                "input must be (batch, horizon, transition), got {:?}",
                x.dims()
            ),
        })?;
        if width != self.config.transition_dim || t.len() != batch {
            return Err(NnError::Shape {
                op: "value_net",
                problem: format!(
                    "input {:?} with {} steps: expected (batch, horizon, {}) and one step per item",
                    x.dims(),
                    t.len(),
                    self.config.transition_dim
                ),
            });
        }
        let fc_in = self.fc1.in_features()?;
        if self.config.fc_dim(h) + self.config.dim != fc_in {
            return Err(NnError::Shape {
                op: "value_net",
                problem: format!(
                    "horizon {h} leaves {} features for a head built for {}; use a horizon with \
                     the training horizon's final length",
                    self.config.fc_dim(h),
                    fc_in - self.config.dim
                ),
            });
        }
        Ok(batch)
    }

    /// The network's raw output (standardised return), `(batch, 1)`, for `(batch, h,
    /// transition)` inputs at steps `t`.
    ///
    /// # Errors
    /// [`NnError::Shape`] for an input of the wrong width, a step list of the wrong length, or a
    /// horizon whose final length differs from the head's.
    pub fn forward_raw(&self, x: &Tensor, t: &[usize]) -> Result<Tensor, NnError> {
        Ok(self.forward_traced(x, t)?.0)
    }

    /// The raw output with what [`ValueNet::gradient`]'s reverse pass needs: each level's RTB
    /// traces and the length it hands its downsampler, the middle blocks' traces and lengths, the
    /// final activation's shape, the head's input width and its pre-activation. Keeping them costs
    /// no arithmetic (they are values the forward pass computes anyway).
    fn forward_traced(&self, x: &Tensor, t: &[usize]) -> Result<(Tensor, Trace), NnError> {
        let batch = self.check_input(x, t)?;
        let emb = sinusoidal_embedding(self.config.dim, t)?;
        let temb = self.time2.forward(&mish(&self.time1.forward(&emb)?)?)?;
        let mish_t = mish(&temb)?;
        let mut levels = Vec::with_capacity(self.levels.len());
        let mut h = x.clone();
        for level in &self.levels {
            let (a, t1) = level.rtb1.forward_saved(&h, &mish_t)?;
            let (b, t2) = level.rtb2.forward_saved(&a, &mish_t)?;
            levels.push((t1, t2, b.dim(1)?));
            h = level.down.forward(&b)?;
        }
        let (m1, mid1) = self.mid1.forward_saved(&h, &mish_t)?;
        let (m2, mid2) = self
            .mid2
            .forward_saved(&self.mid_down1.forward(&m1)?, &mish_t)?;
        h = self.mid_down2.forward(&m2)?;
        let (_, final_len, channels) = h.dims3()?;
        // Channel-major flattening, as PyTorch's view of (batch, channels, length).
        let flat = h.transpose(1, 2)?.contiguous()?.reshape((batch, ()))?;
        let fc = flat.dim(1)?;
        let z = Tensor::cat(&[&flat, &temb], 1)?;
        let pre = self.fc1.forward(&z)?;
        let y = self.fc2.forward(&mish(&pre)?)?;
        let trace = Trace {
            levels,
            mid1: (mid1, m1.dim(1)?),
            mid2: (mid2, m2.dim(1)?),
            head: (batch, channels, final_len, fc),
            pre,
        };
        Ok((y, trace))
    }

    /// Raw outputs mapped to return units, `mean + std·y`.
    fn return_units(&self, y: &Tensor) -> Result<Vec<f64>, NnError> {
        let y: Vec<f32> = y.flatten_all()?.to_vec1()?;
        Ok(y.into_iter()
            .map(|v| self.target_mean + self.target_std * f64::from(v))
            .collect())
    }

    /// Predicted returns in return units, one per item.
    ///
    /// # Errors
    /// As [`ValueNet::forward_raw`].
    pub fn forward(&self, x: &Tensor, t: &[usize]) -> Result<Vec<f64>, NnError> {
        self.return_units(&self.forward_raw(x, t)?)
    }

    /// The returns `J(x, t)` (return units) and their gradient with respect to `x`,
    /// `∂(Σ_items J)/∂x`, of the shape of `x`. Only the input is differentiated, by a hand-written
    /// reverse pass over the frozen network: one forward pass on the sampling kernels that keeps
    /// each block's convolution output and normalised values, then for every layer in reverse
    /// the input-only adjoint (`∂y·W` for the linear layers, Mish's derivative, group
    /// normalisation's closed form, and for each convolution the product `∂y·W` folded back onto
    /// the signal). No autograd graph is built and no weight gradient is formed; the arithmetic of
    /// each adjoint is that of the op's own backward pass (`tests/loco_models.rs` checks the result
    /// against candle's reverse mode and against central differences).
    ///
    /// # Errors
    /// As [`ValueNet::forward_raw`].
    pub fn gradient(&self, x: &Tensor, t: &[usize]) -> Result<(Vec<f64>, Tensor), NnError> {
        let (y, trace) = self.forward_traced(&x.detach(), t)?;
        let (batch, channels, final_len, fc) = trace.head;
        // Reverse pass from ∂(std·Σ y)/∂y = std.
        let dy = Tensor::full(self.target_std as f32, (batch, 1), y.device())?;
        let d_pre = mish_input_grad(&trace.pre, &self.fc2.input_grad(&dy)?)?;
        let d_flat = self.fc1.input_grad(&d_pre)?.narrow(1, 0, fc)?;
        let mut g = d_flat
            .reshape((batch, channels, final_len))?
            .transpose(1, 2)?
            .contiguous()?;
        let (mid2, len2) = &trace.mid2;
        let (mid1, len1) = &trace.mid1;
        g = self.mid_down2.input_grad(&g, *len2)?;
        g = self.mid2.input_grad(mid2, &g)?;
        g = self.mid_down1.input_grad(&g, *len1)?;
        g = self.mid1.input_grad(mid1, &g)?;
        for (level, (t1, t2, len)) in self.levels.iter().zip(&trace.levels).rev() {
            g = level.down.input_grad(&g, *len)?;
            g = level.rtb2.input_grad(t2, &g)?;
            g = level.rtb1.input_grad(t1, &g)?;
        }
        Ok((self.return_units(&y)?, g))
    }
}

/// What [`ValueNet::forward_traced`] keeps for the reverse pass.
struct Trace {
    /// Per level: both RTBs' traces and the length entering the downsampler.
    levels: Vec<(RtbTrace, RtbTrace, usize)>,
    /// The middle RTBs' traces and the lengths entering their downsamplers.
    mid1: (RtbTrace, usize),
    mid2: (RtbTrace, usize),
    /// `(batch, channels, final length, flattened width)` at the head.
    head: (usize, usize, usize, usize),
    /// The first head layer's output, before Mish.
    pre: Tensor,
}
