//! The training loop of TD3's reference code, its evaluations, and its resumable state.
//!
//! Each [`Trainer::step_once`] takes one environment step: a uniformly random action during the
//! first `start_steps` steps, then `clip(π(s) + N(0, 0.1²), −1, 1)`; it stores the transition
//! (terminal only when the environment terminated, not when it truncated), then, once the random
//! phase is over, takes one TD3 update. Every `eval_every` steps the current policy runs
//! `eval_episodes` deterministic episodes, always from the same reset states (the seed's
//! evaluation stream restarted), and the mean return and normalised score join the curve.
//!
//! # Resuming
//!
//! [`TrainingState`] holds everything the loop depends on: the networks, targets and Adam
//! moments, the replay buffer, the counters, the curve and the positions of the four training
//! streams. It is taken at an episode boundary ([`Trainer::at_episode_boundary`]), where the
//! environment holds no state the next step needs (the next step starts with a reset), so a
//! resumed run continues bit for bit as the uninterrupted one.

use std::collections::HashMap;
use std::path::Path;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::file::{fail, meta_json, named, read_file, take_prefixed, write_file};
use super::policy::json;
use super::replay::ReplayBuffer;
use super::td3::{Td3Parts, UpdateReport, values};
use super::{EnvStep, Environment, EvalSummary, Policy, RlError, Td3, Td3Config};
use super::{stream_rng, streams};
use crate::io::NamedF32;
use crate::nn::Adam;

/// Value of the `format` metadata key of a training-state file.
pub const STATE_FORMAT: &str = "g2sd-rl-state/1";

const REMAKE: &str = "start the run again without `--resume`";

/// One evaluation of the training curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Environment steps of training before the evaluation.
    pub step: usize,
    /// Mean undiscounted return of the evaluation episodes.
    pub mean_return: f64,
    /// Mean normalised score.
    pub mean_score: f64,
    /// 95 % Student-t interval of the mean normalised score.
    pub score_interval: (f64, f64),
    /// Mean episode length.
    pub mean_length: f64,
}

/// What one training step did.
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    /// Environment steps taken so far, this one included.
    pub step: usize,
    /// The return and length of the episode this step ended, if it ended one.
    pub episode_end: Option<(f64, usize)>,
    /// The update taken after the step (none during the random phase).
    pub update: Option<UpdateReport>,
    /// The evaluation run after the step, when one was due.
    pub evaluation: Option<CurvePoint>,
}

/// Runs `episodes` episodes of `act` in `env`, resetting from `rng`; every episode ends when the
/// environment terminates or truncates it.
///
/// # Errors
/// [`RlError::Config`] for zero episodes; environment and policy errors.
pub fn evaluate<E: Environment + ?Sized>(
    env: &mut E,
    episodes: usize,
    rng: &mut ChaCha8Rng,
    mut act: impl FnMut(&[f64]) -> Result<Vec<f32>, RlError>,
) -> Result<EvalSummary, RlError> {
    if episodes == 0 {
        return Err(RlError::Config(
            "an evaluation needs at least one episode".into(),
        ));
    }
    let mut returns = Vec::with_capacity(episodes);
    let mut lengths = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let mut obs = env.reset(rng);
        let (mut ret, mut len) = (0.0, 0);
        loop {
            let EnvStep {
                obs: next,
                reward,
                terminated,
                truncated,
            } = env.step(&act(&obs)?)?;
            ret += reward;
            len += 1;
            obs = next;
            if terminated || truncated {
                break;
            }
        }
        returns.push(ret);
        lengths.push(len);
    }
    Ok(EvalSummary::of(returns, lengths, |r| {
        env.normalized_score(r)
    }))
}

/// The four training streams, in the order they are stored.
struct Streams {
    reset: ChaCha8Rng,
    explore: ChaCha8Rng,
    sample: ChaCha8Rng,
    smooth: ChaCha8Rng,
}

impl Streams {
    fn new(seed: u64) -> Self {
        Self {
            reset: stream_rng(seed, streams::RESET),
            explore: stream_rng(seed, streams::EXPLORATION),
            sample: stream_rng(seed, streams::SAMPLING),
            smooth: stream_rng(seed, streams::SMOOTHING),
        }
    }

    fn positions(&self) -> [u128; 4] {
        [&self.reset, &self.explore, &self.sample, &self.smooth].map(|r| r.get_word_pos())
    }

