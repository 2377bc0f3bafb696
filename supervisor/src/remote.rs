//! The subcommands that talk to running nodes over the bus, and `up`/`demo` that start them.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use panto_bus::node::{is_set, shutdown_flag};
use panto_bus::BusOptions;
use panto_controller::{Case, Circle, Mode};
use panto_model::units::{parse_length_m, parse_point_m, parse_time_s};
use panto_model::Config;
use panto_protocol::{
    keys, ConfigRequest, Estimate, Header, Measurement, TrajectoryCommand, Truth,
};
use panto_supervisor::client::Client;
use panto_supervisor::distributed::{collect, run_case};
use panto_supervisor::experiment::{CaseResult, CircleSpec, Scorer};
use panto_supervisor::launcher::{default_bin_dir, free_endpoint, LaunchOptions, NodeSet};
use panto_supervisor::manifest::Loaded;
use panto_supervisor::recorder::Recorder;
use panto_supervisor::{output, report};

use crate::{parse_case, parse_circle, CaseArg};

/// deploy/zenoh/loopback-lowlatency.json5, the transport `demo` uses by default.
const LOOPBACK_LOWLATENCY: &str = include_str!("../../deploy/zenoh/loopback-lowlatency.json5");

pub fn load_config_file(path: Option<&Path>) -> Result<Config> {
    Ok(Config::load_or_default(path)?)
}

/// How a client subcommand reaches the nodes.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// Endpoint of a running `pantograph up` (or any node), e.g. tcp/127.0.0.1:7447.
    #[arg(long, env = "PANTOGRAPH_CONNECT", value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Zenoh configuration (JSON5) instead of/in addition to --connect.
    #[arg(long, value_name = "FILE")]
    zenoh: Option<PathBuf>,
    /// Robot id.
    #[arg(long, default_value = "r0")]
    robot: String,
}

