//! Fused affine group normalisation, channels last. For a `(batch, length, channels)` input split
//! into `groups` equal channel groups, each (batch item, group) block is normalised by its own mean
//! and biased variance over length × channels-in-group: `y = (x − μ)/√(σ² + eps) · γ[c] + β[c]`.
//! This is PyTorch's `GroupNorm(groups, channels, eps, affine=True)`.
//!
//! Statistics are accumulated in `f64` (two passes: mean, then squared deviations), which keeps the
//! variance accurate for any offset. The backward pass reuses the forward pass's statistics and
//! applies the closed form
//! `∂x = rstd · (∂x̂ − mean(∂x̂) − x̂ · mean(∂x̂ · x̂))` with `∂x̂ = ∂y · γ`. Batch items are processed in
//! parallel; the per-item partial sums of `∂γ` and `∂β` are added in batch order.

use std::sync::OnceLock;

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::NnError;
use super::cpu::{min_len, storage_slice, tensor_from, widest, with_slice};

/// Group normalisation as a candle op; inputs `x`, `gamma`, `beta`.
struct GroupNorm {
    len: usize,
    channels: usize,
    groups: usize,
    eps: f64,
    /// Every batch item's statistics from the forward pass, for the backward pass (the same
    /// values it would recompute). Dropped with the op when no gradient is tracked.
    saved: OnceLock<Vec<Stats>>,
}

/// Mean and reciprocal standard deviation of the group of every channel, for one batch item.
struct Stats {
    mean: Vec<f64>,
    rstd: Vec<f64>,
}

impl GroupNorm {
    fn new(len: usize, channels: usize, groups: usize, eps: f64) -> Self {
        Self {
            len,
            channels,
            groups,
            eps,
            saved: OnceLock::new(),
        }
    }

    #[inline(always)]
    fn per_group(&self) -> usize {
        self.channels / self.groups
    }

    /// Per-channel sums over the length of one batch item, `Σ_l (x[l, c] − centre[c])²` when
    /// squaring, `Σ_l x[l, c]` otherwise, in `f64`.
    #[inline(always)]
    fn channel_sums(&self, item: &[f32], centre: Option<&[f64]>) -> Vec<f64> {
        let mut acc = vec![0f64; self.channels];
        for row in item.chunks_exact(self.channels) {
            match centre {
                Some(m) => {
                    for ((a, &v), &m) in acc.iter_mut().zip(row).zip(m) {
                        let d = f64::from(v) - m;
                        *a += d * d;
                    }
                }
                None => {
                    for (a, &v) in acc.iter_mut().zip(row) {
                        *a += f64::from(v);
                    }
                }
            }
        }
        acc
    }

    /// Group totals of per-channel values, spread back to one value per channel.
    #[inline(always)]
    fn per_channel_group_total(&self, per_channel: &[f64]) -> Vec<f64> {
        let pg = self.per_group();
        per_channel
            .chunks_exact(pg)
            .flat_map(|g| std::iter::repeat_n(g.iter().sum::<f64>(), pg))
            .collect()
    }

    /// Mean and reciprocal standard deviation of each channel's group, for one batch item.
    #[inline(always)]
    fn stats(&self, item: &[f32]) -> Stats {
        let n = (self.len * self.per_group()) as f64;
        let mean: Vec<f64> = self
            .per_channel_group_total(&self.channel_sums(item, None))
            .into_iter()
            .map(|s| s / n)
            .collect();
        let rstd = self
            .per_channel_group_total(&self.channel_sums(item, Some(&mean)))
            .into_iter()
            .map(|s| 1.0 / (s / n + self.eps).sqrt())
            .collect();
        Stats { mean, rstd }
    }

