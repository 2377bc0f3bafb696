//! `pantograph`: the supervisor command line. Parses arguments and runs the subcommand (one
//! module each under cli/); every error is one line on stderr and a non-zero exit code.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

/// Task-space motion control of a five-bar pantograph with kinematic and dynamic uncertainty.
#[derive(Parser)]
#[command(name = "pantograph", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Start the nodes on loopback, run the paper's four cases across processes, print the
    /// table, shut down. Run this first.
    Demo(cli::demo::Args),
    /// Start plant-sim, observer and controller locally and keep them running (or, with
    /// --manifest and --host, this host's nodes of a multi-machine deployment).
    Up(cli::up::Args),
    /// The host agent: starts, restarts and stops this host's nodes for `pantograph launch`
    /// (one per host, a client of the router; deploy/systemd/panto-agent.service).
    Agent(cli::agent::Args),
    /// Launch a whole manifest through the host agents and wait until the robot is ready (or,
    /// with --stop, stop it controller first; with --status, show what runs).
    Launch(cli::launch::Args),
    /// A node's log, as its host agent kept it (--follow: and what comes after).
    Logs(cli::logs::Args),
    /// Write the deployment's CA and one certificate per host agent, node, supervisor,
    /// viewer and router of the manifests, one folder per host.
    Certs(cli::certs::Args),
    /// Print the router's access control (an allow-list) for the manifests' identities.
    Acl(cli::acl::Args),
    /// Command a circle (refused with a reason if it leaves the workspace or nears a singularity).
    Circle(cli::circle::Args),
    /// Hold the end effector at a point.
    Hold(cli::hold::Args),
    /// Stop: zero current (in lockstep the plant coasts to rest, then the simulation pauses).
    Stop(cli::BusArgs),
    /// Measurement mode: joint (encoders) or task (PSD).
    Mode(cli::mode::Args),
    /// Disturbance observer compensation on or off.
    Dob(cli::dob::Args),
    /// Which nodes are alive, their step rate, latency, overruns and decode errors.
    Status(cli::status::Args),
    /// The observer's live disturbance estimate.
    Estimate(cli::estimate::Args),
    /// Record every stream of a robot into an MCAP file (Foxglove, the mcap tools), until
    /// --duration or Ctrl-C.
    Record(cli::record::Args),
    /// Feed a recording's Sensors and Estimates to a controller in-process and check that it
    /// gives the recorded Commands bit for bit.
    Replay(cli::replay::Args),
    /// Serve a running robot live to Foxglove or Lichtblick (Foxglove WebSocket protocol):
    /// its streams, the error against the reference, the linkage; gains, mode and DOB as
    /// parameters, circle, hold and stop as services.
    View(cli::view::Args),
    /// Draw a recording's last circle: reference vs actual path (µm around the centre), error,
    /// torques and disturbance estimate.
    Plot(cli::plot::Args),
    /// Measure the loop against Zenoh's own round trip, in one run: the floor (ping-pong),
    /// lockstep across processes, realtime rates, the in-process loop, 1-8 robots.
    Bench(cli::bench::Args),
    /// One end of the bench's ping-pong (started by `bench`).
    #[command(hide = true)]
    BenchPeer(cli::bench::PeerArgs),
    /// Run the paper's four cases in-process on its circles and print the error table.
    Experiment(cli::experiment::Args),
    /// Monte Carlo over random link-length errors: joint vs task measurement.
    Tolerance(cli::tolerance::Args),
    /// Search the control gains for the configured robot (or, with --delays, what each
    /// estimate delay costs).
    Tune(cli::tune::Args),
    /// One node from this executable, with that program's flags (how `up`, `demo` and
    /// `bench` start the nodes unless --bin-dir names the standalone binaries).
    #[command(subcommand, hide = true)]
    Node(cli::node::Program),
}

fn main() -> ExitCode {
    panto_runtime::logging::init_tracing();
    let result = match Cli::parse().command {
        Command::Node(program) => return cli::node::run(program),
        Command::Demo(args) => cli::demo::run(args),
        Command::Up(args) => cli::up::run(args),
        Command::Agent(args) => cli::agent::run(args),
        Command::Launch(args) => cli::launch::run(args),
        Command::Logs(args) => cli::logs::run(args),
        Command::Certs(args) => cli::certs::run(args),
        Command::Acl(args) => cli::acl::run(args),
        Command::Circle(args) => cli::circle::run(args),
        Command::Hold(args) => cli::hold::run(args),
        Command::Stop(args) => cli::stop::run(args),
        Command::Mode(args) => cli::mode::run(args),
        Command::Dob(args) => cli::dob::run(args),
        Command::Status(args) => cli::status::run(args),
        Command::Estimate(args) => cli::estimate::run(args),
        Command::Record(args) => cli::record::run(args),
        Command::Replay(args) => cli::replay::run(args),
        Command::Plot(args) => cli::plot::run(args),
        Command::View(args) => cli::view::run(args),
        Command::Bench(args) => cli::bench::run(args),
        Command::BenchPeer(args) => cli::bench::run_peer(args),
        Command::Experiment(args) => cli::experiment::run(args),
        Command::Tolerance(args) => cli::tolerance::run(args),
        Command::Tune(args) => cli::tune::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
