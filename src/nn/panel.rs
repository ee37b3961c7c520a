//! Matrix products against a fixed right-hand side stored as contiguous column panels, for the
//! frozen weights of the Winograd convolutions.
//!
//! At batch 1 a Winograd product `M = V · U` has few rows (one per tile: 24 at the U-Net's
//! deepest level for H = 384), so each weight element is used only a few times after it is
//! loaded. Read in place with the row stride of a `(in, out)` matrix, the weights arrive one cache
//! line per inner step, and the kernel waits on the cache hierarchy: measured on a Zen 3 core,
//! a `24 × 256 × 256` product with weights not yet in L2 ran at 28 GFLOP/s through the `gemm`
//! crate, against 83 with them there. Stored as panels of [`PANEL`] columns, each panel one
//! contiguous run in the order the kernel reads it, the weights stream in sequentially, which the
//! hardware prefetcher keeps ahead of.
//!
//! The kernel computes a `6 × 16` block of the product with twelve 8-lane accumulators. Every
//! output is one fused multiply-add chain over the inner index in increasing order, starting from
//! zero, whatever the shapes: the result equals [`reference()`]'s bit for bit (tested), and does not
//! depend on threads.

/// Columns per panel: two 8-lane vectors.
pub const PANEL: usize = 16;

/// Rows per kernel block.
const ROWS: usize = 6;

/// A `k × n` row-major matrix (`n` a multiple of [`PANEL`]) stored as `n / PANEL` panels, panel
/// `p` holding columns `p·PANEL ..` row by row: element `(i, j)` at `(j / PANEL)·k·PANEL +
/// i·PANEL + j % PANEL`.
#[derive(Clone, Debug)]
pub struct Panels {
    k: usize,
    n: usize,
    data: Vec<f32>,
}

impl Panels {
    /// Packs a row-major `k × n` matrix; `None` when `n` is not a multiple of [`PANEL`] or the
    /// slice has another length.
    pub fn pack(b: &[f32], k: usize, n: usize) -> Option<Self> {
        if n % PANEL != 0 || b.len() != k * n {
            return None;
        }
        let mut data = Vec::with_capacity(k * n);
        for p in 0..n / PANEL {
            for i in 0..k {
                data.extend_from_slice(&b[i * n + p * PANEL..i * n + (p + 1) * PANEL]);
            }
        }
        Some(Self { k, n, data })
    }

    /// Rows (the inner dimension of a product).
    pub fn k(&self) -> usize {
        self.k
    }

    /// Columns.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Whether this CPU runs the panel kernel (x86-64 with AVX2 and FMA). Elsewhere
    /// [`Panels::matmul`] runs [`reference()`], which gives the same bits, slowly.
    pub fn kernel_available() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// `dst ← a · self` for a row-major `m × k` matrix `a` and a row-major `m × n` `dst`.
    ///
    /// # Panics
    /// When the slices do not have these shapes.
    pub fn matmul(&self, m: usize, a: &[f32], dst: &mut [f32]) {
        let (k, n) = (self.k, self.n);
        assert!(
            a.len() == m * k && dst.len() == m * n,
            "panel product shapes"
        );
        #[cfg(target_arch = "x86_64")]
        if Self::kernel_available() {
            for p in 0..n / PANEL {
                let panel = &self.data[p * k * PANEL..(p + 1) * k * PANEL];
                let mut r0 = 0;
                while r0 < m {
                    let rows = ROWS.min(m - r0);
                    // SAFETY: AVX2 and FMA are available (checked above); the block's rows
                    // `r0 .. r0 + rows` of `a` and `dst` and the panel's `k·PANEL` entries are in
                    // bounds (shapes asserted above).
                    unsafe {
                        match rows {
                            6 => block::<6>(k, n, panel, a, dst, r0, p * PANEL),
                            5 => block::<5>(k, n, panel, a, dst, r0, p * PANEL),
                            4 => block::<4>(k, n, panel, a, dst, r0, p * PANEL),
                            3 => block::<3>(k, n, panel, a, dst, r0, p * PANEL),
                            2 => block::<2>(k, n, panel, a, dst, r0, p * PANEL),
                            _ => block::<1>(k, n, panel, a, dst, r0, p * PANEL),
                        }
                    }
                    r0 += rows;
                }
            }
            return;
        }
        let b = self.unpack();
        reference(m, k, n, a, &b, dst);
    }

    /// The row-major `k × n` matrix.
    pub fn unpack(&self) -> Vec<f32> {
        let (k, n) = (self.k, self.n);
        let mut b = vec![0f32; k * n];
        for p in 0..n / PANEL {
            for i in 0..k {
                let src = &self.data[(p * k + i) * PANEL..(p * k + i + 1) * PANEL];
                b[i * n + p * PANEL..i * n + (p + 1) * PANEL].copy_from_slice(src);
            }
        }
        b
    }
}

/// `dst ← a · b` (row-major, `m × k` times `k × n`) with each output one fused multiply-add
/// chain over the inner index in increasing order, from zero: the panel kernel's arithmetic.
pub fn reference(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], dst: &mut [f32]) {
    for i in 0..m {
        for j in 0..n {
            let mut acc = 0f32;
            for l in 0..k {
                acc = a[i * k + l].mul_add(b[l * n + j], acc);
            }
            dst[i * n + j] = acc;
        }
    }
}

/// Rows `r0 .. r0 + R` of `dst` in columns `c0 .. c0 + 16`.
///
/// # Safety
/// AVX2 and FMA must be available; `a` must hold rows `r0 .. r0 + R` of `k` entries, `dst` rows
/// `r0 .. r0 + R` of `n ≥ c0 + 16` entries, and `panel` `k · 16` entries.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block<const R: usize>(
    k: usize,
    n: usize,
    panel: &[f32],
    a: &[f32],
    dst: &mut [f32],
    r0: usize,
    c0: usize,
) {
    use std::arch::x86_64::{
        __m256, _mm256_broadcast_ss, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_setzero_ps,
        _mm256_storeu_ps,
    };
    // SAFETY: the caller guarantees the features and the bounds stated above.
    unsafe {
        debug_assert!(panel.len() == k * PANEL && a.len() >= (r0 + R) * k);
        debug_assert!(dst.len() >= (r0 + R - 1) * n + c0 + PANEL);
        let mut lo: [__m256; R] = [_mm256_setzero_ps(); R];
        let mut hi: [__m256; R] = [_mm256_setzero_ps(); R];
        let pp = panel.as_ptr();
        let ap = a.as_ptr().add(r0 * k);
        for l in 0..k {
            let b0 = _mm256_loadu_ps(pp.add(l * PANEL));
            let b1 = _mm256_loadu_ps(pp.add(l * PANEL + 8));
            for r in 0..R {
                let x = _mm256_broadcast_ss(&*ap.add(r * k + l));
                lo[r] = _mm256_fmadd_ps(x, b0, lo[r]);
                hi[r] = _mm256_fmadd_ps(x, b1, hi[r]);
            }
        }
        let dp = dst.as_mut_ptr();
        for r in 0..R {
            let out = dp.add((r0 + r) * n + c0);
            _mm256_storeu_ps(out, lo[r]);
            _mm256_storeu_ps(out.add(8), hi[r]);
        }
    }
}
