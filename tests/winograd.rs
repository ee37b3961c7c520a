//! Winograd convolution of frozen networks (`g2sd::nn::winograd`) and the panel product it runs on
//! (`g2sd::nn::panel`), against independent references:
//! - the F(m, r) matrices against the correlation's definition, in `f64`;
//! - the panel kernel against a scalar fused multiply-add loop, bit for bit;
//! - the `f32` convolution against an `f64` direct sum, within a rounding-error bound derived from
//!   the algorithm, with a must-fail control;
//! - a frozen U-Net with Winograd against the same network with im2col, and the same bits whatever
//!   the thread count.

use crate::common;

use candle_core::{Device, Tensor};
use g2sd::nn::panel::{PANEL, Panels, reference};
use g2sd::nn::winograd::{ToomCook, WINOGRAD_MIN_LEN, WINOGRAD_TILE, WinogradConv1d};
use g2sd::nn::{ConvKernels, ParamStore, TemporalUnet, UnetConfig, conv1d};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Unit roundoff of `f32`.
const U: f64 = 1.0 / 16_777_216.0;

fn uniform(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

/// Every F(m, r) with at most 8 points computes the correlation `y_i = Σ_k g_k d_{i+k}` exactly
/// in `f64`: the error allowed, `1e−12` of `Σ|g||d|`, is rounding of `f64` sums of at most 8
/// terms whose matrix entries stay below 2⁸ in size (many orders above `2⁻⁵³·8·2⁸`). Control: the
/// convolution (the kernel reversed) is not what the tiles compute.
#[test]
fn toom_cook_tiles_are_the_correlation() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for m in 1..=6 {
        for r in 1..=(9 - m).min(5) {
            let tc = ToomCook::new(m, r).unwrap();
            assert_eq!(tc.alpha(), m + r - 1);
            for _ in 0..20 {
                let g = uniform(&mut rng, r, 1.0);
                let d = uniform(&mut rng, tc.alpha(), 1.0);
                let y = tc.correlate_tile(&g, &d);
                for (i, &yi) in y.iter().enumerate() {
                    let direct: f64 = (0..r).map(|k| g[k] * d[i + k]).sum();
                    let scale: f64 = (0..r).map(|k| (g[k] * d[i + k]).abs()).sum();
                    assert!(
                        (yi - direct).abs() <= 1e-12 * scale.max(1e-300),
                        "F({m}, {r}) output {i}: {yi} against {direct}"
                    );
                }
                if r > 1 {
                    let flipped: f64 = (0..r).map(|k| g[r - 1 - k] * d[k]).sum();
                    let straight: f64 = (0..r).map(|k| g[k] * d[k]).sum();
                    if (flipped - straight).abs() > 1e-6 {
                        assert!((y[0] - flipped).abs() > 1e-9, "control: convolution");
                    }
                }
            }
        }
    }
    assert!(
        ToomCook::new(4, 6).is_err(),
        "9 points are more than there are"
    );
    assert!(ToomCook::new(0, 3).is_err() && ToomCook::new(4, 0).is_err());
}

proptest! {
    #![proptest_config(common::property_config(48))]

    /// The panel kernel is the scalar loop `acc = a·b + acc` (fused, one rounding) over the inner
    /// index from zero, bit for bit, for every row count (the kernel's 1- to 6-row blocks) and
    /// panel count; packing and unpacking return the matrix.
    #[test]
    fn panel_product_is_the_fused_reference(
        m in 1usize..20,
        k in 1usize..70,
        panels in 1usize..4,
        seed in 0u64..1000,
    ) {
        let n = panels * PANEL;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let p = Panels::pack(&b, k, n).unwrap();
        prop_assert_eq!((p.k(), p.n()), (k, n));
        prop_assert_eq!(p.unpack(), b.clone());
        let mut got = vec![f32::NAN; m * n];
        p.matmul(m, &a, &mut got);
        let mut want = vec![0f32; m * n];
        reference(m, k, n, &a, &b, &mut want);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        prop_assert_eq!(bits(&got), bits(&want));
    }
}

#[test]
fn panels_need_whole_panels() {
    assert!(Panels::pack(&[0.0; 15], 1, 15).is_none());
    assert!(Panels::pack(&[0.0; 16], 2, 16).is_none());
    assert!(Panels::pack(&[0.0; 32], 2, 16).is_some());
}

/// A convolution's shape for the property tests.
#[derive(Debug, Clone)]
struct Shape {
    batch: usize,
    len: usize,
    cin: usize,
    cout: usize,
    k: usize,
    padding: usize,
}