    fn at(seed: u64, positions: [u128; 4]) -> Self {
        let mut s = Self::new(seed);
        for (r, p) in [&mut s.reset, &mut s.explore, &mut s.sample, &mut s.smooth]
            .into_iter()
            .zip(positions)
        {
            r.set_word_pos(p);
        }
        s
    }
}

/// TD3 training on an environment, with a second instance for evaluations.
pub struct Trainer<E: Environment> {
    agent: Td3,
    buffer: ReplayBuffer,
    env: E,
    eval_env: E,
    eval_every: usize,
    eval_episodes: usize,
    step: usize,
    episodes: usize,
    obs: Vec<f64>,
    needs_reset: bool,
    episode_return: f64,
    episode_len: usize,
    curve: Vec<CurvePoint>,
    rngs: Streams,
}

impl<E: Environment> Trainer<E> {
    /// A fresh run. `eval_env` must be another instance of the same task.
    ///
    /// # Errors
    /// [`RlError::Config`] for invalid settings, zero `eval_every` or `eval_episodes`, or two
    /// environments of different shapes.
    pub fn new(
        config: Td3Config,
        env: E,
        eval_env: E,
        eval_every: usize,
        eval_episodes: usize,
    ) -> Result<Self, RlError> {
        if eval_every == 0 || eval_episodes == 0 {
            return Err(RlError::Config(format!(
                "eval_every ({eval_every}) and eval_episodes ({eval_episodes}) must be at least 1"
            )));
        }
        let dims = (env.obs_dim(), env.act_dim());
        if dims != (eval_env.obs_dim(), eval_env.act_dim()) || env.name() != eval_env.name() {
            return Err(RlError::Config(
                "the evaluation environment is not the training environment's task".into(),
            ));
        }
        let agent = Td3::new(config.clone(), dims.0, dims.1)?;
        let buffer = ReplayBuffer::new(config.buffer_size, dims.0, dims.1)?;
        Ok(Self {
            agent,
            buffer,
            env,
            eval_env,
            eval_every,
            eval_episodes,
            step: 0,
            episodes: 0,
            obs: Vec::new(),
            needs_reset: true,
            episode_return: 0.0,
            episode_len: 0,
            curve: Vec::new(),
            rngs: Streams::new(config.seed),
        })
    }

    /// Environment steps taken.
    pub fn step(&self) -> usize {
        self.step
    }

    /// Episodes finished.
    pub fn episodes(&self) -> usize {
        self.episodes
    }

    /// The agent.
    pub fn agent(&self) -> &Td3 {
        &self.agent
    }

    /// The replay buffer.
    pub fn buffer(&self) -> &ReplayBuffer {
        &self.buffer
    }

    /// The training curve so far.
    pub fn curve(&self) -> &[CurvePoint] {
        &self.curve
    }

    /// The training environment's name.
    pub fn env_name(&self) -> String {
        self.env.name()
    }

    /// Whether the last step ended an episode (or none was taken), so that
    /// [`Trainer::state`] may be taken.
    pub fn at_episode_boundary(&self) -> bool {
        self.needs_reset
    }

