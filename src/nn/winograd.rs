//! Winograd's minimal filtering algorithm F(m, r) for the stride-1 convolutions of a frozen
//! network: `m` outputs of an `r`-tap correlation from `α = m + r − 1` multiplications instead of
//! `m·r`.
//!
//! # The algorithm
//!
//! A tile of `m` outputs of the correlation `y_i = Σ_k g_k · d_{i+k}` reads `α` inputs `d`. Write
//! `Eₙ` for the `α × n` matrix that evaluates a polynomial of degree `n − 1` (coefficients as a
//! column) at `α − 1` finite points and at infinity (the leading coefficient), and `V = E_α`. The
//! linear convolution `s = x ∗ g` of a length-`m` sequence with `g` is the coefficient vector of
//! the product polynomial, so `s = V⁻¹ [(E_m x) ⊙ (E_r g)]` exactly (Toom–Cook). The correlation
//! is its transpose (`dᵀ s = xᵀ y` for every `x`), hence
//!
//! `y = Aᵀ [(G g) ⊙ (Bᵀ d)]` with `Aᵀ = E_mᵀ`, `G = E_r`, `Bᵀ = V⁻ᵀ`
//!
//! (Lavin and Gray, "Fast algorithms for convolutional neural networks", CVPR 2016, §4). Over
//! channels, the products `(G g) ⊙ (Bᵀ d)` summed over input channels become `α` independent matrix
//! products, one per evaluation point `ξ`: `M_ξ = V_ξ · U_ξ` with the transformed inputs
//! `V_ξ = (Bᵀ d)_ξ` of every tile (rows) and channel (columns), and the transformed weights
//! `U_ξ[c, o] = (G w[o, c, ·])_ξ`, computed once per frozen network.
//!
//! # Cost and accuracy
//!
//! Tiles of [`WINOGRAD_TILE`] = 4 outputs and the U-Net's kernel of 5 taps take 8 multiply-adds
//! per output and input channel where im2col takes 5·4 = 20 per tile: 2.5 times fewer. The
//! transforms are linear in the signal and cost `O(α)` per element, small against the products
//! once channels number in the tens.
//!
//! The points are 0, ±1, ±2, ±½ and infinity, the usual choice for small `α` (their matrices have
//! entries of moderate size; see Barabasz et al., "Error analysis and improving the accuracy of
//! Winograd convolution for deep neural networks", ACM TOMS 2020). The matrices are built in
//! `f64`; the transformed weights are computed in `f64` and rounded once. In `f32`, an output's
//! rounding error is bounded by the standard dot-product bound over the transformed terms
//! (tested); measured on the U-Net's shapes it is about twice that of the direct sum.
//!
//! # Determinism
//!
//! The `α` products are independent; each runs whole on one thread, and the transforms are fixed
//! loops, so the result does not depend on the number of threads. It does differ from im2col's in
//! rounding, which is why a frozen network uses Winograd only from [`WINOGRAD_MIN_LEN`] outputs
//! per item, a rule that depends on the shape of one item alone (so a batch, a shard or a single
//! item give the same bits), and why [`super::TemporalUnet`] can be built without it.

use std::cell::Cell;

use candle_core::Tensor;
use rayon::prelude::*;

use super::NnError;
use super::cpu::{MatRef, matmul, min_len, serial_kernels, tensor_from, widest, with_slice};
use super::panel::Panels;

/// Outputs per tile, `m`.
pub const WINOGRAD_TILE: usize = 4;

/// The largest kernel a frozen network convolves with Winograd: with tiles of 4 it needs
/// `α = 8` points, the number the points below provide.
pub const WINOGRAD_MAX_KERNEL: usize = 5;

/// A frozen network uses Winograd for a convolution with at least this many outputs per batch
/// item ([`super::ConvKernels::Winograd`]). It keeps G2SD's 32-step bridges, and so every stored
/// G2SD result, on im2col's bits. At batch 1 on the paper's network (`benches/unet.rs`, part
/// `winograd`) whole chains gain nothing at a horizon of 64, where only the first, narrowest level
/// reaches it (0.89–1.07×), 1.06–1.16× at 128 and 1.8–2.2× at 384.
pub const WINOGRAD_MIN_LEN: usize = 64;