fn shapes() -> impl Strategy<Value = Shape> {
    (
        1usize..3,
        1usize..80,
        1usize..24,
        prop::sample::select(vec![3usize, 16, 32]),
        1usize..=5,
    )
        .prop_flat_map(|(batch, len, cin, cout, k)| {
            let min_pad = k.saturating_sub(len).div_ceil(2);
            (min_pad..=k.max(min_pad)).prop_map(move |padding| Shape {
                batch,
                len,
                cin,
                cout,
                k,
                padding,
            })
        })
}

/// `(y, bound)` per output: the `f64` direct convolution, and the rounding-error bound of the
/// `f32` Winograd algorithm on these inputs.
///
/// Writing `S_ξ = Σ_k |G_ξk||w_k|` and `T_ξ = Σ_ν |Bᵀ_ξν||d_ν|` (per input channel), an output is
/// `bias + Σ_ξ Aᵀ_iξ Σ_c U_ξc V_ξc`. Its computed value carries: the rounding of `U` to `f32`
/// (`U·S`); the `f32` entries of `Bᵀ` and the `α`-term sums of `V` (`γ_{α+1}·T`); the
/// `cin`-term product (`γ_cin`); the `α + 1`-term output sum with the bias (`γ_{α+1}`). `Aᵀ`'s
/// entries (powers of 0, ±1, ±2, ±½) are exact. To first order the error is therefore at most
/// `γ_{cin + 2α + 3} · (|bias| + Σ_ξ |Aᵀ_iξ| Σ_c S_ξc T_ξc)` with `γ_n = n·U/(1 − n·U)`; the
/// test allows twice that for the second-order terms.
fn direct_and_bound(
    sh: &Shape,
    tc: &ToomCook,
    x: &[f64],
    w: &[f64],
    bias: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let (k, p, cin, cout) = (sh.k, sh.padding, sh.cin, sh.cout);
    let len_out = sh.len + 2 * p + 1 - k;
    let (m, alpha) = (tc.m(), tc.alpha());
    let at = |i: usize, xi: usize| tc.at()[i * alpha + xi];
    let n = (cin + 2 * alpha + 3) as f64;
    let gamma = n * U / (1.0 - n * U);
    let xat = |b: usize, s: isize, c: usize| -> f64 {
        if s < 0 || s as usize >= sh.len {
            0.0
        } else {
            x[(b * sh.len + s as usize) * cin + c]
        }
    };
    let mut y = Vec::new();
    let mut bound = Vec::new();
    for b in 0..sh.batch {
        for l in 0..len_out {
            let (j, i) = (l / m, l % m);
            for o in 0..cout {
                let mut acc = bias[o];
                for c in 0..cin {
                    for kk in 0..k {
                        acc +=
                            w[(o * cin + c) * k + kk] * xat(b, (l + kk) as isize - p as isize, c);
                    }
                }
                y.push(acc);
                let mut s = bias[o].abs();
                for xi in 0..alpha {
                    let mut inner = 0.0;
                    for c in 0..cin {
                        let sg: f64 = (0..k)
                            .map(|kk| (tc.g()[xi * k + kk] * w[(o * cin + c) * k + kk]).abs())
                            .sum();
                        let td: f64 = (0..alpha)
                            .map(|nu| {
                                let s = (j * m + nu) as isize - p as isize;
                                (tc.bt()[xi * alpha + nu] * xat(b, s, c)).abs()
                            })
                            .sum();
                        inner += sg * td;
                    }
                    s += at(i, xi).abs() * inner;
                }
                bound.push(2.0 * gamma * s);
            }
        }
    }
    (y, bound)
}

fn case(sh: &Shape, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect() };
    (
        draw(sh.batch * sh.len * sh.cin),
        draw(sh.cout * sh.cin * sh.k),
        draw(sh.cout),
    )
}

