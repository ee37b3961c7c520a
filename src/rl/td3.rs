//! The TD3 agent: actor, twin critics, their target copies, two Adam optimisers, and one update.
//!
//! One [`Td3::update`] on a minibatch `(s, a, r, s', d)`:
//!
//! 1. `ã = clip(π′(s′) + clip(ε, −c, c), −1, 1)` with `ε ~ N(0, σ²)` (target-policy smoothing);
//! 2. `y = r + γ·(1 − d)·min(Q′₁(s′, ã), Q′₂(s′, ã))`, no gradient;
//! 3. one Adam step on `mean((Q₁(s, a) − y)²) + mean((Q₂(s, a) − y)²)`;
//! 4. on every `policy_delay`-th update only: one Adam step on `−mean(Q₁(s, π(s)))` for the actor
//!    (with the just-updated critic), then `θ′ ← τθ + (1 − τ)θ′` for the actor and both critics.
//!
//! The smoothing noise is drawn row by row, action component by component, from the caller's
//! generator.

use candle_core::{D, Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::replay::Batch;
use super::{RlError, stream_rng, streams};
use crate::nn::Adam;
use crate::nn::mlp::{Mlp, forward};
use crate::nn::{ParamSpec, ParamStore};

/// TD3's settings; the defaults are those of the reference implementation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Td3Config {
    /// Hidden widths of the actor and of each critic (256, 256).
    pub hidden: Vec<usize>,
    /// Adam learning rate of the actor (3e-4).
    pub actor_lr: f64,
    /// Adam learning rate of the critics (3e-4).
    pub critic_lr: f64,
    /// Discount γ (0.99).
    pub gamma: f64,
    /// Polyak factor τ of the target networks (0.005).
    pub tau: f64,
    /// Standard deviation of the target-policy smoothing noise (0.2).
    pub policy_noise: f64,
    /// Clip of the smoothing noise (0.5).
    pub noise_clip: f64,
    /// Critic updates per actor and target update (2).
    pub policy_delay: u64,
    /// Standard deviation of the Gaussian exploration noise (0.1).
    pub exploration_noise: f64,
    /// Minibatch size (256).
    pub batch_size: usize,
    /// Uniformly random actions before learning starts (25 000).
    pub start_steps: usize,
    /// Replay-buffer capacity (1 000 000).
    pub buffer_size: usize,
    /// Seed of every stream ([`super::streams`]).
    pub seed: u64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            exploration_noise: 0.1,
            batch_size: 256,
            start_steps: 25_000,
            buffer_size: 1_000_000,
            seed: 0,
        }
    }
}

impl Td3Config {
    /// Checks every setting.
    ///
    /// # Errors
    /// [`RlError::Config`] naming the first impossible value.
    pub fn validate(&self) -> Result<(), RlError> {
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(RlError::Config(format!(
                "hidden widths {:?} must be one or more positive numbers",
                self.hidden
            )));
        }
        let counts = [
            ("policy_delay", self.policy_delay as usize),
            ("batch_size", self.batch_size),
            ("buffer_size", self.buffer_size),
        ];
        if let Some((name, _)) = counts.iter().find(|(_, v)| *v == 0) {
            return Err(RlError::Config(format!("{name} must be at least 1")));
        }
        let unit = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        let checks = [
            ("actor_lr", self.actor_lr > 0.0 && self.actor_lr.is_finite()),
            (
                "critic_lr",
                self.critic_lr > 0.0 && self.critic_lr.is_finite(),
            ),
            ("gamma", unit(self.gamma)),
            ("tau", unit(self.tau)),
            ("policy_noise", non_negative(self.policy_noise)),
            ("noise_clip", non_negative(self.noise_clip)),
            ("exploration_noise", non_negative(self.exploration_noise)),
        ];
        match checks.iter().find(|(_, ok)| !ok) {
            Some((name, _)) => Err(RlError::Config(format!(
                "{name} is out of range: learning rates must be positive, gamma and tau in [0, 1], \
                 noise scales non-negative"
            ))),
            None => Ok(()),
        }
    }
}

/// Losses of one update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateReport {
    /// The summed mean-squared error of both critics, before their step.
    pub critic_loss: f32,
    /// `−mean Q₁(s, π(s))` before the actor's step, on delayed updates only.
    pub actor_loss: Option<f32>,
}

