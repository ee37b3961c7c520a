//! The temporal U-Net of Diffuser (Janner et al., 2022), the denoiser shared by every diffusion
//! planner in this project.
//!
//! Architecture, as in the original `TemporalUnet`: channel widths `dims = [transition, dim·m₀,
//! dim·m₁, …]`. Each level `i` holds two residual temporal blocks `RTB(dims[i] → dims[i+1])`,
//! `RTB(dims[i+1] → dims[i+1])` and, except on the last level, a downsampler `Conv1d(C, C, 3,
//! stride 2, padding 1)`. Two more RTBs form the middle. Each up level concatenates the matching
//! skip, applies `RTB(2·C_out → C_in)`, `RTB(C_in → C_in)` and an upsampler `ConvTranspose1d(C, C, 4,
//! stride 2, padding 1)`. The head is `Conv1dBlock(dim → dim)` then a 1×1 `Conv1d(dim → transition)`.
//! A `Conv1dBlock` is `Conv1d(k = 5, padding 2) → GroupNorm(8) → Mish`; an RTB adds `Linear(Mish(t))`
//! (broadcast over the horizon) after its first block and a residual (a 1×1 convolution when the
//! channel count changes). The time embedding is sinusoidal (`dim` features, sines first) followed
//! by `Linear(dim, 4·dim) → Mish → Linear(4·dim, dim)`. As in the original, the skip of the first
//! level is stored but never used, and the `cond` argument of the original plays no part
//! (conditioning is by inpainting, in [`crate::diffusion`]).
//!
//! Departures: activations are channels-last (see [`crate::nn`]), so the network takes and returns
//! `(batch, horizon, transition)` without the original's two transposes; `Mish(t)` is computed once
//! and shared by all blocks instead of once per block (the same values). Parameter names are the
//! PyTorch state-dict names, so a Diffuser checkpoint exported to safetensors loads directly.

use std::collections::HashMap;

use candle_core::Tensor;

use super::conv1d::conv1d_input_grad;
use super::group_norm::group_norm_input_grad;
use super::mish::mish_input_grad;
use super::params::{ParamInit, ParamSpec};
use super::winograd::{WINOGRAD_MAX_KERNEL, WINOGRAD_MIN_LEN, WinogradConv1d};
use super::{
    NnError, conv_transpose1d, conv1d, conv1d_frozen, group_norm, mish, pack_conv1d_weight,
};

/// The environment variable [`ConvKernels::from_env`] reads.
pub const CONV_KERNELS_ENV: &str = "G2SD_CONV";

/// Which kernels the stride-1 convolutions of a frozen network use. A trainable network always
/// uses im2col, whose backward pass is gradient-checked.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ConvKernels {
    /// Winograd F(4, k) ([`super::winograd`]) for convolutions with at least
    /// [`WINOGRAD_MIN_LEN`] outputs per item, im2col below: 2.5 times fewer multiply-adds on
    /// long horizons (Diffuser's H = 384), the same bits as im2col on short ones (G2SD's
    /// bridges). The default.
    #[default]
    Winograd,
    /// Winograd F(4, k) for every stride-1 convolution, whatever its length: for networks that
    /// sample short windows in large batches, where the products have rows enough (the
    /// Hierarchical Diffuser's 25 low-level segments of 16 states).
    WinogradAll,
    /// im2col and one matrix product for every convolution, as in training.
    Im2col,
}

impl ConvKernels {
    /// Every choice, in the order of [`ConvKernels::name`]'s list.
    pub const ALL: [ConvKernels; 3] = [
        ConvKernels::Winograd,
        ConvKernels::WinogradAll,
        ConvKernels::Im2col,
    ];

