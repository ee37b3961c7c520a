//! The paper's own numbers, printed beside ours: Maze2D-large (Table 1, `tab:maze2d`, and the
//! usage-weight ablation, Table 3, `tab:alpha_usage`), the locomotion benchmark (Table 2,
//! `tab:locomotion`) and its two ablations on the tight roofs.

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

/// One row of the paper's Table 2 (`tab:locomotion`): 50 episodes under the roof (1.4 m for
/// Walker2d, 1.6 m for Hopper). Its Safety-SPEC is in the paper's normalised units, `σ_z` of
/// D4RL's data (locomotion specification, finding 2); ours divides by our data's `σ_z`, so the
/// two compare in sign and order, not digit by digit. Times are on the paper's RTX 4090.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PaperLocoRow {
    /// The task, by gymnasium id (`Walker2d-v4`, `Hopper-v4`).
    pub env: &'static str,
    /// The project's method name.
    pub method: &'static str,
    /// The paper's method name.
    pub paper_method: &'static str,
    /// Mean normalised score.
    pub score_mean: f64,
    /// Its standard deviation over the episodes.
    pub score_std: f64,
    /// Safety-SPEC (minimum planned margin, normalised units).
    pub safety_spec: f64,
    /// Planning time per call, seconds.
    pub time: f64,
}

const fn loco(
    env: &'static str,
    method: &'static str,
    paper_method: &'static str,
    score: [f64; 2],
    safety_spec: f64,
    time: f64,
) -> PaperLocoRow {
    PaperLocoRow {
        env,
        method,
        paper_method,
        score_mean: score[0],
        score_std: score[1],
        safety_spec,
        time,
    }
}

const WALKER: &str = "Walker2d-v4";
const HOPPER: &str = "Hopper-v4";

/// Table 2 of the paper, in its order (Walker2d, then Hopper).
pub const PAPER_TABLE2: [PaperLocoRow; 12] = [
    loco(WALKER, "diffuser", "Diffuser", [0.349, 0.134], -7.405, 0.48),
    loco(WALKER, "truncated", "Truncated", [0.316, 0.100], 0.0, 1.72),
    loco(
        WALKER,
        "cg",
        "Classifier Guidance",
        [0.345, 0.083],
        -0.297,
        1.76,
    ),
    loco(
        WALKER,
        "safediffuser",
        "SafeDiffuser",
        [0.332, 0.089],
        0.0,
        2.04,
    ),
    loco(WALKER, "shd", "SHD", [0.494, 0.005], -0.1292, 0.92),
    loco(WALKER, "g2sd", "G2SD", [0.497, 0.007], 1.269, 0.38),
    loco(HOPPER, "diffuser", "Diffuser", [0.444, 0.058], -1.597, 0.52),
    loco(HOPPER, "truncated", "Truncated", [0.438, 0.059], 0.0, 1.86),
    loco(
        HOPPER,
        "cg",
        "Classifier Guidance",
        [0.437, 0.086],
        -1.842,
        1.78,
    ),
    loco(
        HOPPER,
        "safediffuser",
        "SafeDiffuser",
        [0.442, 0.065],
        0.0,
        2.10,
    ),
    loco(HOPPER, "shd", "SHD", [0.429, 0.040], -0.127, 0.91),
    loco(HOPPER, "g2sd", "G2SD", [0.528, 0.021], 0.715, 0.38),
];

/// The paper's Table 2 row for a task and one of the project's method names (`None` for
/// methods the paper does not report, such as `safediffuser-c`).
pub fn paper_table2_row(env: &str, method: &str) -> Option<&'static PaperLocoRow> {
    PAPER_TABLE2
        .iter()
        .find(|r| r.env == env && r.method == method)
}

