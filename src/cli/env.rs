//! `g2sd env ...`
use std::process::ExitCode;

use clap::Subcommand;

/// Environment commands.
#[derive(Debug, Subcommand)]
pub enum EnvCmd {}

/// Runs an environment command.
pub fn run(cmd: EnvCmd) -> anyhow::Result<ExitCode> {
    match cmd {}
}
