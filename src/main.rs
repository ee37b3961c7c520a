//! The `g2sd` command-line tool: `g2sd <noun> <verb>`.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    cli::run()
}