fn tensors(sh: &Shape, x: &[f32], w: &[f32], b: &[f32]) -> (Tensor, Tensor, Tensor) {
    let d = &Device::Cpu;
    (
        Tensor::from_slice(x, (sh.batch, sh.len, sh.cin), d).unwrap(),
        Tensor::from_slice(w, (sh.cout, sh.cin, sh.k), d).unwrap(),
        Tensor::from_slice(b, sh.cout, d).unwrap(),
    )
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

proptest! {
    #![proptest_config(common::property_config(40))]

    /// The Winograd convolution is the convolution (`conv1d`'s geometry and layouts) within the
    /// algorithm's rounding bound, on random shapes: output widths with and without whole
    /// panels (3 takes the `gemm` path), kernels of 1 to 5 taps, paddings up to the kernel,
    /// lengths not divisible by the tile. Its output shape is `conv1d`'s.
    #[test]
    fn winograd_is_the_convolution_within_its_bound(sh in shapes(), seed in 0u64..1000) {
        let (x, w, b) = case(&sh, seed);
        let (xt, wt, bt) = tensors(&sh, &x, &w, &b);
        let conv = WinogradConv1d::new(&wt, &bt, sh.padding).unwrap();
        let got = conv.forward(&xt).unwrap();
        let im2col = conv1d(&xt, &wt, &bt, 1, sh.padding).unwrap();
        prop_assert_eq!(got.dims(), im2col.dims());
        let got: Vec<f32> = got.flatten_all().unwrap().to_vec1().unwrap();
        let (y, bound) = direct_and_bound(&sh, conv.transform(), &f64s(&x), &f64s(&w), &f64s(&b));
        for (idx, ((&g, &yv), &bd)) in got.iter().zip(&y).zip(&bound).enumerate() {
            prop_assert!(
                (f64::from(g) - yv).abs() <= bd,
                "output {idx}: {g} against {yv}, bound {bd:e} ({sh:?})"
            );
        }
    }
}

/// The bound of the property test rejects a wrong convolution: the same weights reversed in
/// time (a convolution where a correlation is due), on a fixed shape. Must fail.
#[test]
fn the_bound_rejects_a_reversed_kernel() {
    let sh = Shape {
        batch: 1,
        len: 40,
        cin: 8,
        cout: 16,
        k: 5,
        padding: 2,
    };
    let (x, w, b) = case(&sh, 7);
    let reversed: Vec<f32> = w
        .chunks(sh.k)
        .flat_map(|taps| taps.iter().rev().copied().collect::<Vec<_>>())
        .collect();
    let (xt, wt, bt) = tensors(&sh, &x, &reversed, &b);
    let conv = WinogradConv1d::new(&wt, &bt, sh.padding).unwrap();
    let got: Vec<f32> = conv
        .forward(&xt)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let (y, bound) = direct_and_bound(&sh, conv.transform(), &f64s(&x), &f64s(&w), &f64s(&b));
    let outside = got
        .iter()
        .zip(&y)
        .zip(&bound)
        .filter(|((g, y), b)| (f64::from(**g) - **y).abs() > **b)
        .count();
    assert!(
        outside > got.len() / 2,
        "only {outside} of {} outputs outside",
        got.len()
    );
}

#[test]
fn bad_inputs_are_named() {
    let d = &Device::Cpu;
    let w = Tensor::zeros((4, 3, 5), candle_core::DType::F32, d).unwrap();
    let b = Tensor::zeros(4, candle_core::DType::F32, d).unwrap();
    let conv = WinogradConv1d::new(&w, &b, 2).unwrap();
    let wrong = Tensor::zeros((1, 10, 2), candle_core::DType::F32, d).unwrap();
    let err = conv.forward(&wrong).unwrap_err().to_string();
    assert!(
        err.contains("2 channels") && err.contains("takes 3"),
        "{err}"
    );
    let short = Tensor::zeros((1, 0, 3), candle_core::DType::F32, d).unwrap();
    assert!(conv.forward(&short).is_err());
    let tracked = candle_core::Var::zeros((1, 10, 3), candle_core::DType::F32, d).unwrap();
    let err = conv.forward(tracked.as_tensor()).unwrap_err().to_string();
    assert!(err.contains("forward only"), "{err}");
    let long = Tensor::zeros((4, 3, 6), candle_core::DType::F32, d).unwrap();
    assert!(WinogradConv1d::new(&long, &b, 2).is_err());
    let bad_bias = Tensor::zeros(3, candle_core::DType::F32, d).unwrap();
    assert!(WinogradConv1d::new(&w, &bad_bias, 2).is_err());
    assert_eq!(
        ConvKernels::from_name("im2col").unwrap(),
        ConvKernels::Im2col
    );
    let err = ConvKernels::from_name("fft").unwrap_err().to_string();
    assert!(err.contains("winograd") && err.contains("im2col"), "{err}");
}

fn small_net() -> (UnetConfig, ParamStore) {
    let cfg = UnetConfig::diffuser(6, 16, &[1, 2]);
    let store = ParamStore::init(&cfg.param_specs(), &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    (cfg, store)
}

fn forward_bits(net: &TemporalUnet, x: &Tensor, t: &[usize]) -> Vec<f32> {
    net.forward(x, t)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

fn signal(batch: usize, horizon: usize, seed: u64) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data: Vec<f32> = (0..batch * horizon * 6)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    Tensor::from_vec(data, (batch, horizon, 6), &Device::Cpu).unwrap()
}

/// A frozen network built with Winograd (the default) uses it from `WINOGRAD_MIN_LEN` outputs per
/// item and gives the im2col network's output up to rounding: at horizon 128 (both levels use
/// Winograd) the outputs differ, by at most `3e−5` of the output scale, about 500 `f32`
/// roundings. Each convolution's relative error is a few roundings (the property test's bound);
/// the network's normalisations and 11 convolutions in sequence amplify it (measured here:
/// `3e−6` of the scale, about 50 roundings; the inputs are fixed, so this cannot fail by chance).
/// Below the threshold (horizon 32) the bits are im2col's. A control perturbation of one weight
/// by 1e−3 exceeds the tolerance, so it is tight enough to see a wrong kernel.
#[test]
fn winograd_network_is_the_im2col_network() {
    let (cfg, store) = small_net();
    let params = store.detached();
    let fast = TemporalUnet::new(&cfg, &params).unwrap();
    let plain = TemporalUnet::with_kernels(&cfg, &params, ConvKernels::Im2col).unwrap();
    assert_eq!(fast.kernels(), ConvKernels::Winograd);
    assert_eq!(plain.kernels(), ConvKernels::Im2col);
    let tracked = TemporalUnet::new(&cfg, &store.tracked()).unwrap();
    assert_eq!(
        tracked.kernels(),
        ConvKernels::Im2col,
        "training never uses Winograd"
    );
    // Horizon 128 puts both levels (128 and 64 outputs) at or above the threshold.
    const { assert!(WINOGRAD_MIN_LEN <= 64 && WINOGRAD_TILE == 4) };

    let t = [255, 3];
    let short = signal(2, 32, 5);
    assert_eq!(
        forward_bits(&fast, &short, &t),
        forward_bits(&plain, &short, &t)
    );
    // Winograd at every length: used at 32 too, within the same tolerance.
    let all = TemporalUnet::with_kernels(&cfg, &params, ConvKernels::WinogradAll).unwrap();
    assert_eq!(all.kernels(), ConvKernels::WinogradAll);
    let a = forward_bits(&all, &short, &t);
    let b = forward_bits(&plain, &short, &t);
    let gap = relative_gap(&a, &b);
    assert!(
        a != b && gap <= NETWORK_TOLERANCE,
        "winograd-all at 32: {gap}"
    );

    let long = signal(2, 128, 6);
    let a = forward_bits(&fast, &long, &t);
    let b = forward_bits(&plain, &long, &t);
    assert!(a != b, "Winograd was not used at horizon 128");
    let gap = relative_gap(&a, &b);
    assert!(gap <= NETWORK_TOLERANCE, "relative difference {gap}");

    let mut moved = params.clone();
    let name = "downs.0.0.blocks.0.block.0.weight";
    let w = &moved[name];
    let bump = Tensor::zeros(w.dims(), w.dtype(), w.device())
        .unwrap()
        .broadcast_add(&Tensor::new(1e-3f32, w.device()).unwrap())
        .unwrap();
    moved.insert(name.into(), (w + bump).unwrap());
    let control = TemporalUnet::with_kernels(&cfg, &moved, ConvKernels::Im2col).unwrap();
    let gap = relative_gap(&forward_bits(&control, &long, &t), &b);
    assert!(
        gap > NETWORK_TOLERANCE,
        "control: perturbed weights within tolerance ({gap})"
    );
}

/// See [`winograd_network_is_the_im2col_network`].
const NETWORK_TOLERANCE: f32 = 3e-5;

/// The largest difference between two outputs, relative to the largest magnitude in `b`.
fn relative_gap(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().fold(0f32, |s, v| s.max(v.abs()));
    a.iter().zip(b).fold(0f32, |s, (x, y)| s.max((x - y).abs())) / scale
}

/// The same bits on one thread and on two, at a horizon where Winograd runs, for one item and a
/// batch; and each batch item's bits do not depend on the batch it is in.
#[test]
fn winograd_network_bits_do_not_depend_on_threads_or_batch() {
    let (cfg, store) = small_net();
    let net = TemporalUnet::new(&cfg, &store.detached()).unwrap();
    let x = signal(3, 128, 8);
    let t = [200, 100, 0];
    let one = common::on_threads(1, || forward_bits(&net, &x, &t));
    let two = common::on_threads(2, || forward_bits(&net, &x, &t));
    assert_eq!(one, two);
    let first = x.narrow(0, 0, 1).unwrap();
    let alone = common::on_threads(2, || forward_bits(&net, &first, &t[..1]));
    assert_eq!(alone, one[..alone.len()].to_vec());
}
