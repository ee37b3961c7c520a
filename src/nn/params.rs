//! A named, ordered parameter store: candle [`Var`]s under PyTorch state-dict names, seeded
//! initialisation from the caller's RNG with PyTorch's default distributions, and safetensors
//! checkpoints with string metadata.
//!
//! PyTorch initialises a convolution or linear weight with `kaiming_uniform_(a = √5)`, which is
//! `U(−1/√fan_in, 1/√fan_in)`, and its bias with the same bound; `fan_in` is `in · k` for a
//! convolution and, a PyTorch quirk, `out · k` for a transposed convolution (the weight's dimension
//! 1). Normalisation scales start at 1 and shifts at 0. The draws here follow those distributions
//! but come from the caller's generator, parameter by parameter in declaration order, so the same
//! seed gives the same network on every machine.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;

use super::NnError;

/// How one parameter is initialised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ParamInit {
    /// Independent draws from `U(−bound, bound)`.
    Uniform {
        /// Half-width of the interval.
        bound: f64,
    },
    /// All ones (a normalisation scale).
    Ones,
    /// All zeros (a normalisation shift).
    Zeros,
}

/// Name, shape and initialisation of one parameter.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSpec {
    /// PyTorch state-dict name, e.g. `downs.0.0.blocks.0.block.0.weight`.
    pub name: String,
    /// Tensor shape in PyTorch's layout.
    pub shape: Vec<usize>,
    /// Initial distribution.
    pub init: ParamInit,
}

impl ParamSpec {
    /// Number of scalars in the parameter.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Trainable parameters in declaration order, addressable by name.
pub struct ParamStore {
    names: Vec<String>,
    vars: Vec<Var>,
    index: HashMap<String, usize>,
}

impl ParamStore {
    /// Draws every parameter of `specs` from `rng`, in order.
    ///
    /// # Errors
    /// [`NnError::Candle`] if a tensor cannot be allocated; [`NnError::Param`] for a duplicate name.
    pub fn init<R: Rng + ?Sized>(specs: &[ParamSpec], rng: &mut R) -> Result<Self, NnError> {
        let tensors = specs
            .iter()
            .map(|spec| {
                let data: Vec<f32> = match spec.init {
                    ParamInit::Uniform { bound } => {
                        let b = bound as f32;
                        (0..spec.numel()).map(|_| rng.random_range(-b..b)).collect()
                    }
                    ParamInit::Ones => vec![1.0; spec.numel()],
                    ParamInit::Zeros => vec![0.0; spec.numel()],
                };
                Ok((
                    spec.name.clone(),
                    Tensor::from_vec(data, spec.shape.as_slice(), &Device::Cpu)?,
                ))
            })
            .collect::<Result<Vec<_>, NnError>>()?;
        Self::from_named(tensors)
    }

    /// Builds a store from tensors keyed by name, checking that it holds exactly `specs`, with the
    /// declared shapes; the store follows the order of `specs`.
    ///
    /// # Errors
    /// [`NnError::Param`] naming the first missing, unexpected or misshapen parameter.
    pub fn from_map(
        specs: &[ParamSpec],
        mut tensors: HashMap<String, Tensor>,
    ) -> Result<Self, NnError> {
        let mut ordered = Vec::with_capacity(specs.len());
        for spec in specs {
            let t = tensors.remove(&spec.name).ok_or_else(|| NnError::Param {
                name: spec.name.clone(),
                problem: "missing".into(),
            })?;
            if t.dims() != spec.shape.as_slice() {
                return Err(NnError::Param {
                    name: spec.name.clone(),
                    problem: format!("shape {:?}, expected {:?}", t.dims(), spec.shape),
                });
            }
            ordered.push((spec.name.clone(), t.to_dtype(DType::F32)?));
        }
        if let Some(extra) = tensors.keys().min() {
            return Err(NnError::Param {
                name: extra.clone(),
                problem: "not a parameter of this network".into(),
            });
        }
        Self::from_named(ordered)
    }

    fn from_named(tensors: Vec<(String, Tensor)>) -> Result<Self, NnError> {
        let mut store = Self {
            names: Vec::with_capacity(tensors.len()),
            vars: Vec::with_capacity(tensors.len()),
            index: HashMap::with_capacity(tensors.len()),
        };
        for (name, t) in tensors {
            if store.index.insert(name.clone(), store.vars.len()).is_some() {
                return Err(NnError::Param {
                    name,
                    problem: "declared twice".into(),
                });
            }
            store.vars.push(Var::from_tensor(&t)?);
            store.names.push(name);
        }
        Ok(store)
    }

    /// Parameter names, in declaration order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The trainable variables, in declaration order.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// The variable called `name`.
    pub fn get(&self, name: &str) -> Option<&Var> {
        self.index.get(name).map(|&i| &self.vars[i])
    }

    /// Total number of scalars.
    pub fn num_params(&self) -> usize {
        self.vars.iter().map(|v| v.elem_count()).sum()
    }

    /// The variables as tensors that record gradients, keyed by name (for building a trainable
    /// network).
    pub fn tracked(&self) -> HashMap<String, Tensor> {
        self.named(|v| v.as_tensor().clone())
    }

    /// Detached copies sharing no autograd state (for building a frozen network: a forward pass
    /// through it records no graph).
    pub fn detached(&self) -> HashMap<String, Tensor> {
        self.named(|v| v.as_tensor().detach())
    }

    fn named(&self, f: impl Fn(&Var) -> Tensor) -> HashMap<String, Tensor> {
        self.names
            .iter()
            .cloned()
            .zip(self.vars.iter().map(f))
            .collect()
    }

    /// Writes the parameters to a safetensors file under their names, with `metadata` in the header,
    /// atomically (a temporary file renamed into place).
    ///
    /// # Errors
    /// [`NnError::Io`] if the file cannot be written.
    pub fn save(&self, path: &Path, metadata: HashMap<String, String>) -> Result<(), NnError> {
        let tensors: Vec<(String, Tensor)> = self
            .names
            .iter()
            .cloned()
            .zip(self.vars.iter().map(|v| v.as_tensor().detach()))
            .collect();
        let io = |message: String| NnError::Io {
            path: path.display().to_string(),
            message,
        };
        let bytes =
            safetensors::serialize(tensors, Some(metadata)).map_err(|e| io(e.to_string()))?;
        crate::io::write_atomic(path, &bytes).map_err(|e| io(e.to_string()))
    }

    /// Reads a checkpoint written by [`ParamStore::save`] (or a PyTorch state dict exported to
    /// safetensors with the same names), checking it against `specs`; returns the store and the
    /// header metadata.
    ///
    /// # Errors
    /// [`NnError::Io`] for an unreadable or malformed file, [`NnError::Param`] for a missing, extra
    /// or misshapen parameter.
    pub fn load(
        path: &Path,
        specs: &[ParamSpec],
    ) -> Result<(Self, HashMap<String, String>), NnError> {
        let io = |message: String| NnError::Io {
            path: path.display().to_string(),
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| io(e.to_string()))?;
        let (_, header) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| io(e.to_string()))?;
        let metadata = header.metadata().clone().unwrap_or_default();
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .map_err(|e| io(e.to_string()))?;
        Ok((Self::from_map(specs, tensors)?, metadata))
    }
}
