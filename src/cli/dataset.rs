//! `g2sd dataset ...`
use std::process::ExitCode;

use clap::Subcommand;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum DatasetCmd {}

/// Runs a dataset command.
pub fn run(cmd: DatasetCmd) -> anyhow::Result<ExitCode> {
    match cmd {}
}