    /// The name used on the command line, in the environment and in result files.
    pub fn name(self) -> &'static str {
        match self {
            ConvKernels::Winograd => "winograd",
            ConvKernels::WinogradAll => "winograd-all",
            ConvKernels::Im2col => "im2col",
        }
    }

    /// The fewest outputs per item for which a convolution uses Winograd; `None` for im2col.
    pub fn winograd_min_len(self) -> Option<usize> {
        match self {
            ConvKernels::Winograd => Some(WINOGRAD_MIN_LEN),
            ConvKernels::WinogradAll => Some(1),
            ConvKernels::Im2col => None,
        }
    }

    /// Parses [`ConvKernels::name`].
    ///
    /// # Errors
    /// [`NnError::Config`] naming the valid choices.
    pub fn from_name(name: &str) -> Result<Self, NnError> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| NnError::Config(Self::unknown(name)))
    }

    fn unknown(name: &str) -> String {
        format!("unknown convolution kernels `{name}`: use `winograd`, `winograd-all` or `im2col`")
    }

    /// The choice in [`CONV_KERNELS_ENV`], or `default` when it is unset.
    ///
    /// # Errors
    /// [`NnError::Config`] for an unknown value, naming the variable and the valid values.
    pub fn from_env(default: ConvKernels) -> Result<Self, NnError> {
        Ok(Self::env_override()?.unwrap_or(default))
    }

    /// The choice in [`CONV_KERNELS_ENV`], `None` when it is unset.
    ///
    /// # Errors
    /// As [`ConvKernels::from_env`].
    pub fn env_override() -> Result<Option<Self>, NnError> {
        let Ok(v) = std::env::var(CONV_KERNELS_ENV) else {
            return Ok(None);
        };
        Self::from_name(v.trim()).map(Some).map_err(|_| {
            NnError::Config(format!(
                "{CONV_KERNELS_ENV}={v}: {}",
                Self::unknown(v.trim())
            ))
        })
    }
}

/// GroupNorm's epsilon, PyTorch's default.
const GROUP_NORM_EPS: f64 = 1e-5;

/// Shape of a temporal U-Net.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnetConfig {
    /// Features per trajectory step (actions then observations; 6 on Maze2D).
    pub transition_dim: usize,
    /// Base channel width, also the time-embedding width (Diffuser: 32).
    pub dim: usize,
    /// Channel multipliers per level (Diffuser Maze2D: `[1, 4, 8]`).
    pub dim_mults: Vec<usize>,
    /// Kernel size of the residual blocks' convolutions (Diffuser: 5).
    pub kernel: usize,
    /// Groups of every GroupNorm (Diffuser: 8).
    pub groups: usize,
    /// Kernel of each downsampler `Conv1d(C, C, k, stride 2, padding 1)`, one per level but the
    /// last (Diffuser: 3 everywhere; Hierarchical Diffuser's high level: 4, 3).
    pub down_kernels: Vec<usize>,
    /// Kernel of each upsampler `ConvTranspose1d(C, C, k, stride 2, padding 1)`, in the order the
    /// up path applies them (Diffuser: 4 everywhere; Hierarchical Diffuser's high level: 3, 4).
    pub up_kernels: Vec<usize>,
}

impl UnetConfig {
    /// Diffuser's configuration with the given transition width, base width and multipliers
    /// (kernel 5, 8 groups).
    pub fn diffuser(transition_dim: usize, dim: usize, dim_mults: &[usize]) -> Self {
        Self {
            transition_dim,
            dim,
            dim_mults: dim_mults.to_vec(),
            kernel: 5,
            groups: 8,
            down_kernels: vec![3; dim_mults.len().saturating_sub(1)],
            up_kernels: vec![4; dim_mults.len().saturating_sub(1)],
        }
    }

    /// The same network with other resampling kernels.
    pub fn with_resampling(mut self, down_kernels: &[usize], up_kernels: &[usize]) -> Self {
        self.down_kernels = down_kernels.to_vec();
        self.up_kernels = up_kernels.to_vec();
        self
    }

    /// Whether the resampling kernels are Diffuser's (3 down, 4 up), for which any multiple of
    /// [`UnetConfig::horizon_divisor`] fits.
    fn standard_resampling(&self) -> bool {
        self.down_kernels.iter().all(|&k| k == 3) && self.up_kernels.iter().all(|&k| k == 4)
    }

    /// The sequence lengths of the levels for `horizon`, or `None` when a resampler cannot take
    /// its input or the up path does not return to each skip's length.
    fn level_lengths(&self, horizon: usize) -> Option<Vec<usize>> {
        let mut lengths = vec![horizon];
        for &k in &self.down_kernels {
            let l = *lengths.last().expect("non-empty");
            if l + 2 < k {
                return None;
            }
            lengths.push((l + 2 - k) / 2 + 1);
        }
        // Up j maps level (n − 1 − j) back to level (n − 2 − j).
        let n = lengths.len();
        for (j, &k) in self.up_kernels.iter().enumerate() {
            let l = lengths[n - 1 - j];
            if l == 0 || 2 * (l - 1) + k < 2 || 2 * (l - 1) + k - 2 != lengths[n - 2 - j] {
                return None;
            }
        }
        Some(lengths)
    }

