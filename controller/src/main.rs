//! `controller`: the pantograph controller on the bus. Thin: parse flags, load the
//! configuration, open the session, run the node until SIGINT/SIGTERM.

fn main() -> std::process::ExitCode {
    panto_runtime::logging::init_tracing();
    panto_controller::cli::main(clap::Parser::parse())
}
