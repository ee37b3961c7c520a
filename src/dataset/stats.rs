//! Summary statistics of a dataset, for comparison with a faithful D4RL generator run.

use serde::{Deserialize, Serialize};

use super::Dataset;

/// Statistics printed by `g2sd dataset stats`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetStats {
    /// Rows.
    pub rows: usize,
    /// Goal segments ended by a `timeouts` flag.
    pub goal_segments: usize,
    /// Mean rows per finished goal segment.
    pub mean_segment_length: f64,
    /// Longest finished goal segment.
    pub max_segment_length: usize,
    /// Segments cut by the 800-row limit rather than by reaching the goal.
    pub timed_out_segments: usize,
    /// Fraction of action components at exactly ±1 (clipped).
    pub frac_actions_saturated: f64,
    /// Fraction of rows whose step had a wall contact.
    pub frac_contact_steps: f64,
    /// Mean observed speed ‖(vx, vy)‖.
    pub mean_speed: f64,
    /// Largest observed |vx| or |vy|.
    pub max_abs_velocity: f64,
    /// Fraction of rows within 0.5 of the evaluation goal (the sparse reward's mean).
    pub frac_near_goal: f64,
    /// Rows whose observation repeats the previous row's (the stale-observation quirk).
    pub repeated_observations: usize,
    /// The generator's seed.
    pub seed: u64,
    /// The generator's action noise.
    pub action_noise: f64,
    /// The dataset's content hash.
    pub content_hash: String,
}

impl DatasetStats {
    /// Computes the statistics.
    pub fn of(d: &Dataset) -> Self {
        let n = d.len();
        let finished: Vec<usize> = d
            .segments()
            .iter()
            .filter(|s| d.timeouts[s.end - 1])
            .map(|s| s.len())
            .collect();
        let saturated = d.actions.iter().filter(|a| a.abs() == 1.0).count();
        let mut speed_sum = 0.0;
        let mut max_abs = 0.0f64;
        let mut repeated = 0;
        for i in 0..n {
            let o = d.observation(i);
            speed_sum += f64::from(o[2]).hypot(f64::from(o[3]));
            max_abs = max_abs.max(f64::from(o[2].abs().max(o[3].abs())));
            repeated += usize::from(i > 0 && o == d.observation(i - 1));
        }
        let nf = n.max(1) as f64;
        Self {
            rows: n,
            goal_segments: finished.len(),
            mean_segment_length: finished.iter().sum::<usize>() as f64
                / finished.len().max(1) as f64,
            max_segment_length: finished.iter().copied().max().unwrap_or(0),
            timed_out_segments: finished
                .iter()
                .filter(|&&l| l > super::generator::SEGMENT_LIMIT)
                .count(),
            frac_actions_saturated: saturated as f64 / (2.0 * nf),
            frac_contact_steps: d.contacts.iter().filter(|&&c| c > 0).count() as f64 / nf,
            mean_speed: speed_sum / nf,
            max_abs_velocity: max_abs,
            frac_near_goal: d.rewards.iter().map(|&r| f64::from(r)).sum::<f64>() / nf,
            repeated_observations: repeated,
            seed: d.meta.seed,
            action_noise: d.meta.action_noise,
            content_hash: d.meta.content_hash.clone(),
        }
    }
}
