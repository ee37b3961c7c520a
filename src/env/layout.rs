//! Maze layouts: the D4RL strings, the cell grid, and the wall boxes in the qpos frame.
//!
//! D4RL writes a layout as rows joined by a backslash; `'#'` is a wall, `'O'`, `' '` and `'0'`
//! are empty, `'G'` is the goal. Cell `(r, c)` is row `r`, column `c`. World x is the row index
//! and world y the column index. In the qpos frame (the one this project uses everywhere) the wall
//! at `(r, c)` is the box `[r − 0.7, r + 0.3] × [c − 0.7, c + 0.3]`, because D4RL places walls at
//! world `(r + 1, c + 1)` and the ball body at world `(1.2, 1.2)`.

use std::fmt;

use serde::{Deserialize, Serialize};

use super::EnvError;

/// Offset between D4RL's integer "cell coordinates" `(r, c)` and the true centre of the cell's
/// square in qpos, `(r − 0.2, c − 0.2)`.
pub const CELL_CENTRE_OFFSET: f64 = 0.2;

/// Half the side of a wall box.
pub const WALL_HALF_SIZE: f64 = 0.5;

/// D4RL's `LARGE_MAZE` (used by `maze2d-large-v1`), 9 rows × 12 columns.
pub const LARGE_MAZE: &str = "############\\#OOOO#OOOOO#\\#O##O#O#O#O#\\#OOOOOO#OOO#\\#O####O###O#\\#OO#O#OOOOO#\\##O#O#O#O###\\#OO#OOO#OGO#\\############";

/// D4RL's `MEDIUM_MAZE`, 8 × 8.
pub const MEDIUM_MAZE: &str =
    "########\\#OO##OO#\\#OO#OOO#\\##OOO###\\#OO#OOO#\\#O#OO#O#\\#OOO#OG#\\########";

/// D4RL's `U_MAZE`, 5 × 5.
pub const U_MAZE: &str = "#####\\#GOO#\\###O#\\#OOO#\\#####";

/// What a grid cell holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Cell {
    /// A wall box.
    Wall,
    /// Free space.
    Empty,
    /// Free space marked as the evaluation goal.
    Goal,
}

/// A named D4RL layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LayoutName {
    /// `maze2d-large`, the default.
    #[default]
    Large,
    /// `maze2d-medium`.
    Medium,
    /// `maze2d-umaze`.
    Umaze,
}

impl LayoutName {
    /// The D4RL layout string.
    pub fn source(self) -> &'static str {
        match self {
            LayoutName::Large => LARGE_MAZE,
            LayoutName::Medium => MEDIUM_MAZE,
            LayoutName::Umaze => U_MAZE,
        }
    }
}

impl fmt::Display for LayoutName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            LayoutName::Large => "large",
            LayoutName::Medium => "medium",
            LayoutName::Umaze => "umaze",
        })
    }
}

/// An axis-aligned box in qpos.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WallBox {
    /// Centre `(r − 0.2, c − 0.2)`.
    pub centre: [f64; 2],
    /// The grid cell it fills.
    pub cell: (usize, usize),
}

impl WallBox {
    /// Signed Euclidean distance from a point to the box (negative inside).
    pub fn signed_distance(&self, p: [f64; 2]) -> f64 {
        let dx = (p[0] - self.centre[0]).abs() - WALL_HALF_SIZE;
        let dy = (p[1] - self.centre[1]).abs() - WALL_HALF_SIZE;
        let outside = dx.max(0.0).hypot(dy.max(0.0));
        outside + dx.max(dy).min(0.0)
    }

    /// The signed distance ([`WallBox::signed_distance`]) and its gradient, the outward unit
    /// normal: from the nearest boundary point towards `p` outside the box, along the axis of
    /// least penetration inside it (a point on a tie takes the first axis, a point at the centre
    /// the positive direction).
    pub fn signed_distance_and_normal(&self, p: [f64; 2]) -> (f64, [f64; 2]) {
        let q = [p[0] - self.centre[0], p[1] - self.centre[1]];
        let sign = |v: f64| if v < 0.0 { -1.0 } else { 1.0 };
        let dx = q[0].abs() - WALL_HALF_SIZE;
        let dy = q[1].abs() - WALL_HALF_SIZE;
        if dx > 0.0 || dy > 0.0 {
            let (ox, oy) = (dx.max(0.0), dy.max(0.0));
            let d = ox.hypot(oy);
            (d, [sign(q[0]) * ox / d, sign(q[1]) * oy / d])
        } else if dx >= dy {
            (dx, [sign(q[0]), 0.0])
        } else {
            (dy, [0.0, sign(q[1])])
        }
    }
}

