//! One module per subcommand of `pantograph`, each an `Args` struct with its own `run`; here
//! what several share: how a client reaches the nodes, how the nodes are started, the common
//! options of the in-process runs, and the value parsers.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use panto_bus::BusOptions;
use panto_controller::Case;
use panto_model::units::parse_frequency_hz;
use panto_model::Config;
use panto_protocol::{Node, Stepping};
use panto_runtime::process::LocalTransport;
use panto_sim::experiment::CircleSpec;
use panto_supervisor::client::Client;
use panto_supervisor::launcher::{LaunchOptions, NodeSet, Programs};
use panto_supervisor::manifest::Loaded;

pub mod acl;
pub mod agent;
pub mod bench;
pub mod certs;
pub mod circle;
pub mod conformance;
pub mod demo;
pub mod dob;
pub mod estimate;
pub mod experiment;
pub mod feed;
pub mod hold;
pub mod launch;
pub mod logs;
pub mod mode;
pub mod motion;
pub mod node;
pub mod path;
pub mod plot;
pub mod record;
pub mod replay;
pub mod schema;
pub mod status;
pub mod stop;
pub mod tolerance;
pub mod tune;
pub mod up;
pub mod view;

/// deploy/zenoh/loopback-lowlatency.json5, the transport `demo` and `bench` use by default.
pub const LOOPBACK_LOWLATENCY: &str =
    include_str!("../../../deploy/zenoh/loopback-lowlatency.json5");

pub fn load_config_file(path: Option<&Path>) -> Result<Config> {
    Ok(Config::load_or_default(path)?)
}

/// The effective configuration as the nodes read it.
pub fn toml_of(config: &Config) -> Result<String> {
    toml::to_string(config).context("writing the effective configuration")
}

/// The identities of a secured deployment, read from its manifests (`certs`, `acl`): who
/// runs where, whatever files the manifests name (those commands write some of them).
pub fn identities(manifests: &[PathBuf]) -> Result<panto_supervisor::identities::Identities> {
    let loaded = manifests
        .iter()
        .map(|m| Loaded::read(m).map_err(|e| anyhow!(e)))
        .collect::<Result<Vec<_>>>()?;
    panto_supervisor::identities::Identities::of(&loaded).map_err(|e| anyhow!(e))
}

/// How a client reaches the bus.
#[derive(Debug, Clone, clap::Args)]
pub struct SessionArgs {
    /// Endpoint of a running `pantograph up` (or any node, or the router), e.g.
    /// tcp/127.0.0.1:7447.
    #[arg(long, env = "PANTOGRAPH_CONNECT", value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Zenoh configuration (JSON5) instead of/in addition to --connect.
    #[arg(long, value_name = "FILE")]
    zenoh: Option<PathBuf>,
    /// Mutual TLS with the certificates of this folder (this host's, as `pantograph certs`
    /// writes them): ca.pem and the identity's .pem and .key.
    #[arg(long, value_name = "DIR")]
    tls: Option<PathBuf>,
    /// The identity of --tls to present (default: supervisor; an agent's: agent-<host>).
    #[arg(long, value_name = "NAME", requires = "tls")]
    identity: Option<String>,
}

impl SessionArgs {
    /// The session's options: client mode unless a configuration file says otherwise,
    /// presenting the supervisor's identity with --tls.
    pub fn options(&self) -> Result<BusOptions> {
        self.options_as("supervisor")
    }

    /// [`SessionArgs::options`] with `identity` presented when --identity is not given.
    pub fn options_as(&self, identity: &str) -> Result<BusOptions> {
        if self.connect.is_empty() && self.zenoh.is_none() {
            bail!("--connect: give the endpoint that `pantograph up` printed (or set PANTOGRAPH_CONNECT)");
        }
        // Client mode: everything is routed by the `up` router it connects to.
        let mode = if self.zenoh.is_none() {
            Some("client".to_string())
        } else {
            None
        };
        Ok(BusOptions {
            config_file: self.zenoh.clone(),
            mode,
            connect: self.connect.clone(),
            tls: self.tls.as_ref().map(|dir| panto_bus::TlsIdentity {
                dir: dir.clone(),
                name: self
                    .identity
                    .clone()
                    .unwrap_or_else(|| identity.to_string()),
            }),
            ..Default::default()
        })
    }

