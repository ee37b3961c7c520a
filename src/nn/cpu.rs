//! CPU plumbing shared by the custom ops: borrowing `f32` slices out of storages and tensors, the
//! patch matrix of a one-dimensional convolution (im2col) and its adjoint (col2im), and a checked
//! wrapper over the `gemm` kernel.

use candle_core::{CpuStorage, Layout, Result, Storage, Tensor, bail};
use rayon::prelude::*;
use std::cell::Cell;
use std::mem::MaybeUninit;

/// The contiguous `f32` data of a custom op's input.
pub(crate) fn storage_slice<'a>(storage: &'a CpuStorage, layout: &Layout) -> Result<&'a [f32]> {
    let data = storage.as_slice::<f32>()?;
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("custom op input is not contiguous: call .contiguous() first"),
    }
}

/// Runs `f` on the contiguous `f32` data of a CPU tensor (copying only if it is strided).
pub(crate) fn with_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> Result<R>) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(cpu) => f(storage_slice(cpu, layout)?),
        _ => bail!("the g2sd kernels run on the CPU device only"),
    }
}

/// A CPU `f32` tensor of the given shape holding `data`.
pub(crate) fn tensor_from(data: Vec<f32>, like: &Tensor, dims: &[usize]) -> Result<Tensor> {
    Tensor::from_vec(data, dims, like.device())
}

/// Geometry of a patch matrix. `X` is a `(batch, len_in, channels)` signal; the patch matrix `P` has
/// `batch · len_out` rows and `channels · kernel` columns, with
/// `P[(b, l), c·kernel + k] = X[b, l·stride + k − padding, c]` (zero where that index falls outside
/// the signal). The column order (channel major, tap minor) is that of PyTorch's weight layouts, so
/// weights are used in place, never permuted: at small batches (sampling) a weight copy per call
/// would cost more than the patch matrix itself.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Patches {
    pub batch: usize,
    pub len_in: usize,
    pub len_out: usize,
    pub channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl Patches {
    /// Number of columns of the patch matrix.
    pub fn width(&self) -> usize {
        self.channels * self.kernel
    }

    /// True when the patch matrix is the signal itself (a 1×1 convolution).
    pub fn is_identity(&self) -> bool {
        self.kernel == 1 && self.stride == 1 && self.padding == 0 && self.len_in == self.len_out
    }

    /// Signal position read by tap `k` of patch row `l`, if inside the signal.
    fn source(&self, l: usize, k: usize) -> Option<usize> {
        (l * self.stride + k)
            .checked_sub(self.padding)
            .filter(|&j| j < self.len_in)
    }

    /// The first signal position of patch row `l` when all its taps lie inside the signal, so
    /// that the row reads the contiguous block of `kernel` signal positions starting there.
    fn interior(&self, l: usize) -> Option<usize> {
        (l * self.stride)
            .checked_sub(self.padding)
            .filter(|&j| j + self.kernel <= self.len_in)
    }

    /// im2col: builds the patch matrix of `x`.
    pub fn gather(&self, x: &[f32]) -> Vec<f32> {
        let (width, ch) = (self.width(), self.channels);
        let n = self.batch * self.len_out * width;
        let mut out: Vec<f32> = Vec::with_capacity(n);
        out.spare_capacity_mut()[..n]
            .par_chunks_mut(self.len_out * width)
            .zip(x.par_chunks(self.len_in * ch))
            .with_min_len(min_len(self.batch, n))
            .for_each(|(rows, signal)| {
                for (l, row) in rows.chunks_exact_mut(width).enumerate() {
                    match self.interior(l) {
                        Some(j) => self.gather_block(row, &signal[j * ch..(j + self.kernel) * ch]),
                        None => self.gather_edge(l, row, signal),
                    }
                }
            });
        // SAFETY: the chunks cover the first `n` slots, and both row writers write every slot
        // of their row (see `gather_block` and `gather_edge`).
        unsafe { out.set_len(n) };
        out
    }

    /// One interior patch row: `row[c·kernel + k] = block[k·channels + c]`, the transpose of
    /// the `(kernel, channels)` block the row reads, written in order. The common kernel sizes
    /// are compile-time constants, so their tap loops unroll; the values are the same either way.
    fn gather_block(&self, row: &mut [MaybeUninit<f32>], block: &[f32]) {
        match self.kernel {
            5 => transpose_taps::<5>(row, block, self.channels),
            4 => transpose_taps::<4>(row, block, self.channels),
            3 => transpose_taps::<3>(row, block, self.channels),
            kernel => {
                for (c, dst) in row.chunks_exact_mut(kernel).enumerate() {
                    for (k, d) in dst.iter_mut().enumerate() {
                        d.write(block[k * self.channels + c]);
                    }
                }
            }
        }
    }

    /// A patch row with at least one tap in the zero padding: tap by tap, zeros where the tap
    /// falls outside the signal.
    fn gather_edge(&self, l: usize, row: &mut [MaybeUninit<f32>], signal: &[f32]) {
        let (ch, kernel) = (self.channels, self.kernel);
        for k in 0..kernel {
            match self.source(l, k) {
                Some(j) => {
                    let src = &signal[j * ch..(j + 1) * ch];
                    for (c, &v) in src.iter().enumerate() {
                        row[c * kernel + k].write(v);
                    }
                }
                None => {
                    for c in 0..ch {
                        row[c * kernel + k].write(0.0);
                    }
                }
            }
        }
    }

    /// col2im, the adjoint of [`Patches::gather`]: adds every patch entry back onto the signal
    /// position it was read from. Each batch item is summed by one thread, in row order: every
    /// signal entry receives its terms in increasing patch-row order (a row reads each signal
    /// entry at most once), so the interior fast path and the tap-by-tap edge path give the same
    /// sums, bit for bit.
    pub fn scatter(&self, patches: &[f32]) -> Vec<f32> {
        let (width, ch, kernel) = (self.width(), self.channels, self.kernel);
        let mut out = vec![0f32; self.batch * self.len_in * ch];
        let work = patches.len();
        out.par_chunks_mut(self.len_in * ch)
            .zip(patches.par_chunks(self.len_out * width))
            .with_min_len(min_len(self.batch, work))
            .for_each(|(signal, rows)| {
                for (l, row) in rows.chunks_exact(width).enumerate() {
                    if let Some(j) = self.interior(l) {
                        let block = &mut signal[j * ch..(j + kernel) * ch];
                        for (c, src) in row.chunks_exact(kernel).enumerate() {
                            for (k, &v) in src.iter().enumerate() {
                                block[k * ch + c] += v;
                            }
                        }
                        continue;
                    }
                    for k in 0..kernel {
                        let Some(j) = self.source(l, k) else { continue };
                        let dst = &mut signal[j * ch..(j + 1) * ch];
                        for (c, d) in dst.iter_mut().enumerate() {
                            *d += row[c * kernel + k];
                        }
                    }
                }
            });
        out
    }
}

