//! TD3, its training loop and checkpoints, the locomotion dataset file and the value fit.
//!
//! The algorithm is checked on a quadratic bandit whose optimal policy is known, its update
//! against an independent f64 re-computation of TD3's loss, and its target and delay mechanics
//! exactly; the MuJoCo parts (collection with a policy, the command line end to end) need the
//! `mujoco` feature.

use std::path::Path;

use g2sd::dataset::{LocomotionDataset, LocomotionMeta, PolicyShare};
use g2sd::nn::ParamStore;
use g2sd::rl::{
    EnvStep, Environment, Policy, ReplayBuffer, RlError, Td3, Td3Config, Trainer, TrainingState,
    ValueConfig, ValueFunction, discounted_returns, fit_value, mean_interval, stream_rng,
    student_t_quantile,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// One-step episodes: the state `s ~ U(−1, 1)`, reward `−(a − (s/2 + shift))²`, then terminal.
/// The optimal policy is `a*(s) = s/2 + shift`.
struct Bandit {
    shift: f64,
    s: f64,
}

impl Bandit {
    fn new(shift: f64) -> Self {
        Self { shift, s: 0.0 }
    }

    fn optimum(&self, s: f64) -> f64 {
        0.5 * s + self.shift
    }
}

impl Environment for Bandit {
    fn name(&self) -> String {
        format!("quadratic-bandit-{}", self.shift)
    }
    fn obs_dim(&self) -> usize {
        1
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        self.s = rng.random_range(-1.0..1.0);
        vec![self.s]
    }
    fn step(&mut self, action: &[f32]) -> Result<EnvStep, RlError> {
        let a = f64::from(action[0]);
        Ok(EnvStep {
            obs: vec![self.s],
            reward: -(a - self.optimum(self.s)).powi(2),
            terminated: true,
            truncated: false,
        })
    }
    fn normalized_score(&self, episode_return: f64) -> f64 {
        episode_return
    }
}

fn small_config(seed: u64) -> Td3Config {
    Td3Config {
        hidden: vec![64, 64],
        actor_lr: 1e-3,
        critic_lr: 1e-3,
        batch_size: 128,
        start_steps: 256,
        buffer_size: 10_000,
        seed,
        ..Td3Config::default()
    }
}

fn trainer(shift: f64, seed: u64) -> Trainer<Bandit> {
    Trainer::new(
        small_config(seed),
        Bandit::new(shift),
        Bandit::new(shift),
        500,
        20,
    )
    .unwrap()
}

fn values(store: &ParamStore) -> Vec<Vec<f32>> {
    store
        .vars()
        .iter()
        .map(|v| {
            v.as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        })
        .collect()
}

/// The largest distance between the agent's action and `a*(s) = s/2 + shift` on a grid of 21
/// states over [−1, 1].
fn policy_error(agent: &Td3, shift: f64) -> f64 {
    (0..=20)
        .map(|k| {
            let s = -1.0 + 0.1 * f64::from(k);
            (f64::from(agent.act(&[s]).unwrap()[0]) - (0.5 * s + shift)).abs()
        })
        .fold(0.0, f64::max)
}

// The optimum is a line inside the action box; 0.05 is 5 % of the action range, far below the
// 0.5 spread of the optimum over the states and the 0.3 shift of the control.
const POLICY_TOL: f64 = 0.05;

#[test]
fn td3_finds_the_optimum_of_a_quadratic_bandit() {
    let mut t = trainer(0.0, 0);
    assert!(
        policy_error(t.agent(), 0.0) > POLICY_TOL,
        "control: the untrained policy must fail the check"
    );
    t.run_until(5000).unwrap();
    let err = policy_error(t.agent(), 0.0);
    assert!(err < POLICY_TOL, "max |π(s) − s/2| = {err}");
    let last = t.curve().last().unwrap();
    // Evaluation returns are −(π(s) − a*)², so a mean above −POLICY_TOL² says the same.
    assert!(last.mean_return > -POLICY_TOL * POLICY_TOL, "{last:?}");
}

/// Must-fail control of the convergence check: a policy trained on a bandit whose optimum is
/// shifted by 0.3 converges there, and fails the check against the unshifted optimum.
#[test]
fn convergence_check_rejects_a_policy_of_another_optimum() {
    let mut t = trainer(0.3, 0);
    t.run_until(5000).unwrap();
    assert!(policy_error(t.agent(), 0.3) < POLICY_TOL);
    assert!(policy_error(t.agent(), 0.0) > POLICY_TOL);
}

/// A plain f64 forward pass of an `nn.Sequential` of linear layers and ReLUs, read by name: the
/// oracle for the candle networks.
fn mlp_f64(store: &ParamStore, prefix: &str, layers: usize, x: &[f64]) -> Vec<f64> {
    let mut h = x.to_vec();
    for k in 0..layers {
        let get = |what: &str| {
            let v = store.get(&format!("{prefix}.{}.{what}", 2 * k)).unwrap();
            (
                v.dims().to_vec(),
                v.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap(),
            )
        };
        let ((shape, w), (_, b)) = (get("weight"), get("bias"));
        let (out, inp) = (shape[0], shape[1]);
        h = (0..out)
            .map(|o| {
                let z = f64::from(b[o])
                    + (0..inp)
                        .map(|i| f64::from(w[o * inp + i]) * h[i])
                        .sum::<f64>();
                if k + 1 < layers { z.max(0.0) } else { z }
            })
            .collect();
    }
    h
}

struct Transition {
    s: Vec<f64>,
    a: Vec<f32>,
    r: f64,
    s2: Vec<f64>,
    terminal: bool,
}

fn random_transitions(n: usize, obs: usize, act: usize, rng: &mut ChaCha8Rng) -> Vec<Transition> {
    (0..n)
        .map(|i| Transition {
            s: (0..obs).map(|_| rng.random_range(-1.0..1.0)).collect(),
            a: (0..act).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            r: rng.random_range(-1.0..1.0),
            s2: (0..obs).map(|_| rng.random_range(-2.0..2.0)).collect(),
            terminal: i % 3 == 0,
        })
        .collect()
}

/// TD3's critic loss recomputed in f64 from the networks before the update: smoothing noise
/// drawn from a copy of the generator in the agent's order, the clipped target action, the
/// smaller target critic, and the terminal mask (or, for the control, no mask).
fn oracle_loss(agent: &Td3, batch: &[Transition], rng: &mut ChaCha8Rng, mask: bool) -> f64 {
    let c = agent.config();
    let layers = c.hidden.len() + 1;
    let n = batch.len() as f64;
    let mut sum = 0.0;
    for t in batch {
        let pi = mlp_f64(agent.actor_target(), "actor", layers, &t.s2);
        let a2: Vec<f64> = pi
            .iter()
            .map(|p| {
                let e: f64 = rng.sample(StandardNormal);
                let noise =
                    f64::from((c.policy_noise * e).clamp(-c.noise_clip, c.noise_clip) as f32);
                (p.tanh() + noise).clamp(-1.0, 1.0)
            })
            .collect();
        let x2: Vec<f64> = t.s2.iter().copied().chain(a2).collect();
        let q1t = mlp_f64(agent.critic_target(), "q1", layers, &x2)[0];
        let q2t = mlp_f64(agent.critic_target(), "q2", layers, &x2)[0];
        let not_done = if mask && t.terminal { 0.0 } else { 1.0 };
        let y = t.r + c.gamma * not_done * q1t.min(q2t);
        let x: Vec<f64> =
            t.s.iter()
                .copied()
                .chain(t.a.iter().map(|&a| f64::from(a)))
                .collect();
        let q1 = mlp_f64(agent.critic(), "q1", layers, &x)[0];
        let q2 = mlp_f64(agent.critic(), "q2", layers, &x)[0];
        sum += (q1 - y).powi(2) + (q2 - y).powi(2);
    }
    sum / n
}

#[test]
fn critic_loss_matches_an_independent_computation() {
    let (obs, act) = (3, 2);
    let mut agent = Td3::new(small_config(3), obs, act).unwrap();
    let mut data_rng = stream_rng(99, 0);
    let mut buffer = ReplayBuffer::new(100, obs, act).unwrap();
    let batch = random_transitions(32, obs, act, &mut data_rng);
    for t in &batch {
        buffer.push(&t.s, &t.a, t.r, &t.s2, t.terminal).unwrap();
    }
    let tensors = buffer
        .gather(&(0..batch.len()).collect::<Vec<_>>())
        .unwrap();
    // Two updates, so the second sees a critic that has moved and targets that have not.
    for _ in 0..2 {
        let noise = stream_rng(5, 4);
        let expected = oracle_loss(&agent, &batch, &mut noise.clone(), true);
        let unmasked = oracle_loss(&agent, &batch, &mut noise.clone(), false);
        let report = agent.update(&tensors, &mut noise.clone()).unwrap();
        let got = f64::from(report.critic_loss);
        // candle computes in f32: relative error of a few f32 ulps per layer, far below 1e-4.
        assert!(
            ((got - expected) / expected).abs() < 1e-4,
            "{got} vs {expected}"
        );
        // Control: bootstrapping through terminal states gives another loss.
        assert!(
            ((got - unmasked) / unmasked).abs() > 1e-2,
            "{got} vs {unmasked}"
        );
    }
}

#[test]
fn policy_delay_and_soft_target_updates_are_exact() {
    let (obs, act) = (2, 1);
    let mut config = small_config(4);
    config.policy_delay = 3;
    let mut agent = Td3::new(config, obs, act).unwrap();
    assert_eq!(values(agent.actor()), values(agent.actor_target()));
    assert_eq!(values(agent.critic()), values(agent.critic_target()));
    let mut buffer = ReplayBuffer::new(64, obs, act).unwrap();
    for t in random_transitions(64, obs, act, &mut stream_rng(1, 0)) {
        buffer.push(&t.s, &t.a, t.r, &t.s2, t.terminal).unwrap();
    }
    let mut rng = stream_rng(2, 0);
    let tau = agent.config().tau;
    for k in 1..=6u64 {
        let before = [
            agent.actor(),
            agent.critic(),
            agent.actor_target(),
            agent.critic_target(),
        ]
        .map(values);
        let batch = buffer.sample(16, &mut rng).unwrap();
        let report = agent.update(&batch, &mut rng).unwrap();
        let after = [
            agent.actor(),
            agent.critic(),
            agent.actor_target(),
            agent.critic_target(),
        ]
        .map(values);
        assert_ne!(after[1], before[1], "the critic moves at every update");
        if k % 3 != 0 {
            assert!(report.actor_loss.is_none());
            assert_eq!(after[0], before[0], "update {k}: the actor waits");
            assert_eq!(after[2], before[2], "update {k}: the actor target waits");
            assert_eq!(after[3], before[3], "update {k}: the critic target waits");
            continue;
        }
        assert!(report.actor_loss.is_some());
        assert_ne!(after[0], before[0], "update {k}: the actor moves");
        let mix = |new: &[Vec<f32>], old: &[Vec<f32>], tau: f64| -> Vec<Vec<f32>> {
            let (a, b) = (tau as f32, (1.0 - tau) as f32);
            new.iter()
                .zip(old)
                .map(|(n, o)| n.iter().zip(o).map(|(n, o)| a * n + b * o).collect())
                .collect()
        };
        // Exact: θ′ ← τθ + (1 − τ)θ′ with the just-updated θ, in f32.
        assert_eq!(after[2], mix(&after[0], &before[2], tau));
        assert_eq!(after[3], mix(&after[1], &before[3], tau));
        // Controls: the pre-update networks, or another τ, do not give the new targets.
        assert_ne!(after[2], mix(&before[0], &before[2], tau));
        assert_ne!(after[3], mix(&after[1], &before[3], 0.006));
    }
    assert_eq!(agent.updates(), 6);
}

#[test]
fn training_is_deterministic_and_the_seed_matters() {
    let run = |seed| {
        let mut t = trainer(0.0, seed);
        t.run_until(600).unwrap();
        (
            values(t.agent().actor()),
            values(t.agent().critic()),
            t.curve().to_vec(),
        )
    };
    let a = run(7);
    assert_eq!(a, run(7));
    assert_ne!(a.0, run(8).0);
}

#[test]
fn a_resumed_run_continues_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.safetensors");
    let mut straight = trainer(0.0, 11);
    straight.run_until(700).unwrap();
    let mut first = trainer(0.0, 11);
    first.run_until(400).unwrap();
    assert!(first.at_episode_boundary());
    first.state().unwrap().save(&path).unwrap();
    drop(first);
    let state = TrainingState::load(&path).unwrap();
    assert_eq!(state.step(), 400);
    let mut resumed = Trainer::resume(state, Bandit::new(0.0), Bandit::new(0.0)).unwrap();
    resumed.run_until(700).unwrap();
    for (a, b) in [
        (straight.agent().actor(), resumed.agent().actor()),
        (straight.agent().critic(), resumed.agent().critic()),
        (
            straight.agent().actor_target(),
            resumed.agent().actor_target(),
        ),
        (
            straight.agent().critic_target(),
            resumed.agent().critic_target(),
        ),
    ] {
        assert_eq!(values(a), values(b));
    }
    assert_eq!(straight.buffer(), resumed.buffer());
    assert_eq!(straight.curve(), resumed.curve());
    assert_eq!(straight.episodes(), resumed.episodes());
    // Control: a state of another task is refused.
    let state = TrainingState::load(&path).unwrap();
    let err = Trainer::resume(state, Bandit::new(0.3), Bandit::new(0.3))
        .err()
        .unwrap();
    assert!(err.to_string().contains("training state is of"), "{err}");
}