/// A parsed maze: the grid, its wall boxes and the ordered list of reset cells.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    name: Option<LayoutName>,
    rows: usize,
    cols: usize,
    cells: Vec<Cell>,
    walls: Vec<WallBox>,
}

impl Layout {
    /// One of D4RL's layouts.
    pub fn named(name: LayoutName) -> Self {
        let mut layout = Self::parse(name.source()).expect("built-in layouts parse");
        layout.name = Some(name);
        layout
    }

    /// Parses a D4RL layout string (rows joined by `\`).
    ///
    /// # Errors
    /// [`EnvError::Layout`] if the rows have different lengths, a character is unknown, or the
    /// border is not all walls (the physics assumes the ball cannot leave the grid).
    pub fn parse(source: &str) -> Result<Self, EnvError> {
        let lines: Vec<&str> = source.split('\\').collect();
        let rows = lines.len();
        let cols = lines.first().map_or(0, |l| l.chars().count());
        if rows < 3 || cols < 3 {
            return Err(EnvError::Layout(format!(
                "a layout needs at least 3 rows and 3 columns, got {rows} × {cols}"
            )));
        }
        let mut cells = Vec::with_capacity(rows * cols);
        for (r, line) in lines.iter().enumerate() {
            if line.chars().count() != cols {
                return Err(EnvError::Layout(format!(
                    "row {r} has {} characters, row 0 has {cols}; every row must be as long",
                    line.chars().count()
                )));
            }
            for (c, ch) in line.chars().enumerate() {
                cells.push(match ch {
                    '#' => Cell::Wall,
                    'O' | ' ' | '0' => Cell::Empty,
                    'G' => Cell::Goal,
                    other => {
                        return Err(EnvError::Layout(format!(
                            "unknown character {other:?} at row {r}, column {c}; use '#', 'O' or 'G'"
                        )));
                    }
                });
            }
        }
        let layout = Self {
            name: None,
            rows,
            cols,
            walls: Self::wall_boxes(rows, cols, &cells),
            cells,
        };
        for r in 0..rows {
            for c in 0..cols {
                let border = r == 0 || c == 0 || r == rows - 1 || c == cols - 1;
                if border && layout.cell(r, c) != Cell::Wall {
                    return Err(EnvError::Layout(format!(
                        "border cell ({r}, {c}) is not a wall; close the maze with '#'"
                    )));
                }
            }
        }
        Ok(layout)
    }

