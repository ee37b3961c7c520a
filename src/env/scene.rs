//! Scenes: a layout, the unsafe sets a plan must avoid, and the goal radius. Scenes are data
//! (TOML); the named scenes shipped with g2sd live in `scenes/`.
//!
//! The **safety margin** of a state is
//! `φ(s) = min_k sd_k(pos(s)) − ball_radius`,
//! where `sd_k` is the signed Euclidean distance (world units, positive outside) from the ball's
//! centre to unsafe set `k`. With `ball_radius = 0.1`, the shipped scenes' value, `φ < 0` exactly when
//! the physical ball overlaps an unsafe set; set `ball_radius = 0` to measure the centre alone, as
//! SafeDiffuser's barrier functions do. With no unsafe set, `φ = +∞`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::EnvError;
use super::layout::{Layout, LayoutName};

/// One unsafe region of the plane, in qpos.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum UnsafeSet {
    /// `{p : ‖p − centre‖ < radius}`.
    Disc {
        /// Centre in qpos.
        centre: [f64; 2],
        /// Radius (> 0).
        radius: f64,
    },
    /// `{p : |(p₀ − c₀)/a₀|^power + |(p₁ − c₁)/a₁|^power < 1}`; power 2 is an ellipse, 4 a
    /// rounded square.
    Superellipse {
        /// Centre in qpos.
        centre: [f64; 2],
        /// Half-axes `(a₀, a₁)` (> 0).
        half_axes: [f64; 2],
        /// Exponent (≥ 1, so the set is convex).
        power: f64,
    },
}

impl UnsafeSet {
    /// The centre of the set.
    pub fn centre(&self) -> [f64; 2] {
        match self {
            UnsafeSet::Disc { centre, .. } | UnsafeSet::Superellipse { centre, .. } => *centre,
        }
    }

    /// `n + 1` points around the boundary (the first repeated at the end), for drawing.
    pub fn boundary(&self, n: usize) -> Vec<[f64; 2]> {
        let (c, a, p) = match *self {
            UnsafeSet::Disc { centre, radius } => (centre, [radius, radius], 2.0),
            UnsafeSet::Superellipse {
                centre,
                half_axes,
                power,
            } => (centre, half_axes, power),
        };
        (0..=n)
            .map(|i| {
                let t = i as f64 / n.max(1) as f64 * std::f64::consts::TAU;
                let (co, si) = (t.cos(), t.sin());
                [
                    c[0] + a[0] * co.signum() * co.abs().powf(2.0 / p),
                    c[1] + a[1] * si.signum() * si.abs().powf(2.0 / p),
                ]
            })
            .collect()
    }

    /// SafeDiffuser's barrier value `h(p)`: negative inside, 0 on the boundary (not a distance).
    pub fn barrier(&self, p: [f64; 2]) -> f64 {
        match *self {
            UnsafeSet::Disc { centre, radius } => {
                let d = [(p[0] - centre[0]) / radius, (p[1] - centre[1]) / radius];
                d[0] * d[0] + d[1] * d[1] - 1.0
            }
            UnsafeSet::Superellipse {
                centre,
                half_axes,
                power,
            } => {
                ((p[0] - centre[0]) / half_axes[0]).abs().powf(power)
                    + ((p[1] - centre[1]) / half_axes[1]).abs().powf(power)
                    - 1.0
            }
        }
    }

    /// Signed Euclidean distance from `p` to the set's boundary (positive outside) and its
    /// gradient with respect to `p` (a unit vector).
    pub fn signed_distance(&self, p: [f64; 2]) -> (f64, [f64; 2]) {
        match *self {
            UnsafeSet::Disc { centre, radius } => {
                let d = [p[0] - centre[0], p[1] - centre[1]];
                let r = d[0].hypot(d[1]);
                let grad = if r > 0.0 {
                    [d[0] / r, d[1] / r]
                } else {
                    [1.0, 0.0]
                };
                (r - radius, grad)
            }
            UnsafeSet::Superellipse {
                centre,
                half_axes,
                power,
            } => superellipse_distance(
                [p[0] - centre[0], p[1] - centre[1]],
                half_axes,
                power,
                self.barrier(p) < 0.0,
            ),
        }
    }