    /// The current policy with the curve so far.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn policy(&self) -> Result<Policy, RlError> {
        Policy::of_agent(&self.agent, &self.env.name(), self.step, &self.curve)
    }

    /// Evaluates the current policy on the evaluation environment.
    ///
    /// # Errors
    /// Environment and tensor errors.
    pub fn evaluate_now(&mut self) -> Result<EvalSummary, RlError> {
        let mut rng = stream_rng(self.agent.config().seed, streams::EVALUATION);
        let agent = &self.agent;
        evaluate(&mut self.eval_env, self.eval_episodes, &mut rng, |o| {
            agent.act(o)
        })
    }

    /// Takes one environment step, the update after it and, when due, an evaluation.
    ///
    /// # Errors
    /// Environment and tensor errors.
    pub fn step_once(&mut self) -> Result<StepReport, RlError> {
        if self.needs_reset {
            self.obs = self.env.reset(&mut self.rngs.reset);
            self.needs_reset = false;
            self.episode_return = 0.0;
            self.episode_len = 0;
        }
        let config = self.agent.config();
        let action: Vec<f32> = if self.step < config.start_steps {
            (0..self.agent.dims().1)
                .map(|_| self.rngs.explore.random_range(-1.0f32..=1.0))
                .collect()
        } else {
            self.agent.explore(&self.obs, &mut self.rngs.explore)?
        };
        let out = self.env.step(&action)?;
        self.buffer
            .push(&self.obs, &action, out.reward, &out.obs, out.terminated)?;
        self.step += 1;
        self.episode_return += out.reward;
        self.episode_len += 1;
        self.obs = out.obs;
        let update = if self.step > self.agent.config().start_steps {
            let batch = self
                .buffer
                .sample(self.agent.config().batch_size, &mut self.rngs.sample)?;
            Some(self.agent.update(&batch, &mut self.rngs.smooth)?)
        } else {
            None
        };
        let episode_end = (out.terminated || out.truncated).then(|| {
            self.needs_reset = true;
            self.episodes += 1;
            (self.episode_return, self.episode_len)
        });
        let evaluation = if self.step % self.eval_every == 0 {
            let summary = self.evaluate_now()?;
            let point = CurvePoint {
                step: self.step,
                mean_return: summary.mean_return,
                mean_score: summary.mean_score,
                score_interval: summary.score_interval,
                mean_length: summary.lengths.iter().sum::<usize>() as f64
                    / summary.lengths.len() as f64,
            };
            self.curve.push(point);
            Some(point)
        } else {
            None
        };
        Ok(StepReport {
            step: self.step,
            episode_end,
            update,
            evaluation,
        })
    }

    /// Steps until `steps` environment steps have been taken in all.
    ///
    /// # Errors
    /// As [`Trainer::step_once`].
    pub fn run_until(&mut self, steps: usize) -> Result<(), RlError> {
        while self.step < steps {
            self.step_once()?;
        }
        Ok(())
    }

    /// The resumable state.
    ///
    /// # Errors
    /// [`RlError::Config`] when not at an episode boundary; tensor errors.
    pub fn state(&self) -> Result<TrainingState, RlError> {
        if !self.needs_reset {
            return Err(RlError::Config(
                "the training state is taken between episodes; step until an episode ends".into(),
            ));
        }
        let (actor_adam, critic_adam) = self.agent.optimisers();
        Ok(TrainingState {
            env: self.env.name(),
            config: self.agent.config().clone(),
            obs_dim: self.agent.dims().0,
            act_dim: self.agent.dims().1,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            step: self.step,
            episodes: self.episodes,
            curve: self.curve.clone(),
            stream_positions: self.rngs.positions(),
            parts: Td3Parts {
                actor: values(self.agent.actor())?,
                critic: values(self.agent.critic())?,
                actor_target: values(self.agent.actor_target())?,
                critic_target: values(self.agent.critic_target())?,
                actor_adam: actor_adam.clone(),
                critic_adam: critic_adam.clone(),
                updates: self.agent.updates(),
            },
            buffer: self.buffer.clone(),
        })
    }

    /// A run resumed from `state`, on fresh environments of the same task.
    ///
    /// # Errors
    /// [`RlError::Config`] when the environments are not the state's task; shape errors.
    pub fn resume(state: TrainingState, env: E, eval_env: E) -> Result<Self, RlError> {
        if env.name() != state.env || eval_env.name() != state.env {
            return Err(RlError::Config(format!(
                "the training state is of {}, not {}",
                state.env,
                env.name()
            )));
        }
        let mut trainer = Self::new(
            state.config.clone(),
            env,
            eval_env,
            state.eval_every,
            state.eval_episodes,
        )?;
        trainer.agent = Td3::from_parts(state.config, state.obs_dim, state.act_dim, state.parts)?;
        trainer.buffer = state.buffer;
        trainer.step = state.step;
        trainer.episodes = state.episodes;
        trainer.curve = state.curve;
        trainer.rngs = Streams::at(trainer.agent.config().seed, state.stream_positions);
        Ok(trainer)
    }
}

/// Everything a [`Trainer`] needs to continue a run, with its file ([`STATE_FORMAT`]).
pub struct TrainingState {
    env: String,
    config: Td3Config,
    obs_dim: usize,
    act_dim: usize,
    eval_every: usize,
    eval_episodes: usize,
    step: usize,
    episodes: usize,
    curve: Vec<CurvePoint>,
    stream_positions: [u128; 4],
    parts: Td3Parts,
    buffer: ReplayBuffer,
}

const STORES: [&str; 4] = ["actor/", "critic/", "actor_target/", "critic_target/"];
const BUFFER: [&str; 5] = ["obs", "action", "reward", "next_obs", "not_done"];

