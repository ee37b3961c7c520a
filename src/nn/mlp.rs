//! Fully connected ReLU networks over a [`ParamStore`], with PyTorch's `nn.Linear` names and
//! initialisation: layer `k` of a network called `prefix` has parameters `prefix.{2k}.weight`
//! (`out × in`) and `prefix.{2k}.bias`, as in an `nn.Sequential` of linear layers and ReLUs, both
//! drawn from `U(−1/√in, 1/√in)`.

use candle_core::Tensor;

use super::{NnError, ParamInit, ParamSpec, ParamStore};

/// The shape of one network: input width, hidden widths, output width, and the parameter prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mlp {
    /// Parameter-name prefix (`actor`, `q1`, `q2`, `value`).
    pub prefix: String,
    /// Widths from input to output: `[in, h₁, …, out]`.
    pub widths: Vec<usize>,
}

impl Mlp {
    /// A network `input → hidden… → output` under `prefix`.
    pub fn new(prefix: &str, input: usize, hidden: &[usize], output: usize) -> Self {
        let mut widths = vec![input];
        widths.extend_from_slice(hidden);
        widths.push(output);
        Self {
            prefix: prefix.into(),
            widths,
        }
    }

    /// Number of linear layers.
    pub fn layers(&self) -> usize {
        self.widths.len() - 1
    }

    /// Input width.
    pub fn input(&self) -> usize {
        self.widths[0]
    }

    /// Names, shapes and initialisations of the parameters, weight then bias of each layer.
    pub fn specs(&self) -> Vec<ParamSpec> {
        self.widths
            .windows(2)
            .enumerate()
            .flat_map(|(k, w)| {
                let bound = 1.0 / (w[0] as f64).sqrt();
                let init = ParamInit::Uniform { bound };
                [
                    ParamSpec {
                        name: format!("{}.{}.weight", self.prefix, 2 * k),
                        shape: vec![w[1], w[0]],
                        init,
                    },
                    ParamSpec {
                        name: format!("{}.{}.bias", self.prefix, 2 * k),
                        shape: vec![w[1]],
                        init,
                    },
                ]
            })
            .collect()
    }

    /// The network's `(weight, bias)` pairs from `store`: tensors that record gradients when
    /// `tracked`, detached copies otherwise.
    ///
    /// # Errors
    /// [`NnError::Shape`] when the store lacks one of the parameters.
    pub fn weights(
        &self,
        store: &ParamStore,
        tracked: bool,
    ) -> Result<Vec<(Tensor, Tensor)>, NnError> {
        let get = |name: String| -> Result<Tensor, NnError> {
            let var = store.get(&name).ok_or_else(|| NnError::Shape {
                op: "MLP",
                problem: format!("the parameter store has no parameter {name:?}"),
            })?;
            Ok(if tracked {
                var.as_tensor().clone()
            } else {
                var.as_tensor().detach()
            })
        };
        (0..self.layers())
            .map(|k| {
                Ok((
                    get(format!("{}.{}.weight", self.prefix, 2 * k))?,
                    get(format!("{}.{}.bias", self.prefix, 2 * k))?,
                ))
            })
            .collect()
    }
}

/// `x ↦ W_L·relu(… relu(W₁x + b₁) …) + b_L` for a `(batch, in)` input.
///
/// # Errors
/// Tensor errors (mismatched widths).
pub fn forward(x: &Tensor, layers: &[(Tensor, Tensor)]) -> candle_core::Result<Tensor> {
    let mut h = x.clone();
    for (i, (w, b)) in layers.iter().enumerate() {
        h = h.matmul(&w.t()?)?.broadcast_add(b)?;
        if i + 1 < layers.len() {
            h = h.relu()?;
        }
    }
    Ok(h)
}