    /// Checks the configuration.
    ///
    /// # Errors
    /// [`NnError::Config`] naming the bad value: an empty multiplier list, an odd kernel, a base
    /// width below 4 or odd (the sinusoidal embedding needs `dim/2 ≥ 2` frequencies), or a width
    /// not divisible by the group count.
    pub fn validate(&self) -> Result<(), NnError> {
        let bad = |s: String| Err(NnError::Config(s));
        if self.dim_mults.is_empty() || self.dim_mults.contains(&0) {
            return bad(format!(
                "dim_mults {:?} must be non-empty and positive",
                self.dim_mults
            ));
        }
        if self.kernel % 2 == 0 {
            return bad(format!(
                "kernel {} must be odd to keep the horizon",
                self.kernel
            ));
        }
        if self.dim < 4 || self.dim % 2 == 1 {
            return bad(format!("dim {} must be even and at least 4", self.dim));
        }
        if self.transition_dim == 0 {
            return bad("transition_dim must be positive".into());
        }
        let resamplers = self.dim_mults.len() - 1;
        if self.down_kernels.len() != resamplers || self.up_kernels.len() != resamplers {
            return bad(format!(
                "{} levels need {resamplers} down and {resamplers} up kernels, got {:?} and {:?}",
                self.dim_mults.len(),
                self.down_kernels,
                self.up_kernels
            ));
        }
        if self
            .down_kernels
            .iter()
            .chain(&self.up_kernels)
            .any(|&k| k == 0)
        {
            return bad("resampling kernels must be positive".into());
        }
        if let Some(w) = self
            .widths()
            .into_iter()
            .skip(1)
            .find(|w| self.groups == 0 || w % self.groups != 0)
        {
            return bad(format!(
                "channel width {w} is not divisible by {} groups",
                self.groups
            ));
        }
        Ok(())
    }

    /// `[transition, dim·m₀, dim·m₁, …]`.
    fn widths(&self) -> Vec<usize> {
        std::iter::once(self.transition_dim)
            .chain(self.dim_mults.iter().map(|m| self.dim * m))
            .collect()
    }

    /// The horizon must be a multiple of this: `2^(levels − 1)`.
    pub fn horizon_divisor(&self) -> usize {
        1 << (self.dim_mults.len() - 1)
    }

    /// Checks that a horizon fits the network.
    ///
    /// # Errors
    /// [`NnError::Horizon`] when it is not a positive multiple of [`UnetConfig::horizon_divisor`].
    pub fn check_horizon(&self, horizon: usize) -> Result<(), NnError> {
        if !self.standard_resampling() {
            return match self.level_lengths(horizon) {
                Some(_) if horizon > 0 => Ok(()),
                _ => Err(NnError::Config(format!(
                    "horizon {horizon} does not pass through down kernels {:?} and up kernels {:?} \
                     (stride 2, padding 1) back to its own length",
                    self.down_kernels, self.up_kernels
                ))),
            };
        }
        let divisor = self.horizon_divisor();
        if horizon == 0 || horizon % divisor != 0 {
            return Err(NnError::Horizon {
                horizon,
                levels: self.dim_mults.len(),
                halvings: self.dim_mults.len() - 1,
                divisor,
            });
        }
        Ok(())
    }

    /// Every parameter, with PyTorch's names, shapes and default initialisation, in the order of
    /// the original module's state dict.
    pub fn param_specs(&self) -> Vec<ParamSpec> {
        let mut s = Specs::default();
        let dim = self.dim;
        s.linear("time_mlp.1", dim, 4 * dim);
        s.linear("time_mlp.3", 4 * dim, dim);
        let widths = self.widths();
        let levels = widths.len() - 1;
        for i in 0..levels {
            let (cin, cout) = (widths[i], widths[i + 1]);
            s.rtb(&format!("downs.{i}.0"), cin, cout, dim, self.kernel);
            s.rtb(&format!("downs.{i}.1"), cout, cout, dim, self.kernel);
            if i + 1 < levels {
                s.conv(
                    &format!("downs.{i}.2.conv"),
                    cout,
                    cout,
                    self.down_kernels[i],
                );
            }
        }
        let mid = widths[levels];
        s.rtb("mid_block1", mid, mid, dim, self.kernel);
        s.rtb("mid_block2", mid, mid, dim, self.kernel);
        for (j, i) in (1..levels).rev().enumerate() {
            let (cin, cout) = (widths[i], widths[i + 1]);
            s.rtb(&format!("ups.{j}.0"), 2 * cout, cin, dim, self.kernel);
            s.rtb(&format!("ups.{j}.1"), cin, cin, dim, self.kernel);
            s.conv_transpose(&format!("ups.{j}.2.conv"), cin, cin, self.up_kernels[j]);
        }
        s.conv_block("final_conv.0", dim, dim, self.kernel);
        s.conv("final_conv.1", dim, self.transition_dim, 1);
        s.0
    }

