//! The `observer` program: its flags and what it does with them, shared by the `observer` binary
//! and `pantograph node observer` (how `pantograph up` and `demo` start the node from one
//! executable).

use std::process::ExitCode;

use clap::Parser;
use panto_model::Config;
use panto_runtime::args::NodeArgs;

/// Joint-space and task-space disturbance observer of one pantograph.
#[derive(Debug, Clone, Parser)]
#[command(name = "observer", version, about)]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
}

/// Runs the node with `args` until SIGINT/SIGTERM; an error is one line on stderr.
pub fn main(args: Args) -> ExitCode {
    let load = || {
        let config = Config::load_or_default(args.node.config.as_deref())?;
        // Before the session opens, on the loop's thread: zenoh's threads inherit them.
        crate::node::apply_realtime(&config);
        Ok::<_, anyhow::Error>(config)
    };
    panto_bus::node::run_program("observer", &args.node, load, |bus, config, shutdown| {
        crate::node::run(bus, &config, &args.node.robot, args.node.stepping, shutdown)
            .map_err(anyhow::Error::from)
    })
}