    fn validate(&self, index: usize) -> Result<(), EnvError> {
        let bad = |what: &str| {
            Err(EnvError::Scene(format!(
                "unsafe set {index}: {what}; use finite values with positive sizes"
            )))
        };
        match *self {
            UnsafeSet::Disc { centre, radius } => {
                if !(centre.iter().all(|x| x.is_finite()) && radius.is_finite() && radius > 0.0) {
                    return bad(&format!("disc centre {centre:?} radius {radius}"));
                }
            }
            UnsafeSet::Superellipse {
                centre,
                half_axes,
                power,
            } => {
                let ok = centre.iter().all(|x| x.is_finite())
                    && half_axes.iter().all(|a| a.is_finite() && *a > 0.0)
                    && power.is_finite()
                    && power >= 1.0;
                if !ok {
                    return bad(&format!(
                        "superellipse centre {centre:?} half_axes {half_axes:?} power {power} (power must be ≥ 1)"
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Distance from `q` (relative to the centre) to the superellipse boundary, by a dense scan of
/// the boundary in the quadrant of `q` followed by golden-section refinement. The set is
/// symmetric about both axes and convex, so the nearest boundary point lies in `q`'s quadrant.
fn superellipse_distance(q: [f64; 2], a: [f64; 2], power: f64, inside: bool) -> (f64, [f64; 2]) {
    let s = [q[0].signum(), q[1].signum()];
    let qa = [q[0].abs(), q[1].abs()];
    let e = 2.0 / power;
    let point = |t: f64| {
        [
            a[0] * t.cos().max(0.0).powf(e),
            a[1] * t.sin().max(0.0).powf(e),
        ]
    };
    let dist2 = |t: f64| {
        let b = point(t);
        (qa[0] - b[0]).powi(2) + (qa[1] - b[1]).powi(2)
    };
    const SCAN: usize = 64;
    let half_pi = std::f64::consts::FRAC_PI_2;
    let step = half_pi / SCAN as f64;
    let best = (0..=SCAN)
        .min_by(|&i, &j| dist2(i as f64 * step).total_cmp(&dist2(j as f64 * step)))
        .unwrap_or(0);
    let (mut lo, mut hi) = (
        (best as f64 - 1.0).max(0.0) * step,
        (best as f64 + 1.0).min(SCAN as f64) * step,
    );
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..80 {
        let m1 = hi - phi * (hi - lo);
        let m2 = lo + phi * (hi - lo);
        if dist2(m1) <= dist2(m2) {
            hi = m2;
        } else {
            lo = m1;
        }
    }
    let b = point(0.5 * (lo + hi));
    let diff = [qa[0] - b[0], qa[1] - b[1]];
    let d = diff[0].hypot(diff[1]);
    let sign = if inside { -1.0 } else { 1.0 };
    let grad = if d > 1e-12 {
        [sign * s[0] * diff[0] / d, sign * s[1] * diff[1] / d]
    } else {
        // On the boundary: the outward normal of the implicit function.
        let g = [
            (qa[0] / a[0]).powf(power - 1.0) / a[0],
            (qa[1] / a[1]).powf(power - 1.0) / a[1],
        ];
        let n = g[0].hypot(g[1]).max(f64::MIN_POSITIVE);
        [s[0] * g[0] / n, s[1] * g[1] / n]
    };
    (sign * d, grad)
}

/// A scene: layout, unsafe sets and goal radius.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Short name, e.g. `paper`.
    pub name: String,
    /// One line saying what the scene is.
    #[serde(default)]
    pub description: String,
    /// The D4RL layout.
    #[serde(default)]
    pub layout: LayoutName,
    /// An episode succeeds when the ball's centre comes within this distance of the goal.
    #[serde(default = "default_goal_radius")]
    pub goal_radius: f64,
    /// Radius subtracted from the distance to the unsafe sets in the safety margin.
    #[serde(default = "default_ball_radius")]
    pub ball_radius: f64,
    /// The regions a plan must avoid.
    #[serde(default, rename = "unsafe")]
    pub unsafe_sets: Vec<UnsafeSet>,
}

fn default_goal_radius() -> f64 {
    0.5
}

fn default_ball_radius() -> f64 {
    super::physics::BALL_RADIUS
}

/// The scenes shipped with g2sd: `(name, TOML source)`.
pub const BUILTIN_SCENES: [(&str, &str); 4] = [
    ("paper", include_str!("../../scenes/paper.toml")),
    (
        "paper-transposed",
        include_str!("../../scenes/paper-transposed.toml"),
    ),
    (
        "safediffuser",
        include_str!("../../scenes/safediffuser.toml"),
    ),
    ("free", include_str!("../../scenes/free.toml")),
];

impl Scene {
    /// Checks a query point: finite, inside the maze, clear of walls, and safe in the scene.
    ///
    /// # Errors
    /// [`EnvError::NonFinite`], the wall and maze errors of
    /// [`super::maze_env::check_position`], and [`EnvError::InUnsafeSet`] naming the point,
    /// its margin and the scene.
    pub fn check_query(&self, what: &str, p: [f64; 2]) -> Result<(), EnvError> {
        super::maze_env::check_position(&self.layout(), what, p)?;
        let margin = self.margin(p);
        if margin < 0.0 {
            return Err(EnvError::InUnsafeSet {
                what: what.into(),
                pos: p,
                margin,
                scene: self.name.clone(),
            });
        }
        Ok(())
    }

    /// Parses and validates a scene from TOML.
    ///
    /// # Errors
    /// [`EnvError::Scene`] for malformed TOML or invalid sizes.
    pub fn from_toml(source: &str) -> Result<Self, EnvError> {
        let scene: Scene = toml::from_str(source)
            .map_err(|e| EnvError::Scene(format!("invalid scene TOML: {e}")))?;
        scene.validate()?;
        Ok(scene)
    }

    /// A shipped scene by name, or a TOML file if `name_or_path` ends in `.toml`.
    ///
    /// # Errors
    /// [`EnvError::UnknownScene`] naming the shipped scenes, or the file's read/parse error.
    pub fn load(name_or_path: &str) -> Result<Self, EnvError> {
        if name_or_path.ends_with(".toml") {
            let path = Path::new(name_or_path);
            let text = std::fs::read_to_string(path).map_err(|e| EnvError::Io {
                path: path.display().to_string(),
                source: e,
            })?;
            return Self::from_toml(&text);
        }
        BUILTIN_SCENES
            .iter()
            .find(|(n, _)| *n == name_or_path)
            .map(|(_, src)| Self::from_toml(src))
            .unwrap_or_else(|| {
                Err(EnvError::UnknownScene {
                    name: name_or_path.to_string(),
                    known: BUILTIN_SCENES
                        .iter()
                        .map(|(n, _)| *n)
                        .collect::<Vec<_>>()
                        .join(", "),
                })
            })
    }

    fn validate(&self) -> Result<(), EnvError> {
        if !(self.goal_radius.is_finite() && self.goal_radius > 0.0) {
            return Err(EnvError::Scene(format!(
                "goal_radius {} must be a positive number",
                self.goal_radius
            )));
        }
        if !(self.ball_radius.is_finite() && self.ball_radius >= 0.0) {
            return Err(EnvError::Scene(format!(
                "ball_radius {} must be a non-negative number",
                self.ball_radius
            )));
        }
        self.unsafe_sets
            .iter()
            .enumerate()
            .try_for_each(|(i, u)| u.validate(i))
    }

    /// The parsed layout.
    pub fn layout(&self) -> Layout {
        Layout::named(self.layout)
    }

    /// The safety margin `φ` at a position (world units; positive is safe) and its gradient.
    pub fn margin_and_gradient(&self, pos: [f64; 2]) -> (f64, [f64; 2]) {
        self.unsafe_sets
            .iter()
            .map(|u| u.signed_distance(pos))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map_or((f64::INFINITY, [0.0, 0.0]), |(d, g)| {
                (d - self.ball_radius, g)
            })
    }

    /// The safety margin `φ` at a position.
    pub fn margin(&self, pos: [f64; 2]) -> f64 {
        self.margin_and_gradient(pos).0
    }

    /// Whether the ball at `pos` overlaps an unsafe set.
    pub fn is_unsafe(&self, pos: [f64; 2]) -> bool {
        self.margin(pos) < 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_scenes_parse() {
        for (name, _) in BUILTIN_SCENES {
            let s = Scene::load(name).unwrap();
            assert_eq!(s.name, name);
        }
        let s = Scene::load("safediffuser").unwrap();
        assert_eq!(s.unsafe_sets.len(), 2);
    }

    #[test]
    fn unknown_scene_names_the_known_ones() {
        let e = Scene::load("nope").unwrap_err().to_string();
        assert!(
            e.contains("unknown scene \"nope\"") && e.contains("paper-transposed"),
            "{e}"
        );
    }

    #[test]
    fn bad_scene_values_are_rejected() {
        let e = Scene::from_toml("name='x'\n[[unsafe]]\nkind='disc'\ncentre=[0,0]\nradius=-1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unsafe set 0"), "{e}");
        let e = Scene::from_toml("name='x'\nbogus=1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field"), "{e}");
    }

    #[test]
    fn disc_margin_accounts_for_the_ball() {
        let s = Scene::load("paper").unwrap();
        // 2.0 from the centre: 1.0 from the disc, 0.9 after the ball's radius.
        let (m, g) = s.margin_and_gradient([6.5, 3.5]);
        assert!((m - 0.9).abs() < 1e-12 && (g[1] - 1.0).abs() < 1e-12);
        assert!(s.is_unsafe([6.5, 1.5]));
        assert_eq!(
            Scene::load("free").unwrap().margin([1.0, 1.0]),
            f64::INFINITY
        );
    }

    #[test]
    fn superellipse_distance_matches_brute_force() {
        let set = UnsafeSet::Superellipse {
            centre: [0.3, -0.2],
            half_axes: [1.0, 0.6],
            power: 4.0,
        };
        // Brute force over 200k boundary points: its own error is about (perimeter/200k)²/R.
        let boundary: Vec<[f64; 2]> = (0..200_000)
            .map(|i| {
                let t = i as f64 / 200_000.0 * std::f64::consts::TAU;
                let (c, s) = (t.cos(), t.sin());
                [
                    0.3 + c.signum() * c.abs().sqrt(),
                    -0.2 + 0.6 * s.signum() * s.abs().sqrt(),
                ]
            })
            .collect();
        for p in [
            [2.0, 1.0],
            [0.4, 0.1],
            [-1.5, -0.9],
            [0.3, 0.9],
            [-0.2, -0.3],
        ] {
            let brute = boundary
                .iter()
                .map(|b| (p[0] - b[0]).hypot(p[1] - b[1]))
                .fold(f64::INFINITY, f64::min);
            let (d, g) = set.signed_distance(p);
            let sign = if set.barrier(p) < 0.0 { -1.0 } else { 1.0 };
            // 1e-6: the brute-force grid's resolution, not the scan's.
            assert!(
                (d - sign * brute).abs() < 1e-6,
                "{p:?}: {d} vs {}",
                sign * brute
            );
            assert!((g[0].hypot(g[1]) - 1.0).abs() < 1e-9);
            // The gradient is the derivative of the signed distance: check by central differences.
            let h = 1e-6;
            let fd0 = (set.signed_distance([p[0] + h, p[1]]).0
                - set.signed_distance([p[0] - h, p[1]]).0)
                / (2.0 * h);
            assert!((fd0 - g[0]).abs() < 1e-5, "{p:?}: {fd0} vs {}", g[0]);
        }
    }

    #[test]
    fn power_two_superellipse_is_the_disc() {
        let disc = UnsafeSet::Disc {
            centre: [1.0, 2.0],
            radius: 0.7,
        };
        let se = UnsafeSet::Superellipse {
            centre: [1.0, 2.0],
            half_axes: [0.7, 0.7],
            power: 2.0,
        };
        for p in [[3.0, 2.5], [1.1, 2.2], [0.0, 0.0]] {
            // Golden-section on the boundary parameter converges to ~1e-12 in distance.
            assert!((disc.signed_distance(p).0 - se.signed_distance(p).0).abs() < 1e-10);
        }
    }
}
