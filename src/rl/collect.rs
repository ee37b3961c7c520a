//! Collecting a locomotion dataset with trained policies (feature `mujoco`): each policy acts for
//! its share of rows with Gaussian noise on its actions, episodes restarting from gymnasium's
//! reset distribution, and the shares are concatenated in the order given (medium, then expert
//! for D4RL's medium-expert).

use rand::Rng;
use rand_distr::StandardNormal;

use super::{Environment, EvalSummary, LocomotionTask, Policy, RlError, stream_rng, streams};
use crate::dataset::{LocomotionDataset, LocomotionMeta, PolicyShare};
use crate::env::locomotion::Task;

/// Settings of a collection.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectConfig {
    /// Rows collected with each policy.
    pub transitions: usize,
    /// Standard deviation of the Gaussian noise added to every action component before clipping
    /// to [−1, 1].
    pub action_noise: f64,
    /// Seed of the reset and noise streams.
    pub seed: u64,
}

/// Collects `config.transitions` rows with each of `policies` (label, policy, content hash) on
/// `task`. `progress(rows)` is called every 1000 rows.
///
/// # Errors
/// [`RlError::Config`] for no policies, zero transitions, a negative noise, or a policy trained on
/// another task; environment errors.
pub fn collect_medium_expert(
    task: Task,
    policies: &[(String, Policy, String)],
    config: &CollectConfig,
    mut progress: impl FnMut(usize),
) -> Result<LocomotionDataset, RlError> {
    if policies.is_empty() || policies.len() > usize::from(u8::MAX) || config.transitions == 0 {
        return Err(RlError::Config(
            "a collection needs 1 to 255 policies and at least one transition each".into(),
        ));
    }
    if !(config.action_noise.is_finite() && config.action_noise >= 0.0) {
        return Err(RlError::Config(format!(
            "action noise {} must be a non-negative number",
            config.action_noise
        )));
    }
    for (label, p, _) in policies {
        if p.env != task.id() || p.obs_dim != task.obs_dim() || p.act_dim != task.nu() {
            return Err(RlError::Config(format!(
                "policy {label:?} was trained on {} ({} observations, {} actions), not {}",
                p.env,
                p.obs_dim,
                p.act_dim,
                task.id()
            )));
        }
    }
    let mut env = LocomotionTask::new(task).map_err(|e| RlError::Env(e.to_string()))?;
    let mut data = LocomotionDataset {
        obs_dim: task.obs_dim(),
        act_dim: task.nu(),
        nq: task.nq(),
        observations: Vec::new(),
        next_observations: Vec::new(),
        actions: Vec::new(),
        rewards: Vec::new(),
        terminals: Vec::new(),
        timeouts: Vec::new(),
        qpos: Vec::new(),
        qvel: Vec::new(),
        policy: Vec::new(),
        meta: LocomotionMeta {
            env: task.id().to_string(),
            seed: config.seed,
            action_noise: config.action_noise,
            policies: Vec::new(),
            code_version: String::new(),
            content_hash: String::new(),
        },
    };
    let mut reset_rng = stream_rng(config.seed, streams::COLLECT_RESET);
    let mut noise_rng = stream_rng(config.seed, streams::COLLECT_NOISE);
    for (k, (label, policy, hash)) in policies.iter().enumerate() {
        let (mut returns, mut lengths) = (Vec::new(), Vec::new());
        let mut obs = env.reset(&mut reset_rng);
        let (mut ret, mut len) = (0.0, 0usize);
        for row in 0..config.transitions {
            let action: Vec<f32> = policy
                .act(&obs)?
                .into_iter()
                .map(|a| {
                    let e: f64 = noise_rng.sample(StandardNormal);
                    (f64::from(a) + config.action_noise * e).clamp(-1.0, 1.0) as f32
                })
                .collect();
            // The row's simulator state is the one before the step.
            let (qpos, qvel) = (env.inner().qpos().to_vec(), env.inner().qvel().to_vec());
            let out = env.step(&action)?;
            data.observations.extend(obs.iter().map(|&x| x as f32));
            data.next_observations
                .extend(out.obs.iter().map(|&x| x as f32));
            data.actions.extend_from_slice(&action);
            data.rewards.push(out.reward as f32);
            data.qpos.extend(qpos);
            data.qvel.extend(qvel);
            let last = row + 1 == config.transitions;
            data.terminals.push(out.terminated);
            data.timeouts
                .push(!out.terminated && (out.truncated || last));
            data.policy.push(k as u8);
            ret += out.reward;
            len += 1;
            if out.terminated || out.truncated {
                returns.push(ret);
                lengths.push(len);
                (ret, len) = (0.0, 0);
                obs = env.reset(&mut reset_rng);
            } else {
                obs = out.obs;
            }
            if data.rewards.len() % 1000 == 0 {
                progress(data.rewards.len());
            }
        }
        let complete = returns.len();
        let summary = EvalSummary::of(returns, lengths, |r| task.normalized_score(r));
        data.meta.policies.push(PolicyShare {
            label: label.clone(),
            policy_hash: hash.clone(),
            policy_step: policy.step,
            rows: config.transitions,
            complete_episodes: complete,
            mean_return: (complete > 0).then_some(summary.mean_return),
            mean_score: (complete > 0).then_some(summary.mean_score),
            score_interval: (complete > 0).then_some(summary.score_interval),
        });
    }
    Ok(data)
}
