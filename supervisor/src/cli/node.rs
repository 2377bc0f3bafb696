//! `pantograph node <program>`: plant-sim, observer or controller run from this executable,
//! with exactly that program's flags. `up`, `demo` and `bench` start the nodes this way unless
//! `--bin-dir` (or PANTOGRAPH_BIN_DIR) names the standalone binaries, so the nodes are always
//! the build the user ran.

use std::process::ExitCode;

#[derive(clap::Subcommand)]
pub enum Program {
    PlantSim(panto_plant_sim::cli::Args),
    Observer(panto_observer::cli::Args),
    Controller(panto_controller::cli::Args),
}

pub fn run(program: Program) -> ExitCode {
    match program {
        Program::PlantSim(args) => panto_plant_sim::cli::main(args),
        Program::Observer(args) => panto_observer::cli::main(args),
        Program::Controller(args) => panto_controller::cli::main(args),
    }
}