/// The finite interpolation points, in the order they are used; infinity is always the last.
const FINITE_POINTS: [f64; 7] = [0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5];

/// The three matrices of F(m, r), in `f64`, row-major.
#[derive(Clone, Debug)]
pub struct ToomCook {
    m: usize,
    r: usize,
    /// `Aᵀ`, `m × α`.
    at: Vec<f64>,
    /// `G`, `α × r`.
    g: Vec<f64>,
    /// `Bᵀ`, `α × α`.
    bt: Vec<f64>,
}

/// The `α × n` matrix evaluating a polynomial of degree `n − 1` at the first `α − 1` finite
/// points and at infinity, row-major.
fn evaluation(alpha: usize, n: usize) -> Vec<f64> {
    (0..alpha)
        .flat_map(|i| {
            (0..n).map(move |j| {
                if i + 1 == alpha {
                    if j + 1 == n { 1.0 } else { 0.0 }
                } else {
                    FINITE_POINTS[i].powi(j as i32)
                }
            })
        })
        .collect()
}

/// The transpose of a row-major `rows × cols` matrix.
fn transpose(a: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    (0..cols)
        .flat_map(|j| (0..rows).map(move |i| a[i * cols + j]))
        .collect()
}

/// The inverse of a row-major `n × n` matrix by Gauss–Jordan elimination with partial pivoting;
/// `None` when a pivot vanishes.
fn inverse(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut work = a.to_vec();
    let mut inv: Vec<f64> = (0..n * n)
        .map(|k| if k / n == k % n { 1.0 } else { 0.0 })
        .collect();
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&p, &q| work[p * n + col].abs().total_cmp(&work[q * n + col].abs()))?;
        if work[pivot * n + col] == 0.0 {
            return None;
        }
        for j in 0..n {
            work.swap(col * n + j, pivot * n + j);
            inv.swap(col * n + j, pivot * n + j);
        }
        let scale = 1.0 / work[col * n + col];
        for j in 0..n {
            work[col * n + j] *= scale;
            inv[col * n + j] *= scale;
        }
        for row in (0..n).filter(|&r| r != col) {
            let f = work[row * n + col];
            if f != 0.0 {
                for j in 0..n {
                    work[row * n + j] -= f * work[col * n + j];
                    inv[row * n + j] -= f * inv[col * n + j];
                }
            }
        }
    }
    Some(inv)
}

impl ToomCook {
    /// The matrices of F(m, r).
    ///
    /// # Errors
    /// [`NnError::Config`] when `m` or `r` is zero or `m + r − 1` exceeds the 8 points available.
    pub fn new(m: usize, r: usize) -> Result<Self, NnError> {
        let alpha = m + r.max(1) - 1;
        if m == 0 || r == 0 || alpha > FINITE_POINTS.len() + 1 {
            return Err(NnError::Config(format!(
                "Winograd F({m}, {r}) needs m, r ≥ 1 and m + r − 1 ≤ {} points",
                FINITE_POINTS.len() + 1
            )));
        }
        // A Vandermonde matrix of distinct points (with infinity) is invertible.
        let v_inv = inverse(&evaluation(alpha, alpha), alpha)
            .ok_or_else(|| NnError::Config("singular Vandermonde matrix".into()))?;
        Ok(Self {
            m,
            r,
            at: transpose(&evaluation(alpha, m), alpha, m),
            g: evaluation(alpha, r),
            bt: transpose(&v_inv, alpha, alpha),
        })
    }

    /// Outputs per tile.
    pub fn m(&self) -> usize {
        self.m
    }

    /// Kernel taps.
    pub fn r(&self) -> usize {
        self.r
    }

    /// Points (and products per tile), `m + r − 1`.
    pub fn alpha(&self) -> usize {
        self.m + self.r - 1
    }