/// [`Patches::gather_block`] for a kernel of `K` taps.
#[inline(always)]
fn transpose_taps<const K: usize>(row: &mut [MaybeUninit<f32>], block: &[f32], ch: usize) {
    for (c, dst) in row.chunks_exact_mut(K).enumerate() {
        // A fixed-size view, so that the tap loop has a compile-time length and unrolls.
        let dst: &mut [MaybeUninit<f32>; K] = dst.try_into().expect("chunks of K slots");
        for (k, d) in dst.iter_mut().enumerate() {
            d.write(block[k * ch + c]);
        }
    }
}

/// A read-only matrix view: element `(i, j)` is `data[i·rs + j·cs]`.
#[derive(Clone, Copy)]
pub(crate) struct MatRef<'a> {
    pub data: &'a [f32],
    pub rs: usize,
    pub cs: usize,
}

impl<'a> MatRef<'a> {
    /// A row-major `rows × cols` matrix.
    pub fn row_major(data: &'a [f32], cols: usize) -> Self {
        Self {
            data,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose of a row-major matrix with `cols` columns, viewed without copying.
    pub fn transposed(data: &'a [f32], cols: usize) -> Self {
        Self {
            data,
            rs: 1,
            cs: cols,
        }
    }

    fn fits(&self, rows: usize, cols: usize) -> bool {
        rows == 0 || cols == 0 || (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len()
    }
}

/// `dst ← [dst +] lhs · rhs` for a row-major `m × n` destination, `lhs` of shape `m × k` and `rhs`
/// of shape `k × n`. Uses the current rayon pool's threads; see the module docs on determinism.
pub(crate) fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    accumulate: bool,
    lhs: MatRef<'_>,
    rhs: MatRef<'_>,
) -> Result<()> {
    if dst.len() != m * n || !lhs.fits(m, k) || !rhs.fits(k, n) {
        bail!("internal matmul shape error: m={m} n={n} k={k}");
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            dst.fill(0.0);
        }
        return Ok(());
    }
    let threads = rayon::current_num_threads();
    let parallelism = if threads > 1 && !in_serial_scope() && m * n * k >= PARALLEL_MIN_GEMM {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the bounds of all three matrices were checked above, `dst` is exclusively borrowed
    // and cannot alias the shared inputs.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
    Ok(())
}

/// Below this many elements an elementwise loop runs on the calling thread: fanning out from
/// outside the pool costs two context switches, more than the loop itself.
const PARALLEL_MIN_WORK: usize = 1 << 17;

/// Below this many multiply-adds a matrix product runs on one thread: splitting it costs more
/// in synchronisation than it saves. Measured at 2 threads on the U-Net: parallel products
/// slowed plans (up to 384 × 1280 × 256 multiply-adds) by up to 40 % and sped up only the
/// training step (8192 × 640 × 128 and larger) by about 15 %.
const PARALLEL_MIN_GEMM: usize = 1 << 28;

/// The `with_min_len` of a parallel loop over `chunks` chunks holding `work` elements in all:
/// the whole loop as one piece, which rayon runs inline on the calling thread, on a one-thread
/// pool or below [`PARALLEL_MIN_WORK`]; one chunk per piece otherwise. The chunks, and so the
/// results, are the same either way.
pub(crate) fn min_len(chunks: usize, work: usize) -> usize {
    if rayon::current_num_threads() > 1 && !in_serial_scope() && work >= PARALLEL_MIN_WORK {
        1
    } else {
        chunks.max(1)
    }
}

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// True inside [`serial_kernels`].
pub(crate) fn in_serial_scope() -> bool {
    SERIAL.with(Cell::get)
}

/// Runs `f` with every kernel it calls on the calling thread: elementwise loops inline and matrix
/// products unsplit. For data parallelism, where each thread runs a whole forward and backward
/// pass, kernel-level splitting would only add synchronisation. Results are unchanged: the
/// kernels' chunking, and so their arithmetic, does not depend on how they are scheduled.
pub fn serial_kernels<T>(f: impl FnOnce() -> T) -> T {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.with(|s| s.set(self.0));
        }
    }
    let _restore = Restore(SERIAL.with(|s| s.replace(true)));
    f()
}

