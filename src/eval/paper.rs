//! The paper's own Maze2D-large numbers (Table 1, `tab:maze2d`), printed beside ours.

use serde::Serialize;

/// One row of the paper's Table 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PaperRow {
    /// The paper's method name.
    pub method: &'static str,
    /// Success rate.
    pub success: f64,
    /// Fractions failing by wall contact, unsafe-set entry and time-out.
    pub fail_wall: f64,
    /// Fraction entering the unsafe set.
    pub fail_obst: f64,
    /// Fraction timing out.
    pub fail_time: f64,
    /// Safety-SPEC.
    pub safety_spec: f64,
    /// Plan length, mean.
    pub steps_mean: f64,
    /// Plan length, standard deviation.
    pub steps_std: f64,
    /// Planning time (s), on the paper's GPU.
    pub time: f64,
}

const fn row(
    method: &'static str,
    r: [f64; 4],
    safety_spec: f64,
    steps: [f64; 2],
    time: f64,
) -> PaperRow {
    PaperRow {
        method,
        success: r[0],
        fail_wall: r[1],
        fail_obst: r[2],
        fail_time: r[3],
        safety_spec,
        steps_mean: steps[0],
        steps_std: steps[1],
        time,
    }
}

/// Table 1 of the paper, in its order.
pub const PAPER_TABLE1: [PaperRow; 6] = [
    row(
        "Diffuser",
        [0.52, 0.26, 0.21, 0.01],
        -0.924,
        [384.0, 0.0],
        0.70,
    ),
    row(
        "Truncated",
        [0.37, 0.30, 0.33, 0.00],
        -8.941e-7,
        [384.0, 0.0],
        2.02,
    ),
    row(
        "Classifier Guidance",
        [0.52, 0.26, 0.21, 0.01],
        -0.922,
        [384.0, 0.0],
        0.73,
    ),
    row(
        "SafeDiffuser",
        [0.36, 0.40, 0.23, 0.01],
        0.010,
        [384.0, 0.0],
        40.69,
    ),
    row("SHD", [0.46, 0.19, 0.32, 0.00], -0.985, [372.0, 0.0], 1.02),
    row(
        "G2SD",
        [0.98, 0.02, 0.00, 0.00],
        0.770,
        [219.5, 138.9],
        0.99,
    ),
];

/// The paper's row for one of the project's method names (`None` for methods the paper does not
/// report, such as `safediffuser-res` or `truncated-all`).
pub fn paper_row(method: &str) -> Option<&'static PaperRow> {
    let name = match method {
        "diffuser" => "Diffuser",
        "truncated" => "Truncated",
        "cg" => "Classifier Guidance",
        "safediffuser" | "safediffuser-qp" => "SafeDiffuser",
        "hd" => "SHD",
        "g2sd" => "G2SD",
        _ => return None,
    };
    PAPER_TABLE1.iter().find(|r| r.method == name)
}

/// A Safety-SPEC value as the paper prints it: three decimals, or scientific notation for
/// values below 10⁻³ in magnitude (Truncated's −8.941e−7).
pub fn format_spec(v: f64) -> String {
    if v != 0.0 && v.abs() < 1e-3 {
        format!("{v:.3e}")
    } else {
        format!("{v:.3}")
    }
}