    /// The certificates folder given with --tls.
    pub fn tls_dir(&self) -> Option<&Path> {
        self.tls.as_deref()
    }

    /// A client of `robot` on this session.
    pub fn client(&self, robot: &str) -> Result<Client> {
        panto_protocol::keys::validate_robot_id(robot)?;
        Ok(Client::connect(&self.options()?, robot)?)
    }
}

/// How a client subcommand reaches the nodes.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    #[command(flatten)]
    session: SessionArgs,
    /// Robot id.
    #[arg(long, default_value = "r0")]
    robot: String,
}

impl BusArgs {
    pub fn robot(&self) -> &str {
        &self.robot
    }

    pub fn client(&self) -> Result<Client> {
        self.session.client(&self.robot)
    }
}

/// How `up` and `demo` start the nodes on this machine.
#[derive(Debug, Clone, clap::Args)]
pub struct LaunchArgs {
    /// Robot and control configuration (TOML) for every node.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Robot id.
    #[arg(long, default_value = "r0")]
    pub robot: String,
    /// Run the standalone node binaries in this folder (default: this executable runs them,
    /// as `pantograph node ...`; PANTOGRAPH_BIN_DIR sets a folder too).
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,
    /// Zenoh configuration (JSON5) for the supervisor and every node; endpoints are chosen here.
    #[arg(long, value_name = "FILE")]
    pub zenoh: Option<PathBuf>,
    /// How the nodes reach each other on this host: tcp (loopback) or unix (Unix domain
    /// sockets); clients still connect over TCP at the listening endpoint.
    #[arg(long, default_value = "tcp", value_name = "TRANSPORT")]
    pub transport: LocalTransport,
}

/// Starts the three nodes wired to a hub that the supervisor's own session (a router) listens
/// on, and waits until each is ready ([`Client::wait_ready`]): a client that connects to the
/// hub once this returns is answered at its first request.
pub fn start_local_nodes(
    args: &LaunchArgs,
    hub: &str,
    stepping: Stepping,
    plant_args: Vec<String>,
    controller_args: Vec<String>,
) -> Result<(Client, NodeSet)> {
    let external = External::default();
    start_nodes(args, hub, stepping, plant_args, controller_args, &external)
}

/// The roles someone else runs (`up --external`) and how long to wait for them to be ready.
#[derive(Debug, Clone)]
pub struct External {
    pub nodes: Vec<Node>,
    pub wait: Duration,
}

impl Default for External {
    fn default() -> External {
        External {
            nodes: vec![],
            wait: Duration::from_secs(20),
        }
    }
}

/// [`start_local_nodes`] without the roles in `external`: those are waited for, under the same
/// readiness contract, for `external.wait`.
pub fn start_nodes(
    args: &LaunchArgs,
    hub: &str,
    stepping: Stepping,
    plant_args: Vec<String>,
    controller_args: Vec<String>,
    external: &External,
) -> Result<(Client, NodeSet)> {
    panto_protocol::keys::validate_robot_id(&args.robot)?;
    // A router, so that clients connecting here reach every node through it.
    let options = BusOptions {
        config_file: args.zenoh.clone(),
        mode: Some("router".into()),
        listen: vec![hub.to_string()],
        ..Default::default()
    };
    let client =
        Client::connect(&options, &args.robot).with_context(|| format!("listening on {hub}"))?;
    let nodes = NodeSet::launch(&LaunchOptions {
        programs: Programs::resolve(args.bin_dir.clone()).map_err(|e| anyhow!(e))?,
        robot: args.robot.clone(),
        stepping,
        config: args.config.clone(),
        zenoh: args.zenoh.clone(),
        hub: hub.to_string(),
        transport: args.transport,
        plant_args,
        controller_args,
        observer_args: vec![],
        external: external.nodes.clone(),
    })
    .map_err(|e| anyhow!(e))?;
    if !external.nodes.is_empty() {
        let names: Vec<&str> = external.nodes.iter().map(|n| n.name()).collect();
        println!(
            "pantograph up: waiting up to {:.0} s for the external {} of robot {} ({stepping}): start it with --connect {hub}",
            external.wait.as_secs_f64(),
            names.join(" and "),
            args.robot
        );
        let _ = std::io::stdout().flush();
    }
    client.wait_ready(&Node::ALL, external.wait)?;
    Ok((client, nodes))
}