fn adam_tensors(adam: &Adam, prefix: &str) -> NamedF32 {
    let (m, v) = adam.moments();
    let each = |which: &str, list: &[Vec<f32>]| -> NamedF32 {
        list.iter()
            .enumerate()
            .map(|(i, x)| (format!("{prefix}{which}/{i:04}"), vec![x.len()], x.clone()))
            .collect()
    };
    [each("m", m), each("v", v)].concat()
}

fn adam_from(
    path: &Path,
    tensors: &mut NamedF32,
    prefix: &str,
    lr: f64,
    step: u64,
) -> Result<Adam, RlError> {
    let mut list = |which: &str| -> Vec<Vec<f32>> {
        let mut entries = take_prefixed(tensors, &format!("{prefix}{which}/"));
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        entries.into_iter().map(|(_, _, v)| v).collect()
    };
    let (m, v) = (list("m"), list("v"));
    Adam::from_state(lr, step, m, v).map_err(|e| fail(path, e.to_string()))
}

/// The tensors under `prefix`, in the order of `names`.
fn flat(
    path: &Path,
    tensors: &mut NamedF32,
    prefix: &str,
    names: &[String],
) -> Result<Vec<Vec<f32>>, RlError> {
    let mut by_name: HashMap<String, Vec<f32>> = take_prefixed(tensors, prefix)
        .into_iter()
        .map(|(n, _, v)| (n, v))
        .collect();
    let ordered = names
        .iter()
        .map(|n| {
            by_name
                .remove(n)
                .ok_or_else(|| fail(path, format!("tensor {prefix}{n} is missing")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    match by_name.keys().min() {
        Some(extra) => Err(fail(path, format!("unexpected tensor {prefix}{extra}"))),
        None => Ok(ordered),
    }
}

impl TrainingState {
    /// Environment steps taken.
    pub fn step(&self) -> usize {
        self.step
    }

    /// The environment the run trains on.
    pub fn env(&self) -> &str {
        &self.env
    }

    /// Writes the state atomically; returns its content hash.
    ///
    /// # Errors
    /// [`RlError::File`] if writing fails; tensor errors.
    pub fn save(&self, path: &Path) -> Result<String, RlError> {
        let agent = Td3::from_parts(
            self.config.clone(),
            self.obs_dim,
            self.act_dim,
            Td3Parts {
                actor: self.parts.actor.clone(),
                critic: self.parts.critic.clone(),
                actor_target: self.parts.actor_target.clone(),
                critic_target: self.parts.critic_target.clone(),
                actor_adam: self.parts.actor_adam.clone(),
                critic_adam: self.parts.critic_adam.clone(),
                updates: self.parts.updates,
            },
        )?;
        let mut tensors = NamedF32::new();
        for (prefix, store) in STORES.iter().zip([
            agent.actor(),
            agent.critic(),
            agent.actor_target(),
            agent.critic_target(),
        ]) {
            tensors.extend(named(store, prefix)?);
        }
        tensors.extend(adam_tensors(&self.parts.actor_adam, "adam_actor/"));
        tensors.extend(adam_tensors(&self.parts.critic_adam, "adam_critic/"));
        let (next, arrays) = self.buffer.parts();
        let widths = [self.obs_dim, self.act_dim, 1, self.obs_dim, 1];
        for ((name, data), w) in BUFFER.iter().zip(arrays).zip(widths) {
            tensors.push((
                format!("buffer/{name}"),
                vec![data.len() / w, w],
                data.to_vec(),
            ));
        }
        let positions: Vec<String> = self.stream_positions.iter().map(u128::to_string).collect();
        let meta = HashMap::from([
            ("format".to_string(), STATE_FORMAT.to_string()),
            ("env".to_string(), self.env.clone()),
            ("config".to_string(), json(&self.config)),
            ("obs_dim".to_string(), self.obs_dim.to_string()),
            ("act_dim".to_string(), self.act_dim.to_string()),
            ("eval_every".to_string(), self.eval_every.to_string()),
            ("eval_episodes".to_string(), self.eval_episodes.to_string()),
            ("step".to_string(), self.step.to_string()),
            ("episodes".to_string(), self.episodes.to_string()),
            ("curve".to_string(), json(&self.curve)),
            ("stream_positions".to_string(), json(&positions)),
            ("updates".to_string(), self.parts.updates.to_string()),
            (
                "adam_steps".to_string(),
                json(&[
                    self.parts.actor_adam.steps(),
                    self.parts.critic_adam.steps(),
                ]),
            ),
            ("buffer_next".to_string(), next.to_string()),
        ]);
        write_file(path, meta, &tensors)
    }

    /// Reads a state file, checking its format and content hash.
    ///
    /// # Errors
    /// [`RlError::File`] for a missing, truncated, foreign or modified file.
    pub fn load(path: &Path) -> Result<Self, RlError> {
        let (meta, mut tensors) = read_file(path, STATE_FORMAT, REMAKE)?;
        let config: Td3Config = meta_json(path, &meta, "config")?;
        let obs_dim: usize = meta_json(path, &meta, "obs_dim")?;
        let act_dim: usize = meta_json(path, &meta, "act_dim")?;
        let probe = Td3::new(config.clone(), obs_dim, act_dim)
            .map_err(|e| fail(path, format!("recorded settings: {e}")))?;
        let (actor_names, critic_names) = (probe.actor().names(), probe.critic().names());
        let actor = flat(path, &mut tensors, STORES[0], actor_names)?;
        let critic = flat(path, &mut tensors, STORES[1], critic_names)?;
        let actor_target = flat(path, &mut tensors, STORES[2], actor_names)?;
        let critic_target = flat(path, &mut tensors, STORES[3], critic_names)?;
        let [actor_steps, critic_steps]: [u64; 2] = meta_json(path, &meta, "adam_steps")?;
        let actor_adam = adam_from(
            path,
            &mut tensors,
            "adam_actor/",
            config.actor_lr,
            actor_steps,
        )?;
        let critic_adam = adam_from(
            path,
            &mut tensors,
            "adam_critic/",
            config.critic_lr,
            critic_steps,
        )?;
        let mut buffer_arrays = Vec::new();
        for name in BUFFER {
            let mut t = take_prefixed(&mut tensors, &format!("buffer/{name}"));
            let (_, _, v) = t
                .pop()
                .ok_or_else(|| fail(path, format!("tensor buffer/{name} is missing")))?;
            buffer_arrays.push(v);
        }
        let buffer_arrays: [Vec<f32>; 5] = buffer_arrays.try_into().expect("five buffer arrays");
        let buffer = ReplayBuffer::from_parts(
            config.buffer_size,
            obs_dim,
            act_dim,
            meta_json(path, &meta, "buffer_next")?,
            buffer_arrays,
        )
        .map_err(|e| fail(path, e.to_string()))?;
        let positions: Vec<String> = meta_json(path, &meta, "stream_positions")?;
        let positions: Vec<u128> = positions
            .iter()
            .map(|p| {
                p.parse()
                    .map_err(|_| fail(path, format!("stream position {p:?} is not a number")))
            })
            .collect::<Result<_, _>>()?;
        let stream_positions: [u128; 4] = positions
            .try_into()
            .map_err(|_| fail(path, "metadata \"stream_positions\" needs four entries"))?;
        let state = Self {
            env: meta
                .get("env")
                .cloned()
                .ok_or_else(|| fail(path, "metadata \"env\" is missing"))?,
            config,
            obs_dim,
            act_dim,
            eval_every: meta_json(path, &meta, "eval_every")?,
            eval_episodes: meta_json(path, &meta, "eval_episodes")?,
            step: meta_json(path, &meta, "step")?,
            episodes: meta_json(path, &meta, "episodes")?,
            curve: meta_json(path, &meta, "curve")?,
            stream_positions,
            parts: Td3Parts {
                actor,
                critic,
                actor_target,
                critic_target,
                actor_adam,
                critic_adam,
                updates: meta_json(path, &meta, "updates")?,
            },
            buffer,
        };
        Ok(state)
    }
}

/// The files of a whole training run ([`run_to`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunFiles {
    /// The policy, rewritten with every state checkpoint and at the end.
    pub policy: std::path::PathBuf,
    /// The full training state for resuming.
    pub state: std::path::PathBuf,
    /// The evaluation log, one JSON object per line (appended).
    pub log: std::path::PathBuf,
    /// The snapshot taken the first time an evaluation reaches the medium score.
    pub medium: std::path::PathBuf,
}

/// When a run ([`run_to`]) writes what.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSchedule {
    /// Environment steps to reach.
    pub steps: usize,
    /// Steps at which a policy snapshot `<policy stem>.step-N.safetensors` is written.
    pub save_at: Vec<usize>,
    /// Least steps between two state checkpoints (taken at episode ends only, so that a resumed
    /// run continues bit for bit).
    pub state_every: usize,
    /// The normalised score at which the medium snapshot is taken (none: no snapshot).
    pub medium_score: Option<f64>,
    /// Whether the medium snapshot already exists from an earlier part of the run.
    pub medium_done: bool,
}

impl RunSchedule {
    /// Checks the schedule.
    ///
    /// # Errors
    /// [`RlError::Config`] for zero steps, a snapshot step outside `1..=steps`, a zero state
    /// interval or a medium score that is not finite.
    pub fn validate(&self) -> Result<(), RlError> {
        let bad = |m: String| Err(RlError::Config(m));
        if self.steps == 0 {
            return bad("--steps must be at least 1".into());
        }
        if let Some(&s) = self.save_at.iter().find(|&&s| s == 0 || s > self.steps) {
            return bad(format!("--save-at {s} is outside 1..={}", self.steps));
        }
        if self.state_every == 0 {
            return bad("--state-every must be at least 1".into());
        }
        if let Some(m) = self.medium_score.filter(|m| !m.is_finite()) {
            return bad(format!("--medium-score {m} is not a finite number"));
        }
        Ok(())
    }
}

/// What a run reports as it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum RunEvent<'a> {
    /// A step was taken (the steps so far).
    Step(usize),
    /// A policy snapshot of `save_at` was written.
    Snapshot(&'a Path),
    /// An evaluation of the training curve.
    Evaluated(&'a CurvePoint),
    /// The medium snapshot was written: the evaluation's score reached the threshold.
    Medium {
        /// The snapshot.
        path: &'a Path,
        /// The evaluation's mean normalised score.
        score: f64,
        /// The medium score asked for.
        threshold: f64,
    },
}

/// `path` with its extension replaced by `suffix` (`a/b.safetensors` → `a/b.suffix`).
#[must_use]
pub fn beside(path: &Path, suffix: &str) -> std::path::PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    path.with_file_name(format!("{stem}.{suffix}"))
}

fn append_log(path: &Path, point: &CurvePoint, seconds: f64) -> Result<(), RlError> {
    use std::io::Write;
    let io = |e: std::io::Error| RlError::File {
        path: path.display().to_string(),
        message: format!("cannot append to the evaluation log: {e}"),
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io)?;
    let line = serde_json::json!({
        "step": point.step,
        "mean_return": point.mean_return,
        "mean_score": point.mean_score,
        "score_interval": point.score_interval,
        "mean_length": point.mean_length,
        "seconds": seconds,
    });
    writeln!(file, "{line}").map_err(io)
}

/// Trains to `schedule.steps`, writing the snapshots, the evaluation log, the medium snapshot
/// and the state checkpoints of `files` as `schedule` says, and the final policy; returns the
/// policy's content hash.
///
/// # Errors
/// An invalid schedule, training errors, or a file that cannot be written.
pub fn run_to<E: Environment>(
    trainer: &mut Trainer<E>,
    schedule: &RunSchedule,
    files: &RunFiles,
    mut event: impl FnMut(RunEvent<'_>),
) -> Result<String, RlError> {
    schedule.validate()?;
    let mut medium_done = schedule.medium_done;
    let start = std::time::Instant::now();
    let mut last_state = trainer.step();
    while trainer.step() < schedule.steps {
        let r = trainer.step_once()?;
        event(RunEvent::Step(r.step));
        if schedule.save_at.contains(&r.step) {
            let path = beside(&files.policy, &format!("step-{}.safetensors", r.step));
            trainer.policy()?.save(&path)?;
            event(RunEvent::Snapshot(&path));
        }
        if let Some(p) = r.evaluation {
            append_log(&files.log, &p, start.elapsed().as_secs_f64())?;
            event(RunEvent::Evaluated(&p));
            if let Some(m) = schedule
                .medium_score
                .filter(|&m| !medium_done && p.mean_score >= m)
            {
                trainer.policy()?.save(&files.medium)?;
                medium_done = true;
                event(RunEvent::Medium {
                    path: &files.medium,
                    score: p.mean_score,
                    threshold: m,
                });
            }
        }
        if r.episode_end.is_some() && r.step - last_state >= schedule.state_every {
            trainer.state()?.save(&files.state)?;
            trainer.policy()?.save(&files.policy)?;
            last_state = r.step;
        }
    }
    if trainer.at_episode_boundary() && trainer.step() > last_state {
        trainer.state()?.save(&files.state)?;
    }
    trainer.policy()?.save(&files.policy)
}