    /// `Aᵀ`, `m × α`, row-major.
    pub fn at(&self) -> &[f64] {
        &self.at
    }

    /// `G`, `α × r`, row-major.
    pub fn g(&self) -> &[f64] {
        &self.g
    }

    /// `Bᵀ`, `α × α`, row-major.
    pub fn bt(&self) -> &[f64] {
        &self.bt
    }

    /// One tile in `f64`: `Aᵀ [(G g) ⊙ (Bᵀ d)]` for `r` taps `g` and `α` inputs `d`.
    ///
    /// # Panics
    /// When the slices have other lengths.
    pub fn correlate_tile(&self, g: &[f64], d: &[f64]) -> Vec<f64> {
        let alpha = self.alpha();
        assert!(g.len() == self.r && d.len() == alpha, "tile shape");
        let prod: Vec<f64> = (0..alpha)
            .map(|xi| {
                let gx: f64 = (0..self.r).map(|k| self.g[xi * self.r + k] * g[k]).sum();
                let dx: f64 = (0..alpha).map(|nu| self.bt[xi * alpha + nu] * d[nu]).sum();
                gx * dx
            })
            .collect();
        (0..self.m)
            .map(|i| {
                (0..alpha)
                    .map(|xi| self.at[i * alpha + xi] * prod[xi])
                    .sum()
            })
            .collect()
    }
}

/// A stride-1 convolution with bias, frozen weights transformed for Winograd; computes exactly
/// what [`super::conv1d()`] does (same layouts), up to rounding. Forward only.
#[derive(Clone, Debug)]
pub struct WinogradConv1d {
    transform: ToomCook,
    /// `Aᵀ` and `Bᵀ` rounded to `f32`, row-major.
    at: Vec<f32>,
    bt: Vec<f32>,
    u: Weights,
    bias: Vec<f32>,
    cin: usize,
    cout: usize,
    padding: usize,
}

impl WinogradConv1d {
    /// Transforms a PyTorch-layout `(out, in, k)` weight and its `(out)` bias for a stride-1
    /// convolution with the given zero padding, in tiles of [`WINOGRAD_TILE`] outputs.
    ///
    /// # Errors
    /// [`NnError::Shape`] for a misshapen weight or bias or a kernel longer than
    /// [`WINOGRAD_MAX_KERNEL`]; [`NnError::Candle`] for a non-`f32` tensor.
    pub fn new(weight: &Tensor, bias: &Tensor, padding: usize) -> Result<Self, NnError> {
        let (cout, cin, k) = weight.dims3().map_err(|_| {
            shape_error(format!(
                "weight must be (out, in, k), got {:?}",
                weight.dims()
            ))
        })?;
        if bias.dims() != [cout] {
            return Err(shape_error(format!(
                "bias must be ({cout}), got {:?}",
                bias.dims()
            )));
        }
        if k == 0 || k > WINOGRAD_MAX_KERNEL {
            return Err(shape_error(format!(
                "kernel of {k} taps: Winograd here takes 1 to {WINOGRAD_MAX_KERNEL}"
            )));
        }
        let transform = ToomCook::new(WINOGRAD_TILE, k)?;
        let alpha = transform.alpha();
        let w: Vec<f32> = weight.flatten_all()?.to_vec1()?;
        let mut u = vec![0f32; alpha * cin * cout];
        for xi in 0..alpha {
            let gx = &transform.g()[xi * k..(xi + 1) * k];
            for c in 0..cin {
                for o in 0..cout {
                    let taps = &w[(o * cin + c) * k..(o * cin + c + 1) * k];
                    let v: f64 = gx.iter().zip(taps).map(|(&a, &b)| a * f64::from(b)).sum();
                    u[(xi * cin + c) * cout + o] = v as f32;
                }
            }
        }
        let panels = Panels::kernel_available()
            .then(|| {
                u.chunks(cin * cout)
                    .map(|ux| Panels::pack(ux, cin, cout))
                    .collect::<Option<Vec<_>>>()
            })
            .flatten();
        let u = match panels {
            Some(p) => Weights::Panels(p),
            None => Weights::RowMajor(u),
        };
        Ok(Self {
            at: transform.at().iter().map(|&v| v as f32).collect(),
            bt: transform.bt().iter().map(|&v| v as f32).collect(),
            transform,
            u,
            bias: bias.to_vec1()?,
            cin,
            cout,
            padding,
        })
    }

