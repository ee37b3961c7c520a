//! The trained actor as a file ([`POLICY_FORMAT`]): its weights under `actor.*` and metadata with
//! the environment, dimensions, TD3 settings, the environment step reached, the training curve,
//! a content hash and the code version. Written atomically.

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;

use super::file::{fail, meta_json, named, read_file, store_from, write_file};
use super::td3::{Td3, act_one};
use super::{CurvePoint, RlError, Td3Config};
use crate::nn::Mlp;
use crate::nn::ParamStore;

/// Value of the `format` metadata key of a policy file.
pub const POLICY_FORMAT: &str = "g2sd-rl-policy/1";

const REMAKE: &str = "train it again with `g2sd rl train`";

/// A deterministic policy `π(s) = tanh(actor(s))` with its provenance.
pub struct Policy {
    /// The environment it was trained on ([`super::Environment::name`]).
    pub env: String,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub act_dim: usize,
    /// The settings of the run that trained it.
    pub config: Td3Config,
    /// Environment steps of training behind the weights.
    pub step: usize,
    /// The training curve up to `step`.
    pub curve: Vec<CurvePoint>,
    /// The actor's weights.
    pub params: ParamStore,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("env", &self.env)
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("step", &self.step)
            .field("curve_points", &self.curve.len())
            .finish()
    }
}

impl Policy {
    /// A copy of an agent's current actor.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn of_agent(
        agent: &Td3,
        env: &str,
        step: usize,
        curve: &[CurvePoint],
    ) -> Result<Self, RlError> {
        let (obs_dim, act_dim) = agent.dims();
        let net = Td3::actor_mlp(&agent.config().hidden, obs_dim, act_dim);
        let params = ParamStore::from_map(&net.specs(), agent.actor().detached())?;
        Ok(Self {
            env: env.into(),
            obs_dim,
            act_dim,
            config: agent.config().clone(),
            step,
            curve: curve.to_vec(),
            params,
        })
    }

    fn net(&self) -> Mlp {
        Td3::actor_mlp(&self.config.hidden, self.obs_dim, self.act_dim)
    }

    /// The action of one observation.
    ///
    /// # Errors
    /// [`RlError::Shape`] for an observation of the wrong length.
    pub fn act(&self, obs: &[f64]) -> Result<Vec<f32>, RlError> {
        act_one(&self.net(), &self.params, obs)
    }

    /// The actions of a `(batch, obs_dim)` tensor of observations.
    ///
    /// # Errors
    /// Tensor errors for a wrong width.
    pub fn act_batch(&self, obs: &Tensor) -> Result<Tensor, RlError> {
        let layers = self.net().weights(&self.params, false)?;
        Ok(crate::nn::mlp::forward(obs, &layers)?.tanh()?)
    }

    fn meta(&self) -> HashMap<String, String> {
        HashMap::from([
            ("format".to_string(), POLICY_FORMAT.to_string()),
            ("env".to_string(), self.env.clone()),
            ("obs_dim".to_string(), self.obs_dim.to_string()),
            ("act_dim".to_string(), self.act_dim.to_string()),
            ("config".to_string(), json(&self.config)),
            ("step".to_string(), self.step.to_string()),
            ("curve".to_string(), json(&self.curve)),
            ("seed".to_string(), self.config.seed.to_string()),
        ])
    }

    /// Writes the policy atomically; returns its content hash.
    ///
    /// # Errors
    /// [`RlError::File`] if writing fails.
    pub fn save(&self, path: &Path) -> Result<String, RlError> {
        write_file(path, self.meta(), &named(&self.params, "")?)
    }

    /// Reads a policy file, checking its format, parameters and content hash; returns the policy
    /// and the hash.
    ///
    /// # Errors
    /// [`RlError::File`] for a missing, truncated, foreign or modified file.
    pub fn load(path: &Path) -> Result<(Self, String), RlError> {
        let (meta, tensors) = read_file(path, POLICY_FORMAT, REMAKE)?;
        let config: Td3Config = meta_json(path, &meta, "config")?;
        config
            .validate()
            .map_err(|e| fail(path, format!("recorded settings: {e}")))?;
        let obs_dim: usize = meta_json(path, &meta, "obs_dim")?;
        let act_dim: usize = meta_json(path, &meta, "act_dim")?;
        let net = Td3::actor_mlp(&config.hidden, obs_dim, act_dim);
        let params = store_from(path, &net.specs(), tensors)?;
        let policy = Self {
            env: meta
                .get("env")
                .cloned()
                .ok_or_else(|| fail(path, "metadata \"env\" is missing"))?,
            obs_dim,
            act_dim,
            config,
            step: meta_json(path, &meta, "step")?,
            curve: meta_json(path, &meta, "curve")?,
            params,
        };
        let hash = meta.get("content_hash").cloned().unwrap_or_default();
        Ok((policy, hash))
    }
}

/// A metadata value as JSON text.
pub(crate) fn json<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("metadata values serialise")
}