fn truncated_copy(path: &Path, dir: &Path) -> std::path::PathBuf {
    let bytes = std::fs::read(path).unwrap();
    let cut = dir.join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    cut
}

fn flipped_copy(path: &Path, dir: &Path) -> std::path::PathBuf {
    let mut bytes = std::fs::read(path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    let out = dir.join("flipped.safetensors");
    std::fs::write(&out, &bytes).unwrap();
    out
}

#[test]
fn policy_checkpoint_round_trip_and_refusals() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = trainer(0.0, 5);
    t.run_until(500).unwrap();
    let policy = t.policy().unwrap();
    let path = dir.path().join("p.safetensors");
    let hash = policy.save(&path).unwrap();
    let (back, back_hash) = Policy::load(&path).unwrap();
    assert_eq!(hash, back_hash);
    assert_eq!(back.env, "quadratic-bandit-0");
    assert_eq!(back.step, 500);
    assert_eq!(back.curve, t.curve());
    assert_eq!(back.config, *t.agent().config());
    for s in [-0.9, -0.1, 0.0, 0.4, 1.0] {
        assert_eq!(back.act(&[s]).unwrap(), t.agent().act(&[s]).unwrap());
    }
    // The same weights give the same hash when written again.
    assert_eq!(back.save(&dir.path().join("q.safetensors")).unwrap(), hash);
    let err = Policy::load(&truncated_copy(&path, dir.path()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("truncated"), "{err}");
    let err = Policy::load(&flipped_copy(&path, dir.path()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("content hash"), "{err}");
    let state = dir.path().join("state.safetensors");
    t.state().unwrap().save(&state).unwrap();
    let err = Policy::load(&state).unwrap_err().to_string();
    assert!(err.contains("expected \"g2sd-rl-policy/1\""), "{err}");
    let err = TrainingState::load(&truncated_copy(&state, dir.path()))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("truncated"), "{err}");
    let err = back.act(&[0.0, 1.0]).unwrap_err().to_string();
    assert!(err.contains("the policy takes 1"), "{err}");
}

#[test]
fn bad_settings_are_refused() {
    let bad = |f: fn(&mut Td3Config)| {
        let mut c = Td3Config::default();
        f(&mut c);
        Td3::new(c, 3, 1).err().unwrap().to_string()
    };
    assert!(bad(|c| c.tau = 1.5).contains("tau"));
    assert!(bad(|c| c.policy_delay = 0).contains("policy_delay"));
    assert!(bad(|c| c.hidden = vec![]).contains("hidden"));
    assert!(Td3::new(Td3Config::default(), 0, 1).is_err());
    let err = Trainer::new(small_config(0), Bandit::new(0.0), Bandit::new(0.0), 0, 1)
        .err()
        .unwrap();
    assert!(err.to_string().contains("eval_every"), "{err}");
}

#[test]
fn student_t_quantiles_match_the_table() {
    // Reference values t_{0.975, ν} from the standard table (to 7 digits).
    for (nu, t) in [(1.0, 12.706_205), (10.0, 2.228_139), (49.0, 2.009_575)] {
        assert!((student_t_quantile(0.975, nu) - t).abs() < 1e-5, "ν = {nu}");
    }
    assert!((student_t_quantile(0.975, 1e7) - 1.959_964).abs() < 1e-5);
    // Control: the normal quantile is not the t quantile at ten degrees of freedom.
    assert!((student_t_quantile(0.975, 10.0) - 1.959_964).abs() > 0.2);
    // statrs' Student-t quantile as an independent oracle over p and ν; statrs inverts its CDF
    // numerically to about 1e-9 at the largest ν, so agreement is asked to 1e-7.
    use statrs::distribution::{ContinuousCDF, StudentsT};
    for nu in [1.0, 2.0, 3.5, 7.0, 19.0, 49.0, 199.0, 1000.0] {
        let t = StudentsT::new(0.0, 1.0, nu).unwrap();
        for p in [0.6, 0.8, 0.9, 0.95, 0.975, 0.99, 0.995, 0.999] {
            let (ours, theirs) = (student_t_quantile(p, nu), t.inverse_cdf(p));
            assert!(
                (ours - theirs).abs() < 1e-7 * theirs.abs().max(1.0),
                "ν = {nu}, p = {p}: {ours} vs statrs {theirs}"
            );
        }
        // Control: a quantile at a neighbouring ν is told apart by the same comparison.
        let other = StudentsT::new(0.0, 1.0, nu * 1.01).unwrap();
        assert!((student_t_quantile(0.99, nu) - other.inverse_cdf(0.99)).abs() > 1e-7);
    }
    let (m, (lo, hi)) = mean_interval(&[1.0, 2.0, 3.0]);
    assert_eq!(m, 2.0);
    // s = 1, n = 3: half-width t_{0.975,2}/√3 = 4.302653/1.732051.
    assert!((hi - lo - 2.0 * 4.302_653 / 3f64.sqrt()).abs() < 1e-5);
}

#[test]
fn discounted_returns_follow_terminals_and_timeouts() {
    let rewards = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
    let terminals = [false, true, false, false, false, false];
    let timeouts = [false, false, false, true, false, false];
    let gamma = 0.9;
    let tail = |t: usize| 10.0 * t as f64;
    let g = discounted_returns(&rewards, &terminals, &timeouts, gamma, tail);
    // Terminal at 1: nothing after it. Timeout at 3: the tail of row 3 bootstraps. The last row
    // is cut by the end of the data and bootstraps too.
    let g5 = 6.0 + 0.9 * 50.0;
    let g4 = 5.0 + 0.9 * g5;
    let g3 = 4.0 + 0.9 * 30.0;
    let g2 = 3.0 + 0.9 * g3;
    let expected = [1.0 + 0.9 * 2.0, 2.0, g2, g3, g4, g5];
    for (a, b) in g.iter().zip(expected) {
        // Same operations in another order: a few ulps.
        assert!((a - b).abs() < 1e-12, "{g:?} vs {expected:?}");
    }
}

/// A synthetic dataset: `episodes` episodes of `len` steps, observation the fraction of the
/// episode elapsed, reward 1 per step, the last step terminal. `G_t = (1 − γ^{len−t})/(1 − γ)`.
fn synthetic(episodes: usize, len: usize) -> LocomotionDataset {
    let n = episodes * len;
    let obs: Vec<f32> = (0..n).map(|i| (i % len) as f32 / len as f32).collect();
    let next: Vec<f32> = (0..n)
        .map(|i| ((i % len) + 1) as f32 / len as f32)
        .collect();
    LocomotionDataset {
        obs_dim: 1,
        act_dim: 1,
        nq: 1,
        observations: obs,
        next_observations: next,
        actions: vec![0.0; n],
        rewards: vec![1.0; n],
        terminals: (0..n).map(|i| i % len == len - 1).collect(),
        timeouts: vec![false; n],
        qpos: vec![0.0; n],
        qvel: vec![0.0; n],
        policy: vec![0; n],
        meta: LocomotionMeta {
            env: "synthetic".into(),
            seed: 0,
            action_noise: 0.0,
            policies: vec![PolicyShare {
                label: "constant".into(),
                policy_hash: "none".into(),
                policy_step: 0,
                rows: n,
                complete_episodes: episodes,
                mean_return: Some(len as f64),
                mean_score: None,
                score_interval: None,
            }],
            code_version: String::new(),
            content_hash: String::new(),
        },
    }
}

#[test]
fn value_fit_recovers_known_discounted_returns() {
    let (episodes, len) = (40, 50);
    let data = synthetic(episodes, len);
    let config = ValueConfig {
        hidden: vec![64, 64],
        lr: 1e-3,
        batch_size: 128,
        steps: 1500,
        rounds: 1,
        ..ValueConfig::default()
    };
    let vf = fit_value(&data, &config, |_, _| {}).unwrap();
    let exact = |gamma: f64| -> Vec<f64> {
        (0..episodes * len)
            .map(|i| (1.0 - gamma.powi((len - i % len) as i32)) / (1.0 - gamma))
            .collect()
    };
    let pred = vf.predict(&data.observations).unwrap();
    let rms = |target: &[f64]| {
        (pred
            .iter()
            .zip(target)
            .map(|(p, t)| (p - t).powi(2))
            .sum::<f64>()
            / pred.len() as f64)
            .sqrt()
    };
    // Returns span 1 … 39.5; 0.4 is 1 % of the range.
    assert!(rms(&exact(0.99)) < 0.4, "rms {}", rms(&exact(0.99)));
    assert!(vf.fit.holdout_r2[0].unwrap() > 0.99, "{:?}", vf.fit);
    // Control: the returns of another discount are not what was fitted.
    assert!(rms(&exact(0.97)) > 4.0 * 0.4, "rms {}", rms(&exact(0.97)));

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.safetensors");
    vf.save(&path).unwrap();
    let back = ValueFunction::load(&path).unwrap();
    assert_eq!(back.predict(&data.observations).unwrap(), pred);
    assert_eq!(back.fit, vf.fit);
    let err = ValueFunction::load(&truncated_copy(&path, dir.path()))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("truncated"), "{err}");
}

