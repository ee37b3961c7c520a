//! Gradient and forward checks of the custom ops in `g2sd::nn` against independent `f64` references
//! written from the operations' definitions with plain loops.
//!
//! For every op and random small shapes, the `f32` forward must match the reference within a
//! forward-error bound, and the analytic gradient (candle's backward through our kernels) of the
//! loss `L = Σ r ⊙ y`, with fixed random `r`, must match a fourth-order central finite difference of
//! the `f64` reference loss. Tolerances are rounding-error bounds, derived per op in the comments;
//! the unit roundoff of `f32` is `U = 2⁻²⁴`.

use crate::common;

use candle_core::{Device, Tensor, Var};
use g2sd::nn::{
    conv_transpose1d, conv1d, conv1d_frozen, group_norm, mish, mish_scalar, pack_conv1d_weight,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Unit roundoff of `f32`.
const U: f64 = 1.0 / 16_777_216.0;

/// Finite-difference step. The references are smooth on the sampled inputs; with the fourth-order
/// stencil the truncation error is `h⁴·|L⁽⁵⁾|/30` (about 1e−18 times the fifth derivative), and
/// the `f64` rounding error is about `1e−16·Σ|r·y|/h = 1e−12·Σ|r·y|`.
const H: f64 = 1e-4;

/// Allowance for the finite-difference error itself, relative to `1 + Σ|r·y|`: three orders of
/// magnitude above the estimate in [`H`]'s comment, and still far below the `f32` tolerances.
const FD_ALLOWANCE: f64 = 1e-9;

fn uniform(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

fn to_f64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

fn abs(v: &[f64]) -> Vec<f64> {
    v.iter().map(|x| x.abs()).collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Fourth-order central difference of `loss` with respect to every entry of input `which`.
fn fd_grad(inputs: &[Vec<f64>], which: usize, loss: &dyn Fn(&[Vec<f64>]) -> f64) -> Vec<f64> {
    (0..inputs[which].len())
        .map(|j| {
            let at = |delta: f64| {
                let mut p = inputs.to_vec();
                p[which][j] += delta;
                loss(&p)
            };
            (8.0 * (at(H) - at(-H)) - (at(2.0 * H) - at(-2.0 * H))) / (12.0 * H)
        })
        .collect()
}

/// The analytic gradients of `Σ r ⊙ op(inputs)` with respect to every input, and the forward output.
fn analytic(
    inputs: &[(Vec<f32>, Vec<usize>)],
    r: &[f32],
    op: &dyn Fn(&[Tensor]) -> Tensor,
) -> (Vec<f32>, Vec<Vec<f32>>) {
    let vars: Vec<Var> = inputs
        .iter()
        .map(|(v, d)| Var::from_vec(v.clone(), d.as_slice(), &Device::Cpu).unwrap())
        .collect();
    let tensors: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let y = op(&tensors);
    let rt = Tensor::from_slice(r, y.dims(), &Device::Cpu).unwrap();
    let grads = (&y * &rt).unwrap().sum_all().unwrap().backward().unwrap();
    let out = y.flatten_all().unwrap().to_vec1().unwrap();
    let g = vars
        .iter()
        .map(|v| {
            grads
                .get(v.as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        })
        .collect();
    (out, g)
}

/// Largest ratio |a − b| / tol over the entries; ≤ 1 means within tolerance.
fn worst(a: &[f32], b: &[f64], tol: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    assert_eq!(a.len(), tol.len());
    a.iter()
        .zip(b)
        .zip(tol)
        .map(|((&x, &y), &t)| (f64::from(x) - y).abs() / t)
        .fold(0.0, f64::max)
}

// ---------------------------------------------------------------------------------------------
// References, channels last: x (B, L, C).

#[derive(Clone, Copy, Debug)]
struct ConvShape {
    b: usize,
    l: usize,
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    p: usize,
}

impl ConvShape {
    fn lout(&self) -> usize {
        (self.l + 2 * self.p - self.k) / self.s + 1
    }
    fn lout_t(&self) -> usize {
        (self.l - 1) * self.s + self.k - 2 * self.p
    }
}

/// PyTorch's Conv1d: y[b, l, o] = bias[o] + Σ_{c,k} w[o, c, k]·x[b, l·s + k − p, c].
fn conv_ref(sh: &ConvShape, x: &[f64], w: &[f64], bias: &[f64]) -> Vec<f64> {
    let lo = sh.lout();
    let mut y = vec![0.0; sh.b * lo * sh.cout];
    for b in 0..sh.b {
        for l in 0..lo {
            for o in 0..sh.cout {
                let mut acc = bias[o];
                for c in 0..sh.cin {
                    for k in 0..sh.k {
                        let j = (l * sh.s + k) as isize - sh.p as isize;
                        if j >= 0 && (j as usize) < sh.l {
                            acc += w[(o * sh.cin + c) * sh.k + k]
                                * x[(b * sh.l + j as usize) * sh.cin + c];
                        }
                    }
                }
                y[(b * lo + l) * sh.cout + o] = acc;
            }
        }
    }
    y
}

/// PyTorch's ConvTranspose1d, weight (in, out, k): y[b, l·s + k − p, o] += w[c, o, k]·x[b, l, c].
fn conv_t_ref(sh: &ConvShape, x: &[f64], w: &[f64], bias: &[f64]) -> Vec<f64> {
    let lo = sh.lout_t();
    let mut y = vec![0.0; sh.b * lo * sh.cout];
    for b in 0..sh.b {
        for j in 0..lo {
            for o in 0..sh.cout {
                y[(b * lo + j) * sh.cout + o] = bias[o];
            }
        }
        for l in 0..sh.l {
            for c in 0..sh.cin {
                for o in 0..sh.cout {
                    for k in 0..sh.k {
                        let j = (l * sh.s + k) as isize - sh.p as isize;
                        if j >= 0 && (j as usize) < lo {
                            y[(b * lo + j as usize) * sh.cout + o] +=
                                w[(c * sh.cout + o) * sh.k + k] * x[(b * sh.l + l) * sh.cin + c];
                        }
                    }
                }
            }
        }
    }
    y
}

/// A reference implementation `(x, weight, bias) → y`.
type Reference<'a> = dyn Fn(&[f64], &[f64], &[f64]) -> Vec<f64> + 'a;

/// Checks forward and gradients of a bilinear op (conv or transposed conv). Its forward and every
/// gradient entry are sums of at most `n` products; the standard bound for a sum of `n` rounded
/// products, `|fl(Σ) − Σ| ≤ n·U·Σ|terms|/(1 − n·U)`, is applied with `2n·U` (covering the final
/// rounding and the bias addition), where `Σ|terms|` is the same op evaluated on absolute values
/// (forward) or the gradient of the absolute-valued loss (gradients). Returns the worst ratio.
fn check_bilinear(
    inputs: &[(Vec<f32>, Vec<usize>)],
    reference: &Reference<'_>,
    op: &dyn Fn(&[Tensor]) -> Tensor,
    n_terms: usize,
    seed: u64,
    sabotage: bool,
) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let p64: Vec<Vec<f64>> = inputs.iter().map(|(v, _)| to_f64(v)).collect();
    let y_ref = reference(&p64[0], &p64[1], &p64[2]);
    let r = uniform(&mut rng, y_ref.len(), 1.0);
    let r64 = to_f64(&r);
    let (y, mut grads) = analytic(inputs, &r, op);
    if sabotage {
        // A classic indexing bug: taps 0 and 1 of the weight gradient swapped.
        let k = inputs[1].1[2];
        for chunk in grads[1].chunks_mut(k) {
            chunk.swap(0, 1);
        }
    }
    let bound = 2.0 * n_terms as f64 * U;
    let y_abs = reference(&abs(&p64[0]), &abs(&p64[1]), &abs(&p64[2]));
    let fwd_tol: Vec<f64> = y_abs.iter().map(|s| bound * s + 1e-30).collect();
    let mut ratio = worst(&y, &y_ref, &fwd_tol);
    let loss = |p: &[Vec<f64>]| dot(&r64, &reference(&p[0], &p[1], &p[2]));
    let abs_p: Vec<Vec<f64>> = p64.iter().map(|v| abs(v)).collect();
    let r_abs = abs(&r64);
    let abs_loss = |p: &[Vec<f64>]| dot(&r_abs, &reference(&p[0], &p[1], &p[2]));
    let scale = 1.0 + dot(&r_abs, &y_abs);
    for (i, g) in grads.iter().enumerate() {
        let fd = fd_grad(&p64, i, &loss);
        let s = fd_grad(&abs_p, i, &abs_loss);
        let tol: Vec<f64> = s.iter().map(|s| bound * s + FD_ALLOWANCE * scale).collect();
        ratio = ratio.max(worst(g, &fd, &tol));
    }
    ratio
}

fn conv_inputs(sh: &ConvShape, seed: u64, transposed: bool) -> Vec<(Vec<f32>, Vec<usize>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let wdims = if transposed {
        vec![sh.cin, sh.cout, sh.k]
    } else {
        vec![sh.cout, sh.cin, sh.k]
    };
    vec![
        (
            uniform(&mut rng, sh.b * sh.l * sh.cin, 1.0),
            vec![sh.b, sh.l, sh.cin],
        ),
        (uniform(&mut rng, sh.cout * sh.cin * sh.k, 1.0), wdims),
        (uniform(&mut rng, sh.cout, 1.0), vec![sh.cout]),
    ]
}

fn check_conv(sh: ConvShape, seed: u64, sabotage: bool) -> f64 {
    let inputs = conv_inputs(&sh, seed, false);
    // Longest sum: a forward entry has cin·k + 1 terms, ∂x at most cout·k, ∂w and ∂bias b·lout.
    let n = (sh.cin * sh.k + 1)
        .max(sh.cout * sh.k)
        .max(sh.b * sh.lout());
    check_bilinear(
        &inputs,
        &|x, w, b| conv_ref(&sh, x, w, b),
        &|t| conv1d(&t[0], &t[1], &t[2], sh.s, sh.p).unwrap(),
        n,
        seed,
        sabotage,
    )
}

fn check_conv_t(sh: ConvShape, seed: u64) -> f64 {
    let inputs = conv_inputs(&sh, seed, true);
    // A forward entry gathers at most cin·k products + bias; ∂x sums cout·k, ∂w b·l, ∂bias b·lout.
    let n = (sh.cin * sh.k + 1)
        .max(sh.cout * sh.k)
        .max(sh.b * sh.l)
        .max(sh.b * sh.lout_t());
    check_bilinear(
        &inputs,
        &|x, w, b| conv_t_ref(&sh, x, w, b),
        &|t| conv_transpose1d(&t[0], &t[1], &t[2], sh.s, sh.p).unwrap(),
        n,
        seed,
        false,
    )
}

fn conv_shape() -> impl Strategy<Value = ConvShape> {
    (
        1usize..4,
        1usize..10,
        1usize..6,
        1usize..6,
        1usize..6,
        1usize..4,
        0usize..3,
    )
        .prop_filter_map(
            "kernel must fit the padded signal",
            |(b, l, cin, cout, k, s, p)| {
                let sh = ConvShape {
                    b,
                    l,
                    cin,
                    cout,
                    k,
                    s,
                    p,
                };
                (l + 2 * p >= k).then_some(sh)
            },
        )
}

fn conv_t_shape() -> impl Strategy<Value = ConvShape> {
    (
        1usize..4,
        1usize..8,
        1usize..6,
        1usize..6,
        1usize..6,
        1usize..4,
        0usize..3,
    )
        .prop_filter_map("output must be non-empty", |(b, l, cin, cout, k, s, p)| {
            let sh = ConvShape {
                b,
                l,
                cin,
                cout,
                k,
                s,
                p,
            };
            ((l - 1) * s + k > 2 * p).then_some(sh)
        })
}

proptest! {
    #![proptest_config(common::property_config(48))]

    #[test]
    fn conv1d_matches_reference(sh in conv_shape(), seed in any::<u64>()) {
        let ratio = check_conv(sh, seed, false);
        prop_assert!(ratio <= 1.0, "{sh:?}: worst error/tolerance {ratio}");
    }

    #[test]
    fn conv_transpose1d_matches_reference(sh in conv_t_shape(), seed in any::<u64>()) {
        let ratio = check_conv_t(sh, seed);
        prop_assert!(ratio <= 1.0, "{sh:?}: worst error/tolerance {ratio}");
    }
}

/// Shapes for the packed-weight convolution, up to the U-Net's sizes, so that the matrix product
/// runs through the gemm kernel's blocked paths as well as its small-matrix ones.
fn packed_shape() -> impl Strategy<Value = ConvShape> {
    (
        1usize..9,
        4usize..48,
        1usize..80,
        1usize..80,
        prop::sample::select(vec![1usize, 3, 5]),
        1usize..3,
        0usize..3,
    )
        .prop_map(|(b, l, cin, cout, k, s, p)| ConvShape {
            b,
            l,
            cin,
            cout,
            k,
            s,
            p: p.min(k / 2),
        })
}

proptest! {
    #![proptest_config(common::property_config(24))]

    /// The packed layout changes how the weight is read, not what is summed or in which order:
    /// the outputs are the same bits.
    #[test]
    fn packed_conv1d_equals_conv1d_bit_for_bit(sh in packed_shape(), seed in any::<u64>()) {
        let inputs = conv_inputs(&sh, seed, false);
        let t: Vec<Tensor> = inputs
            .iter()
            .map(|(v, d)| Tensor::from_vec(v.clone(), d.as_slice(), &Device::Cpu).unwrap())
            .collect();
        let plain = conv1d(&t[0], &t[1], &t[2], sh.s, sh.p).unwrap();
        let packed_w = pack_conv1d_weight(&t[1]).unwrap();
        prop_assert_eq!(packed_w.dims(), &[sh.cin * sh.k, sh.cout]);
        let packed = conv1d_frozen(&t[0], &t[1], &packed_w, &t[2], sh.s, sh.p).unwrap();
        let a: Vec<u32> = plain.flatten_all().unwrap().to_vec1::<f32>().unwrap()
            .iter().map(|v| v.to_bits()).collect();
        let b: Vec<u32> = packed.flatten_all().unwrap().to_vec1::<f32>().unwrap()
            .iter().map(|v| v.to_bits()).collect();
        prop_assert_eq!(plain.dims(), packed.dims());
        prop_assert!(a == b, "{sh:?}: packed and plain convolutions differ");
    }
}

#[test]
fn packed_conv1d_refuses_backward_and_bad_shapes() {
    // 64 rows × 8 outputs: large enough for the packed layout.
    let sh = ConvShape {
        b: 4,
        l: 16,
        cin: 3,
        cout: 8,
        k: 5,
        s: 1,
        p: 2,
    };
    let inputs = conv_inputs(&sh, 7, false);
    let tensor = |i: usize| {
        Tensor::from_vec(inputs[i].0.clone(), inputs[i].1.as_slice(), &Device::Cpu).unwrap()
    };
    let (x, w, b) = (tensor(0), tensor(1), tensor(2));
    let packed = pack_conv1d_weight(&w).unwrap();
    assert!(conv1d_frozen(&x, &w, &packed, &b, 1, 2).is_ok());
    // An input tracked for gradients is refused, with the way to train named.
    let tracked = Var::from_tensor(&x).unwrap();
    let err = conv1d_frozen(tracked.as_tensor(), &w, &packed, &b, 1, 2)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no backward pass") && err.contains("tracked"),
        "{err}"
    );
    // A packed weight that is not this weight's shape is refused by name.
    let err = conv1d_frozen(&x, &w, &packed.t().unwrap(), &b, 1, 2)
        .unwrap_err()
        .to_string();
    assert!(err.contains("packed weight"), "{err}");
}

#[test]
fn upsampler_shape_doubles_length() {
    let sh = ConvShape {
        b: 2,
        l: 5,
        cin: 3,
        cout: 4,
        k: 4,
        s: 2,
        p: 1,
    };
    assert_eq!(sh.lout_t(), 10);
    let ratio = check_conv_t(sh, 7);
    assert!(ratio <= 1.0, "worst error/tolerance {ratio}");
}

#[test]
fn gradient_check_rejects_swapped_weight_taps() {
    // Power control: the same comparison must fail when the weight gradient has a plausible bug.
    let sh = ConvShape {
        b: 2,
        l: 7,
        cin: 3,
        cout: 4,
        k: 3,
        s: 1,
        p: 1,
    };
    assert!(check_conv(sh, 11, false) <= 1.0);
    assert!(check_conv(sh, 11, true) > 1.0);
}

// ---------------------------------------------------------------------------------------------
// Group norm.

#[derive(Clone, Copy, Debug)]
struct GnShape {
    b: usize,
    l: usize,
    c: usize,
    g: usize,
}

const EPS: f64 = 1e-5;

/// PyTorch's GroupNorm: per (item, group), y = (x − μ)/√(σ² + eps)·γ + β with the biased variance.
/// Also returns the group statistics (μ, rstd) per (item, group).
fn gn_ref(sh: &GnShape, x: &[f64], gamma: &[f64], beta: &[f64]) -> (Vec<f64>, Vec<(f64, f64)>) {
    let pg = sh.c / sh.g;
    let n = (sh.l * pg) as f64;
    let mut y = vec![0.0; x.len()];
    let mut stats = Vec::new();
    for b in 0..sh.b {
        for g in 0..sh.g {
            let idx = |l: usize, c: usize| (b * sh.l + l) * sh.c + g * pg + c;
            let mut mean = 0.0;
            for l in 0..sh.l {
                for c in 0..pg {
                    mean += x[idx(l, c)];
                }
            }
            mean /= n;
            let mut var = 0.0;
            for l in 0..sh.l {
                for c in 0..pg {
                    var += (x[idx(l, c)] - mean).powi(2);
                }
            }
            let rstd = 1.0 / (var / n + EPS).sqrt();
            for l in 0..sh.l {
                for c in 0..pg {
                    let ch = g * pg + c;
                    y[idx(l, c)] = (x[idx(l, c)] - mean) * rstd * gamma[ch] + beta[ch];
                }
            }
            stats.push((mean, rstd));
        }
    }
    (y, stats)
}

fn check_gn(sh: GnShape, seed: u64) -> Result<f64, TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let offsets = uniform(&mut rng, sh.c, 2.0);
    let x: Vec<f32> = uniform(&mut rng, sh.b * sh.l * sh.c, 1.0)
        .into_iter()
        .enumerate()
        .map(|(i, v)| v + offsets[i % sh.c])
        .collect();
    let gamma = uniform(&mut rng, sh.c, 2.0);
    let beta = uniform(&mut rng, sh.c, 1.0);
    let inputs = vec![
        (x, vec![sh.b, sh.l, sh.c]),
        (gamma, vec![sh.c]),
        (beta, vec![sh.c]),
    ];
    let p64: Vec<Vec<f64>> = inputs.iter().map(|(v, _)| to_f64(v)).collect();
    let (y_ref, stats) = gn_ref(&sh, &p64[0], &p64[1], &p64[2]);
    // Nearly constant groups make the op ill-conditioned (rstd → 1/√eps) and finite differences
    // meaningless; a group standard deviation below 0.05 is rare for these inputs and skipped.
    prop_assume!(stats.iter().all(|&(_, rstd)| rstd < 20.0));
    let r = uniform(&mut rng, y_ref.len(), 1.0);
    let r64 = to_f64(&r);
    let (y, grads) = analytic(&inputs, &r, &|t| {
        group_norm(&t[0], &t[1], &t[2], sh.g, EPS).unwrap()
    });
    let pg = sh.c / sh.g;
    let group_of = |i: usize| (i / (sh.l * sh.c)) * sh.g + (i % sh.c) / pg;
    // Forward in f32 from f64 statistics: μ and rstd·γ are rounded once each (relative U), x − μ
    // once more, the product and the sum with β once each: at most 5 roundings of quantities bounded
    // by (|x| + |μ|)·rstd·|γ| + |β|; 8U of that bound covers them.
    let fwd_tol: Vec<f64> = (0..y.len())
        .map(|i| {
            let (mean, rstd) = stats[group_of(i)];
            let ch = i % sh.c;
            8.0 * U * ((p64[0][i].abs() + mean.abs()) * rstd * p64[1][ch].abs() + p64[2][ch].abs())
        })
        .collect();
    let mut ratio = worst(&y, &y_ref, &fwd_tol);
    // The backward pass computes in f64 from the f32 inputs and rounds each result once to f32, so
    // its error is U·|g| plus f64 rounding (~1e−16 relative to the terms). 4U·|g| + 1e−10 covers
    // both, and the finite-difference allowance covers the reference's own error.
    let loss = |p: &[Vec<f64>]| dot(&r64, &gn_ref(&sh, &p[0], &p[1], &p[2]).0);
    let scale = 1.0 + dot(&abs(&r64), &abs(&y_ref));
    for (i, g) in grads.iter().enumerate() {
        let fd = fd_grad(&p64, i, &loss);
        let tol: Vec<f64> = fd
            .iter()
            .map(|v| 4.0 * U * v.abs() + 1e-10 + FD_ALLOWANCE * scale)
            .collect();
        ratio = ratio.max(worst(g, &fd, &tol));
    }
    Ok(ratio)
}

fn gn_shape() -> impl Strategy<Value = GnShape> {
    (1usize..4, 1usize..7, 1usize..4, 1usize..4).prop_filter_map(
        "groups of at least 4 entries",
        |(b, l, pg, g)| {
            let sh = GnShape { b, l, c: pg * g, g };
            (l * pg >= 4).then_some(sh)
        },
    )
}

proptest! {
    #![proptest_config(common::property_config(48))]

    #[test]
    fn group_norm_matches_reference(sh in gn_shape(), seed in any::<u64>()) {
        let ratio = check_gn(sh, seed)?;
        prop_assert!(ratio <= 1.0, "{sh:?}: worst error/tolerance {ratio}");
    }
}

// ---------------------------------------------------------------------------------------------
// Mish.

/// Mish in f64 from its definition, x·tanh(ln(1 + eˣ)), and the two terms of its derivative
/// tanh(sp) and x·sech²(sp)·σ(x).
fn mish_ref(x: f64) -> (f64, f64, f64) {
    let sp = x.exp().ln_1p();
    let t = sp.tanh();
    let sigmoid = 1.0 / (1.0 + (-x).exp());
    (x * t, t, x * (1.0 - t * t) * sigmoid)
}

proptest! {
    #![proptest_config(common::property_config(48))]

    #[test]
    fn mish_matches_reference(n in 1usize..64, scale in 0.1f32..30.0, seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let x = uniform(&mut rng, n, scale);
        let r = uniform(&mut rng, n, 1.0);
        let (y, grads) = analytic(&[(x.clone(), vec![n])], &r, &|t| mish(&t[0]).unwrap());
        let x64 = to_f64(&x);
        let refs: Vec<(f64, f64, f64)> = x64.iter().map(|&v| mish_ref(v)).collect();
        // Forward: exp (within 2 ulp), then five multiplications, additions of positive numbers
        // and a division: a relative error of at most about 8U, so 16U·|y| (+1e−37 for underflow).
        let y_ref: Vec<f64> = refs.iter().map(|v| v.0).collect();
        let fwd_tol: Vec<f64> = y_ref.iter().map(|v| 16.0 * U * v.abs() + 1e-37).collect();
        let mut ratio = worst(&y, &y_ref, &fwd_tol);
        // Gradient: r·(t + x·sech²·σ), each term to about 10U relative; the terms may cancel, so
        // the bound is relative to their absolute sum: 16U·|r|·(|t| + |x·sech²·σ|).
        let loss = |p: &[Vec<f64>]| p[0].iter().zip(&r).map(|(&v, &w)| mish_ref(v).0 * f64::from(w)).sum::<f64>();
        let fd = fd_grad(std::slice::from_ref(&x64), 0, &loss);
        let lscale = 1.0 + y_ref.iter().zip(&r).map(|(a, &b)| (a * f64::from(b)).abs()).sum::<f64>();
        let tol: Vec<f64> = refs
            .iter()
            .zip(&r)
            .map(|(v, &w)| 16.0 * U * f64::from(w).abs() * (v.1.abs() + v.2.abs()) + FD_ALLOWANCE * lscale)
            .collect();
        ratio = ratio.max(worst(&grads[0], &fd, &tol));
        prop_assert!(ratio <= 1.0, "worst error/tolerance {ratio}");
    }
}

#[test]
fn mish_is_finite_and_exact_at_extremes() {
    let xs = [
        -1e30f32, -1e4, -200.0, -88.8, 20.0, 20.001, 88.8, 200.0, 1e4, 1e30,
    ];
    let (y, grads) = analytic(&[(xs.to_vec(), vec![xs.len()])], &[1.0; 10], &|t| {
        mish(&t[0]).unwrap()
    });
    for ((&x, &v), &g) in xs.iter().zip(&y).zip(&grads[0]) {
        assert!(
            v.is_finite() && g.is_finite(),
            "mish({x}) = {v}, mish'({x}) = {g}"
        );
        assert_eq!(v, mish_scalar(x));
        if x >= 20.0 {
            // Above 20 the factor tanh(softplus(x)) is 1 − O(e^{−2x}), below f32 resolution, and
            // the derivative 1 − O(x·e^{−2x}): both exact in f32.
            assert_eq!(v, x);
            assert_eq!(g, 1.0);
        } else {
            // Far below zero Mish and its derivative decay like x·eˣ: zero in f32 below −104 and
            // under 1e−36 in absolute value at −88.8 (a subnormal or zero).
            assert!(
                v.abs() < 1e-36 && g.abs() < 1e-36,
                "mish({x}) = {v}, mish'({x}) = {g}"
            );
        }
    }
}