/// Column sums of a row-major matrix with `cols` columns, accumulated in `f64` in row order.
pub(crate) fn column_sums(data: &[f32], cols: usize) -> Vec<f32> {
    let mut acc = vec![0f64; cols];
    for row in data.chunks(cols) {
        for (a, &v) in acc.iter_mut().zip(row) {
            *a += f64::from(v);
        }
    }
    acc.into_iter().map(|a| a as f32).collect()
}

/// Writes `bias` into every row of a row-major matrix with `bias.len()` columns.
pub(crate) fn fill_rows(dst: &mut [f32], bias: &[f32]) {
    let block = bias.len().max(1) * 64;
    let pieces = min_len(dst.len().div_ceil(block), dst.len());
    dst.par_chunks_mut(block)
        .with_min_len(pieces)
        .for_each(|block| {
            for row in block.chunks_mut(bias.len()) {
                row.copy_from_slice(bias);
            }
        });
}

/// The checked dimensions of a convolution's operands.
pub(crate) struct ConvDims {
    pub batch: usize,
    pub len: usize,
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
}

/// Checks a `(batch, length, in)` signal, a PyTorch-layout weight (`(out, in, k)` for a
/// convolution, `(in, out, k)` for a transposed one) and an `(out)` bias, naming `op` in errors.
pub(crate) fn conv_dims(
    op: &'static str,
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    transposed: bool,
) -> std::result::Result<ConvDims, super::NnError> {
    let fail = |problem: String| super::NnError::Shape { op, problem };
    let (batch, len, cin) = x.dims3().map_err(|_| {
        fail(format!(
            "input must be (batch, length, channels), got {:?}",
            x.dims()
        ))
    })?;
    let layout = if transposed {
        "(in, out, k)"
    } else {
        "(out, in, k)"
    };
    let (a, b, k) = weight
        .dims3()
        .map_err(|_| fail(format!("weight must be {layout}, got {:?}", weight.dims())))?;
    let (win, cout) = if transposed { (a, b) } else { (b, a) };
    if win != cin || bias.dims() != [cout] {
        let expected = if transposed {
            format!("({cin}, out, k)")
        } else {
            format!("(out, {cin}, k)")
        };
        return Err(fail(format!(
            "input has {cin} channels, weight is {:?}, bias is {:?}: expected weight {expected} \
             and bias (out)",
            weight.dims(),
            bias.dims()
        )));
    }
    Ok(ConvDims {
        batch,
        len,
        cin,
        cout,
        k,
    })
}

/// Defines `$name`, which runs the `#[inline(always)]` function `$body` compiled for the widest
/// vector unit the CPU has (AVX-512, else AVX2, else the x86-64 baseline of 4 lanes), chosen at run
/// time. For the elementwise and per-channel loops of the custom ops: they are plain floating-point
/// arithmetic in a fixed order, which Rust never reorders or contracts into fused multiply-adds, so
/// every width gives the same bits (tested per op); only the number of lanes per instruction
/// changes. `$body` and everything it calls must be `#[inline(always)]`, so that they are compiled
/// inside the wide functions.
macro_rules! widest {
    ($name:ident, $body:path, ($($arg:ident: $ty:ty),*) $(-> $ret:ty)?) => {
        fn $name($($arg: $ty),*) $(-> $ret)? {
            /// The body compiled with AVX-512F.
            ///
            /// # Safety
            /// The CPU must support AVX-512F.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f")]
            unsafe fn avx512($($arg: $ty),*) $(-> $ret)? {
                $body($($arg),*)
            }

            /// The body compiled with AVX2.
            ///
            /// # Safety
            /// The CPU must support AVX2.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                $body($($arg),*)
            }

            #[cfg(target_arch = "x86_64")]
            {
                if std::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports AVX-512F, checked just above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU supports AVX2, checked just above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use widest;