    /// The transform in use.
    pub fn transform(&self) -> &ToomCook {
        &self.transform
    }

    /// Output length for an input of `len` steps, if the padded input holds the kernel.
    pub fn len_out(&self, len: usize) -> Option<usize> {
        (len + 2 * self.padding + 1).checked_sub(self.transform.r())
    }

    /// Convolves a `(batch, length, in)` signal; returns `(batch, length_out, out)`.
    ///
    /// # Errors
    /// [`NnError::Shape`] for another channel count, a signal shorter than the kernel or an input
    /// that records an autograd graph (this op has no backward pass).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor, NnError> {
        let (batch, len, cin) = x.dims3().map_err(|_| {
            shape_error(format!(
                "input must be (batch, length, channels), got {:?}",
                x.dims()
            ))
        })?;
        if cin != self.cin {
            return Err(shape_error(format!(
                "input has {cin} channels, the weight takes {}",
                self.cin
            )));
        }
        let len_out = self.len_out(len).filter(|&l| l > 0).ok_or_else(|| {
            shape_error(format!(
                "length {len} with padding {} cannot hold kernel {}",
                self.padding,
                self.transform.r()
            ))
        })?;
        if x.track_op() {
            return Err(shape_error(
                "the Winograd convolution is forward only: use conv1d for a tracked input".into(),
            ));
        }
        let (m, alpha, cout) = (self.transform.m(), self.transform.alpha(), self.cout);
        let tiles = len_out.div_ceil(m);
        let rows = batch * tiles;
        let geometry = Geometry {
            batch,
            len,
            tiles,
            m,
            alpha,
            cin,
            padding: self.padding,
        };
        let y = with_slice(x, |xs| {
            // One product per point, each whole on one thread: M_ξ = V_ξ · U_ξ.
            let mut prods = take_scratch(&PRODUCTS, alpha * rows * cout);
            let pieces = min_len(alpha, alpha * rows * cin * cout);
            let products = prods
                .par_chunks_mut(rows * cout)
                .with_min_len(pieces)
                .enumerate()
                .try_for_each(|(xi, dst)| {
                    let mut v = take_scratch(&INPUTS, rows * cin);
                    input_transform(
                        xs,
                        &self.bt[xi * alpha..(xi + 1) * alpha],
                        &geometry,
                        &mut v,
                    );
                    let done = match &self.u {
                        Weights::Panels(panels) => {
                            panels[xi].matmul(rows, &v, dst);
                            Ok(())
                        }
                        Weights::RowMajor(u) => {
                            let u = &u[xi * cin * cout..(xi + 1) * cin * cout];
                            // Each product whole on this thread: the points are the parallelism.
                            serial_kernels(|| {
                                matmul(
                                    rows,
                                    cout,
                                    cin,
                                    dst,
                                    false,
                                    MatRef::row_major(&v, cin),
                                    MatRef::row_major(u, cout),
                                )
                            })
                        }
                    };
                    INPUTS.with(|slot| slot.set(v));
                    done
                });
            let y = products.map(|()| {
                let mut y = vec![0f32; batch * len_out * cout];
                let tile = m * cout;
                let pieces = min_len(rows, alpha * rows * tile);
                for (b, item) in y.chunks_mut(len_out * cout).enumerate() {
                    item.par_chunks_mut(tile)
                        .with_min_len(pieces)
                        .enumerate()
                        .for_each(|(j, out)| {
                            output_tile(
                                out,
                                &prods,
                                &self.at,
                                &self.bias,
                                alpha,
                                b * tiles + j,
                                rows,
                            );
                        });
                }
                y
            });
            PRODUCTS.with(|slot| slot.set(prods));
            y
        })?;
        Ok(tensor_from(y, x, &[batch, len_out, cout])?)
    }
}