impl BusArgs {
    fn client(&self) -> Result<Client> {
        panto_protocol::keys::validate_robot_id(&self.robot)?;
        if self.connect.is_empty() && self.zenoh.is_none() {
            bail!("--connect: give the endpoint that `pantograph up` printed (or set PANTOGRAPH_CONNECT)");
        }
        // Client mode: everything is routed by the `up` router it connects to.
        let mode = if self.zenoh.is_none() {
            Some("client".to_string())
        } else {
            None
        };
        let options = BusOptions {
            config_file: self.zenoh.clone(),
            mode,
            connect: self.connect.clone(),
            ..Default::default()
        };
        Ok(Client::connect(&options, &self.robot)?)
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct LaunchArgs {
    /// Robot and control configuration (TOML) for every node.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Robot id.
    #[arg(long, default_value = "r0")]
    robot: String,
    /// Where the node binaries are (default: next to this executable).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Zenoh configuration (JSON5) for the supervisor and every node; endpoints are chosen here.
    #[arg(long, value_name = "FILE")]
    zenoh: Option<PathBuf>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct UpArgs {
    #[command(flatten)]
    launch: LaunchArgs,
    /// Endpoint where outside Zenoh clients (and the other subcommands) connect; default a
    /// free loopback port, printed at start.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Option<String>,
    /// lockstep (deterministic, simulated time) or realtime (wall-clock deadlines).
    #[arg(long, default_value = "lockstep", value_parser = ["lockstep", "realtime"])]
    stepping: String,
    /// Initial case of the controller.
    #[arg(long, default_value = "task-dob", value_parser = parse_case)]
    case: CaseArg,
    /// Seed of the plant's PSD noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Launch manifest (deploy/*.toml): start the nodes it assigns to --host instead.
    #[arg(long, value_name = "FILE")]
    manifest: Option<PathBuf>,
    /// Which host of the manifest this machine is.
    #[arg(long, requires = "manifest")]
    host: Option<String>,
    /// Validate the manifest (one line per problem) and start nothing.
    #[arg(long, requires = "manifest")]
    check: bool,
    /// The zenoh router's program, for manifests whose host runs zenohd.
    #[arg(long, value_name = "PROGRAM", default_value = "zenohd")]
    zenohd: PathBuf,
}

fn launch(
    args: &LaunchArgs,
    hub: &str,
    stepping: &str,
    plant_args: Vec<String>,
    controller_args: Vec<String>,
) -> Result<(Client, NodeSet)> {
    panto_protocol::keys::validate_robot_id(&args.robot)?;
    // The supervisor's own session listens on the hub endpoint; every node connects to it.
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
        bin_dir: args.bin_dir.clone().unwrap_or_else(default_bin_dir),
        robot: args.robot.clone(),
        stepping: stepping.to_string(),
        config: args.config.clone(),
        zenoh: args.zenoh.clone(),
        hub: hub.to_string(),
        plant_args,
        controller_args,
        observer_args: vec![],
    })
    .map_err(|e| anyhow!(e))?;
    client.wait_alive(
        &["plant", "observer", "controller"],
        Duration::from_secs(20),
    )?;
    Ok((client, nodes))
}

pub fn up(args: UpArgs) -> Result<()> {
    if let Some(path) = &args.manifest {
        return up_manifest(&args, path);
    }
    load_config_file(args.launch.config.as_deref())?;
    let hub = match args.listen {
        Some(ep) => ep,
        None => free_endpoint().context("--listen: no free loopback port")?,
    };
    let shutdown = shutdown_flag()?;
    let (client, mut nodes) = launch(
        &args.launch,
        &hub,
        &args.stepping,
        vec!["--seed".into(), args.seed.to_string()],
        vec!["--case".into(), args.case.0.name().into()],
    )?;
    println!(
        "pantograph up: robot {} ({}), listening on {hub}",
        client.robot, args.stepping
    );
    for (name, pid) in nodes.pids() {
        println!("  {name:<10} pid {pid}");
    }
    println!("connect with: pantograph status --connect {hub}   (Ctrl-C stops everything)");
    let _ = std::io::stdout().flush();
    while !is_set(&shutdown) {
        if let Some(exited) = nodes.exited() {
            nodes.shutdown(Duration::from_secs(3));
            bail!("{exited}; stopped the other nodes");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let killed = nodes.shutdown(Duration::from_secs(3));
    if !killed.is_empty() {
        eprintln!("pantograph up: had to kill {}", killed.join(", "));
    }
    Ok(())
}

/// `up --manifest`: checks the manifest, or starts the nodes it assigns to `--host` and keeps
/// them running until SIGINT/SIGTERM (or until one exits).
fn up_manifest(args: &UpArgs, path: &Path) -> Result<()> {
    let loaded = Loaded::read(path).map_err(|e| anyhow!(e))?;
    if args.check {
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
        println!("{}: ok", path.display());
        for (name, host) in &loaded.manifest.hosts {
            let nodes = if host.nodes.is_empty() {
                "no nodes (supervisor)".to_string()
            } else {
                host.nodes.join(", ")
            };
            println!("  {name:<12} {nodes}");
        }
        return Ok(());
    }
    let Some(host) = &args.host else {
        bail!("--host: which host of {} is this machine?", path.display());
    };
    let shutdown = shutdown_flag()?;
    let bin_dir = args.launch.bin_dir.clone().unwrap_or_else(default_bin_dir);
    let mut nodes =
        NodeSet::launch_manifest(&loaded, host, &bin_dir, &args.zenohd).map_err(|e| anyhow!(e))?;
    let m = &loaded.manifest;
    if nodes.pids().is_empty() {
        println!(
            "pantograph up: host {host} of {} runs no nodes",
            path.display()
        );
        return Ok(());
    }
    println!(
        "pantograph up: robot {} ({}), host {host} of {}",
        m.robot,
        m.stepping,
        path.display()
    );
    for (name, pid) in nodes.pids() {
        println!("  {name:<10} pid {pid}");
    }
    let _ = std::io::stdout().flush();
    while !is_set(&shutdown) {
        if let Some(exited) = nodes.exited() {
            nodes.shutdown(Duration::from_secs(3));
            bail!("{exited}; stopped the other nodes of host {host}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let killed = nodes.shutdown(Duration::from_secs(3));
    if !killed.is_empty() {
        eprintln!("pantograph up: had to kill {}", killed.join(", "));
    }
    Ok(())
}

#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    #[command(flatten)]
    launch: LaunchArgs,
    /// Cases, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_case, default_values_t = Case::ALL.map(CaseArg))]
    cases: Vec<CaseArg>,
    /// Circle.
    #[arg(long, default_value = "d100um", value_parser = parse_circle)]
    circle: CircleSpec,
    /// Turns per case (overrides trajectory.turns; scored after the first period).
    #[arg(long, default_value_t = 1.25)]
    turns: f64,
    /// Seed of the PSD noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print one JSON object, as `experiment --json`.
    #[arg(long)]
    json: bool,
    /// Folder for one recording and one figure per case, and the joint-vs-task figure.
    #[arg(long, default_value = "out", value_name = "DIR")]
    out: PathBuf,
    /// Only the table: no recordings or figures.
    #[arg(long)]
    no_out: bool,
}

pub fn demo(args: DemoArgs) -> Result<()> {
    let mut config = load_config_file(args.launch.config.as_deref())?;
    config.trajectory.turns = args.turns;
    config.validate().context("--turns")?;
    // The nodes read the configuration from a file: write the effective one.
    let dir = std::env::temp_dir().join(format!("pantograph-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let config_path = dir.join("robot.toml");
    std::fs::write(&config_path, toml_of(&config)?)?;
    let mut launch_args = args.launch.clone();
    launch_args.config = Some(config_path);
    // A closed set of processes: zenoh's low-latency transport unless told otherwise.
    if launch_args.zenoh.is_none() {
        let zenoh_path = dir.join("zenoh.json5");
        std::fs::write(&zenoh_path, LOOPBACK_LOWLATENCY)?;
        launch_args.zenoh = Some(zenoh_path);
    }
    let hub = free_endpoint()?;
    if !args.json {
        println!("pantograph demo: starting plant-sim, observer and controller on loopback ({hub}), lockstep");
    }
    if !args.no_out {
        output::create_dir(&args.out)?;
    }
    let (client, mut nodes) = launch(&launch_args, &hub, "lockstep", vec![], vec![])?;
    let mut results: Vec<CaseResult> = Vec::new();
    let mut traces = Vec::new();
    let mut written = Vec::new();
    let started = std::time::Instant::now();
    for CaseArg(case) in &args.cases {
        let bar = output::progress_bar(0, case.name());
        let mut progress = |done: u64, total: u64| {
            bar.set_length(total);
            bar.set_position(done);
        };
        let recording = args
            .out
            .join(format!("{}.mcap", output::stem(&args.circle, *case)));
        let recorder = match args.no_out {
            true => None,
            false => Some(Recorder::start(&client.bus, &client.robot, &recording)?),
        };
        let result = run_case(
            &client,
            &config,
            *case,
            &args.circle,
            args.seed,
            None,
            &mut progress,
        );
        bar.finish_and_clear();
        results.push(result.map_err(|e| anyhow!("{}: {e}", case.name()))?);
        if let Some(recorder) = recorder {
            let summary = recorder.stop()?;
            if summary.gaps() > 0 || summary.dropped > 0 {
                tracing::warn!(
                    gaps = summary.gaps(),
                    dropped = summary.dropped,
                    "{}: the recording missed samples",
                    recording.display()
                );
            }
            traces.push((*case, output::trace_of_recording(&recording, None)?));
            written.push(recording);
        }
    }
    if !args.no_out {
        written.extend(output::write_figures(
            &args.out,
            &args.circle.name,
            &traces,
        )?);
    }
    let elapsed = started.elapsed();
    let killed = nodes.shutdown(Duration::from_secs(3));
    let _ = std::fs::remove_dir_all(&dir);
    if args.json {
        println!("{}", serde_json::json!({ "cases": results }));
    } else {
        let steps: u64 = results.iter().map(|r| r.steps).sum();
        println!(
            "\nAcross processes: {}\n{} steps in {:.1} s ({:.0} lockstep steps/s over zenoh).\n",
            report::describe_conditions(&config, args.seed),
            steps,
            elapsed.as_secs_f64(),
            steps as f64 / elapsed.as_secs_f64()
        );
        print!("{}", report::experiment_table(&results));
        let cases: Vec<Case> = args.cases.iter().map(|c| c.0).collect();
        print!("\n{}", report::case_legend(&cases));
        println!(
            "\nThe same run in one process gives the same numbers: `pantograph experiment --circles {} --turns {} --seed {}`",
            args.circle.name, args.turns, args.seed
        );
        if !written.is_empty() {
            println!("\nWritten to {}:", args.out.display());
            for path in &written {
                println!("  {}", path.display());
            }
        }
    }
    if !killed.is_empty() {
        bail!("had to kill {} at shutdown", killed.join(", "));
    }
    Ok(())
}

#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The recording to write (.mcap).
    file: PathBuf,
    /// Stop after this long, e.g. 5s (default: at Ctrl-C).
    #[arg(long, value_parser = parse_time_s)]
    duration: Option<f64>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn record(args: RecordArgs) -> Result<()> {
    let client = args.bus.client()?;
    let shutdown = shutdown_flag()?;
    let recorder = Recorder::start(&client.bus, &client.robot, &args.file)?;
    // Ready, and saying so, only once the subscription is in place where the nodes publish:
    // a query to each alive node follows the declaration over the same links, so its reply
    // means that node routes its samples here. With a plant alive, also once its current
    // sample is in (it publishes every step, and a waiting lockstep plant republishes every
    // 200 ms): the sample the next step answers is then in the file. A script may start a
    // run right after the line.
    let alive = client.alive().unwrap_or_default();
    for node in &alive {
        let _ = client.stats(node);
    }
    if alive.iter().any(|n| n == "plant") {
        let deadline = std::time::Instant::now() + 5 * panto_plant_sim::node::REPUBLISH;
        while !recorder.has_sensors() && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    eprintln!(
        "recording {} into {}{}",
        keys::all(&client.robot),
        args.file.display(),
        match args.duration {
            Some(d) => format!(" for {d} s"),
            None => ", Ctrl-C to stop".into(),
        }
    );
    let started = std::time::Instant::now();
    while !is_set(&shutdown)
        && args
            .duration
            .is_none_or(|d| started.elapsed().as_secs_f64() < d)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    let summary = recorder.stop()?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
        return Ok(());
    }
    println!(
        "{:<36} {:>9} {:>6} {:>6} {:>8}",
        "key", "messages", "gaps", "late", "repeats"
    );
    for (key, c) in &summary.streams {
        println!(
            "{key:<36} {:>9} {:>6} {:>6} {:>8}",
            c.messages, c.gaps, c.late, c.repeats
        );
    }
    println!(
        "{}: {} messages, {} sequence gaps, {} dropped by the recorder, {} malformed",
        args.file.display(),
        summary.messages(),
        summary.gaps(),
        summary.dropped,
        summary.malformed
    );
    if summary.messages() == 0 {
        eprintln!(
            "warning: nothing was published on {} while recording",
            keys::all(&client.robot)
        );
    }
    Ok(())
}

fn toml_of(config: &Config) -> Result<String> {
    toml::to_string(config).context("writing the effective configuration")
}

#[derive(Debug, Clone, clap::Args)]
pub struct CircleArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// Diameter, e.g. 100um (or give --radius).
    #[arg(long, value_parser = parse_length_m, conflicts_with = "radius")]
    diameter: Option<f64>,
    /// Radius, e.g. 50um.
    #[arg(long, value_parser = parse_length_m)]
    radius: Option<f64>,
    /// Centre x,y, e.g. 15mm,65mm.
    #[arg(long, value_parser = parse_point_m, default_value = "15mm,65mm")]
    center: [f64; 2],
    /// Time of one turn.
    #[arg(long, value_parser = parse_time_s, default_value = "2s")]
    period: f64,
    #[arg(long, default_value_t = 3.0)]
    turns: f64,
    /// Smooth speed ramp at start and end.
    #[arg(long, value_parser = parse_time_s, default_value = "0.5s")]
    ramp: f64,
    /// Follow the circle to its end and print the error table.
    #[arg(long)]
    wait: bool,
    /// With --wait: print the result as JSON.
    #[arg(long)]
    json: bool,
}

pub fn circle(args: CircleArgs) -> Result<()> {
    let radius_m = match (args.diameter, args.radius) {
        (Some(d), None) => d / 2.0,
        (None, Some(r)) => r,
        _ => bail!("--diameter or --radius: give one"),
    };
    let circle = Circle {
        center_m: args.center,
        radius_m,
        period_s: args.period,
        turns: args.turns,
        ramp_s: args.ramp,
    };
    let client = args.bus.client()?;
    let mut truth = if args.wait {
        Some(
            client
                .bus
                .subscriber::<Truth>(&keys::truth(&client.robot), 1 << 16)?,
        )
    } else {
        None
    };
    let ack = client.trajectory(TrajectoryCommand::Circle(circle.into()))?;
    if !ack.accepted {
        bail!("circle refused: {}", ack.reason);
    }
    let Some(truth) = truth.as_mut() else {
        println!(
            "circle accepted: {:.1} µm radius, {} turns of {} s ({:.2} s)",
            radius_m * 1e6,
            args.turns,
            args.period,
            circle.duration_s()
        );
        return Ok(());
    };
    let config = client.config(ConfigRequest {
        header: Header::new(0, 0),
        measurement: None,
        dob: None,
        kp_per_s2: None,
        kv_per_s: None,
    })?;
    let case = case_of(Mode {
        measurement: config.measurement,
        dob: config.dob,
    });
    // The circle starts at the controller's next step: read it back.
    let start_seq = wait_start(&client)?;
    let mut scorer = Scorer::new(circle, 1.0 / config.rate_hz);
    let json = args.json;
    let mut progress = |done: u64, total: u64| {
        if !json {
            eprint!("\r  {:>3}%", 100 * done / total.max(1));
        }
    };
    let epoch = client.controller_status()?.header.epoch;
    let before = client.stats("controller")?;
    let missing = collect(truth, epoch, start_seq, &mut scorer, None, &mut progress)
        .map_err(|e| anyhow!(e))?;
    if missing > 0 {
        eprintln!(
            "warning: {missing} of {} truth samples were lost on the way here; scored the rest",
            scorer.steps
        );
    }
    if !json {
        eprintln!();
    }
    let after = client.stats("controller")?;
    let grew = |name: &str| {
        let count = |s: &panto_protocol::NodeStats| s.counter(name).unwrap_or(0);
        count(&after).saturating_sub(count(&before))
    };
    let result = CaseResult {
        case: case.name(),
        circle: format!("r{:.0}um", radius_m * 1e6),
        error: scorer.summary(),
        rate_hz: config.rate_hz,
        // The seed the running plant was started or last reset with is not reported; 0 = unknown.
        seed: 0,
        steps: scorer.steps,
        saturated_steps: grew("saturated"),
        faults: grew("faults"),
    };
    if json {
        println!("{}", serde_json::json!({ "cases": [result] }));
    } else {
        print!("{}", report::experiment_table(&[result]));
    }
    Ok(())
}

fn case_of(mode: Mode) -> Case {
    Case::ALL
        .into_iter()
        .find(|c| c.mode() == mode)
        .unwrap_or(Case::TaskDob)
}

fn wait_start(client: &Client) -> Result<u64> {
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(start) = client.controller_status()?.start_seq {
            return Ok(start);
        }
        if std::time::Instant::now() > deadline {
            bail!("the controller did not start the circle within 5 s (is the plant running?)");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct HoldArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// Point x,y, e.g. 15mm,65mm.
    #[arg(long, value_parser = parse_point_m, default_value = "15mm,65mm")]
    at: [f64; 2],
}

pub fn hold(args: HoldArgs) -> Result<()> {
    let ack = args.bus.client()?.trajectory(TrajectoryCommand::Hold {
        position_m: args.at,
    })?;
    if !ack.accepted {
        bail!("hold refused: {}", ack.reason);
    }
    println!(
        "holding at ({:.3}, {:.3}) mm",
        args.at[0] * 1e3,
        args.at[1] * 1e3
    );
    Ok(())
}

pub fn stop(args: BusArgs) -> Result<()> {
    let ack = args.client()?.trajectory(TrajectoryCommand::Stop)?;
    if !ack.accepted {
        bail!("stop refused: {}", ack.reason);
    }
    println!("stopped");
    Ok(())
}

#[derive(Debug, Clone, clap::Args)]
pub struct ModeArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// joint or task.
    #[arg(value_parser = ["joint", "task"])]
    measurement: String,
}

fn configure(client: &Client, request: ConfigRequest) -> Result<()> {
    let reply = client.config(request)?;
    if !reply.accepted {
        bail!("refused: {}", reply.reason);
    }
    let m = match reply.measurement {
        Measurement::Joint => "joint",
        Measurement::Task => "task",
    };
    println!(
        "measurement {m}, DOB {}, Kp {} 1/s², Kv {} 1/s",
        if reply.dob { "on" } else { "off" },
        reply.kp_per_s2,
        reply.kv_per_s
    );
    Ok(())
}

fn config_request() -> ConfigRequest {
    ConfigRequest {
        header: Header::new(0, 0),
        measurement: None,
        dob: None,
        kp_per_s2: None,
        kv_per_s: None,
    }
}

pub fn mode(args: ModeArgs) -> Result<()> {
    let measurement = if args.measurement == "joint" {
        Measurement::Joint
    } else {
        Measurement::Task
    };
    configure(
        &args.bus.client()?,
        ConfigRequest {
            measurement: Some(measurement),
            ..config_request()
        },
    )
}

#[derive(Debug, Clone, clap::Args)]
pub struct DobArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// on or off.
    #[arg(value_parser = ["on", "off"])]
    state: String,
}

pub fn dob(args: DobArgs) -> Result<()> {
    configure(
        &args.bus.client()?,
        ConfigRequest {
            dob: Some(args.state == "on"),
            ..config_request()
        },
    )
}

#[derive(Debug, Clone, clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[arg(long)]
    json: bool,
}

/// Why the loop runs below its designed performance (empty when it does not).
fn degraded_reasons(
    alive: &[String],
    stats: &[panto_protocol::NodeStats],
    controller: Option<&panto_protocol::ControllerStatus>,
) -> Vec<String> {
    let mut reasons: Vec<String> = keys::NODES
        .iter()
        .filter(|n| !alive.iter().any(|a| a == *n))
        .map(|n| format!("{n} not alive"))
        .collect();
    let running = |c: &&panto_protocol::ControllerStatus| {
        matches!(
            c.motion,
            panto_protocol::MotionState::Moving | panto_protocol::MotionState::Holding
        )
    };
    if let Some(c) = controller
        .filter(|c| c.dob && c.dob_weight < 0.999)
        .filter(running)
    {
        reasons.push(format!(
            "DOB compensation at weight {:.2}: estimates stale or missing, tracking at the non-DOB error",
            c.dob_weight
        ));
    }
    let counter = |s: &panto_protocol::NodeStats, name: &str| s.counter(name).unwrap_or(0);
    for s in stats {
        let trips = counter(s, "watchdog_trips");
        if trips > 0 {
            reasons.push(format!(
                "{}: watchdog tripped {trips} time(s) (zero torque)",
                s.node
            ));
        }
        let controllers = counter(s, "controllers_alive");
        if controllers > 1 {
            reasons.push(format!(
                "{}: {controllers} controllers alive for one plant: following neither, braked",
                s.node
            ));
        }
    }
    reasons
}

pub fn status(args: StatusArgs) -> Result<()> {
    let client = args.bus.client()?;
    let alive = client.alive()?;
    let mut stats = Vec::new();
    for node in keys::NODES {
        if alive.iter().any(|a| a == node) {
            stats.push(client.stats(node)?);
        }
    }
    let controller = if alive.iter().any(|a| a == "controller") {
        Some(client.controller_status()?)
    } else {
        None
    };
    let degraded = degraded_reasons(&alive, &stats, controller.as_ref());
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "robot": client.robot, "alive": alive, "stats": stats, "controller": controller, "degraded": degraded })
        );
        return Ok(());
    }
    println!(
        "robot {}: alive: {}",
        client.robot,
        if alive.is_empty() {
            "none".to_string()
        } else {
            alive.join(", ")
        }
    );
    println!(
        "{:<11} {:<9} {:>10} {:>11} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8}",
        "node",
        "stepping",
        "steps",
        "rate Hz",
        "p50 µs",
        "p99 µs",
        "max µs",
        "overrun",
        "decode",
        "stale"
    );
    for s in &stats {
        println!(
            "{:<11} {:<9} {:>10} {:>11.0} {:>9.1} {:>9.1} {:>9.1} {:>8} {:>8} {:>8}",
            s.node,
            s.stepping,
            s.steps,
            s.step_rate_hz,
            s.latency_p50_us,
            s.latency_p99_us,
            s.latency_max_us,
            s.overruns,
            s.decode_errors,
            s.stale_samples
        );
    }
    for node in keys::NODES {
        if !alive.iter().any(|a| a == node) {
            println!("{node:<11} NOT ALIVE");
        }
    }
    if let Some(s) = stats.iter().find(|s| s.node == "controller") {
        let counter = |name: &str| s.counter(name).unwrap_or(0);
        println!(
            "controller: estimate age p50 {} µs, p99 {} µs, max {} µs; estimates fresh {}, stale {}, missing {}",
            counter("estimate_age_p50_us"),
            counter("estimate_age_p99_us"),
            counter("estimate_age_max_us"),
            counter("estimates_fresh"),
            counter("estimates_stale"),
            counter("estimates_missing")
        );
    }
    for reason in &degraded {
        println!("DEGRADED: {reason}");
    }
    if let Some(c) = controller {
        println!(
            "controller: {:?} measurement, DOB {} (weight {:.2}), {:?}, t = {:.2} / {:.2} s",
            c.measurement,
            if c.dob { "on" } else { "off" },
            c.dob_weight,
            c.motion,
            c.trajectory_time_s,
            c.trajectory_duration_s
        );
    }
    Ok(())
}

