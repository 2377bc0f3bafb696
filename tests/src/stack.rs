//! A stack of the three node processes on loopback for fault and bad-input tests, with the
//! helpers those tests share.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use panto_model::Config;
use panto_protocol::{
    keys, ControllerCounters, Injected, Node, NodeStats, ObserverCounters, PlantCounters, Stepping,
    Truth,
};
use panto_supervisor::client::{BusOptions, Client};
use panto_supervisor::launcher::{free_endpoint, LaunchOptions, NodeSet, Programs};

use crate::{bin_dir, binary, config_file, Reaped};

/// Three node processes on loopback, connected to a client that listens on the hub.
pub struct Stack {
    pub client: Client,
    pub nodes: NodeSet,
    pub hub: String,
    pub config_path: std::path::PathBuf,
    pub stepping: Stepping,
}

/// Extra flags per node.
#[derive(Debug, Clone, Default)]
pub struct Flags {
    pub plant: Vec<String>,
    pub controller: Vec<String>,
    pub observer: Vec<String>,
}

/// Words of a flag string, e.g. `"--inject-faults drop=0.1"`.
pub fn words(s: &str) -> Vec<String> {
    s.split_whitespace().map(str::to_string).collect()
}

/// Realtime at 1 kHz with a DOB that is stable there (the bench's realtime configuration): 2
/// steps of estimate delay, a slower DOB and an estimate age limit to match.
pub fn realtime_dob_config() -> Config {
    panto_bench::realtime_config(1000.0).unwrap()
}

/// The three nodes with the controller in `case`.
pub fn start(tag: &str, config: &Config, stepping: Stepping, case: &str) -> Stack {
    start_with(
        tag,
        config,
        stepping,
        &Flags {
            controller: words(&format!("--case {case}")),
            ..Flags::default()
        },
    )
}

/// The three nodes with extra flags.
pub fn start_with(tag: &str, config: &Config, stepping: Stepping, flags: &Flags) -> Stack {
    let (_, path) = config_file(tag, config.trajectory.turns);
    std::fs::write(&path, toml::to_string(config).unwrap()).unwrap();
    let hub = free_endpoint().unwrap();
    let client = Client::connect(
        &BusOptions {
            mode: Some("router".into()),
            listen: vec![hub.clone()],
            ..Default::default()
        },
        "r0",
    )
    .unwrap();
    let nodes = NodeSet::launch(&LaunchOptions {
        programs: Programs::Binaries(bin_dir()),
        robot: "r0".into(),
        stepping,
        config: Some(path.clone()),
        zenoh: None,
        hub: hub.clone(),
        transport: Default::default(),
        plant_args: flags.plant.clone(),
        controller_args: flags.controller.clone(),
        observer_args: flags.observer.clone(),
        external: vec![],
    })
    .unwrap();
    client
        .wait_alive(&Node::ALL, Duration::from_secs(20))
        .unwrap();
    Stack {
        client,
        nodes,
        hub,
        config_path: path,
        stepping,
    }
}

impl Stack {
    pub fn pid(&self, node: Node) -> u32 {
        self.nodes
            .pids()
            .into_iter()
            .find(|(n, _)| n == node.name())
            .map(|(_, p)| p)
            .unwrap()
    }

    pub fn sigkill(&self, node: Node) {
        self.signal(node, Signal::SIGKILL);
    }

    pub fn signal(&self, node: Node, signal: Signal) {
        kill(Pid::from_raw(self.pid(node) as i32), signal).unwrap();
    }

    pub fn stats(&self, node: Node) -> NodeStats {
        self.client.stats(node).unwrap()
    }

    /// The plant's counters now.
    pub fn plant(&self) -> PlantCounters {
        let s = self.stats(Node::Plant);
        *s.plant()
            .unwrap_or_else(|| panic!("not a plant's stats: {s:?}"))
    }

    /// The controller's counters now.
    pub fn controller(&self) -> ControllerCounters {
        let s = self.stats(Node::Controller);
        *s.controller()
            .unwrap_or_else(|| panic!("not a controller's stats: {s:?}"))
    }

    /// The observer's counters now.
    pub fn observer(&self) -> ObserverCounters {
        let s = self.stats(Node::Observer);
        *s.observer()
            .unwrap_or_else(|| panic!("not an observer's stats: {s:?}"))
    }

    /// What the fault injector of `node` did (panics when none runs there).
    pub fn injected(&self, node: Node) -> Injected {
        let s = self.stats(node);
        s.injected
            .unwrap_or_else(|| panic!("no fault injector in {node}: {s:?}"))
    }