    fn forward(&self, x: &[f32], gamma: &[f32], beta: &[f32]) -> Vec<f32> {
        let block = self.len * self.channels;
        let mut y = vec![0f32; x.len()];
        let stats: Vec<Stats> = y
            .par_chunks_mut(block)
            .zip(x.par_chunks(block))
            .with_min_len(min_len(x.len() / block.max(1), x.len()))
            .map(|(out, item)| forward_item_wide(self, out, item, gamma, beta))
            .collect();
        // Only the first forward pass of an op runs, so the slot is always empty here.
        let _ = self.saved.set(stats);
        y
    }

    /// Normalises one batch item into `out` and returns its statistics.
    #[inline(always)]
    fn forward_item(&self, out: &mut [f32], item: &[f32], gamma: &[f32], beta: &[f32]) -> Stats {
        let s = self.stats(item);
        let mean: Vec<f32> = s.mean.iter().map(|&m| m as f32).collect();
        let scale: Vec<f32> = s
            .rstd
            .iter()
            .zip(gamma)
            .map(|(&r, &g)| r as f32 * g)
            .collect();
        for (orow, irow) in out
            .chunks_exact_mut(self.channels)
            .zip(item.chunks_exact(self.channels))
        {
            // Zipped rather than indexed, so that no bounds check keeps the loop from vectorising.
            let params = mean.iter().zip(&scale).zip(beta);
            for ((o, &v), ((&m, &k), &b)) in orow.iter_mut().zip(irow).zip(params) {
                *o = (v - m) * k + b;
            }
        }
        s
    }

    /// Gradient of one batch item: writes `∂x` and returns its `(∂γ, ∂β)` partial sums.
    #[inline(always)]
    fn backward_item(
        &self,
        s: &Stats,
        item: &[f32],
        dy: &[f32],
        gamma: &[f32],
        dx: &mut [f32],
    ) -> (Vec<f64>, Vec<f64>) {
        let n = (self.len * self.per_group()) as f64;
        let channels = self.channels;
        // Σ_l ∂y·(x − μ) and Σ_l ∂y per channel; x̂ = (x − μ)·rstd.
        let mut dyx = vec![0f64; channels];
        let mut dbeta = vec![0f64; channels];
        for (xrow, grow) in item.chunks_exact(channels).zip(dy.chunks_exact(channels)) {
            for c in 0..channels {
                let g = f64::from(grow[c]);
                dyx[c] += g * (f64::from(xrow[c]) - s.mean[c]);
                dbeta[c] += g;
            }
        }
        let dgamma: Vec<f64> = dyx.iter().zip(&s.rstd).map(|(d, r)| d * r).collect();
        let gamma64: Vec<f64> = gamma.iter().map(|&g| f64::from(g)).collect();
        let weighted = |v: &[f64]| -> Vec<f64> {
            let prod: Vec<f64> = v.iter().zip(&gamma64).map(|(a, g)| a * g).collect();
            self.per_channel_group_total(&prod)
                .into_iter()
                .map(|t| t / n)
                .collect()
        };
        // mean(∂x̂) and mean(∂x̂·x̂) over the group, with ∂x̂ = ∂y·γ.
        let m1 = weighted(&dbeta);
        let m2 = weighted(&dgamma);
        // ∂x = rstd·(∂y·γ − m1) − (x − μ)·rstd²·m2.
        let a: Vec<f64> = s.rstd.iter().zip(&gamma64).map(|(r, g)| r * g).collect();
        let b: Vec<f64> = s.rstd.iter().zip(&m1).map(|(r, m)| r * m).collect();
        let k: Vec<f64> = s.rstd.iter().zip(&m2).map(|(r, m)| r * r * m).collect();
        for ((orow, xrow), grow) in dx
            .chunks_exact_mut(channels)
            .zip(item.chunks_exact(channels))
            .zip(dy.chunks_exact(channels))
        {
            for c in 0..channels {
                let centred = f64::from(xrow[c]) - s.mean[c];
                orow[c] = (a[c] * f64::from(grow[c]) - b[c] - centred * k[c]) as f32;
            }
        }
        (dgamma, dbeta)
    }
}