/// Bootstrapped tails: a process that pays 1 per step forever, seen through a constant
/// observation and cut by timeouts every `len` steps, so every fit is a constant: round 1 the mean
/// truncated return `A`, giving `V₁`; round 2 the mean of `G_t + γ^{len−t}·V₁`, that is
/// `A + ρ·V₁` with `ρ` the mean of `γ^{len−t}` over the training rows.
#[test]
fn value_fit_bootstraps_cut_episodes() {
    let (episodes, len) = (20, 50);
    let mut data = synthetic(episodes, len);
    data.observations.iter_mut().for_each(|o| *o = 0.5);
    data.next_observations.iter_mut().for_each(|o| *o = 0.5);
    std::mem::swap(&mut data.terminals, &mut data.timeouts);
    let config = |rounds| ValueConfig {
        hidden: vec![16],
        lr: 3e-3,
        batch_size: 256,
        steps: 1500,
        rounds,
        ..ValueConfig::default()
    };
    // The same seed makes the one-round fit the first round of the two-round fit.
    let v1 = fit_value(&data, &config(1), |_, _| {})
        .unwrap()
        .predict(&[0.5])
        .unwrap()[0];
    let vf = fit_value(&data, &config(2), |_, _| {}).unwrap();
    let v2 = vf.predict(&[0.5]).unwrap()[0];
    let train = vf.fit.train_rows;
    let gamma = 0.99f64;
    let discount = |i: usize| gamma.powi((len - i % len) as i32);
    let a = (0..train)
        .map(|i| (1.0 - discount(i)) / (1.0 - gamma))
        .sum::<f64>()
        / train as f64;
    let rho = (0..train).map(discount).sum::<f64>() / train as f64;
    // Adam on minibatch means leaves the constant within about 1 % of the least-squares one.
    assert!((v1 / a - 1.0).abs() < 0.01, "V₁ {v1}, A {a}");
    assert!(
        (v2 / (a + rho * v1) - 1.0).abs() < 0.01,
        "V₂ {v2}, A {a}, ρ {rho}"
    );
    // Control: without the bootstrap the second round would stay at A (ρ ≈ 0.78).
    assert!((v2 / a - 1.0).abs() > 0.5, "V₂ {v2}, A {a}");
}