    fn wall_boxes(rows: usize, cols: usize, cells: &[Cell]) -> Vec<WallBox> {
        let mut walls = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                if cells[r * cols + c] == Cell::Wall {
                    walls.push(WallBox {
                        centre: [r as f64 - CELL_CENTRE_OFFSET, c as f64 - CELL_CENTRE_OFFSET],
                        cell: (r, c),
                    });
                }
            }
        }
        walls
    }

    /// The layout's D4RL name, if it is one of the built-in layouts.
    pub fn name(&self) -> Option<LayoutName> {
        self.name
    }

    /// Number of rows (the x extent).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns (the y extent).
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The content of cell `(r, c)`. Panics outside the grid.
    pub fn cell(&self, r: usize, c: usize) -> Cell {
        self.cells[r * self.cols + c]
    }

    /// Whether `(r, c)` is inside the grid and a wall. Cells outside the grid count as walls.
    pub fn is_wall(&self, r: i64, c: i64) -> bool {
        if r < 0 || c < 0 || r as usize >= self.rows || c as usize >= self.cols {
            return true;
        }
        self.cell(r as usize, c as usize) == Cell::Wall
    }

    /// All wall boxes, row-major.
    pub fn walls(&self) -> &[WallBox] {
        &self.walls
    }

    /// D4RL's `empty_and_goal_locations`: the empty cells in row-major order, then the goal cells.
    pub fn reset_cells(&self) -> Vec<(usize, usize)> {
        let mut out = self.cells_of(Cell::Empty);
        out.extend(self.cells_of(Cell::Goal));
        out
    }

    /// The cells holding `kind`, row-major.
    pub fn cells_of(&self, kind: Cell) -> Vec<(usize, usize)> {
        (0..self.rows)
            .flat_map(|r| (0..self.cols).map(move |c| (r, c)))
            .filter(|&(r, c)| self.cell(r, c) == kind)
            .collect()
    }

    /// The evaluation goal cell `'G'` (the first one if there are several).
    pub fn goal_cell(&self) -> Option<(usize, usize)> {
        self.cells_of(Cell::Goal).first().copied()
    }

    /// The grid cell whose square contains the qpos point `p`, or `None` outside the grid.
    pub fn cell_at(&self, p: [f64; 2]) -> Option<(usize, usize)> {
        let r = (p[0] + 0.5 + CELL_CENTRE_OFFSET).floor();
        let c = (p[1] + 0.5 + CELL_CENTRE_OFFSET).floor();
        if !(r >= 0.0 && c >= 0.0 && r < self.rows as f64 && c < self.cols as f64) {
            return None;
        }
        Some((r as usize, c as usize))
    }

    /// Signed distance from a qpos point to the nearest wall box (negative inside a wall).
    pub fn wall_distance(&self, p: [f64; 2]) -> f64 {
        self.walls
            .iter()
            .map(|w| w.signed_distance(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// The nearest wall box's signed distance and outward normal
    /// ([`WallBox::signed_distance_and_normal`]); `None` for a layout without walls.
    pub fn wall_distance_and_normal(&self, p: [f64; 2]) -> Option<(f64, [f64; 2])> {
        self.walls
            .iter()
            .map(|w| w.signed_distance_and_normal(p))
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// The qpos extent covered by the grid: `([x_min, y_min], [x_max, y_max])`.
    pub fn extent(&self) -> ([f64; 2], [f64; 2]) {
        let lo = -WALL_HALF_SIZE - CELL_CENTRE_OFFSET;
        ([lo, lo], [lo + self.rows as f64, lo + self.cols as f64])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_maze_counts_match_d4rl() {
        let l = Layout::named(LayoutName::Large);
        assert_eq!((l.rows(), l.cols()), (9, 12));
        assert_eq!(l.walls().len(), 62);
        assert_eq!(l.cells_of(Cell::Empty).len(), 45);
        assert_eq!(l.goal_cell(), Some((7, 9)));
        assert_eq!(l.reset_cells().len(), 46);
        assert_eq!(*l.reset_cells().last().unwrap(), (7, 9));
    }

    #[test]
    fn isolated_walls_of_the_large_maze() {
        let l = Layout::named(LayoutName::Large);
        let isolated: Vec<_> = l
            .cells_of(Cell::Wall)
            .into_iter()
            .filter(|&(r, c)| {
                let (r, c) = (r as i64, c as i64);
                [(0, -1), (0, 1), (-1, 0), (1, 0)]
                    .iter()
                    .all(|(dr, dc)| l.is_wall(r + dr, c + dc))
            })
            .collect();
        let expected = [
            (0, 0),
            (0, 5),
            (0, 11),
            (6, 0),
            (6, 11),
            (8, 0),
            (8, 3),
            (8, 7),
            (8, 11),
        ];
        assert_eq!(isolated, expected);
    }

    #[test]
    fn other_layouts_parse() {
        assert_eq!(Layout::named(LayoutName::Medium).goal_cell(), Some((6, 6)));
        assert_eq!(Layout::named(LayoutName::Umaze).goal_cell(), Some((1, 1)));
    }

    #[test]
    fn bad_layouts_are_rejected_with_a_reason() {
        let err = Layout::parse("###\\#x#\\###").unwrap_err().to_string();
        assert!(err.contains("unknown character 'x'"), "{err}");
        let err = Layout::parse("###\\#O\\###").unwrap_err().to_string();
        assert!(err.contains("row 1 has 2 characters"), "{err}");
        let err = Layout::parse("###\\OO#\\###").unwrap_err().to_string();
        assert!(err.contains("border cell (1, 0)"), "{err}");
    }

    #[test]
    fn cell_squares_are_offset_by_point_two() {
        let l = Layout::named(LayoutName::Large);
        assert_eq!(l.cell_at([1.0, 1.0]), Some((1, 1)));
        assert_eq!(l.cell_at([0.31, 1.0]), Some((1, 1)));
        assert_eq!(l.cell_at([0.29, 1.0]), Some((0, 1)));
        assert_eq!(l.cell_at([1.29, 1.0]), Some((1, 1)));
        assert_eq!(l.cell_at([1.31, 1.0]), Some((2, 1)));
        // The face of wall (1, 5) nearest to cell (1, 4) is at y = 4.3.
        let d = l.wall_distance([1.0, 4.2]);
        assert!((d - 0.1).abs() < 1e-12, "{d}");
    }
}