widest!(forward_item_wide, GroupNorm::forward_item, (gn: &GroupNorm, out: &mut [f32], item: &[f32], gamma: &[f32], beta: &[f32]) -> Stats);
widest!(backward_item_wide, GroupNorm::backward_item, (gn: &GroupNorm, s: &Stats, item: &[f32], dy: &[f32], gamma: &[f32], dx: &mut [f32]) -> (Vec<f64>, Vec<f64>));

impl CustomOp3 for GroupNorm {
    fn name(&self) -> &'static str {
        "g2sd-group-norm"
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
        );
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let block = self.len * self.channels;
        with_slice(grad, |dy| {
            with_slice(x, |xs| {
                with_slice(gamma, |gs| {
                    let mut dx = vec![0f32; xs.len()];
                    // candle records an op only after running its forward pass.
                    let stats = self.saved.get().ok_or_else(|| {
                        candle_core::Error::Msg(
                            "group norm backward pass without its forward pass".into(),
                        )
                    })?;
                    let partials: Vec<(Vec<f64>, Vec<f64>)> = dx
                        .par_chunks_mut(block)
                        .zip(xs.par_chunks(block).zip(dy.par_chunks(block)))
                        .zip(stats.par_iter())
                        .with_min_len(min_len(xs.len() / block.max(1), xs.len()))
                        .map(|((out, (item, g)), s)| backward_item_wide(self, s, item, g, gs, out))
                        .collect();
                    let mut dgamma = vec![0f64; self.channels];
                    let mut dbeta = vec![0f64; self.channels];
                    for (pg, pb) in &partials {
                        for c in 0..self.channels {
                            dgamma[c] += pg[c];
                            dbeta[c] += pb[c];
                        }
                    }
                    let to_f32 = |v: Vec<f64>| v.into_iter().map(|a| a as f32).collect();
                    Ok((
                        Some(tensor_from(dx, x, x.dims())?),
                        Some(tensor_from(to_f32(dgamma), gamma, gamma.dims())?),
                        Some(tensor_from(to_f32(dbeta), beta, beta.dims())?),
                    ))
                })
            })
        })
    }
}

/// Group normalisation of a `(batch, length, channels)` tensor with `groups` groups, per-channel
/// scale `gamma` and shift `beta` (both `(channels)`), and `eps` added to the variance (PyTorch's
/// default is 1e-5). Differentiable in all three inputs.
///
/// # Errors
/// [`NnError::Shape`] when `x` is not rank 3, `groups` does not divide the channel count, or
/// `gamma`/`beta` are not `(channels)`; [`NnError::Candle`] for a non-`f32` or non-CPU tensor.
pub fn group_norm(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    groups: usize,
    eps: f64,
) -> std::result::Result<Tensor, NnError> {
    let shape_error = |problem: String| NnError::Shape {
        op: "group_norm",
        problem,
    };
    let (_, len, channels) = x.dims3().map_err(|_| {
        shape_error(format!(
            "input must be (batch, length, channels), got {:?}",
            x.dims()
        ))
    })?;
    if groups == 0 || channels % groups != 0 || len == 0 {
        return Err(shape_error(format!(
            "{channels} channels cannot be split into {groups} equal groups over length {len}"
        )));
    }
    if gamma.dims() != [channels] || beta.dims() != [channels] {
        return Err(shape_error(format!(
            "gamma {:?} and beta {:?} must both be ({channels})",
            gamma.dims(),
            beta.dims()
        )));
    }
    let op = GroupNorm::new(len, channels, groups, eps);
    Ok(x.contiguous()?
        .apply_op3(&gamma.contiguous()?, &beta.contiguous()?, op)?)
}

