//! Gaussian processes pinned at anchor times: the Brownian bridge and its smooth impostor.
//!
//! # Statement
//!
//! For a centred Gaussian process with covariance `k` observed at times `t`, conditioning on
//! `X(a_j) = 0` at anchors `a` leaves a centred Gaussian vector with covariance
//! `C = K_tt − K_ta K_aa⁻¹ K_at`. With the Brownian kernel `σ² min(s, t)` and anchors at the
//! segment ends, `C` is the covariance of independent Brownian bridges, one per segment (the
//! Markov property). With the squared-exponential (SE) kernel `v e^{−(s−t)²/(2ℓ²)}`, `C` is the
//! covariance of a *smooth* pinned process, which is the positive control of the Brownian-bridge
//! diagnostics in [`crate::diagnostics`]: its variance profile looks parabolic, but its quadratic
//! variation vanishes and residuals next to a shared anchor are strongly anti-correlated.
//!
//! # Method
//!
//! `C` is factored as `L Lᵀ` by a pivoted Cholesky decomposition that stops when the largest
//! remaining diagonal falls below `1e-12` of the largest variance (the SE covariance has low
//! numerical rank); a draw is `L z` with `z` standard normal.

use crate::error::{self, Result, TheoryError};
use rand::Rng;
use rand_distr::StandardNormal;

/// A covariance kernel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kernel {
    /// Brownian motion started at 0 with diffusion coefficient `sigma²`: `σ² min(s, t)`.
    Brownian {
        /// `σ`.
        sigma: f64,
    },
    /// Squared exponential `variance · exp(−(s − t)²/(2 length²))`.
    SquaredExponential {
        /// Length scale `ℓ`.
        length: f64,
        /// Marginal variance `v`.
        variance: f64,
    },
}

impl Kernel {
    /// `k(s, t)`.
    pub fn eval(&self, s: f64, t: f64) -> f64 {
        match *self {
            Kernel::Brownian { sigma } => sigma * sigma * s.min(t),
            Kernel::SquaredExponential { length, variance } => {
                let d = (s - t) / length;
                variance * (-0.5 * d * d).exp()
            }
        }
    }

    fn validate(&self) -> Result<()> {
        match *self {
            Kernel::Brownian { sigma } => error::positive("sigma", sigma).map(|_| ()),
            Kernel::SquaredExponential { length, variance } => {
                error::positive("length", length)?;
                error::positive("variance", variance).map(|_| ())
            }
        }
    }
}

/// A Gaussian process conditioned to vanish at anchor times, ready to sample on a time grid.
#[derive(Debug, Clone)]
pub struct PinnedProcess {
    times: Vec<f64>,
    /// Columns of the low-rank factor `L`, each of length `times.len()`.
    columns: Vec<Vec<f64>>,
}

impl PinnedProcess {
    /// Conditions `kernel` on zeros at `anchors` and factors the covariance on `times`.
    ///
    /// The anchors' covariance matrix must be positive definite (for the Brownian kernel do not
    /// pass the anchor 0, where the process already vanishes).
    pub fn new(kernel: Kernel, times: &[f64], anchors: &[f64]) -> Result<Self> {
        kernel.validate()?;
        let k_aa: Vec<Vec<f64>> = anchors
            .iter()
            .map(|&a| anchors.iter().map(|&b| kernel.eval(a, b)).collect())
            .collect();
        let chol = cholesky(&k_aa).ok_or(TheoryError::Undefined {
            what: "the conditioning on the anchors",
            why: "the anchors' covariance is singular; remove duplicate anchors (and t = 0 for the Brownian kernel)",
        })?;
        // W = L_aa⁻¹ K_at, so K_ta K_aa⁻¹ K_at = Wᵀ W.
        let w: Vec<Vec<f64>> = times
            .iter()
            .map(|&t| {
                let col: Vec<f64> = anchors.iter().map(|&a| kernel.eval(a, t)).collect();
                forward_solve(&chol, &col)
            })
            .collect();
        let n = times.len();
        let cov = |i: usize, j: usize| {
            let reduce: f64 = w[i].iter().zip(&w[j]).map(|(a, b)| a * b).sum();
            kernel.eval(times[i], times[j]) - reduce
        };
        Ok(Self {
            times: times.to_vec(),
            columns: pivoted_cholesky(n, cov),
        })
    }

    /// The time grid.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// The numerical rank of the conditioned covariance.
    pub fn rank(&self) -> usize {
        self.columns.len()
    }

    /// One draw of the pinned process on the time grid.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<f64> {
        let mut x = vec![0.0; self.times.len()];
        for col in &self.columns {
            let z: f64 = rng.sample(StandardNormal);
            x.iter_mut().zip(col).for_each(|(xi, c)| *xi += z * c);
        }
        x
    }

    /// The conditioned variance at each grid time (the diagonal of `L Lᵀ`).
    pub fn variance_profile(&self) -> Vec<f64> {
        (0..self.times.len())
            .map(|i| self.columns.iter().map(|c| c[i] * c[i]).sum())
            .collect()
    }
}