/// Options of the in-process runs (`experiment`, `tolerance`).
#[derive(clap::Args)]
pub struct Common {
    /// Robot and control configuration (TOML); default: the embedded deploy/robot.toml.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Control rate, e.g. 10kHz or 1000Hz (overrides control.rate_hz).
    #[arg(long, value_parser = parse_frequency_hz)]
    rate: Option<f64>,
    /// Seed of the sensor noise (and of the Monte Carlo draws).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

impl Common {
    /// The configuration file (or the embedded one) with `--rate` applied.
    pub fn config(&self) -> Result<Config> {
        let mut config = load_config_file(self.config.as_deref())?;
        if let Some(rate) = self.rate {
            config.control.rate_hz = rate;
            config.validate().context("--rate")?;
        }
        Ok(config)
    }
}

/// A case as a command-line value.
#[derive(Debug, Clone, Copy)]
pub struct CaseArg(pub Case);

impl std::fmt::Display for CaseArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0.name())
    }
}

pub fn parse_case(s: &str) -> Result<CaseArg, String> {
    Case::from_name(s).map(CaseArg).ok_or_else(|| {
        let names: Vec<_> = Case::ALL.iter().map(|c| c.name()).collect();
        format!("unknown case {s:?}; one of {}", names.join(", "))
    })
}

pub fn parse_circle(s: &str) -> Result<CircleSpec, String> {
    s.parse()
}

/// Reads a manifest and refuses it, one line per problem on stderr, unless it has none.
pub fn load_manifest(path: &Path) -> Result<Loaded> {
    let loaded = Loaded::read(path).map_err(|e| anyhow!(e))?;
    let problems = loaded.problems();
    if !problems.is_empty() {
        for p in &problems {
            eprintln!("{}: {p}", path.display());
        }
        bail!(
            "{}: {} problem(s); nothing started",
            path.display(),
            problems.len()
        );
    }
    Ok(loaded)
}

