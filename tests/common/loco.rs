//! A Hopper-shaped synthetic locomotion dataset for the tests that need no MuJoCo.

use g2sd::dataset::{LocomotionDataset, LocomotionMeta, PolicyShare};

/// Observation width of the synthetic data (Hopper's).
pub const OBS: usize = 11;
/// Action width of the synthetic data (Hopper's).
pub const ACT: usize = 3;

/// A Hopper-shaped dataset of `lens.len()` episodes: observation 0 the elapsed fraction of the
/// episode (a torso height between 0.8 and 1.3),
/// observation 1 the episode's index (a marker), the others small oscillations; reward
/// `1 + obs[2]`; episode `k` ends terminal when `k` is even, by timeout when odd.
pub fn synthetic(lens: &[usize]) -> LocomotionDataset {
    let n: usize = lens.iter().sum();
    let mut observations = Vec::with_capacity(n * OBS);
    let mut rewards = Vec::with_capacity(n);
    let mut terminals = Vec::with_capacity(n);
    let mut timeouts = Vec::with_capacity(n);
    let mut actions = Vec::with_capacity(n * ACT);
    for (k, &len) in lens.iter().enumerate() {
        for t in 0..len {
            let tau = t as f32 * 0.05;
            let mut o = vec![0f32; OBS];
            o[0] = 0.8 + 0.5 * t as f32 / len as f32;
            o[1] = k as f32;
            for (j, v) in o.iter_mut().enumerate().skip(2) {
                *v = 0.3 * (tau * j as f32 * 0.3 + k as f32).cos();
            }
            rewards.push(1.0 + o[2]);
            observations.extend_from_slice(&o);
            actions.extend((0..ACT).map(|j| 0.5 * (tau + j as f32).sin()));
            let last = t + 1 == len;
            terminals.push(last && k % 2 == 0);
            timeouts.push(last && k % 2 == 1);
        }
    }
    let next = observations.clone();
    LocomotionDataset {
        obs_dim: OBS,
        act_dim: ACT,
        nq: 6,
        observations,
        next_observations: next,
        actions,
        rewards,
        terminals,
        timeouts,
        qpos: vec![0.0; n * 6],
        qvel: vec![0.0; n * 6],
        policy: vec![0; n],
        meta: LocomotionMeta {
            env: "Hopper-v4".into(),
            seed: 0,
            action_noise: 0.0,
            policies: vec![PolicyShare {
                label: "synthetic".into(),
                policy_hash: "none".into(),
                policy_step: 0,
                rows: n,
                complete_episodes: lens.len(),
                mean_return: None,
                mean_score: None,
                score_interval: None,
            }],
            code_version: String::new(),
            content_hash: "synthetic-hash".into(),
        },
    }
}