#[test]
fn locomotion_dataset_file_round_trip_and_refusals() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.safetensors");
    let mut data = synthetic(3, 7);
    data.save(&path).unwrap();
    assert_eq!(data.meta.content_hash.len(), 64);
    let back = LocomotionDataset::load(&path).unwrap();
    assert_eq!(back, data);
    let err = LocomotionDataset::load(&truncated_copy(&path, dir.path()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("truncated"), "{err}");
    let err = LocomotionDataset::load(&flipped_copy(&path, dir.path()))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("content hash") || err.contains("damaged"),
        "{err}"
    );
    let mut both = synthetic(3, 7);
    both.timeouts[6] = true;
    let err = both
        .save(&dir.path().join("e.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("row 6 is both terminal and a timeout"),
        "{err}"
    );
}

#[cfg(not(feature = "mujoco"))]
#[test]
fn without_mujoco_the_rl_commands_say_how_to_enable_it() {
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_g2sd"))
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let reference = run(&["env", "render", "--scene", "hopper", "--out", "unused.png"]);
    assert!(reference.contains("--features mujoco"), "{reference}");
    for args in [
        &[
            "rl",
            "train",
            "--env",
            "hopper",
            "--steps",
            "10",
            "--out",
            "unused.safetensors",
        ][..],
        &["rl", "eval", "--policy", "unused.safetensors"],
        &[
            "dataset",
            "locomotion",
            "--policies",
            "a.safetensors",
            "--out",
            "unused.safetensors",
        ],
    ] {
        assert_eq!(run(args), reference, "{args:?}");
    }
}