/// Every subcommand of `pantograph`, each an `Args` of its module with its `run`.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Start the nodes on loopback, run the paper's four cases across processes, print the
    /// table, shut down. Run this first.
    Demo(demo::Args),
    /// Start plant-sim, observer and controller locally and keep them running (or, with
    /// --manifest and --host, this host's nodes of a multi-machine deployment).
    Up(up::Args),
    /// The host agent: starts, restarts and stops this host's nodes for `pantograph launch`
    /// (one per host, a client of the router; deploy/systemd/panto-agent.service).
    Agent(agent::Args),
    /// Launch a whole manifest through the host agents and wait until the robot is ready (or,
    /// with --stop, stop it controller first; with --status, show what runs).
    Launch(launch::Args),
    /// A node's log, as its host agent kept it (--follow: and what comes after).
    Logs(logs::Args),
    /// Write the deployment's CA and one certificate per host agent, node, supervisor,
    /// viewer and router of the manifests, one folder per host.
    Certs(certs::Args),
    /// Print the router's access control (an allow-list) for the manifests' identities.
    Acl(acl::Args),
    /// Command a circle (refused with a reason if it leaves the workspace or nears a singularity).
    Circle(circle::Args),
    /// Hold the end effector at a point.
    Hold(hold::Args),
    /// A G-code program or a CSV of waypoints, timed within the limits from where the robot
    /// is and run (--wait: to its end, scored); with --check, validated and timed, its timing
    /// and peaks printed (no stack needed; nothing moves).
    Path(path::Args),
    /// A point-to-point move from where the robot is (rest to rest, straight, jerk-limited).
    Move(motion::MoveArgs),
    /// A straight feed move from where the robot is, timed along its length.
    Line(motion::LineArgs),
    /// Pause the moving path: it decelerates along itself to rest, within the limits.
    Pause(BusArgs),
    /// Resume a paused path.
    Resume(BusArgs),
    /// Run the moving path at a share of its timed feed, e.g. `override 50%`.
    Override(feed::OverrideArgs),
    /// Stop: zero current (in lockstep the plant coasts to rest, then the simulation pauses).
    Stop(BusArgs),
    /// Measurement mode: joint (encoders) or task (PSD).
    Mode(mode::Args),
    /// Disturbance observer compensation on or off.
    Dob(dob::Args),
    /// Which nodes are alive, their step rate, latency, overruns and decode errors.
    Status(status::Args),
    /// The observer's live disturbance estimate.
    Estimate(estimate::Args),
    /// Record every stream of a robot into an MCAP file (Foxglove, the mcap tools), until
    /// --duration or Ctrl-C.
    Record(record::Args),
    /// Feed a recording's Sensors and Estimates to a controller in-process and check that it
    /// gives the recorded Commands bit for bit.
    Replay(replay::Args),
    /// Serve a running robot live to Foxglove or Lichtblick (Foxglove WebSocket protocol):
    /// its streams, the error against the reference, the linkage; gains, mode and DOB as
    /// parameters, circle, hold and stop as services.
    View(view::Args),
    /// Draw a recording's last circle or path: reference vs actual path (a circle in µm
    /// around its centre, a path in mm), error, torques and disturbance estimate.
    Plot(plot::Args),
    /// Measure the loop against Zenoh's own round trip, in one run: the floor (ping-pong),
    /// lockstep across processes, realtime rates, the in-process loop, 1-8 robots.
    Bench(bench::Args),
    /// One end of the bench's ping-pong (started by `bench`).
    #[command(hide = true)]
    BenchPeer(bench::PeerArgs),
    /// Run the paper's four cases in-process on its circles and print the error table.
    Experiment(experiment::Args),
    /// Monte Carlo over random link-length errors: joint vs task measurement.
    Tolerance(tolerance::Args),
    /// Drive one running node (plant, observer or controller) through every obligation of
    /// the protocol, playing the other roles; pass or fail per obligation.
    Conformance(conformance::Args),
    /// The JSON Schema of every message and request of the protocol (docs/protocol.md), or
    /// of one by name.
    Schema(schema::Args),
    /// Search the control gains for the configured robot (or, with --delays, what each
    /// estimate delay costs).
    Tune(tune::Args),
    /// One node from this executable, with that program's flags (how `up`, `demo` and
    /// `bench` start the nodes unless --bin-dir names the standalone binaries).
    #[command(subcommand, hide = true)]
    Node(node::Program),
}

impl Command {
    /// Runs the subcommand: every error is one line on stderr and a non-zero exit code.
    pub fn run(self) -> std::process::ExitCode {
        let result = match self {
            Command::Node(program) => return node::run(program),
            Command::Demo(args) => demo::run(args),
            Command::Up(args) => up::run(args),
            Command::Agent(args) => agent::run(args),
            Command::Launch(args) => launch::run(args),
            Command::Logs(args) => logs::run(args),
            Command::Certs(args) => certs::run(args),
            Command::Acl(args) => acl::run(args),
            Command::Circle(args) => circle::run(args),
            Command::Hold(args) => hold::run(args),
            Command::Path(args) => path::run(args),
            Command::Move(args) => motion::run_move(args),
            Command::Line(args) => motion::run_line(args),
            Command::Pause(args) => feed::pause(args),
            Command::Resume(args) => feed::resume(args),
            Command::Override(args) => feed::run_override(args),
            Command::Stop(args) => stop::run(args),
            Command::Mode(args) => mode::run(args),
            Command::Dob(args) => dob::run(args),
            Command::Status(args) => status::run(args),
            Command::Estimate(args) => estimate::run(args),
            Command::Record(args) => record::run(args),
            Command::Replay(args) => replay::run(args),
            Command::Plot(args) => plot::run(args),
            Command::View(args) => view::run(args),
            Command::Bench(args) => bench::run(args),
            Command::BenchPeer(args) => bench::run_peer(args),
            Command::Experiment(args) => experiment::run(args),
            Command::Tolerance(args) => tolerance::run(args),
            Command::Schema(args) => schema::run(args),
            Command::Conformance(args) => conformance::run(args),
            Command::Tune(args) => tune::run(args),
        };
        match result {
            Ok(()) => std::process::ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                std::process::ExitCode::FAILURE
            }
        }
    }
}