    pub fn truth(&self) -> panto_bus::Subscriber<Truth> {
        self.client
            .bus
            .subscriber(&keys::truth("r0"), 4096)
            .unwrap()
    }

    /// `pantograph <args> --connect <hub>`.
    pub fn cli(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new(binary("pantograph"));
        cmd.args(args).args(["--connect", &self.hub]);
        cmd
    }

    pub fn status(&self) -> serde_json::Value {
        let out = self.cli(&["status", "--json"]).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    }

    /// Waits (bounded) until `done` holds for the plant's stats (a plant that does not answer
    /// yet, e.g. one starting, is waited for too).
    pub fn wait_plant(&self, what: &str, within: Duration, done: impl Fn(&NodeStats) -> bool) {
        let mut last = None;
        let met = panto_runtime::process::wait_until(within, || {
            let s = self.client.stats(Node::Plant);
            let met = s.as_ref().is_ok_and(&done);
            last = Some(s);
            met.then_some(())
        });
        assert!(met.is_some(), "{what} within {within:?}: {last:?}");
    }

    /// Starts another observer process, connected to the hub.
    pub fn restart_observer(&self) -> Reaped {
        Reaped::new(self.spawn("observer", &[]).spawn().unwrap())
    }

    /// Another process of `binary` (plant-sim, controller, observer) for robot r0, connected
    /// to the hub and to every node of the stack, with `extra` flags; not started.
    pub fn spawn(&self, binary_name: &str, extra: &[&str]) -> Command {
        let listen = free_endpoint().unwrap();
        let mut cmd = Command::new(binary(binary_name));
        cmd.args([
            "--robot",
            "r0",
            "--stepping",
            self.stepping.name(),
            "--config",
        ])
        .arg(&self.config_path)
        .args(["--connect", &self.hub, "--listen", &listen])
        .args(extra)
        .stdin(Stdio::null());
        cmd
    }
}

/// The newest truth sample, waiting (bounded) for one.
pub fn newest<M: panto_protocol::Message>(truth: &mut panto_bus::Subscriber<M>) -> M {
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut last = None;
    loop {
        while let Some(t) = truth.try_recv() {
            last = Some(t);
        }
        if let Some(t) = last {
            return t;
        }
        assert!(Instant::now() < deadline, "no truth sample");
        if let Some(t) = truth.recv_timeout(Duration::from_millis(100)) {
            last = Some(t);
        }
    }
}

/// Watches a stream for `window` (draining it all along, so that it never pushes back on the
/// publisher) and returns the newest sample seen: for checks that something does *not* happen
/// over a time, which no condition can end early.
pub fn observe_for<M: panto_protocol::Message>(
    stream: &mut panto_bus::Subscriber<M>,
    window: Duration,
) -> Option<M> {
    let end = Instant::now() + window;
    let mut last = None;
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        if let Some(m) = stream.recv_timeout(left.min(Duration::from_millis(50))) {
            last = Some(m);
        }
    }
    last
}

pub fn circle(stack: &Stack, turns: &str) {
    let out = stack
        .cli(&["circle", "--diameter", "100um", "--turns", turns])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Zero torque and every joint slower than the plant's rest threshold.
pub fn is_at_rest(truth: &Truth) -> bool {
    truth.torque_nm == [0.0, 0.0]
        && truth
            .qd_rad_s
            .iter()
            .all(|w| w.abs() <= panto_plant_sim::REST_RAD_S)
}

pub fn assert_at_rest(truth: &Truth) {
    let finite = truth
        .q_rad
        .iter()
        .chain(&truth.qd_rad_s)
        .chain(&truth.position_m)
        .chain(&truth.torque_nm)
        .all(|v| v.is_finite());
    assert!(finite, "NaN or infinity in the truth: {truth:?}");
    assert_eq!(truth.torque_nm, [0.0, 0.0], "torque is cut: {truth:?}");
    assert!(
        truth
            .qd_rad_s
            .iter()
            .all(|w| w.abs() <= panto_plant_sim::REST_RAD_S),
        "at rest: {truth:?}"
    );
}

/// `circle --wait --json` as a child process; returns its max error in µm.
pub fn circle_wait(stack: &Stack, turns: &str) -> std::process::Child {
    stack
        .cli(&[
            "circle",
            "--diameter",
            "100um",
            "--turns",
            turns,
            "--wait",
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

pub fn max_error(child: std::process::Child) -> f64 {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["cases"][0]["max_um"].as_f64().unwrap()
}