/// Actor, critics, targets and optimisers.
pub struct Td3 {
    config: Td3Config,
    obs_dim: usize,
    act_dim: usize,
    actor_net: Mlp,
    q1: Mlp,
    q2: Mlp,
    actor: ParamStore,
    critic: ParamStore,
    actor_target: ParamStore,
    critic_target: ParamStore,
    actor_adam: Adam,
    critic_adam: Adam,
    updates: u64,
}

/// The flat values of every parameter of a store, in order.
pub(crate) fn values(store: &ParamStore) -> Result<Vec<Vec<f32>>, RlError> {
    store
        .vars()
        .iter()
        .map(|v| Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?))
        .collect()
}

/// Overwrites every parameter of a store with flat values.
pub(crate) fn set_values(store: &ParamStore, values: Vec<Vec<f32>>) -> Result<(), RlError> {
    if values.len() != store.vars().len() {
        return Err(RlError::Shape(format!(
            "{} parameter arrays for a store of {}",
            values.len(),
            store.vars().len()
        )));
    }
    for (var, data) in store.vars().iter().zip(values) {
        if data.len() != var.elem_count() {
            return Err(RlError::Shape(format!(
                "a parameter array of {} values for a parameter of {}",
                data.len(),
                var.elem_count()
            )));
        }
        var.set(&Tensor::from_vec(data, var.dims(), &Device::Cpu)?)?;
    }
    Ok(())
}

fn copy_store(specs: &[ParamSpec], source: &ParamStore) -> Result<ParamStore, RlError> {
    // `ParamStore::from_map` makes each tensor a new variable, which copies its storage, so the
    // copy does not alias the source.
    Ok(ParamStore::from_map(specs, source.detached())?)
}

/// Gradients of `vars` in `grads`, zero for a variable that received none.
pub(crate) fn gradients(
    grads: &candle_core::backprop::GradStore,
    store: &ParamStore,
) -> Result<Vec<Vec<f32>>, RlError> {
    store
        .vars()
        .iter()
        .map(|v| match grads.get(v.as_tensor()) {
            Some(g) => Ok(g.flatten_all()?.to_vec1::<f32>()?),
            None => Ok(vec![0.0; v.elem_count()]),
        })
        .collect()
}

fn sizes(store: &ParamStore) -> Vec<usize> {
    store.vars().iter().map(|v| v.elem_count()).collect()
}

/// The networks and optimiser state of an agent, for [`Td3::from_parts`].
pub(crate) struct Td3Parts {
    pub actor: Vec<Vec<f32>>,
    pub critic: Vec<Vec<f32>>,
    pub actor_target: Vec<Vec<f32>>,
    pub critic_target: Vec<Vec<f32>>,
    pub actor_adam: Adam,
    pub critic_adam: Adam,
    pub updates: u64,
}

impl Td3 {
    /// A new agent: the actor, then both critics, drawn from the seed's initialisation stream;
    /// the targets start as copies.
    ///
    /// # Errors
    /// [`RlError::Config`] for invalid settings or zero dimensions.
    pub fn new(config: Td3Config, obs_dim: usize, act_dim: usize) -> Result<Self, RlError> {
        config.validate()?;
        if obs_dim == 0 || act_dim == 0 {
            return Err(RlError::Config(format!(
                "observation and action dimensions must be positive, got {obs_dim} and {act_dim}"
            )));
        }
        let mut rng = stream_rng(config.seed, streams::INIT);
        let actor_net = Self::actor_mlp(&config.hidden, obs_dim, act_dim);
        let q1 = Mlp::new("q1", obs_dim + act_dim, &config.hidden, 1);
        let q2 = Mlp::new("q2", obs_dim + act_dim, &config.hidden, 1);
        let actor = ParamStore::init(&actor_net.specs(), &mut rng)?;
        let critic_specs = [q1.specs(), q2.specs()].concat();
        let critic = ParamStore::init(&critic_specs, &mut rng)?;
        let actor_target = copy_store(&actor_net.specs(), &actor)?;
        let critic_target = copy_store(&critic_specs, &critic)?;
        let actor_adam = Adam::new(config.actor_lr, &sizes(&actor));
        let critic_adam = Adam::new(config.critic_lr, &sizes(&critic));
        Ok(Self {
            config,
            obs_dim,
            act_dim,
            actor_net,
            q1,
            q2,
            actor,
            critic,
            actor_target,
            critic_target,
            actor_adam,
            critic_adam,
            updates: 0,
        })
    }

