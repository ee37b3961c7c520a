//! The Lambert W function: the solutions `w` of `w e^w = x`.
//!
//! # Statement
//!
//! For `x ≥ −1/e` the principal branch `W₀(x) ≥ −1` exists; for `−1/e ≤ x < 0` there is a second
//! real branch `W₋₁(x) ≤ −1`. Both meet at `W(−1/e) = −1`.
//!
//! # Method
//!
//! A starting value from the branch-point series `W ≈ −1 + p − p²/3 + 11p³/72`,
//! `p = ±√(2(1 + e x))` (near `−1/e`), or from logarithms (away from it), refined by Halley's
//! iteration on `w e^w − x` until the step is at the rounding level.

use crate::error::{self, Result, TheoryError};
use std::f64::consts::E;

/// `−1/e`, the branch point.
pub const BRANCH_POINT: f64 = -1.0 / E;

/// The principal branch `W₀(x)` for `x ≥ −1/e`.
pub fn lambert_w0(x: f64) -> Result<f64> {
    error::finite("x", x)?;
    check_domain(x)?;
    if x == 0.0 {
        return Ok(0.0);
    }
    let start = if x < -0.25 {
        branch_series(x, 1.0)
    } else if x < 3.0 {
        (1.0 + x).ln() * 0.8
    } else {
        let l = x.ln();
        l - l.ln()
    };
    Ok(halley(x, start))
}

/// The lower branch `W₋₁(x)` for `−1/e ≤ x < 0`.
pub fn lambert_wm1(x: f64) -> Result<f64> {
    error::finite("x", x)?;
    check_domain(x)?;
    if x >= 0.0 {
        return Err(TheoryError::OutOfRange {
            name: "x",
            value: x,
            expected: "-1/e <= x < 0 for the branch W_-1",
        });
    }
    let start = if x < -0.25 {
        branch_series(x, -1.0)
    } else {
        let l = (-x).ln();
        l - (-l).ln()
    };
    Ok(halley(x, start))
}

fn check_domain(x: f64) -> Result<()> {
    // One ulp of slack: −1/e itself is not representable, and callers compute it.
    if x < BRANCH_POINT - 1e-17 {
        return Err(TheoryError::OutOfRange {
            name: "x",
            value: x,
            expected: "x >= -1/e (about -0.367879)",
        });
    }
    Ok(())
}

/// The series at the branch point, with `p` of the given sign.
fn branch_series(x: f64, sign: f64) -> f64 {
    let p = sign * (2.0 * (1.0 + E * x)).max(0.0).sqrt();
    -1.0 + p - p * p / 3.0 + 11.0 / 72.0 * p * p * p
}

fn halley(x: f64, mut w: f64) -> f64 {
    for _ in 0..100 {
        let ew = w.exp();
        let f = w * ew - x;
        if f == 0.0 || w == -1.0 {
            break;
        }
        let wp1 = w + 1.0;
        let step = f / (ew * wp1 - (w + 2.0) * f / (2.0 * wp1));
        w -= step;
        if step.abs() <= 4.0 * f64::EPSILON * w.abs().max(1.0) {
            break;
        }
    }
    w
}