    /// Total number of parameters.
    pub fn num_params(&self) -> usize {
        self.param_specs().iter().map(ParamSpec::numel).sum()
    }
}

/// Accumulates parameter specs with PyTorch's default initialisation.
#[derive(Default)]
pub(super) struct Specs(pub(super) Vec<ParamSpec>);

impl Specs {
    fn push(&mut self, name: String, shape: Vec<usize>, init: ParamInit) {
        self.0.push(ParamSpec { name, shape, init });
    }

    fn weight_bias(&mut self, prefix: &str, shape: Vec<usize>, bias: usize, fan_in: usize) {
        let init = ParamInit::Uniform {
            bound: 1.0 / (fan_in as f64).sqrt(),
        };
        self.push(format!("{prefix}.weight"), shape, init);
        self.push(format!("{prefix}.bias"), vec![bias], init);
    }

    pub(super) fn linear(&mut self, prefix: &str, cin: usize, cout: usize) {
        self.weight_bias(prefix, vec![cout, cin], cout, cin);
    }

    pub(super) fn conv(&mut self, prefix: &str, cin: usize, cout: usize, k: usize) {
        self.weight_bias(prefix, vec![cout, cin, k], cout, cin * k);
    }

    fn conv_transpose(&mut self, prefix: &str, cin: usize, cout: usize, k: usize) {
        self.weight_bias(prefix, vec![cin, cout, k], cout, cout * k);
    }

    fn conv_block(&mut self, prefix: &str, cin: usize, cout: usize, k: usize) {
        self.conv(&format!("{prefix}.block.0"), cin, cout, k);
        self.push(
            format!("{prefix}.block.2.weight"),
            vec![cout],
            ParamInit::Ones,
        );
        self.push(
            format!("{prefix}.block.2.bias"),
            vec![cout],
            ParamInit::Zeros,
        );
    }

    pub(super) fn rtb(&mut self, prefix: &str, cin: usize, cout: usize, embed: usize, k: usize) {
        self.conv_block(&format!("{prefix}.blocks.0"), cin, cout, k);
        self.conv_block(&format!("{prefix}.blocks.1"), cout, cout, k);
        self.linear(&format!("{prefix}.time_mlp.1"), embed, cout);
        if cin != cout {
            self.conv(&format!("{prefix}.residual_conv"), cin, cout, 1);
        }
    }
}

/// Looks parameters up by name, and says whether convolutions keep packed weight copies and
/// Winograd-transformed ones.
pub(super) struct Lookup<'a> {
    pub(super) params: &'a HashMap<String, Tensor>,
    pub(super) pack: bool,
    /// The kernels of the frozen convolutions: im2col unless `pack`.
    pub(super) kernels: ConvKernels,
}

impl Lookup<'_> {
    fn get(&self, name: &str) -> Result<Tensor, NnError> {
        self.params
            .get(name)
            .cloned()
            .ok_or_else(|| NnError::Param {
                name: name.to_string(),
                problem: "missing".into(),
            })
    }

    fn pair(&self, prefix: &str) -> Result<(Tensor, Tensor), NnError> {
        Ok((
            self.get(&format!("{prefix}.weight"))?,
            self.get(&format!("{prefix}.bias"))?,
        ))
    }
}

pub(super) struct Linear {
    w: Tensor,
    b: Tensor,
}

impl Linear {
    pub(super) fn new(p: &Lookup, prefix: &str) -> Result<Self, NnError> {
        let (w, b) = p.pair(prefix)?;
        Ok(Self { w, b })
    }

    pub(super) fn forward(&self, x: &Tensor) -> Result<Tensor, NnError> {
        Ok(x.matmul(&self.w.t()?)?.broadcast_add(&self.b)?)
    }

