//! `g2sd-monte-carlo`: the theory toolkit of the G2SD planner. No ML dependencies.
//!
//! # The problem, as mathematics
//!
//! The G2SD paper makes three claims that this crate turns into computable objects.
//!
//! 1. **Lemma (Kolmogorov tail).** For a Brownian bridge `B` on `[0, Δt]` with diffusion
//!    coefficient `σ²` (so `Var B_t = σ² t (Δt − t)/Δt`),
//!    `P(sup_t |B_t| > β) = Q(β / (σ√Δt)) ≤ min(1, 2 e^{−2β²/(σ²Δt)})`, where
//!    `Q(b) = P(K > b)` is the Kolmogorov survival function. See [`kolmogorov`], [`bridge`] and
//!    [`bounds::lemma_bound`].
//! 2. **Theorem 2 (segment bound).** A horizon `H` split into `M` independent bridges of length
//!    `H/M` exceeds a margin `δ` in some segment with probability
//!    `P_ex(M) = 1 − (1 − Q(a√M))^M ≤ min(1, M Q(a√M)) ≤ min(1, 2M e^{−cM})`,
//!    `a = δ/(σ√H)`, `c = 2a²`. The right-hand side is not monotone in `M`; see [`bounds`].
//! 3. **Theorem 1 (manifold rupture).** For `τ' = τ + η g + √η z`, `z ~ N(0, I)`, and
//!    `r = d_M²/2`, `E[r(τ')] = r(τ) + η [d nᵀg + ½ Tr ∇²r(τ)] + o(η)`. [`manifold`] computes
//!    both sides exactly for flat subspaces, spheres and a circle in `R³`, and evaluates the
//!    theorem's hypotheses and conclusion at a point.
//!
//! Monte-Carlo checks are *identity* tests: an estimate with an exact confidence interval
//! ([`stats`]) against an exact value, with fixed seeds and block-wise random streams that make
//! every result bit-identical for any number of threads ([`parallel`]). Model-adequacy
//! diagnostics for the Brownian-bridge assumption live in [`diagnostics`] and [`gp_bridge`].
//!
//! # Conventions
//!
//! `σ²` is always the diffusion coefficient (variance per unit time), never the bridge's
//! mid-point variance `σ²Δt/4`. Probabilities are `f64`; logarithms are natural.
//!
//! # Determinism
//!
//! Every stochastic function takes a seed or a `ChaCha8Rng`; nothing reads a global generator.

#![warn(missing_docs)]

pub mod bounds;
pub mod bridge;
pub mod diagnostics;
pub mod error;
pub mod experiments;
pub mod gp_bridge;
pub mod kolmogorov;
pub mod lambert_w;
pub mod manifold;
pub mod parallel;
pub mod sampler;
pub mod segments;
pub mod shards;
pub mod special;
pub mod stats;

pub use error::{Result, TheoryError};