#[derive(Debug, Clone, clap::Args)]
pub struct EstimateArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[arg(long)]
    json: bool,
    /// Keep printing (about 10 per second) until Ctrl-C.
    #[arg(long)]
    follow: bool,
}

fn print_estimate(e: &Estimate, json: bool) {
    if json {
        println!("{}", serde_json::to_string(e).unwrap_or_default());
    } else {
        println!(
            "k {:>9}  valid {:<5}  joint d̂ [{:+.3e}, {:+.3e}] N·m  task F̂ [{:+.3e}, {:+.3e}] N",
            e.header.seq,
            e.valid,
            e.joint_disturbance_nm[0],
            e.joint_disturbance_nm[1],
            e.task_disturbance_n[0],
            e.task_disturbance_n[1]
        );
    }
}

pub fn estimate(args: EstimateArgs) -> Result<()> {
    let client = args.bus.client()?;
    if !args.follow {
        print_estimate(&client.estimate()?, args.json);
        return Ok(());
    }
    let shutdown = shutdown_flag()?;
    let mut sub = client
        .bus
        .subscriber::<Estimate>(&keys::estimate(&client.robot), 1024)?;
    let mut last_print = std::time::Instant::now() - Duration::from_secs(1);
    while !is_set(&shutdown) {
        if let (Some(e), _) = sub.latest() {
            if last_print.elapsed() >= Duration::from_millis(100) {
                print_estimate(&e, args.json);
                last_print = std::time::Instant::now();
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// A few seconds per part (a smoke run; the README's figures are from a full run).
    #[arg(long)]
    quick: bool,
    /// Print one JSON object (for tracking over time).
    #[arg(long)]
    json: bool,
    /// Robot counts of the scale part, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 2, 4, 8])]
    scale: Vec<usize>,
    /// Where the node binaries are (default: next to this executable).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Zenoh configuration (JSON5) for every session instead of the low-latency loopback one.
    #[arg(long, value_name = "FILE")]
    zenoh: Option<PathBuf>,
}

pub fn bench(args: BenchArgs) -> Result<()> {
    use panto_supervisor::bench;
    let (zenoh, transport, written) = match &args.zenoh {
        Some(path) => {
            panto_bus::check_config_file(path)?;
            (
                path.clone(),
                format!("zenoh config {}", path.display()),
                false,
            )
        }
        None => (
            bench::write_zenoh_config(LOOPBACK_LOWLATENCY).map_err(|e| anyhow!(e))?,
            "loopback TCP, zenoh low-latency transport (deploy/zenoh/loopback-lowlatency.json5)"
                .to_string(),
            true,
        ),
    };
    let options = bench::BenchOptions {
        quick: args.quick,
        bin_dir: args.bin_dir.clone().unwrap_or_else(default_bin_dir),
        peer_program: std::env::current_exe().context("locating this program")?,
        zenoh: zenoh.clone(),
        transport,
        scale: args.scale.clone(),
    };
    bench::check(&options).map_err(|e| anyhow!(e))?;
    let result = bench::run(&options, &|part| eprintln!("bench: {part}"));
    if written {
        if let Some(dir) = zenoh.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
    let report = result.map_err(|e| anyhow!(e))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", bench::table(&report));
    }
    Ok(())
}

#[derive(Debug, Clone, clap::Args)]
pub struct BenchPeerArgs {
    /// ping or pong.
    #[arg(value_parser = ["ping", "pong"])]
    role: String,
    #[arg(long)]
    tag: String,
    #[arg(long, value_name = "FILE")]
    zenoh: Option<PathBuf>,
    #[arg(long)]
    listen: Vec<String>,
    #[arg(long)]
    connect: Vec<String>,
    #[arg(long, default_value_t = 64)]
    request_bytes: usize,
    #[arg(long, default_value_t = 64)]
    reply_bytes: usize,
    #[arg(long, default_value = "1s", value_parser = parse_time_s)]
    warmup: f64,
    #[arg(long, default_value = "10s", value_parser = parse_time_s)]
    duration: f64,
}

pub fn bench_peer(args: BenchPeerArgs) -> Result<()> {
    let shutdown = shutdown_flag()?;
    let options = panto_supervisor::bench::PeerOptions {
        ping: args.role == "ping",
        tag: args.tag,
        zenoh: args.zenoh,
        listen: args.listen,
        connect: args.connect,
        request_bytes: args.request_bytes,
        reply_bytes: args.reply_bytes,
        warmup: Duration::from_secs_f64(args.warmup),
        duration: Duration::from_secs_f64(args.duration),
    };
    if let Some(report) =
        panto_supervisor::bench::run_peer(&options, &shutdown).map_err(|e| anyhow!(e))?
    {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}