    /// `∂x = ∂y · W` for a constant weight.
    pub(super) fn input_grad(&self, dy: &Tensor) -> Result<Tensor, NnError> {
        Ok(dy.matmul(&self.w)?)
    }

    /// Input features of the layer.
    pub(super) fn in_features(&self) -> Result<usize, NnError> {
        Ok(self.w.dim(1)?)
    }
}

/// A convolution (`transposed = false`) or transposed convolution with fixed stride and padding.
pub(super) struct Conv {
    w: Tensor,
    b: Tensor,
    stride: usize,
    padding: usize,
    transposed: bool,
    /// For a frozen network (no parameter records an autograd graph), the convolution weight in
    /// the packed layout of [`pack_conv1d_weight`], used whenever the input records none either.
    /// Same outputs, bit for bit; faster at the small batches of sampling.
    packed: Option<Tensor>,
    /// For a frozen network with Winograd kernels, the Winograd-transformed weight of a stride-1
    /// convolution with 2 to [`WINOGRAD_MAX_KERNEL`] taps, and the fewest outputs per item
    /// ([`ConvKernels::winograd_min_len`]) from which untracked inputs use it.
    winograd: Option<(WinogradConv1d, usize)>,
}

impl Conv {
    pub(super) fn new(
        p: &Lookup,
        prefix: &str,
        stride: usize,
        padding: usize,
    ) -> Result<Self, NnError> {
        let (w, b) = p.pair(prefix)?;
        let packed = if p.pack {
            Some(pack_conv1d_weight(&w)?)
        } else {
            None
        };
        let taps = w.dim(2)?;
        let winograd = match p.kernels.winograd_min_len() {
            Some(min_len) if stride == 1 && (2..=WINOGRAD_MAX_KERNEL).contains(&taps) => {
                Some((WinogradConv1d::new(&w, &b, padding)?, min_len))
            }
            _ => None,
        };
        Ok(Self {
            w,
            b,
            stride,
            padding,
            transposed: false,
            packed,
            winograd,
        })
    }

    /// A transposed convolution, which reads its weight with unit stride already and so keeps no
    /// packed copy.
    fn transposed(
        p: &Lookup,
        prefix: &str,
        stride: usize,
        padding: usize,
    ) -> Result<Self, NnError> {
        let (w, b) = p.pair(prefix)?;
        Ok(Self {
            w,
            b,
            stride,
            padding,
            transposed: true,
            packed: None,
            winograd: None,
        })
    }

    pub(super) fn forward(&self, x: &Tensor) -> Result<Tensor, NnError> {
        if self.transposed {
            return conv_transpose1d(x, &self.w, &self.b, self.stride, self.padding);
        }
        if let Some((wg, min_len)) = &self.winograd
            && !x.track_op()
            && wg.len_out(x.dim(1)?).is_some_and(|l| l >= *min_len)
        {
            return wg.forward(x);
        }
        match &self.packed {
            Some(packed) if !x.track_op() => {
                conv1d_frozen(x, &self.w, packed, &self.b, self.stride, self.padding)
            }
            _ => conv1d(x, &self.w, &self.b, self.stride, self.padding),
        }
    }

    /// The input gradient for a constant weight, from the output gradient `dy` of a forward pass
    /// over `len_in` rows ([`conv1d_input_grad`]). Transposed convolutions have none here.
    pub(super) fn input_grad(&self, dy: &Tensor, len_in: usize) -> Result<Tensor, NnError> {
        if self.transposed {
            return Err(NnError::Shape {
                op: "conv_transpose1d",
                problem: "no input-only gradient for a transposed convolution".into(),
            });
        }
        conv1d_input_grad(dy, &self.w, len_in, self.stride, self.padding)
    }
}

/// `Conv1d → GroupNorm → Mish`.
struct ConvBlock {
    conv: Conv,
    gamma: Tensor,
    beta: Tensor,
    groups: usize,
}

