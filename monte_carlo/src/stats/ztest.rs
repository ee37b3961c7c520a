//! z-tests of a Monte-Carlo mean against an exact value.
//!
//! # Statement
//!
//! If `m` is the mean of `n` independent draws with variance `v` (known, or estimated with many
//! draws), `z = (m − μ)/√(v/n)` is approximately standard normal when the true mean is `μ`. The
//! test rejects when `|z| > Φ⁻¹(1 − α/2)`.

use crate::error::{self, Result};
use crate::special::{normal_quantile, normal_sf};
use serde::{Deserialize, Serialize};

/// The outcome of a z-test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZTest {
    /// The standardised difference `(estimate − exact)/std_error`.
    pub z: f64,
    /// The two-sided p-value `2(1 − Φ(|z|))`.
    pub p_value: f64,
    /// The threshold `Φ⁻¹(1 − α/2)`.
    pub threshold: f64,
    /// Whether `|z| ≤ threshold` (the estimate is consistent with the exact value).
    pub consistent: bool,
}

/// The two-sided threshold `Φ⁻¹(1 − alpha/2)`.
pub fn z_threshold(alpha: f64) -> Result<f64> {
    error::level("alpha", alpha)?;
    Ok(-normal_quantile(alpha / 2.0))
}

/// Tests `estimate` against `exact` with standard error `std_error` at two-sided level `alpha`.
pub fn z_test(estimate: f64, exact: f64, std_error: f64, alpha: f64) -> Result<ZTest> {
    error::finite("estimate", estimate)?;
    error::finite("exact", exact)?;
    error::positive("std_error", std_error)?;
    let threshold = z_threshold(alpha)?;
    let z = (estimate - exact) / std_error;
    Ok(ZTest {
        z,
        p_value: 2.0 * normal_sf(z.abs()),
        threshold,
        consistent: z.abs() <= threshold,
    })
}
