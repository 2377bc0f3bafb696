//! `observer`: the disturbance observer on the bus. Thin: parse flags, load the
//! configuration, open the session, run the node until SIGINT/SIGTERM.

fn main() -> std::process::ExitCode {
    panto_runtime::logging::init_tracing();
    panto_observer::cli::main(clap::Parser::parse())
}
