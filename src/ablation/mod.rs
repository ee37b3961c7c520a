//! Ablations that retrain a model per setting and run the episode benchmark on each: the VQ-VAE
//! usage weight `α_usage` of the paper's Table 3 ([`usage`]).
//!
//! An ablation sits above [`crate::eval`] (it plans and tracks episodes) and below
//! [`crate::report`] (which renders its table and judges the paper's claims about it).

pub mod usage;

pub use usage::{
    PAPER_TABLE3, PaperUsageRow, USAGE_FORMAT, UsageAblation, UsageAblationConfig, UsageError,
    UsageProgress, UsageRow, UsageRun, UsageSettings, run_usage_ablation, usage_markdown,
    usage_table,
};