/// The input gradient of [`group_norm`] alone, for constant `gamma`: `∂x` of the output
/// gradient `dy` at the input `x`. The statistics are recomputed (the forward pass's values) and
/// the closed form is the backward pass's own, so the bits are those of [`group_norm`]'s
/// gradient; no autograd graph is built.
///
/// # Errors
/// As [`group_norm`], and [`NnError::Shape`] when `dy` is not of the shape of `x`.
pub(crate) fn group_norm_input_grad(
    x: &Tensor,
    gamma: &Tensor,
    dy: &Tensor,
    groups: usize,
    eps: f64,
) -> std::result::Result<Tensor, NnError> {
    let (_, len, channels) = x.dims3().map_err(|_| NnError::Shape {
        op: "group_norm",
        problem: format!(
            "input must be (batch, length, channels), got {:?}",
            x.dims()
        ),
    })?;
    if groups == 0 || channels % groups != 0 || gamma.dims() != [channels] || dy.dims() != x.dims()
    {
        return Err(NnError::Shape {
            op: "group_norm",
            problem: format!(
                "gradient {:?}, input {:?}, gamma {:?} with {groups} groups do not fit",
                dy.dims(),
                x.dims(),
                gamma.dims()
            ),
        });
    }
    let op = GroupNorm::new(len, channels, groups, eps);
    let (x, gamma, dy) = (x.contiguous()?, gamma.contiguous()?, dy.contiguous()?);
    let block = len * channels;
    let dx = with_slice(&x, |xs| {
        with_slice(&gamma, |gs| {
            with_slice(&dy, |g| {
                let mut dx = vec![0f32; xs.len()];
                dx.par_chunks_mut(block)
                    .zip(xs.par_chunks(block).zip(g.par_chunks(block)))
                    .with_min_len(min_len(xs.len() / block.max(1), xs.len()))
                    .for_each(|(out, (item, gi))| {
                        let stats = op.stats(item);
                        backward_item_wide(&op, &stats, item, gi, gs, out);
                    });
                tensor_from(dx, &x, x.dims())
            })
        })
    })?;
    Ok(dx)
}

#[cfg(test)]
mod tests {
    use super::{GroupNorm, backward_item_wide, forward_item_wide};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::sync::OnceLock;

    fn bits32(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    fn bits64(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The wide (run-time dispatched) per-item kernels give the bits of the same kernels compiled
    /// for the baseline target, forward and backward, over shapes up to the U-Net's widths and
    /// inputs with a large common offset (where the two-pass variance matters).
    #[test]
    fn wide_kernels_give_the_bits_of_the_baseline_kernels() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for (len, channels, groups) in [(1, 8, 8), (7, 16, 8), (32, 64, 8), (48, 256, 8), (5, 6, 3)]
        {
            let gn = GroupNorm {
                len,
                channels,
                groups,
                eps: 1e-5,
                saved: OnceLock::new(),
            };
            let n = len * channels;
            let mut draw = |scale: f32, offset: f32| -> Vec<f32> {
                (0..n)
                    .map(|_| offset + scale * rng.random_range(-1.0f32..1.0))
                    .collect()
            };
            let item = draw(3.0, 40.0);
            let dy = draw(1.0, 0.0);
            let gamma: Vec<f32> = draw(1.0, 1.0)[..channels].to_vec();
            let beta: Vec<f32> = draw(1.0, 0.0)[..channels].to_vec();
            let (mut wide, mut base) = (vec![0f32; n], vec![0f32; n]);
            let sw = forward_item_wide(&gn, &mut wide, &item, &gamma, &beta);
            let sb = gn.forward_item(&mut base, &item, &gamma, &beta);
            assert_eq!(bits32(&wide), bits32(&base), "forward {len}x{channels}");
            assert_eq!(bits64(&sw.mean), bits64(&sb.mean));
            assert_eq!(bits64(&sw.rstd), bits64(&sb.rstd));
            let pw = backward_item_wide(&gn, &sb, &item, &dy, &gamma, &mut wide);
            let pb = gn.backward_item(&sb, &item, &dy, &gamma, &mut base);
            assert_eq!(bits32(&wide), bits32(&base), "backward {len}x{channels}");
            assert_eq!(bits64(&pw.0), bits64(&pb.0));
            assert_eq!(bits64(&pw.1), bits64(&pb.1));
        }
    }
}