/// Lower-triangular Cholesky factor of a small symmetric positive-definite matrix.
fn cholesky(a: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let mut l = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                let d = a[i][i] - s;
                if d <= 0.0 {
                    return None;
                }
                l[i][i] = d.sqrt();
            } else {
                l[i][j] = (a[i][j] - s) / l[j][j];
            }
        }
    }
    Some(l)
}

/// Solves `L y = b` for lower-triangular `L`.
fn forward_solve(l: &[Vec<f64>], b: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; b.len()];
    for i in 0..b.len() {
        let s: f64 = (0..i).map(|k| l[i][k] * y[k]).sum();
        y[i] = (b[i] - s) / l[i][i];
    }
    y
}

/// Pivoted Cholesky of the `n × n` PSD matrix `cov(i, j)`, stopping at relative tolerance 1e-12.
fn pivoted_cholesky(n: usize, cov: impl Fn(usize, usize) -> f64) -> Vec<Vec<f64>> {
    let mut diag: Vec<f64> = (0..n).map(|i| cov(i, i).max(0.0)).collect();
    let scale = diag.iter().cloned().fold(0.0, f64::max);
    let mut used = vec![false; n];
    let mut columns: Vec<Vec<f64>> = Vec::new();
    for _ in 0..n {
        let (pivot, &d) = diag
            .iter()
            .enumerate()
            .filter(|(i, _)| !used[*i])
            .max_by(|a, b| a.1.total_cmp(b.1))
            .expect("an unused index remains");
        if d <= 1e-12 * scale || d <= 0.0 {
            break;
        }
        used[pivot] = true;
        let root = d.sqrt();
        let mut col = vec![0.0; n];
        for m in 0..n {
            if used[m] && m != pivot {
                continue;
            }
            let prior: f64 = columns.iter().map(|c| c[m] * c[pivot]).sum();
            col[m] = (cov(m, pivot) - prior) / root;
        }
        col[pivot] = root;
        for m in 0..n {
            if !used[m] {
                diag[m] -= col[m] * col[m];
            }
        }
        columns.push(col);
    }
    columns
}

#[cfg(test)]
mod tests {
    //! The factorisations against nalgebra, an independent implementation.
    use super::{cholesky, forward_solve, pivoted_cholesky};
    use nalgebra::{Cholesky, DMatrix};
    use rand::{Rng, SeedableRng};

    fn random_spd(n: usize, rank: usize, rng: &mut impl Rng) -> DMatrix<f64> {
        let b = DMatrix::from_fn(n, rank, |_, _| rng.random_range(-1.0..1.0));
        &b * b.transpose()
    }

    fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
        (0..m.nrows())
            .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
            .collect()
    }

    #[test]
    fn cholesky_and_forward_solve_match_nalgebra() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for n in 1..=8 {
            let a = random_spd(n, n + 2, &mut rng);
            let ours = cholesky(&rows(&a)).expect("positive definite");
            let theirs = Cholesky::new(a.clone()).expect("positive definite").l();
            for i in 0..n {
                for j in 0..n {
                    assert!((ours[i][j] - theirs[(i, j)]).abs() < 1e-12, "n = {n}");
                }
            }
            let b: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let y = forward_solve(&ours, &b);
            let y_theirs = theirs
                .solve_lower_triangular(&DMatrix::from_column_slice(n, 1, &b))
                .unwrap();
            for i in 0..n {
                assert!((y[i] - y_theirs[i]).abs() < 1e-10);
            }
        }
        // Control: an indefinite matrix is refused by both.
        let bad = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(cholesky(&rows(&bad)).is_none());
        assert!(Cholesky::new(bad).is_none());
    }

    /// The conditioned covariances are singular (the process vanishes at the anchors), so the
    /// crate factors them by a pivoted Cholesky that stops at the numerical rank; nalgebra's
    /// Cholesky has no pivoting. The factor's rank equals the numerical rank of nalgebra's
    /// symmetric eigen-decomposition (eigenvalues above 1e-12 of the largest), and it
    /// reproduces the matrix.
    #[test]
    fn pivoted_cholesky_finds_the_rank_of_semidefinite_matrices() {
        use nalgebra::SymmetricEigen;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        for (n, rank) in [(6, 3), (9, 4), (12, 11), (5, 5)] {
            let a = random_spd(n, rank, &mut rng);
            let eig = SymmetricEigen::new(a.clone()).eigenvalues;
            let top = eig.iter().cloned().fold(0.0, f64::max);
            let numerical_rank = eig.iter().filter(|&&l| l > 1e-12 * top).count();
            assert_eq!(numerical_rank, rank);
            let cols = pivoted_cholesky(n, |i, j| a[(i, j)]);
            assert_eq!(cols.len(), numerical_rank, "rank of the factor, n = {n}");
            let l = DMatrix::from_fn(n, cols.len(), |i, k| cols[k][i]);
            assert!((&l * l.transpose() - &a).amax() < 1e-10);
            // Control: the factor of a truncated rank misses the matrix.
            if cols.len() > 1 {
                let short = DMatrix::from_fn(n, cols.len() - 1, |i, k| cols[k][i]);
                assert!((&short * short.transpose() - &a).amax() > 1e-6);
            }
        }
    }
}