    /// The actor's shape: `obs → hidden… → act`, then tanh.
    pub(crate) fn actor_mlp(hidden: &[usize], obs_dim: usize, act_dim: usize) -> Mlp {
        Mlp::new("actor", obs_dim, hidden, act_dim)
    }

    /// An agent with given networks and optimiser state (a resumed run).
    pub(crate) fn from_parts(
        config: Td3Config,
        obs_dim: usize,
        act_dim: usize,
        parts: Td3Parts,
    ) -> Result<Self, RlError> {
        let mut agent = Self::new(config, obs_dim, act_dim)?;
        set_values(&agent.actor, parts.actor)?;
        set_values(&agent.critic, parts.critic)?;
        set_values(&agent.actor_target, parts.actor_target)?;
        set_values(&agent.critic_target, parts.critic_target)?;
        let fits = |adam: &Adam, store: &ParamStore| {
            let (m, _) = adam.moments();
            m.iter().map(Vec::len).eq(sizes(store))
        };
        if !fits(&parts.actor_adam, &agent.actor) || !fits(&parts.critic_adam, &agent.critic) {
            return Err(RlError::Shape(
                "optimiser moments do not match the networks".into(),
            ));
        }
        agent.actor_adam = parts.actor_adam;
        agent.critic_adam = parts.critic_adam;
        agent.updates = parts.updates;
        Ok(agent)
    }

    /// The settings.
    pub fn config(&self) -> &Td3Config {
        &self.config
    }

    /// Observation and action dimensions.
    pub fn dims(&self) -> (usize, usize) {
        (self.obs_dim, self.act_dim)
    }

    /// Updates taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The actor's parameters.
    pub fn actor(&self) -> &ParamStore {
        &self.actor
    }

    /// The critics' parameters (`q1.*` then `q2.*`).
    pub fn critic(&self) -> &ParamStore {
        &self.critic
    }

    /// The target actor's parameters.
    pub fn actor_target(&self) -> &ParamStore {
        &self.actor_target
    }

    /// The target critics' parameters.
    pub fn critic_target(&self) -> &ParamStore {
        &self.critic_target
    }

    /// The two optimisers, actor's first.
    pub(crate) fn optimisers(&self) -> (&Adam, &Adam) {
        (&self.actor_adam, &self.critic_adam)
    }

    /// The deterministic action `π(s)` of each row of a `(batch, obs_dim)` tensor.
    ///
    /// # Errors
    /// Tensor errors for a wrong width.
    pub fn act_batch(&self, obs: &Tensor) -> Result<Tensor, RlError> {
        Ok(forward(obs, &self.actor_net.weights(&self.actor, false)?)?.tanh()?)
    }

    /// The deterministic action `π(s)` of one observation.
    ///
    /// # Errors
    /// [`RlError::Shape`] for an observation of the wrong length.
    pub fn act(&self, obs: &[f64]) -> Result<Vec<f32>, RlError> {
        act_one(&self.actor_net, &self.actor, obs)
    }

    /// The exploration action `clip(π(s) + N(0, σ²), −1, 1)`, noise drawn from `rng`.
    ///
    /// # Errors
    /// As [`Td3::act`].
    pub fn explore(&self, obs: &[f64], rng: &mut ChaCha8Rng) -> Result<Vec<f32>, RlError> {
        let sigma = self.config.exploration_noise;
        Ok(self
            .act(obs)?
            .into_iter()
            .map(|a| {
                let e: f64 = rng.sample(StandardNormal);
                (f64::from(a) + sigma * e).clamp(-1.0, 1.0) as f32
            })
            .collect())
    }

    fn critic_pair(
        &self,
        store: &ParamStore,
        tracked: bool,
        obs: &Tensor,
        action: &Tensor,
    ) -> Result<(Tensor, Tensor), RlError> {
        let x = Tensor::cat(&[obs, action], D::Minus1)?;
        Ok((
            forward(&x, &self.q1.weights(store, tracked)?)?,
            forward(&x, &self.q2.weights(store, tracked)?)?,
        ))
    }

