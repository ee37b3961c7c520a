//! Sampler hooks that are safety operations (the SafeDiffuser family of Maze2D and of the
//! locomotion roof), and what they count.

use serde::{Deserialize, Serialize};

use super::StepHook;

/// Counts of one run (one plan) of a safety operation, summed over denoising steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SafetyStats {
    /// Denoising steps the operation ran at.
    pub steps: u64,
    /// Waypoint positions examined (steps × batch × horizon).
    pub checked: u64,
    /// Waypoint positions the operation changed.
    pub modified: u64,
    /// Per-waypoint quadratic programs posed (SafeDiffuser only; one per examined waypoint).
    pub qps: u64,
    /// QPs whose solution has an active constraint (a non-zero multiplier).
    pub active: u64,
    /// QPs handed to the numerical solver (the others were solved by the feasibility check:
    /// when the reference step already satisfies every constraint it is the optimum).
    pub solver_calls: u64,
    /// Solver results of reduced accuracy (clarabel's `AlmostSolved`), accepted and counted.
    pub reduced_accuracy: u64,
    /// Waypoints where the operation is undefined and left the position unchanged (a projection
    /// from the exact centre of a set, a guidance step along a zero gradient component).
    pub degenerate: u64,
}

impl SafetyStats {
    /// Adds another run's counts.
    pub fn add(&mut self, other: &SafetyStats) {
        self.steps += other.steps;
        self.checked += other.checked;
        self.modified += other.modified;
        self.qps += other.qps;
        self.active += other.active;
        self.solver_calls += other.solver_calls;
        self.reduced_accuracy += other.reduced_accuracy;
        self.degenerate += other.degenerate;
    }
}

/// A sampler hook that is a safety operation, with counts.
pub trait SafetyFilter: StepHook {
    /// The counts since the last [`SafetyFilter::reset`].
    fn stats(&self) -> SafetyStats;
    /// Clears the counts (called before each plan).
    fn reset(&mut self);
}
