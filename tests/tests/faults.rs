//! Faults injected into the real processes on loopback: a controller killed during a circle
//! (realtime and lockstep), an observer killed and restarted, a supervisor killed. Each test
//! asserts the outcome on positions, torques and counters.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use panto_e2e::{bin_dir, binary, config_file, Reaped};
use panto_model::Config;
use panto_protocol::{keys, sensor_flags, NodeStats, Sensors, Truth};
use panto_supervisor::client::{BusOptions, Client};
use panto_supervisor::launcher::{free_endpoint, LaunchOptions, NodeSet};

fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

struct Stack {
    client: Client,
    nodes: NodeSet,
    hub: String,
    config_path: std::path::PathBuf,
    stepping: &'static str,
}

fn start(tag: &str, config: &Config, stepping: &'static str, case: &str) -> Stack {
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
        bin_dir: bin_dir(),
        robot: "r0".into(),
        stepping: stepping.into(),
        config: Some(path.clone()),
        zenoh: None,
        hub: hub.clone(),
        plant_args: vec![],
        controller_args: vec!["--case".into(), case.into()],
    })
    .unwrap();
    client
        .wait_alive(
            &["plant", "observer", "controller"],
            Duration::from_secs(20),
        )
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
    fn pid(&self, node: &str) -> u32 {
        self.nodes
            .pids()
            .into_iter()
            .find(|(n, _)| n == node)
            .map(|(_, p)| p)
            .unwrap()
    }

    fn sigkill(&self, node: &str) {
        kill(Pid::from_raw(self.pid(node) as i32), Signal::SIGKILL).unwrap();
    }

    fn stats(&self, node: &str) -> NodeStats {
        self.client.stats(node).unwrap()
    }

    fn counter(&self, node: &str, name: &str) -> u64 {
        let s = self.stats(node);
        s.counters
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| *v)
            .unwrap_or_else(|| panic!("{node} has no counter {name}: {s:?}"))
    }

    fn truth(&self) -> panto_bus::Subscriber<Truth> {
        self.client
            .bus
            .subscriber(&keys::truth("r0"), 4096)
            .unwrap()
    }

    /// `pantograph <args> --connect <hub>`.
    fn cli(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new(binary("pantograph"));
        cmd.args(args).args(["--connect", &self.hub]);
        cmd
    }

    fn status(&self) -> serde_json::Value {
        let out = self.cli(&["status", "--json"]).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    }

    /// Waits (bounded) until `done` holds for the plant's stats.
    fn wait_plant(&self, what: &str, within: Duration, done: impl Fn(&NodeStats) -> bool) {
        let deadline = Instant::now() + within;
        loop {
            let s = self.stats("plant");
            if done(&s) {
                return;
            }
            assert!(Instant::now() < deadline, "{what} within {within:?}: {s:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Starts a second observer process, connected to the hub.
    fn restart_observer(&self) -> Reaped {
        let listen = free_endpoint().unwrap();
        let child = Command::new(binary("observer"))
            .args(["--robot", "r0", "--stepping", self.stepping, "--config"])
            .arg(&self.config_path)
            .args(["--connect", &self.hub, "--listen", &listen])
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        Reaped(child)
    }
}

/// The newest truth sample, waiting (bounded) for one.
fn newest<M: panto_protocol::Message>(truth: &mut panto_bus::Subscriber<M>) -> M {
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

fn circle(stack: &Stack, turns: &str) {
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

fn assert_at_rest(truth: &Truth) {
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

#[test]
fn controller_killed_in_realtime_the_watchdog_cuts_the_torque_and_the_robot_stops() {
    let _guard = serial();
    let mut config = Config::default_config().unwrap();
    config.control.rate_hz = 1000.0;
    config.trajectory.turns = 10.0;
    let stack = start("fault-rt", &config, "realtime", "task-pd");
    circle(&stack, "10");
    std::thread::sleep(Duration::from_secs(3));
    // Subscribed only while read: an undrained queue would push back on the plant.
    let moving = newest(&mut stack.truth());
    assert!(
        moving.qd_rad_s.iter().any(|w| w.abs() > 1e-4),
        "moving: {moving:?}"
    );
    // On a loaded machine a command can come more than 3 periods late: the watchdog trips,
    // briefly, while the controller lives. Count from here.
    let trips = stack.counter("plant", "watchdog_trips");

    stack.sigkill("controller");
    // Watchdog: 3 periods (3 ms); the mechanism then coasts to rest on friction.
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        stack.counter("plant", "watchdog_trips") > trips,
        "the kill trips the watchdog"
    );
    let braked = stack.counter("plant", "braked_steps");
    std::thread::sleep(Duration::from_millis(500));
    let braking = stack.counter("plant", "braked_steps") - braked;
    assert!(
        braking > 250,
        "braking every period since the kill: {braking} in 0.5 s"
    );
    let s = newest(
        &mut stack
            .client
            .bus
            .subscriber::<Sensors>(&keys::sensors("r0"), 4096)
            .unwrap(),
    );
    assert_ne!(
        s.flags & sensor_flags::WATCHDOG_BRAKE,
        0,
        "Sensors flag the brake: {s:?}"
    );
    let first = newest(&mut stack.truth());
    assert_at_rest(&first);
    std::thread::sleep(Duration::from_millis(300));
    let later = newest(&mut stack.truth());
    assert_at_rest(&later);
    let moved = ((later.position_m[0] - first.position_m[0]).powi(2)
        + (later.position_m[1] - first.position_m[1]).powi(2))
    .sqrt();
    assert!(
        moved < 1e-7,
        "the end effector rests: moved {moved} m in 300 ms"
    );
}

#[test]
fn controller_killed_in_lockstep_the_plant_brakes_to_rest_after_its_step_timeout() {
    let _guard = serial();
    let mut config = Config::default_config().unwrap();
    config.plant.step_timeout_s = 0.5;
    let stack = start("fault-ls", &config, "lockstep", "task-dob");
    circle(&stack, "3");
    stack.wait_plant("the circle under way", Duration::from_secs(180), |s| {
        s.steps > 8000
    });
    assert_eq!(
        stack.counter("plant", "watchdog_trips"),
        0,
        "no trip while controlled"
    );
    stack.sigkill("controller");
    stack.wait_plant("the step timeout trips", Duration::from_secs(20), |s| {
        s.counters
            .iter()
            .any(|(n, v)| n == "watchdog_trips" && *v == 1)
    });
    let braked = stack.counter("plant", "braked_steps");
    assert!(braked > 0, "braked {braked} steps on its own");
    let steps = stack.stats("plant").steps;
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(
        stack.stats("plant").steps,
        steps,
        "at rest, the plant waits again"
    );
    // The plant republishes its last sample while it waits.
    assert_at_rest(&newest(&mut stack.truth()));
    assert_eq!(
        stack.counter("plant", "watchdog_trips"),
        1,
        "one trip, one log line"
    );
}

/// `circle --wait --json` as a child process; returns its max error in µm.
fn circle_wait(stack: &Stack, turns: &str) -> std::process::Child {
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

fn max_error(child: std::process::Child) -> f64 {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["cases"][0]["max_um"].as_f64().unwrap()
}

#[test]
fn observer_killed_the_dob_fades_out_and_comes_back_with_a_new_observer() {
    let _guard = serial();
    let config = Config::default_config().unwrap();
    let stack = start("fault-obs", &config, "lockstep", "task-dob");
    let run = circle_wait(&stack, "2.5");
    // Past the unscored first period, so the fade-out is in the score.
    stack.wait_plant("a period into the circle", Duration::from_secs(180), |s| {
        s.steps > 25_000
    });
    stack.sigkill("observer");
    std::thread::sleep(Duration::from_secs(2));
    let status = stack.status();
    let degraded = status["degraded"].to_string();
    assert!(degraded.contains("observer not alive"), "{status}");
    assert!(
        degraded.contains("DOB compensation at weight 0.00"),
        "{status}"
    );
    let without = max_error(run);
    // The non-DOB (task-pd) error is 42 µm rms / 45 µm max here: the DOB is gone, the loop is
    // stable and still tracks.
    assert!(
        without > 5.0 && without < 100.0,
        "max {without} µm without the observer"
    );

    let observer = stack.restart_observer();
    stack
        .client
        .wait_alive(&["observer"], Duration::from_secs(20))
        .unwrap();
    let with = max_error(circle_wait(&stack, "1.25"));
    assert!(with <= 2.0, "max {with} µm with the restarted observer");
    let status = stack.status();
    assert_eq!(status["degraded"], serde_json::json!([]), "{status}");
    drop(observer);
}

#[test]
fn supervisor_killed_mid_circle_leaves_control_unaffected() {
    let _guard = serial();
    let mut config = Config::default_config().unwrap();
    config.trajectory.turns = 1.25;
    let stack = start("fault-sup", &config, "lockstep", "task-dob");
    let mut supervisor = circle_wait(&stack, "1.25");
    stack.wait_plant("the circle under way", Duration::from_secs(180), |s| {
        s.steps > 3000
    });
    supervisor.kill().unwrap();
    supervisor.wait().unwrap();
    // The circle runs to its end without the supervisor: 2 × 0.5 s ramps + 1.25 × 2 s.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let c = stack.client.controller_status().unwrap();
        if c.motion == panto_protocol::MotionState::Done {
            assert!(
                c.trajectory_time_s >= c.trajectory_duration_s - 1e-9,
                "{c:?}"
            );
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the circle did not finish: {c:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let steps = stack.stats("plant").steps;
    assert!(
        steps >= 25_000,
        "the plant ran the whole circle: {steps} steps"
    );
    assert_eq!(stack.status()["degraded"], serde_json::json!([]));
}
