//! The regularized incomplete beta function in log space, `ln I_x(a, b)` and `ln(1 − I_x(a, b))`.
//!
//! # Method
//!
//! `I_x(a, b) = x^a y^b / (a B(a, b)) · 1/(1 + d₁/(1 + d₂/(1 + …)))` with `y = 1 − x`,
//! `d_{2m+1} = −(a + m)(a + b + m) x / ((a + 2m)(a + 2m + 1))`,
//! `d_{2m} = m (b − m) x / ((a + 2m − 1)(a + 2m))`. The fraction converges quickly for
//! `x < (a + 1)/(a + b + 2)`; on the other side the symmetry `I_x(a, b) = 1 − I_y(b, a)` is used.
//! The prefactor is formed in logs from `ln x`, `ln y` supplied by the caller (so `y` need not be
//! computed as `1 − x`) and [`crate::special::ln_beta`], which cancels the large parts of the
//! log-gammas analytically; the rare-event corner (`b` a small integer, `a` large) uses a finite
//! sum instead (see `ln_direct`). The tail that the fraction computes directly is accurate in relative
//! terms however small it is; the other is its complement.

use crate::special::ln_beta;

/// A point of `(0, 1)` given by both `x` and `y = 1 − x` and their logarithms, so that neither
/// tail loses digits near 0 or 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitPoint {
    /// `x`.
    pub x: f64,
    /// `1 − x`.
    pub y: f64,
    /// `ln x`.
    pub ln_x: f64,
    /// `ln(1 − x)`.
    pub ln_y: f64,
}

impl UnitPoint {
    /// The point with logit `t = ln(x/(1 − x))`; both `x` and `1 − x` are accurate.
    pub fn from_logit(t: f64) -> Self {
        let ln_x = -(-t).exp().ln_1p();
        let ln_y = -t.exp().ln_1p();
        Self {
            x: ln_x.exp(),
            y: ln_y.exp(),
            ln_x,
            ln_y,
        }
    }

    /// The point `x` (with `1 − x` computed by subtraction).
    pub fn new(x: f64) -> Self {
        Self {
            x,
            y: 1.0 - x,
            ln_x: x.ln(),
            ln_y: (-x).ln_1p(),
        }
    }

    /// The mirrored point `1 − x`.
    pub fn mirror(&self) -> Self {
        Self {
            x: self.y,
            y: self.x,
            ln_x: self.ln_y,
            ln_y: self.ln_x,
        }
    }
}

/// `(ln I_x(a, b), ln(1 − I_x(a, b)))` for `a, b > 0`.
pub fn ln_beta_inc(a: f64, b: f64, p: UnitPoint) -> (f64, f64) {
    if p.x <= 0.0 {
        return (f64::NEG_INFINITY, 0.0);
    }
    if p.y <= 0.0 {
        return (0.0, f64::NEG_INFINITY);
    }
    if p.x < (a + 1.0) / (a + b + 2.0) {
        let ln_i = ln_direct(a, b, p);
        (ln_i, ln_one_minus_exp(ln_i))
    } else {
        let ln_c = ln_direct(b, a, p.mirror());
        (ln_one_minus_exp(ln_c), ln_c)
    }
}

/// `ln I_x(a, b)` on the side where it is the small tail.
///
/// When `b` is a small integer and `a` large (the rare-event corner: few failures in many
/// trials, `x` close to 1), the fraction needs very many terms and accumulates rounding, so the
/// finite sum `I_x(a, b) = Σ_{j<b} C(a + b − 1, j) y^j x^{a+b−1−j}` of `b` positive terms is used
/// instead.
fn ln_direct(a: f64, b: f64, p: UnitPoint) -> f64 {
    if b.fract() == 0.0 && b <= 64.0 && a >= 100.0 {
        let n = a + b - 1.0;
        let mut ln_term = n * p.ln_x;
        let first = ln_term;
        let mut sum = 1.0;
        for j in 0..(b as u32 - 1) {
            let j = f64::from(j);
            ln_term += ((n - j) / (j + 1.0)).ln() + p.ln_y - p.ln_x;
            sum += (ln_term - first).exp();
        }
        return first + sum.ln();
    }
    ln_front(a, b, p) + continued_fraction(a, b, p.x).ln()
}

/// `ln(x^a y^b / (a B(a, b)))`.
fn ln_front(a: f64, b: f64, p: UnitPoint) -> f64 {
    a * p.ln_x + b * p.ln_y - ln_beta(a, b) - a.ln()
}

/// `ln(1 − e^l)` for `l ≤ 0`, accurate near both ends.
fn ln_one_minus_exp(l: f64) -> f64 {
    if l > -std::f64::consts::LN_2 {
        (-l.exp_m1()).ln()
    } else {
        (-l.exp()).ln_1p()
    }
}

/// The continued fraction `1/(1 + d₁/(1 + d₂/(1 + …)))` by the modified Lentz method.
fn continued_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    d = if d.abs() < TINY { TINY } else { d };
    d = 1.0 / d;
    let mut f = d;
    for m in 1..200_000u32 {
        let m = f64::from(m);
        let even = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        for coef in [
            even,
            -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0)),
        ] {
            d = 1.0 + coef * d;
            d = if d.abs() < TINY { TINY } else { d };
            c = 1.0 + coef / c;
            c = if c.abs() < TINY { TINY } else { c };
            d = 1.0 / d;
            f *= c * d;
        }
        if (c * d - 1.0).abs() < 1e-16 {
            break;
        }
    }
    f
}
