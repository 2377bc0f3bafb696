//! `pantograph`: the supervisor command line. Parses arguments and runs the subcommand (one
//! module each under cli/); every error is one line on stderr and a non-zero exit code.

use std::process::ExitCode;

use clap::Parser;

mod cli;

/// Task-space motion control of a five-bar pantograph with kinematic and dynamic uncertainty.
#[derive(Parser)]
#[command(name = "pantograph", version, about)]
struct Cli {
    #[command(subcommand)]
    command: cli::Command,
}

fn main() -> ExitCode {
    panto_runtime::logging::init_tracing();
    Cli::parse().command.run()
}