impl ConvBlock {
    fn new(p: &Lookup, prefix: &str, kernel: usize, groups: usize) -> Result<Self, NnError> {
        let (gamma, beta) = p.pair(&format!("{prefix}.block.2"))?;
        Ok(Self {
            conv: Conv::new(p, &format!("{prefix}.block.0"), 1, kernel / 2)?,
            gamma,
            beta,
            groups,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor, NnError> {
        Ok(self.forward_saved(x)?.0)
    }

    /// The output with what [`ConvBlock::input_grad`] needs: the convolution's output and the
    /// normalised values.
    fn forward_saved(&self, x: &Tensor) -> Result<(Tensor, BlockTrace), NnError> {
        let conv = self.conv.forward(x)?;
        let normed = group_norm(&conv, &self.gamma, &self.beta, self.groups, GROUP_NORM_EPS)?;
        let out = mish(&normed)?;
        Ok((
            out,
            BlockTrace {
                len_in: x.dim(1)?,
                conv,
                normed,
            },
        ))
    }

    /// `∂x` from `∂out` for constant weights.
    fn input_grad(&self, trace: &BlockTrace, dy: &Tensor) -> Result<Tensor, NnError> {
        let d_normed = mish_input_grad(&trace.normed, dy)?;
        let d_conv = group_norm_input_grad(
            &trace.conv,
            &self.gamma,
            &d_normed,
            self.groups,
            GROUP_NORM_EPS,
        )?;
        self.conv.input_grad(&d_conv, trace.len_in)
    }
}

/// A [`ConvBlock`]'s forward values kept for its input gradient.
struct BlockTrace {
    len_in: usize,
    conv: Tensor,
    normed: Tensor,
}

/// An [`Rtb`]'s forward values kept for its input gradient.
pub(super) struct RtbTrace {
    len_in: usize,
    block1: BlockTrace,
    block2: BlockTrace,
}

/// Residual temporal block.
pub(super) struct Rtb {
    block1: ConvBlock,
    block2: ConvBlock,
    time: Linear,
    residual: Option<Conv>,
}

impl Rtb {
    pub(super) fn new(
        p: &Lookup,
        prefix: &str,
        cfg: &UnetConfig,
        change: bool,
    ) -> Result<Self, NnError> {
        let residual = if change {
            Some(Conv::new(p, &format!("{prefix}.residual_conv"), 1, 0)?)
        } else {
            None
        };
        Ok(Self {
            block1: ConvBlock::new(p, &format!("{prefix}.blocks.0"), cfg.kernel, cfg.groups)?,
            block2: ConvBlock::new(p, &format!("{prefix}.blocks.1"), cfg.kernel, cfg.groups)?,
            time: Linear::new(p, &format!("{prefix}.time_mlp.1"))?,
            residual,
        })
    }

    /// `x`: `(batch, length, in)`; `mish_t`: `Mish(time embedding)`, `(batch, dim)`.
    pub(super) fn forward(&self, x: &Tensor, mish_t: &Tensor) -> Result<Tensor, NnError> {
        Ok(self.forward_saved(x, mish_t)?.0)
    }

    /// [`Rtb::forward`] with what [`Rtb::input_grad`] needs.
    pub(super) fn forward_saved(
        &self,
        x: &Tensor,
        mish_t: &Tensor,
    ) -> Result<(Tensor, RtbTrace), NnError> {
        let (batch, len_in, _) = x.dims3()?;
        let time = self.time.forward(mish_t)?;
        let channels = time.dim(1)?;
        let (h, block1) = self.block1.forward_saved(x)?;
        let h = h.broadcast_add(&time.reshape((batch, 1, channels))?)?;
        let (h, block2) = self.block2.forward_saved(&h)?;
        let res = match &self.residual {
            Some(conv) => conv.forward(x)?,
            None => x.clone(),
        };
        Ok((
            (h + res)?,
            RtbTrace {
                len_in,
                block1,
                block2,
            },
        ))
    }

    /// `∂x` from `∂out` for constant weights (the time embedding is not differentiated).
    pub(super) fn input_grad(&self, trace: &RtbTrace, dy: &Tensor) -> Result<Tensor, NnError> {
        let d_h = self.block2.input_grad(&trace.block2, dy)?;
        let d_x = self.block1.input_grad(&trace.block1, &d_h)?;
        let d_res = match &self.residual {
            Some(conv) => conv.input_grad(dy, trace.len_in)?,
            None => dy.clone(),
        };
        Ok((d_x + d_res)?)
    }
}

/// One resolution level: two RTBs and an optional resampler.
struct Level {
    rtb1: Rtb,
    rtb2: Rtb,
    resample: Option<Conv>,
}

/// Diffuser's temporal U-Net; see the module docs.
pub struct TemporalUnet {
    config: UnetConfig,
    kernels: ConvKernels,
    time1: Linear,
    time2: Linear,
    downs: Vec<Level>,
    mid1: Rtb,
    mid2: Rtb,
    ups: Vec<Level>,
    head_block: ConvBlock,
    head: Conv,
}

impl TemporalUnet {
    /// Builds the network over the given parameters (from [`super::ParamStore::tracked`] to train
    /// it, or [`super::ParamStore::detached`] for a frozen copy that records no autograd graph).
    /// A frozen copy keeps its convolution weights packed for the matrix products as well
    /// ([`pack_conv1d_weight`]; same outputs, bit for bit).
    ///
    /// # Errors
    /// [`NnError::Config`] for an invalid configuration; [`NnError::Param`] for a missing or
    /// misshapen parameter.
    pub fn new(config: &UnetConfig, params: &HashMap<String, Tensor>) -> Result<Self, NnError> {
        Self::build(config, params, true, ConvKernels::default())
    }

    /// [`TemporalUnet::new`] with the given kernels for a frozen network's convolutions (a
    /// trainable network uses im2col whatever is asked).
    ///
    /// # Errors
    /// As [`TemporalUnet::new`].
    pub fn with_kernels(
        config: &UnetConfig,
        params: &HashMap<String, Tensor>,
        kernels: ConvKernels,
    ) -> Result<Self, NnError> {
        Self::build(config, params, true, kernels)
    }

    /// [`TemporalUnet::new`] without packed weight copies, so that every convolution reads the
    /// PyTorch-layout weight as a trainable network does. The outputs are the same bits; this
    /// exists to show that (tests) and to time what packing saves (benchmarks).
    ///
    /// # Errors
    /// As [`TemporalUnet::new`].
    pub fn new_unpacked(
        config: &UnetConfig,
        params: &HashMap<String, Tensor>,
    ) -> Result<Self, NnError> {
        Self::build(config, params, false, ConvKernels::Im2col)
    }

    fn build(
        config: &UnetConfig,
        params: &HashMap<String, Tensor>,
        pack: bool,
        kernels: ConvKernels,
    ) -> Result<Self, NnError> {
        config.validate()?;
        check_params(config.param_specs(), params)?;
        // Packing, and with it the kernels, is decided once for the whole network: only when no
        // parameter is tracked.
        let pack = pack && params.values().all(|t| !t.track_op());
        let kernels = if pack { kernels } else { ConvKernels::Im2col };
        let p = Lookup {
            params,
            pack,
            kernels,
        };
        let widths = config.widths();
        let levels = widths.len() - 1;
        let mut downs = Vec::with_capacity(levels);
        for i in 0..levels {
            let resample = if i + 1 < levels {
                Some(Conv::new(&p, &format!("downs.{i}.2.conv"), 2, 1)?)
            } else {
                None
            };
            downs.push(Level {
                rtb1: Rtb::new(
                    &p,
                    &format!("downs.{i}.0"),
                    config,
                    widths[i] != widths[i + 1],
                )?,
                rtb2: Rtb::new(&p, &format!("downs.{i}.1"), config, false)?,
                resample,
            });
        }
        let mut ups = Vec::with_capacity(levels - 1);
        for (j, i) in (1..levels).rev().enumerate() {
            let up = Conv::transposed(&p, &format!("ups.{j}.2.conv"), 2, 1)?;
            ups.push(Level {
                rtb1: Rtb::new(
                    &p,
                    &format!("ups.{j}.0"),
                    config,
                    2 * widths[i + 1] != widths[i],
                )?,
                rtb2: Rtb::new(&p, &format!("ups.{j}.1"), config, false)?,
                resample: Some(up),
            });
        }
        Ok(Self {
            config: config.clone(),
            kernels,
            time1: Linear::new(&p, "time_mlp.1")?,
            time2: Linear::new(&p, "time_mlp.3")?,
            downs,
            mid1: Rtb::new(&p, "mid_block1", config, false)?,
            mid2: Rtb::new(&p, "mid_block2", config, false)?,
            ups,
            head_block: ConvBlock::new(&p, "final_conv.0", config.kernel, config.groups)?,
            head: Conv::new(&p, "final_conv.1", 1, 0)?,
        })
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &UnetConfig {
        &self.config
    }

    /// Whether the convolutions of this (frozen) network read packed weights; see
    /// [`pack_conv1d_weight`]. Decided for all of them at once, so the head stands for every one.
    pub fn uses_packed_weights(&self) -> bool {
        self.head.packed.is_some()
    }

    /// The kernels of this network's stride-1 convolutions: those it was built with for a
    /// frozen network, [`ConvKernels::Im2col`] for a trainable one or one built unpacked.
    pub fn kernels(&self) -> ConvKernels {
        self.kernels
    }

    /// Sinusoidal embedding of the integer steps `t`: `(batch, dim)`, sines then cosines, with
    /// frequencies `exp(−k·ln(10⁴)/(dim/2 − 1))`, computed in `f32` as the original does.
    pub fn time_embedding(&self, t: &[usize]) -> Result<Tensor, NnError> {
        sinusoidal_embedding(self.config.dim, t)
    }

    /// Denoises a `(batch, horizon, transition)` batch at steps `t` (one per item); returns the same
    /// shape.
    ///
    /// # Errors
    /// [`NnError::Shape`] when the input is not `(batch, horizon, transition)` or `t` has the wrong
    /// length; [`NnError::Horizon`] when the horizon is not a multiple of
    /// [`UnetConfig::horizon_divisor`].
    pub fn forward(&self, x: &Tensor, t: &[usize]) -> Result<Tensor, NnError> {
        let (batch, horizon, width) = x.dims3().map_err(|_| NnError::Shape {
            op: "temporal_unet",
            problem: format!(
                "input must be (batch, horizon, transition), got {:?}",
                x.dims()
            ),
        })?;
        if width != self.config.transition_dim || t.len() != batch {
            return Err(NnError::Shape {
                op: "temporal_unet",
                problem: format!(
                    "input {:?} with {} steps: expected (batch, horizon, {}) and one step per item",
                    x.dims(),
                    t.len(),
                    self.config.transition_dim
                ),
            });
        }
        self.config.check_horizon(horizon)?;
        let emb = self.time_embedding(t)?;
        let temb = self.time2.forward(&mish(&self.time1.forward(&emb)?)?)?;
        let mish_t = mish(&temb)?;
        let mut h = x.clone();
        let mut skips = Vec::with_capacity(self.downs.len());
        for level in &self.downs {
            h = level.rtb1.forward(&h, &mish_t)?;
            h = level.rtb2.forward(&h, &mish_t)?;
            skips.push(h.clone());
            if let Some(down) = &level.resample {
                h = down.forward(&h)?;
            }
        }
        h = self.mid1.forward(&h, &mish_t)?;
        h = self.mid2.forward(&h, &mish_t)?;
        for level in &self.ups {
            let skip = skips.pop().expect("one skip per down level");
            h = Tensor::cat(&[&h, &skip], 2)?;
            h = level.rtb1.forward(&h, &mish_t)?;
            h = level.rtb2.forward(&h, &mish_t)?;
            if let Some(up) = &level.resample {
                h = up.forward(&h)?;
            }
        }
        self.head.forward(&self.head_block.forward(&h)?)
    }
}

/// Sinusoidal embedding of the integer steps `t` with `dim` features: `(batch, dim)`, sines then
/// cosines, frequencies `exp(−k·ln(10⁴)/(dim/2 − 1))`, in `f32` as Diffuser computes it.
pub(super) fn sinusoidal_embedding(dim: usize, t: &[usize]) -> Result<Tensor, NnError> {
    let half = dim / 2;
    let scale = (10000f32).ln() / (half - 1) as f32;
    let freqs: Vec<f32> = (0..half).map(|k| (k as f32 * -scale).exp()).collect();
    let mut data = Vec::with_capacity(t.len() * 2 * half);
    for &step in t {
        let args = freqs.iter().map(|f| step as f32 * f);
        data.extend(args.clone().map(f32::sin));
        data.extend(args.map(f32::cos));
    }
    Ok(Tensor::from_vec(
        data,
        (t.len(), 2 * half),
        &candle_core::Device::Cpu,
    )?)
}

/// Checks that `params` holds every parameter of `specs` with its shape.
///
/// # Errors
/// [`NnError::Param`] naming the first missing or misshapen parameter.
pub(super) fn check_params(
    specs: Vec<ParamSpec>,
    params: &HashMap<String, Tensor>,
) -> Result<(), NnError> {
    for spec in specs {
        let problem = match params.get(&spec.name) {
            Some(t) if t.dims() == spec.shape.as_slice() => continue,
            Some(t) => format!("shape {:?}, expected {:?}", t.dims(), spec.shape),
            None => "missing".into(),
        };
        return Err(NnError::Param {
            name: spec.name,
            problem,
        });
    }
    Ok(())
}