    /// The TD target `y` of a minibatch, with smoothing noise from `rng`.
    fn target(&self, batch: &Batch, rng: &mut ChaCha8Rng) -> Result<Tensor, RlError> {
        let (rows, _) = batch.obs.dims2()?;
        let c = self.config.noise_clip;
        let noise: Vec<f32> = (0..rows * self.act_dim)
            .map(|_| {
                let e: f64 = rng.sample(StandardNormal);
                (self.config.policy_noise * e).clamp(-c, c) as f32
            })
            .collect();
        let noise = Tensor::from_vec(noise, (rows, self.act_dim), &Device::Cpu)?;
        let next = forward(
            &batch.next_obs,
            &self.actor_net.weights(&self.actor_target, false)?,
        )?
        .tanh()?;
        let next = next.add(&noise)?.clamp(-1f32, 1f32)?;
        let (t1, t2) = self.critic_pair(&self.critic_target, false, &batch.next_obs, &next)?;
        let discounted = (t1.minimum(&t2)?.mul(&batch.not_done)? * self.config.gamma)?;
        Ok(batch.reward.add(&discounted)?.detach())
    }

    /// One TD3 update on `batch`, the smoothing noise drawn from `rng`.
    ///
    /// # Errors
    /// [`RlError::Shape`] for a batch of the wrong widths; tensor errors.
    pub fn update(&mut self, batch: &Batch, rng: &mut ChaCha8Rng) -> Result<UpdateReport, RlError> {
        let (_, ow) = batch.obs.dims2()?;
        let (_, aw) = batch.action.dims2()?;
        if ow != self.obs_dim || aw != self.act_dim {
            return Err(RlError::Shape(format!(
                "a batch of {ow}-wide observations and {aw}-wide actions for an agent of {} and {}",
                self.obs_dim, self.act_dim
            )));
        }
        self.updates += 1;
        let y = self.target(batch, rng)?;
        let (q1, q2) = self.critic_pair(&self.critic, true, &batch.obs, &batch.action)?;
        let loss = q1
            .sub(&y)?
            .sqr()?
            .mean_all()?
            .add(&q2.sub(&y)?.sqr()?.mean_all()?)?;
        let grads = gradients(&loss.backward()?, &self.critic)?;
        self.critic_adam.step_vars(self.critic.vars(), &grads)?;
        let mut report = UpdateReport {
            critic_loss: loss.to_scalar::<f32>()?,
            actor_loss: None,
        };
        if self.updates % self.config.policy_delay == 0 {
            let action =
                forward(&batch.obs, &self.actor_net.weights(&self.actor, true)?)?.tanh()?;
            let x = Tensor::cat(&[&batch.obs, &action], D::Minus1)?;
            let q = forward(&x, &self.q1.weights(&self.critic, false)?)?;
            let actor_loss = q.mean_all()?.neg()?;
            let grads = gradients(&actor_loss.backward()?, &self.actor)?;
            self.actor_adam.step_vars(self.actor.vars(), &grads)?;
            report.actor_loss = Some(actor_loss.to_scalar::<f32>()?);
            polyak(&self.actor_target, &self.actor, self.config.tau)?;
            polyak(&self.critic_target, &self.critic, self.config.tau)?;
        }
        Ok(report)
    }
}

/// `θ′ ← τθ + (1 − τ)θ′` elementwise in `f32`, with `τ` and `1 − τ` rounded to `f32` (PyTorch's
/// `tau * param + (1 - tau) * target` on `f32` tensors).
pub(crate) fn polyak(target: &ParamStore, source: &ParamStore, tau: f64) -> Result<(), RlError> {
    let (a, b) = (tau as f32, (1.0 - tau) as f32);
    let mixed = values(target)?
        .into_iter()
        .zip(values(source)?)
        .map(|(t, s)| t.iter().zip(&s).map(|(t, s)| a * s + b * t).collect())
        .collect();
    set_values(target, mixed)
}

/// `tanh(actor(obs))` for one observation.
pub(crate) fn act_one(net: &Mlp, store: &ParamStore, obs: &[f64]) -> Result<Vec<f32>, RlError> {
    if obs.len() != net.input() {
        return Err(RlError::Shape(format!(
            "the observation has {} components, the policy takes {}",
            obs.len(),
            net.input()
        )));
    }
    let x: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
    let x = Tensor::from_vec(x, (1, obs.len()), &Device::Cpu)?;
    let a = forward(&x, &net.weights(store, false)?)?.tanh()?;
    Ok(a.flatten_all()?.to_vec1::<f32>()?)
}