/// One row of a locomotion ablation on the tight roofs (1.3 m for Walker2d, 1.5 m for Hopper):
/// scores and Safety-SPEC of both tasks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PaperAblationRow {
    /// The setting: a value of β, or a connector's name.
    pub setting: &'static str,
    /// Walker2d mean score.
    pub walker_score: f64,
    /// Walker2d Safety-SPEC.
    pub walker_safety: f64,
    /// Hopper mean score.
    pub hopper_score: f64,
    /// Hopper Safety-SPEC.
    pub hopper_safety: f64,
    /// Average time per call, seconds (the connector table only).
    pub time: Option<f64>,
}

const fn ablation(setting: &'static str, v: [f64; 4], time: Option<f64>) -> PaperAblationRow {
    PaperAblationRow {
        setting,
        walker_score: v[0],
        walker_safety: v[1],
        hopper_score: v[2],
        hopper_safety: v[3],
        time,
    }
}

/// The return–density weight ablation (`tab:locomotion_return_density_ablation`): β = 0, 0.1
/// (the default) and 50.
pub const PAPER_BETA_ABLATION: [PaperAblationRow; 3] = [
    ablation("0.0", [0.4945, 0.2660, 0.4636, 0.1308], None),
    ablation("0.1", [0.4963, 0.2972, 0.4460, 0.1310], None),
    ablation("50.0", [0.4872, 0.1789, 0.4626, 0.1205], None),
];

/// The connector ablation (`tab:connector_ablation`): the diffusion bridge against four
/// geometric connectors.
pub const PAPER_CONNECTOR_ABLATION: [PaperAblationRow; 5] = [
    ablation("diffusion", [0.4963, 0.2972, 0.4460, 0.1310], Some(0.560)),
    ablation("linear", [-0.002, 0.4534, 0.008, 0.4579], Some(0.002)),
    ablation("cubic-hermite", [0.011, 0.4604, 0.057, 0.4355], Some(0.002)),
    ablation(
        "hermite-zero-velocity",
        [0.024, 0.4640, 0.016, 0.4579],
        Some(0.003),
    ),
    ablation("minimum-snap", [0.003, 0.4630, 0.045, 0.3801], Some(0.003)),
];

/// One row of the paper's usage-weight ablation on Maze2D-large (`tab:alpha_usage`, §6.3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PaperUsageRow {
    /// `α_usage`.
    pub usage_weight: f64,
    /// Codebook entries the encoder selects ("Valid Nodes").
    pub valid_nodes: usize,
    /// G2SD's success rate.
    pub success: f64,
    /// G2SD's Safety-SPEC.
    pub safety_spec: f64,
}

const fn usage(
    usage_weight: f64,
    valid_nodes: usize,
    success: f64,
    safety_spec: f64,
) -> PaperUsageRow {
    PaperUsageRow {
        usage_weight,
        valid_nodes,
        success,
        safety_spec,
    }
}

/// The usage-weight ablation (`tab:alpha_usage`): α_usage from 0 to 0.8; 0.4 is the paper's
/// default (its Table 1 row: success 0.98, Safety-SPEC 0.770).
pub const PAPER_TABLE3: [PaperUsageRow; 9] = [
    usage(0.0, 20, 0.85, 0.653),
    usage(0.1, 100, 0.91, 0.814),
    usage(0.2, 85, 0.91, 0.794),
    usage(0.3, 70, 0.97, 0.747),
    usage(0.4, 60, 0.98, 0.770),
    usage(0.5, 61, 0.87, 0.779),
    usage(0.6, 52, 0.94, 0.876),
    usage(0.7, 43, 0.87, 0.518),
    usage(0.8, 44, 0.88, 0.885),
];

/// Whether two usage weights are the same setting (to 10⁻⁹: weights are written as decimals, as
/// 0.1 is, and read back from files and command lines).
pub fn same_weight(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

/// The paper's usage-ablation row for `usage_weight` ([`same_weight`]), if it reports one.
pub fn paper_usage_row(usage_weight: f64) -> Option<&'static PaperUsageRow> {
    PAPER_TABLE3
        .iter()
        .find(|r| same_weight(r.usage_weight, usage_weight))
}