/// The transformed weights `U`: `α` row-major `(in, out)` matrices, as [`Panels`] where the panel
/// kernel runs and `out` is a multiple of its panel width, one after the other otherwise.
#[derive(Clone, Debug)]
enum Weights {
    Panels(Vec<Panels>),
    RowMajor(Vec<f32>),
}

fn shape_error(problem: String) -> NnError {
    NnError::Shape {
        op: "winograd conv1d",
        problem,
    }
}

thread_local! {
    /// Each thread's buffer for the transformed inputs `V_ξ` of its products.
    static INPUTS: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
    /// The calling thread's buffer for the products `M_ξ` of one convolution.
    static PRODUCTS: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// A thread's scratch buffer of `len` entries, taken out of `slot` (and to be put back). Its
/// contents are stale: every user overwrites all of it before reading. Reusing the buffers saves
/// an allocation, with the zeroing or page faults that come with it, per product and per
/// convolution.
fn take_scratch(slot: &'static std::thread::LocalKey<Cell<Vec<f32>>>, len: usize) -> Vec<f32> {
    let mut buf = slot.with(Cell::take);
    buf.resize(len, 0.0);
    buf
}

/// The shape of one Winograd convolution's input side.
struct Geometry {
    batch: usize,
    len: usize,
    tiles: usize,
    m: usize,
    alpha: usize,
    cin: usize,
    padding: usize,
}

/// `V_ξ`: row `(b, j)` is `Σ_ν Bᵀ[ξ, ν] · x[b, j·m + ν − padding, ·]`, zero-padded, for the row
/// `bt_row` of `Bᵀ`. Terms with a zero coefficient or outside the signal are skipped, a rule fixed
/// by the geometry.
#[inline(always)]
fn input_transform_body(x: &[f32], bt_row: &[f32], g: &Geometry, v: &mut [f32]) {
    for b in 0..g.batch {
        let item = &x[b * g.len * g.cin..(b + 1) * g.len * g.cin];
        for j in 0..g.tiles {
            let row = &mut v[(b * g.tiles + j) * g.cin..(b * g.tiles + j + 1) * g.cin];
            row.fill(0.0);
            for (nu, &coef) in bt_row.iter().enumerate().take(g.alpha) {
                let Some(s) = (j * g.m + nu).checked_sub(g.padding) else {
                    continue;
                };
                if coef == 0.0 || s >= g.len {
                    continue;
                }
                axpy_body(row, coef, &item[s * g.cin..(s + 1) * g.cin]);
            }
        }
    }
}

/// One output tile: `out[i, o] = bias[o] + Σ_ξ Aᵀ[i, ξ] · M_ξ[row, o]` for the tile's (up to `m`)
/// rows of `out`.
#[inline(always)]
fn output_tile_body(
    out: &mut [f32],
    prods: &[f32],
    at: &[f32],
    bias: &[f32],
    alpha: usize,
    row: usize,
    rows: usize,
) {
    let cout = bias.len();
    for (i, line) in out.chunks_mut(cout).enumerate() {
        line.copy_from_slice(bias);
        for xi in 0..alpha {
            let coef = at[i * alpha + xi];
            if coef != 0.0 {
                let start = (xi * rows + row) * cout;
                axpy_body(line, coef, &prods[start..start + cout]);
            }
        }
    }
}

widest!(input_transform, input_transform_body, (x: &[f32], bt_row: &[f32], g: &Geometry, v: &mut [f32]));
widest!(output_tile, output_tile_body, (out: &mut [f32], prods: &[f32], at: &[f32], bias: &[f32], alpha: usize, row: usize, rows: usize));

/// `dst += a · src`, a multiply then an add per element (never fused).
#[inline(always)]
fn axpy_body(dst: &mut [f32], a: f32, src: &[f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += a * s;
    }
}
