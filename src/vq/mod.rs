//! The VQ-VAE that discretises states into graph nodes (paper §4.1, appendix D).
//!
//! States `(x, y, vx, vy)` are normalised per dimension to `[−1, 1]` by limits fitted on the dataset
//! (Diffuser's `LimitsNormalizer`). The encoder is an MLP `4 → 128 → 128 → 16` (ReLU), the codebook
//! `Z = 256` entries of dimension 16, the decoder `16 → 128 → 128 → 4`. The loss is
//! `L = L_recon + L_codebook + α_commit·L_commit + α_usage·L_usage` with
//! - `L_recon = mean ‖s − D(z_q)‖²` (mean over batch and dimensions, in normalised units),
//! - `L_codebook = mean ‖z_q − sg[z_e]‖²`, `L_commit = mean ‖z_e − sg[z_q]‖²`, `α_commit = 0.25`,
//! - `L_usage = KL(q̄ ‖ U) = Σ_z q̄_z ln(Z·q̄_z)`, `q̄` the batch mean of the soft assignment
//!   `softmax(−‖z_e − e_z‖²/τ)`, `α_usage = 0.4`.
//!
//! The paper does not give the temperature τ; this project uses **τ = 0.2** (a choice, recorded in
//! every checkpoint), picked by a measured comparison on the 4M-row dataset (4 epochs of 1M states,
//! seed 0): τ = 1 leaves the soft assignment nearly uniform, so the usage loss barely acts (18 codes
//! in use after one 200k-state epoch); τ = 0.05 makes its gradient, which grows with the distance
//! between encoder outputs and codes, overpower the commitment term (codebook loss 82 → 19, the
//! encoder outputs drifting away from every code); τ = 0.2 trains stably (codebook loss 6.5 →
//! 0.21, reconstruction 0.081 → 0.019, 217 codes in use). The decoder is fed the straight-through
//! estimate `z_e + sg[z_q − z_e]`. Adam (lr 1e-4), batch 256.
//!
//! **Velocity scale** (a choice; the paper does not say how states are normalised). The encoder
//! sees the normalised state with both velocity coordinates multiplied by `velocity_scale`; the
//! shipped model uses **0.5**. With the plain normaliser (scale 1) the codes split the dataset's
//! wide spread of velocities (|v| up to 5.2, mean speed 3.45) as finely as its positions, so one
//! code's members can span most of the maze: consecutive route nodes then lie farther apart than a
//! 32-step segment can travel (at most about 1.67), and training is unstable (codebook loss falls
//! until epoch 5 and then rises again). Measured with the same denoiser, 10 epochs per VQ-VAE,
//! G2SD on 30 episodes of `paper` (seed 0; success, mean fraction of plan waypoints overlapping a
//! wall, median largest anchor gap in world units, codes in use):
//!
//! | scale | success | waypoints in walls | anchor gap | codes |
//! |---|---|---|---|---|
//! | 1 | 0.10 | 0.343 | 2.80 | 246 |
//! | 0.5 | 0.47 | 0.046 | 1.85 | 145 |
//! | 0.25 | 0.40 | 0.032 | 1.74 | 83 |
//! | 0.1 | 0.27 | 0.040 | 1.82 | 45 |
//!
//! 0.5 was then chosen over 0.25 on a separate selection set (50 episodes, seed 1: success 0.44
//! against 0.38), so that the reported episodes (seed 0) play no part in the choice beyond this
//! exploration. Smaller scales train stably (total loss 0.028 at scale 0.5 after 10 epochs,
//! against 1.29 at scale 1).

mod model;
mod normalizer;
mod train;

pub use model::{ENCODE_CHUNK, VQ_FORMAT, VqNet, VqVae, VqVaeConfig};
pub use normalizer::LimitsNormalizer;
pub use train::{EpochLog, TrainReport, dataset_states, fit, train};

/// Errors of the VQ-VAE stage.
#[derive(Debug, thiserror::Error)]
pub enum VqError {
    /// A tensor operation failed.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// Parameter store or file errors from the network layer.
    #[error(transparent)]
    Nn(#[from] crate::nn::NnError),
    /// A file that is not a g2sd VQ-VAE checkpoint, or is damaged.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// An impossible setting.
    #[error("invalid VQ-VAE setting: {0}")]
    Config(String),
}