#[cfg(feature = "mujoco")]
mod locomotion {
    use std::process::Command;

    use g2sd::env::locomotion::{LocomotionEnv, Task};
    use g2sd::rl::{CollectConfig, Policy, Td3, Td3Config, collect_medium_expert};

    use super::LocomotionDataset;

    fn untrained(task: Task, seed: u64) -> Policy {
        let config = Td3Config {
            seed,
            ..Td3Config::default()
        };
        let agent = Td3::new(config, task.obs_dim(), task.nu()).unwrap();
        Policy::of_agent(&agent, task.id(), 0, &[]).unwrap()
    }

    #[test]
    fn collected_rows_replay_and_flag_episode_ends() {
        let task = Task::Hopper;
        let policies = vec![
            ("a".to_string(), untrained(task, 1), "hash-a".to_string()),
            ("b".to_string(), untrained(task, 2), "hash-b".to_string()),
        ];
        let config = CollectConfig {
            transitions: 700,
            action_noise: 0.3,
            seed: 4,
        };
        let data = collect_medium_expert(task, &policies, &config, |_| {}).unwrap();
        data.check().unwrap();
        assert_eq!(data.len(), 1400);
        assert_eq!((data.obs_dim, data.act_dim, data.nq), (11, 3, 6));
        assert_eq!(&data.policy[..700], &[0u8; 700][..]);
        assert_eq!(&data.policy[700..], &[1u8; 700][..]);
        assert_eq!(data.meta.policies[1].policy_hash, "hash-b");
        // Untrained hoppers fall within a few dozen steps.
        let terminals = data.terminals.iter().filter(|&&t| t).count();
        assert!(terminals > 10, "{terminals} terminal rows");
        // The end of each share cuts an episode: a timeout unless that step was terminal.
        for end in [699, 1399] {
            assert!(data.terminals[end] || data.timeouts[end]);
        }
        let mut env = LocomotionEnv::new(task).unwrap();
        let (o, q) = (data.obs_dim, data.nq);
        for i in 0..data.len() {
            let ends = data.terminals[i] || data.timeouts[i];
            if !ends && i + 1 < data.len() {
                // Within an episode the next row starts where this one ended.
                assert_eq!(
                    data.observation(i + 1),
                    &data.next_observations[i * o..(i + 1) * o]
                );
            }
            // Every row replays from its simulator state: same observation, next observation,
            // reward and terminal flag. reset_to drops the solver's warm start, hence 1e-6
            // (observations are stored in f32 too).
            let obs = env
                .reset_to(
                    &data.qpos[i * q..(i + 1) * q],
                    &data.qvel[i * q..(i + 1) * q],
                )
                .unwrap();
            let close = |a: &[f32], b: &[f64]| {
                a.iter()
                    .zip(b)
                    .all(|(x, y)| (f64::from(*x) - y).abs() < 1e-5)
            };
            assert!(close(data.observation(i), &obs), "row {i}");
            let out = env.step(&data.actions[i * 3..i * 3 + 3]).unwrap();
            assert!(
                close(&data.next_observations[i * o..(i + 1) * o], &out.obs),
                "row {i}"
            );
            assert!(
                (f64::from(data.rewards[i]) - out.reward).abs() < 1e-4,
                "row {i}"
            );
            assert_eq!(out.terminated, data.terminals[i], "row {i}");
        }
        // Same seed, same rows.
        let again = collect_medium_expert(task, &policies, &config, |_| {}).unwrap();
        assert_eq!(again.compute_hash(), data.compute_hash());
        // A Walker2d policy is refused for Hopper data.
        let walker = vec![(
            "w".to_string(),
            untrained(Task::Walker2d, 1),
            "h".to_string(),
        )];
        let err = collect_medium_expert(task, &walker, &config, |_| {}).unwrap_err();
        assert!(
            err.to_string().contains("was trained on Walker2d-v4"),
            "{err}"
        );
    }

    #[test]
    fn train_eval_collect_and_fit_from_the_command_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = |name: &str| dir.path().join(name).display().to_string();
        let run = |args: &[&str]| {
            let out = Command::new(env!("CARGO_BIN_EXE_g2sd"))
                .args(args)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            String::from_utf8_lossy(&out.stdout).into_owned()
        };
        let out = run(&[
            "rl",
            "train",
            "--env",
            "hopper",
            "--steps",
            "300",
            "--start-steps",
            "200",
            "--eval-every",
            "150",
            "--eval-episodes",
            "2",
            "--save-at",
            "150",
            "--out",
            &p("hopper.safetensors"),
            "--state",
            &p("state.safetensors"),
            "--state-every",
            "100",
            "--log",
            &p("train.log"),
            "--json",
        ]);
        let last: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(last["step"], 300);
        let log = std::fs::read_to_string(p("train.log")).unwrap();
        assert_eq!(log.lines().count(), 2);
        let (policy, _) = Policy::load(std::path::Path::new(&p("hopper.safetensors"))).unwrap();
        assert_eq!(
            (policy.step, policy.curve.len(), policy.env.as_str()),
            (300, 2, "Hopper-v4")
        );
        Policy::load(std::path::Path::new(&p("hopper.step-150.safetensors"))).unwrap();
        let out = run(&[
            "rl",
            "eval",
            "--policy",
            &p("hopper.safetensors"),
            "--episodes",
            "3",
            "--json",
        ]);
        let eval: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(eval["episodes"], 3);
        let lo = eval["score_interval"][0].as_f64().unwrap();
        let hi = eval["score_interval"][1].as_f64().unwrap();
        let mean = eval["mean_score"].as_f64().unwrap();
        assert!(lo <= mean && mean <= hi);
        let step150 = p("hopper.step-150.safetensors");
        let policies = format!("{step150},{}", p("hopper.safetensors"));
        run(&[
            "dataset",
            "locomotion",
            "--policies",
            &policies,
            "--transitions",
            "300",
            "--out",
            &p("data.safetensors"),
            "--json",
        ]);
        let data = LocomotionDataset::load(std::path::Path::new(&p("data.safetensors"))).unwrap();
        assert_eq!(data.len(), 600);
        assert_eq!(data.meta.policies[0].label, "hopper.step-150");
        let out = run(&[
            "rl",
            "value",
            "--dataset",
            &p("data.safetensors"),
            "--steps",
            "30",
            "--json",
        ]);
        let report: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(
            report["dataset_hash"].as_str(),
            Some(data.meta.content_hash.as_str())
        );
        assert!(std::path::Path::new(&p("data.value.safetensors")).exists());
    }
}
