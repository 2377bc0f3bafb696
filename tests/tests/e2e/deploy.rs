//! Deployment tests: the stack across hosts made of network namespaces (zenohd on A with
//! plant-sim and controller, the observer on B, the supervisor on C), router restart, a slow
//! link to the observer, and the TLS and access-control configs of deploy/ on loopback.
//!
//! They need root (ip netns) and the zenoh project's `zenohd`; without them they skip with a
//! message, unless PANTOGRAPH_REQUIRE_DEPLOY=1 (.ci/run installs both and sets it).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use panto_e2e::netns::{self, DelayRelay, Hosts, A_TO_B, A_TO_C};
use panto_e2e::{binary, deploy_dir, pantograph, skip_or_fail, zenohd, Reaped};
use panto_model::Config;
use panto_protocol::Node;

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("panto-deploy-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn json(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "exit {:?}; stdout: {}; stderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or("");
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn counter(status: &serde_json::Value, node: &str, name: &str) -> u64 {
    let stats = status["stats"].as_array().unwrap();
    let s = stats.iter().find(|s| s["node"] == node).unwrap();
    // The JSON of the typed stats: {"counters": {"<node>": {"<name>": n, ...}}}.
    s["counters"][node][name]
        .as_u64()
        .unwrap_or_else(|| panic!("no counter {name} in {s}"))
}

/// Port of zenohd's REST plugin on A.
const REST_PORT: u16 = 8000;

/// Where the REST plugin the test command builds (`-p zenoh-plugin-rest`) is: beside the
/// binaries.
fn rest_plugin_dir() -> Option<PathBuf> {
    let dir = panto_e2e::bin_dir();
    dir.join("libzenoh_plugin_rest.so").is_file().then_some(dir)
}

/// Three hosts with zenohd on A, ready for a manifest.
struct Site {
    hosts: Hosts,
    dir: PathBuf,
    zenohd: PathBuf,
    router: usize,
    router_starts: usize,
}

/// The supervisor on C reaches the router at A's address on the A–C link.
fn router_from_c() -> String {
    format!("tcp/{A_TO_C}:7447")
}

impl Site {
    fn new(tag: &str) -> Option<Site> {
        let Some(zenohd) = zenohd() else {
            skip_or_fail(panto_e2e::ZENOHD_MISSING);
            return None;
        };
        let hosts = match Hosts::create(tag) {
            Ok(h) => h,
            Err(e) => {
                skip_or_fail(&format!("network namespaces not available here: {e}"));
                return None;
            }
        };
        let mut site = Site {
            hosts,
            dir: scratch(tag),
            zenohd,
            router: 0,
            router_starts: 0,
        };
        site.start_router();
        Some(site)
    }

    /// zenohd on A, with its REST plugin on port [`REST_PORT`] when the plugin is built.
    fn start_router(&mut self) {
        let config = deploy_dir()
            .join("zenoh/router.json5")
            .display()
            .to_string();
        let log = self.dir.join(format!("zenohd-{}.log", self.router_starts));
        self.router_starts += 1;
        let a = self.hosts.a.clone();
        let zenohd = self.zenohd.clone();
        let plugins = rest_plugin_dir().map(|d| d.display().to_string());
        let mut args = vec!["-c", &config];
        let port = REST_PORT.to_string();
        if let Some(dir) = &plugins {
            args.extend(["--plugin-search-dir", dir, "--rest-http-port", &port]);
        }
        self.router = self.hosts.spawn(&a, &zenohd, &args, &self.dir, &[], &log);
    }

    /// Writes the manifest of the three hosts (plant-sim and controller on A, the observer on
    /// B, C the supervisor's) for `config`, with `extra` appended, and checks it with `up
    /// --check`. Returns its path.
    fn manifest(
        &self,
        config: &Config,
        stepping: &str,
        observer_connect: &str,
        extra: &str,
    ) -> String {
        std::fs::write(
            self.dir.join("robot.toml"),
            toml::to_string(config).unwrap(),
        )
        .unwrap();
        let client = deploy_dir().join("zenoh/client.json5");
        let manifest = format!(
            r#"robot = "r0"
stepping = "{stepping}"
robot_config = "robot.toml"
case = "task-dob"

[hosts.a]
nodes = ["plant-sim", "controller"]
zenoh = "{client}"
connect = ["tcp/127.0.0.1:7447"]

[hosts.b]
nodes = ["observer"]
zenoh = "{client}"
connect = ["{observer_connect}"]

[hosts.c]
connect = ["{c}"]
{extra}"#,
            client = client.display(),
            c = router_from_c(),
        );
        let path = self.dir.join("site.toml");
        std::fs::write(&path, manifest).unwrap();
        let path = path.display().to_string();
        let check = pantograph(
            &["up", "--manifest", &path, "--check"],
            Duration::from_secs(30),
        );
        assert!(
            check.status.success(),
            "{}",
            String::from_utf8_lossy(&check.stderr)
        );
        path
    }

    /// Writes the manifest for `config`, checks it, and starts host A's and B's nodes with
    /// `pantograph up --manifest … --host`. Returns the indices of the two `up` processes.
    fn launch(&mut self, config: &Config, stepping: &str, observer_connect: &str) -> [usize; 2] {
        let path = self.manifest(config, stepping, observer_connect, "");
        let pg = binary("pantograph");
        let (a, b) = (self.hosts.a.clone(), self.hosts.b.clone());
        let up_a = self.hosts.spawn(
            &a,
            &pg,
            &["up", "--manifest", &path, "--host", "a"],
            &self.dir,
            &[],
            &self.dir.join("up-a.log"),
        );
        let up_b = self.hosts.spawn(
            &b,
            &pg,
            &["up", "--manifest", &path, "--host", "b"],
            &self.dir,
            &[],
            &self.dir.join("up-b.log"),
        );
        [up_a, up_b]
    }

    /// `pantograph <args> --connect <router> --json` run on host C.
    fn supervisor(&self, args: &[&str], timeout: Duration) -> serde_json::Value {
        let ep = router_from_c();
        let mut all: Vec<&str> = args.to_vec();
        all.extend(["--json", "--connect", &ep]);
        json(&self.hosts.run(
            &self.hosts.c,
            &binary("pantograph"),
            &all,
            &self.dir,
            timeout,
        ))
    }

    /// Waits (bounded) until `status` on C lists all three nodes; returns that status.
    fn wait_all_alive(&self, within: Duration) -> serde_json::Value {
        let deadline = Instant::now() + within;
        let ep = router_from_c();
        loop {
            let out = self.hosts.run(
                &self.hosts.c,
                &binary("pantograph"),
                &["status", "--json", "--connect", &ep],
                &self.dir,
                Duration::from_secs(20),
            );
            if out.status.success() {
                let status = json(&out);
                let alive = status["alive"].as_array().map_or(0, Vec::len);
                if alive == 3 {
                    return status;
                }
            }
            assert!(
                Instant::now() < deadline,
                "not every node alive within {within:?}; last: {} {}\nlogs in {}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr),
                self.dir.display()
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

fn config(turns: f64) -> Config {
    let mut config = Config::default_config().unwrap();
    config.trajectory.turns = turns;
    config
}

/// A Foxglove client that subscribes to the truth and exits at the first message.
const VIEW_ONE_TRUTH: &str = r#"
import asyncio, json, sys, websockets
async def main():
    async with websockets.connect(sys.argv[1], subprotocols=["foxglove.sdk.v1"], open_timeout=20) as ws:
        while True:
            m = await asyncio.wait_for(ws.recv(), 20)
            if isinstance(m, bytes):
                print(json.loads(m[13:])["header"]["seq"])
                return
            m = json.loads(m)
            for c in m.get("channels", []) if m.get("op") == "advertise" else []:
                if c["topic"] == "panto/r0/plant/truth":
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": c["id"]}]}))
asyncio.run(main())
"#;

#[test]
fn three_hosts_track_a_circle_and_survive_a_router_restart() {
    let _guard = panto_e2e::side_by_side();
    let Some(mut site) = Site::new("ls") else {
        return;
    };
    let ups = site.launch(&config(3.0), "lockstep", &format!("tcp/{A_TO_B}:7447"));
    let status = site.wait_all_alive(Duration::from_secs(60));
    let stats = status["stats"].as_array().unwrap();
    for node in ["plant", "controller", "observer"] {
        let s = stats.iter().find(|s| s["node"] == node).unwrap();
        assert_eq!(s["stepping"], "lockstep", "{s}");
    }
    let circle = ["circle", "--diameter", "100um", "--turns", "1.25", "--wait"];
    let t = Duration::from_secs(300);
    let first = site.supervisor(&circle, t);
    let max = first["cases"][0]["max_um"].as_f64().unwrap();
    // The in-process margin of task-dob (0.46 µm rms, 1.13 µm max): within 2 µm.
    assert!(max <= 2.0, "task-dob across three hosts: max {max} µm");

    // The lightest client: curl through zenohd's REST plugin, from C.
    match rest_plugin_dir() {
        Some(_) => {
            let url = |path: &str| format!("http://{A_TO_C}:{REST_PORT}/panto/r0/{path}");
            let curl = |path: &str| {
                let out = site.hosts.run(
                    &site.hosts.c,
                    Path::new("curl"),
                    &["-sSf", "--max-time", "20", &url(path)],
                    &site.dir,
                    Duration::from_secs(30),
                );
                assert!(out.status.success(), "curl {}: {}", url(path), String::from_utf8_lossy(&out.stderr));
                serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
            };
            let estimate = curl("observer/estimate?format=json;_raw=true");
            assert_eq!(estimate["header"]["version"], panto_protocol::PROTOCOL_VERSION, "{estimate}");
            assert!(estimate["task_disturbance_n"][0].as_f64().is_some(), "{estimate}");
            let stats = curl("*/stats?format=json");
            let mut keys: Vec<&str> = stats.as_array().unwrap().iter().map(|r| r["key"].as_str().unwrap()).collect();
            keys.sort();
            assert_eq!(keys, ["panto/r0/controller/stats", "panto/r0/observer/stats", "panto/r0/plant/stats"]);
            for reply in stats.as_array().unwrap() {
                assert!(reply["value"]["steps"].as_u64().unwrap() > 0, "{reply}");
            }
        }
        None => skip_or_fail("zenohd's REST plugin not built (the README's test command builds it: -p zenoh-plugin-rest)"),
    }

    // The live view as a client of the router, on C: a Foxglove client there gets truth
    // (of a hold: a lockstep plant whose circle is done waits).
    if crate::view::has_websockets() {
        let hold = site.hosts.run(
            &site.hosts.c,
            &binary("pantograph"),
            &["hold", "--connect", &router_from_c()],
            &site.dir,
            Duration::from_secs(30),
        );
        assert!(
            hold.status.success(),
            "{}",
            String::from_utf8_lossy(&hold.stderr)
        );
        let view = site.hosts.spawn(
            &site.hosts.c.clone(),
            &binary("pantograph"),
            &[
                "view",
                "--connect",
                &router_from_c(),
                "--listen",
                "127.0.0.1:8765",
            ],
            &site.dir,
            &[],
            &site.dir.join("view.log"),
        );
        panto_e2e::wait_for("the view's ready line", Duration::from_secs(30), || {
            std::fs::read_to_string(site.dir.join("view.log"))
                .is_ok_and(|l| l.contains("view: ws://"))
        });
        let out = site.hosts.run(
            &site.hosts.c,
            Path::new("python3"),
            &["-c", VIEW_ONE_TRUTH, "ws://127.0.0.1:8765"],
            &site.dir,
            Duration::from_secs(60),
        );
        assert!(
            out.status.success(),
            "view through the router: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        site.hosts.kill(view);
    }

    // Kill the router and start it again: every node reconnects by itself.
    site.hosts.kill(site.router);
    site.start_router();
    site.wait_all_alive(Duration::from_secs(60));
    for up in ups {
        assert!(
            site.hosts.running(up),
            "an `up` stopped (one of its nodes exited); logs in {}",
            site.dir.display()
        );
    }
    let second = site.supervisor(&circle, t);
    let max = second["cases"][0]["max_um"].as_f64().unwrap();
    assert!(max <= 2.0, "after the router restart: max {max} µm");
}

/// One node's row in `launch --json`'s output.
fn node_run<'a>(launched: &'a serde_json::Value, node: &str) -> &'a serde_json::Value {
    launched["hosts"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|h| h["nodes"].as_array().unwrap())
        .find(|n| n["node"] == node)
        .unwrap_or_else(|| panic!("no {node} in {launched}"))
}

fn pid_of(launched: &serde_json::Value, node: &str) -> u32 {
    let row = node_run(launched, node);
    row["pid"]
        .as_u64()
        .unwrap_or_else(|| panic!("{node} has no pid: {row}")) as u32
}

/// Waits (bounded) for a ready line in an agent's log.
fn wait_agent_ready(log: &Path) {
    panto_e2e::wait_for(
        &format!("the agent's ready line in {}", log.display()),
        Duration::from_secs(30),
        || std::fs::read_to_string(log).is_ok_and(|l| l.contains("ready on panto/agent/")),
    );
}

#[test]
fn agents_launch_the_manifest_from_the_supervisor_host_restart_by_policy_and_stop_everything() {
    let _guard = panto_e2e::side_by_side();
    let Some(mut site) = Site::new("ag") else {
        return;
    };
    let path = site.manifest(
        &config(3.0),
        "lockstep",
        &format!("tcp/{A_TO_B}:7447"),
        "\n[hosts.a.policy.controller]\nrestart = \"on-failure\"\nbackoff_s = 0.5\n",
    );
    // An agent on every host, each a client of the router on A, started as a user would.
    let pg = binary("pantograph");
    let (a, b, c) = (
        site.hosts.a.clone(),
        site.hosts.b.clone(),
        site.hosts.c.clone(),
    );
    let router_from_b = format!("tcp/{A_TO_B}:7447");
    let mut logs = Vec::new();
    for (name, ns, ep) in [
        ("a", &a, "tcp/127.0.0.1:7447".to_string()),
        ("b", &b, router_from_b),
        ("c", &c, router_from_c()),
    ] {
        let state = site.dir.join(format!("state-{name}"));
        let log = site.dir.join(format!("agent-{name}.log"));
        site.hosts.spawn(
            ns,
            &pg,
            &[
                "agent",
                "--host",
                name,
                "--connect",
                &ep,
                "--state-dir",
                &state.display().to_string(),
            ],
            &site.dir,
            &[],
            &log,
        );
        logs.push(log);
    }
    for log in &logs {
        wait_agent_ready(log);
    }

    // One launch from C: every node on its host, alive and ready when it returns.
    let t = Duration::from_secs(300);
    let launched = site.supervisor(&["launch", "--manifest", &path], t);
    let mut pids = Vec::new();
    for node in ["plant-sim", "controller", "observer"] {
        assert_eq!(node_run(&launched, node)["state"], "running", "{launched}");
        pids.push(pid_of(&launched, node));
    }
    let hashes: Vec<&str> = launched["hosts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["hash"].as_str().unwrap())
        .collect();
    assert!(hashes.iter().all(|h| h.len() == 64), "{launched}");
    let circle = ["circle", "--diameter", "100um", "--turns", "1.25", "--wait"];
    let first = site.supervisor(&circle, t);
    let max = first["cases"][0]["max_um"].as_f64().unwrap();
    assert!(max <= 2.0, "task-dob launched by the agents: max {max} µm");

    // restart = "on-failure": a SIGKILLed controller is started again by its agent, which a
    // follower of its log on C sees as it happens.
    let from_c = router_from_c();
    let controller_log = [
        "logs",
        "--host",
        "a",
        "--node",
        "controller",
        "--connect",
        &from_c,
    ];
    let follow_log = site.dir.join("logs-follow.log");
    let follower = site.hosts.spawn(
        &c,
        &pg,
        &[&controller_log[..], &["--follow"]].concat(),
        &site.dir,
        &[],
        &follow_log,
    );
    let status = ["launch", "--manifest", &path, "--status"];
    let controller = pid_of(&launched, "controller");
    let killed_at = Instant::now();
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(controller as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let mut restarted = serde_json::Value::Null;
    panto_e2e::wait_for(
        "the controller back under on-failure",
        Duration::from_secs(10),
        || {
            restarted = site.supervisor(&status, t);
            let row = node_run(&restarted, "controller");
            row["state"] == "running" && row["restarts"] == 1
        },
    );
    let back_in = killed_at.elapsed();
    let row = node_run(&restarted, "controller");
    assert_eq!(row["last_exit"], "signal: 9 (SIGKILL)", "{row}");
    assert_ne!(pid_of(&restarted, "controller"), controller);
    pids.push(pid_of(&restarted, "controller"));
    let started = format!("[agent] started, pid {}", pid_of(&restarted, "controller"));
    panto_e2e::wait_for(
        "logs --follow prints the restart",
        Duration::from_secs(10),
        || {
            std::fs::read_to_string(&follow_log).is_ok_and(|l| {
                l.contains("[agent] ended (signal: 9 (SIGKILL)); restarting in 0.5 s")
                    && l.contains(&started)
            })
        },
    );
    site.hosts.kill(follower);
    site.wait_all_alive(Duration::from_secs(30));
    let second = site.supervisor(&circle, t);
    let max = second["cases"][0]["max_um"].as_f64().unwrap();
    assert!(
        max <= 2.0,
        "after the controller's restart ({back_in:?}): max {max} µm"
    );

    // What the agent kept of the controller's life.
    let out = site
        .hosts
        .run(&c, &pg, &controller_log, &site.dir, Duration::from_secs(30));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success()
            && text.contains("[agent] ended (signal: 9 (SIGKILL)); restarting in 0.5 s"),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // restart = "never" (the default): a SIGKILLed observer stays down, and the table says so.
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pid_of(&launched, "observer") as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    panto_e2e::wait_for("the observer's end seen", Duration::from_secs(10), || {
        node_run(&site.supervisor(&status, t), "observer")["state"] == "exited"
    });
    // Longer than the controller's back-off: nothing starts it again.
    panto_e2e::observation_window(Duration::from_millis(1500));
    let down = site.supervisor(&status, t);
    let row = node_run(&down, "observer");
    assert_eq!(row["state"], "exited", "{row}");
    assert!(row["pid"].is_null() && row["restarts"] == 0, "{row}");
    assert_eq!(row["last_exit"], "signal: 9 (SIGKILL)", "{row}");

    // launch --stop: controller first, then the rest; no process of the deployment is left.
    let stopped = site.supervisor(&["launch", "--manifest", &path, "--stop"], t);
    for node in ["plant-sim", "controller"] {
        assert_eq!(node_run(&stopped, node)["state"], "stopped", "{stopped}");
    }
    for pid in &pids {
        assert!(
            !panto_e2e::process_exists(*pid),
            "pid {pid} still runs after launch --stop"
        );
    }
}

#[test]
fn a_slow_link_to_the_observer_in_realtime_ages_the_estimate_and_the_loop_still_tracks() {
    let _guard = panto_e2e::alone();
    let Some(mut site) = Site::new("rt") else {
        return;
    };
    // Realtime at 1 kHz: the DOB loop with g = 200 rad/s passes the stability check for an
    // estimate 2 steps late; an estimate older than 6 ms is stale and fades out.
    let mut config = config(8.0);
    // The paper's PD and velocity filter (the shipped gains are tuned for 10 kHz).
    config.control = Config::paper_gains().unwrap().control;
    config.control.rate_hz = 1000.0;
    config.control.dob_gain_rad_s = 200.0;
    config.control.estimate_delay_steps = 2;
    config.control.max_estimate_age_s = 0.006;
    let delay = Duration::from_millis(10);
    let relay = if netns::netem_available() {
        eprintln!("delay on the A–B link: tc netem");
        None
    } else {
        eprintln!("delay on the A–B link: no netem in this kernel, a delaying TCP relay in B");
        Some(DelayRelay::start(&site.hosts.b, &format!("{A_TO_B}:7447")).unwrap())
    };
    let observer_connect = match &relay {
        Some(r) => format!("tcp/127.0.0.1:{}", r.port),
        None => format!("tcp/{A_TO_B}:7447"),
    };
    site.launch(&config, "realtime", &observer_connect);
    site.wait_all_alive(Duration::from_secs(60));

    let ep = router_from_c();
    let pg = binary("pantograph");
    let c = site.hosts.c.clone();
    let dir = site.dir.clone();
    let circle_log = dir.join("circle.log");
    let circle = site.hosts.spawn(
        &c,
        &pg,
        // 8 turns of 2 s: the delay is added mid-circle, once the remote estimates are in use,
        // and the status read once the delay shows in the estimate age.
        &[
            "circle",
            "--diameter",
            "100um",
            "--turns",
            "8",
            "--wait",
            "--json",
            "--connect",
            &ep,
        ],
        &dir,
        &[],
        &circle_log,
    );
    let mut before = serde_json::Value::Null;
    panto_e2e::wait_for(
        "the remote observer's estimates in use",
        Duration::from_secs(30),
        || {
            before = site.supervisor(&["status"], Duration::from_secs(20));
            before["controller"]["motion"] == "moving"
                && counter(&before, "controller", "estimates_fresh") > 1000
        },
    );
    let age_before = counter(&before, "controller", "estimate_age_p50_us");
    let fresh_before = counter(&before, "controller", "estimates_fresh");

    match &relay {
        Some(r) => r.set_delay(delay),
        None => assert!(site.hosts.netem_delay(delay), "tc netem failed"),
    }
    // Sensors to B and the estimate back: two crossings of the delayed link. The age is
    // counted in plant periods, and a loaded machine stretches periods (overruns): at least
    // half the wall-clock delay must show. The age window holds the last 4096 steps (4 s at
    // 1 kHz): wait until most of it is delayed.
    let added = 2 * delay.as_micros() as u64;
    let mut after = serde_json::Value::Null;
    panto_e2e::wait_for(
        "the added delay in the estimate age",
        Duration::from_secs(30),
        || {
            after = site.supervisor(&["status"], Duration::from_secs(20));
            counter(&after, "controller", "estimate_age_p50_us") >= age_before + added / 2
                && counter(&after, "controller", "estimates_stale") > 0
        },
    );
    let age_after = counter(&after, "controller", "estimate_age_p50_us");
    let stale_after = counter(&after, "controller", "estimates_stale");
    let weight_after = after["controller"]["dob_weight"].as_f64().unwrap();
    // The delay came mid-circle (the status before it said moving). On a loaded machine the
    // circle may end before the age shows; the loop runs on after it, holding the end point,
    // so the age and the fade are still the delayed loop's.
    assert!(
        matches!(
            after["controller"]["motion"].as_str(),
            Some("moving" | "done")
        ),
        "the loop runs on: {after}"
    );

    let deadline = Instant::now() + Duration::from_secs(90);
    while site.hosts.running(circle) {
        assert!(Instant::now() < deadline, "circle did not finish");
        std::thread::sleep(Duration::from_millis(200));
    }
    let text = std::fs::read_to_string(&circle_log).unwrap();
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("{text}"));
    let result: serde_json::Value = serde_json::from_str(line).unwrap();
    let max = result["cases"][0]["max_um"].as_f64().unwrap();

    eprintln!(
        "estimate age p50 {age_before} µs → {age_after} µs with {delay:?} each way; DOB weight {weight_after}; max error {max} µm"
    );
    assert!(
        fresh_before > 1000,
        "the remote observer's estimates were used: {before}"
    );
    assert!(
        age_before <= 4000,
        "estimate age without delay {age_before} µs"
    );
    assert!(
        age_after >= age_before + added / 2 && age_after <= age_before + added + 10_000,
        "estimate age {age_before} → {age_after} µs for {added} µs added"
    );
    assert!(
        stale_after > 0 && weight_after < 0.5,
        "stale estimates fade the DOB out: {after}"
    );
    // Still tracking: bounded by the PD error (friction-limited, tens of µm), never diverging.
    assert!(max.is_finite() && max < 1000.0, "max error {max} µm");
}

/// A dashboard on host C subscribes to everything through zenohd and stops reading for 10 s:
/// the router drops what that one receiver cannot take (its own count shows the gap), the
/// realtime plant keeps its rate and `status` keeps answering.
#[test]
fn a_subscriber_that_stops_reading_costs_the_realtime_plant_no_steps_and_status_answers() {
    if !panto_e2e::python_has(
        "zenoh",
        "PANTOGRAPH_REQUIRE_PYTHON_ZENOH",
        "pip install eclipse-zenoh==1.10.2",
    ) {
        return;
    }
    let _guard = panto_e2e::alone();
    let Some(mut site) = Site::new("stuck") else {
        return;
    };
    let mut config = config(3.0);
    config.control = Config::paper_gains().unwrap().control;
    config.control.rate_hz = 1000.0;
    config.control.dob_gain_rad_s = 200.0;
    config.control.estimate_delay_steps = 2;
    site.launch(&config, "realtime", &format!("tcp/{A_TO_B}:7447"));
    site.wait_all_alive(Duration::from_secs(60));
    let plant = |site: &Site| {
        let status = site.supervisor(&["status"], Duration::from_secs(20));
        let stats = status["stats"]
            .as_array()
            .and_then(|s| s.iter().find(|s| s["node"] == "plant").cloned())
            .unwrap_or_else(|| panic!("no plant stats: {status}"));
        (
            stats["steps"].as_u64().unwrap() as f64,
            stats["uptime_s"].as_f64().unwrap(),
        )
    };
    let rate = |a: (f64, f64), b: (f64, f64)| (b.0 - a.0) / (b.1 - a.1);
    let before_start = plant(&site);
    panto_e2e::observation_window(Duration::from_secs(3));
    let before_end = plant(&site);
    let rate_before = rate(before_start, before_end);

    let stall = Duration::from_secs(10);
    let c = site.hosts.c.clone();
    let log = site.dir.join("stuck.log");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/e2e/stuck_subscriber.py");
    let dir = site.dir.clone();
    let stuck = site.hosts.spawn(
        &c,
        std::path::Path::new("python3"),
        &[script, &router_from_c(), &stall.as_secs_f64().to_string()],
        &dir,
        &[],
        &log,
    );
    panto_e2e::wait_for("the dashboard subscribed", Duration::from_secs(30), || {
        std::fs::read_to_string(&log).is_ok_and(|t| t.contains("subscribed"))
    });
    let stall_start = plant(&site);
    let stalled_at = Instant::now();
    // Status answers all along (each call asserts its success).
    let mut answered = 0;
    while stalled_at.elapsed() + Duration::from_secs(1) < stall {
        plant(&site);
        answered += 1;
        panto_e2e::observation_window(Duration::from_millis(500));
    }
    let stall_end = plant(&site);
    let rate_stalled = rate(stall_start, stall_end);
    let deadline = Instant::now() + Duration::from_secs(30);
    while site.hosts.running(stuck) {
        assert!(
            Instant::now() < deadline,
            "the dashboard script did not end"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let text = std::fs::read_to_string(&log).unwrap();
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("{text}"));
    let report: serde_json::Value = serde_json::from_str(line).unwrap();
    eprintln!(
        "plant {rate_before:.1} steps/s before, {rate_stalled:.1} while a subscriber stalled \
         (ratio {:.3}); status answered {answered} times; the dashboard: {report}",
        rate_stalled / rate_before
    );
    assert!(
        (rate_stalled / rate_before - 1.0).abs() < 0.05,
        "plant rate {rate_before:.1} → {rate_stalled:.1} steps/s while a subscriber stalled"
    );
    assert!(answered >= 5, "status answered {answered} times");
    // What its buffers and the router's queue could not hold of the stall's samples was
    // dropped by the router and shows as gaps in its step indices; it got the ones after.
    let missed: u64 = [
        "plant/sensors",
        "plant/truth",
        "controller/command",
        "observer/estimate",
    ]
    .iter()
    .map(|k| report["missed"][k].as_u64().unwrap())
    .sum();
    assert!(
        missed > 1000,
        "the router dropped for the stalled receiver: {report}"
    );
    assert!(
        report["received"]["plant/truth"].as_u64().unwrap() > 100,
        "{report}"
    );
}

/// deploy/zenoh copied to a scratch folder with fresh certificates from deploy/tls/gen-certs.sh
/// (plus a second, unrelated CA's), as the nodes find them: relative to their folder.
fn tls_folder(tag: &str) -> PathBuf {
    let dir = scratch(tag);
    let status = std::process::Command::new("cp")
        .args(["-r"])
        .arg(deploy_dir().join("zenoh"))
        .arg(&dir)
        .status()
        .unwrap();
    assert!(status.success());
    for out in ["certs", "rogue-certs"] {
        let out = std::process::Command::new("bash")
            .arg(deploy_dir().join("tls/gen-certs.sh"))
            .arg(dir.join(out))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    dir
}

fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .unwrap()
}

/// A Zenoh configuration with absolute certificate paths, for sessions of this test process.
fn session_config(dir: &Path, certs: &str, identity: &str) -> PathBuf {
    let certs = dir.join(certs);
    let text = format!(
        r#"{{ mode: "client",
  connect: {{ timeout_ms: 5000, exit_on_failure: true }},
  scouting: {{ multicast: {{ enabled: false }} }},
  transport: {{ link: {{ tls: {{
    root_ca_certificate: "{ca}", connect_private_key: "{key}", connect_certificate: "{pem}",
    enable_mtls: true, verify_name_on_connect: true }} }} }} }}"#,
        ca = certs.join("ca.pem").display(),
        key = certs.join(format!("{identity}.key")).display(),
        pem = certs.join(format!("{identity}.pem")).display(),
    );
    let path = dir.join(format!(
        "session-{certs}-{identity}.json5",
        certs = certs.file_name().unwrap().to_string_lossy()
    ));
    std::fs::write(&path, text).unwrap();
    path
}

fn spawn_logged(
    program: &Path,
    args: &[&str],
    dir: &Path,
    envs: &[(&str, &str)],
    log: &str,
) -> Reaped {
    let file = std::fs::File::create(dir.join(log)).unwrap();
    let err = file.try_clone().unwrap();
    let mut cmd = std::process::Command::new(program);
    cmd.args(args).current_dir(dir).stdout(file).stderr(err);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    Reaped::new(
        cmd.spawn()
            .unwrap_or_else(|e| panic!("{}: {e}", program.display())),
    )
}

/// Puts Command(seq) for seq in `seqs` on the command key, as a rogue would.
fn rogue_commands(session: &Path, endpoint: &str, count: u64) {
    let bus = panto_bus::Bus::open(&panto_bus::BusOptions {
        config_file: Some(session.to_path_buf()),
        connect: vec![endpoint.to_string()],
        ..Default::default()
    })
    .unwrap();
    let publisher = bus
        .publisher::<panto_protocol::Command>(
            &panto_protocol::keys::command("r0"),
            panto_bus::StreamQos::Control,
        )
        .unwrap();
    // The rogue reads the plant's run off the sensor stream (anyone may subscribe), so that
    // its commands are not stale by run: only access control can stop them.
    let mut sensors = bus
        .subscriber::<panto_protocol::Sensors>(&panto_protocol::keys::sensors("r0"), 64)
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    // And the step it waits at: Command(k), Command(k + 1)… would each step it.
    let (epoch, k) = loop {
        if let Some(s) = sensors.recv_timeout(Duration::from_millis(100)) {
            break (s.header.epoch, s.header.seq);
        }
        assert!(Instant::now() < deadline, "the rogue sees no sensor sample");
    };
    // That sample came through the router after the publisher's declaration: the route for
    // the rogue's puts is in place.
    drop(sensors);
    for seq in k..k + count {
        let command = panto_protocol::Command {
            header: panto_protocol::Header::new(seq, 0).in_epoch(epoch),
            current_a: [0.5, -0.5],
            estimate_seq: None,
        };
        publisher.put(&command).unwrap();
        // Paced like a controller, one command per sample.
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn plant_steps(session: &Path, endpoint: &str) -> u64 {
    let client = panto_supervisor::client::Client::connect(
        &panto_supervisor::client::BusOptions {
            config_file: Some(session.to_path_buf()),
            connect: vec![endpoint.to_string()],
            ..Default::default()
        },
        "r0",
    )
    .unwrap();
    // Steps taken on a command: the plant's own braking steps (a robot left moving with no
    // controller alive is braked to rest) are not commands.
    let s = client.stats(Node::Plant).unwrap();
    let braked = s.plant().map_or(0, |c| c.braked_steps);
    s.steps - braked
}

/// Waits (bounded) until the ACL router's log in `dir` shows that the certificate `identity`
/// was refused `what` (e.g. "Put (ingress) on panto/r0/controller/command"): the router logs
/// each decision once per session and key.
fn wait_denied(dir: &Path, identity: &str, what: &str) {
    let subject = format!("CertCommonName({identity})");
    let decision = format!("unauthorized to {what}");
    panto_e2e::wait_for(
        &format!("the router's log shows {identity} refused {what}"),
        Duration::from_secs(20),
        || {
            std::fs::read_to_string(dir.join("router-acl.log"))
                .unwrap_or_default()
                .lines()
                .any(|l| l.contains(&subject) && l.contains(&decision))
        },
    );
}

/// zenohd on a free QUIC port of loopback, in a [`tls_folder`]: its endpoint for clients and
/// the one it listens on. None (after the skip message) without zenohd.
struct TlsRouter {
    zenohd: PathBuf,
    dir: PathBuf,
    ep: String,
    listen: String,
}

impl TlsRouter {
    fn new(tag: &str) -> Option<TlsRouter> {
        let Some(zenohd) = zenohd() else {
            skip_or_fail(panto_e2e::ZENOHD_MISSING);
            return None;
        };
        let port = free_port();
        Some(TlsRouter {
            zenohd,
            dir: tls_folder(tag),
            ep: format!("quic/localhost:{port}"),
            listen: format!("quic/127.0.0.1:{port}"),
        })
    }

    /// The router with `config` (relative to the folder), logging to `log` with access-control
    /// tracing (plus `extra_filter`).
    fn start(&self, config: &str, log: &str, extra_filter: &str) -> Reaped {
        let filter =
            format!("warn,zenoh::net::routing::interceptor::access_control=trace{extra_filter}");
        spawn_logged(
            &self.zenohd,
            &["-c", config, "-l", &self.listen],
            &self.dir,
            &[("RUST_LOG", &filter)],
            log,
        )
    }
}

#[test]
fn acl_stops_a_rogue_torque_command_and_tls_refuses_unknown_certificates() {
    let _guard = panto_e2e::side_by_side();
    let Some(site) = TlsRouter::new("acl") else {
        return;
    };
    let (dir, ep) = (site.dir.clone(), site.ep.clone());
    let supervisor = session_config(&dir, "certs", "supervisor");
    let quic = ",zenoh_link_quic=debug";

    // First without access control (mutual TLS only): the rogue's torques reach the plant,
    // which is what the ACL below must prevent.
    let router = site.start("zenoh/tls/router.json5", "router-tls.log", quic);
    let mut nodes = Vec::new();
    for node in ["plant-sim", "observer", "controller"] {
        let config = format!("zenoh/tls/{node}.json5");
        nodes.push(spawn_logged(
            &binary(node),
            &[
                "--zenoh",
                &config,
                "--connect",
                &ep,
                "--stepping",
                "lockstep",
            ],
            &dir,
            &[],
            &format!("{node}.log"),
        ));
    }
    let status = |dir: &Path| -> serde_json::Value {
        let deadline = Instant::now() + Duration::from_secs(40);
        loop {
            let out = std::process::Command::new(binary("pantograph"))
                .args([
                    "status",
                    "--json",
                    "--zenoh",
                    "zenoh/tls/supervisor.json5",
                    "--connect",
                    &ep,
                ])
                .current_dir(dir)
                .output()
                .unwrap();
            if out.status.success() {
                let s = json(&out);
                if s["alive"].as_array().map_or(0, Vec::len) == 3 {
                    return s;
                }
            }
            assert!(
                Instant::now() < deadline,
                "nodes not alive: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            std::thread::sleep(Duration::from_millis(300));
        }
    };
    status(&dir);
    assert_eq!(plant_steps(&supervisor, &ep), 0);
    rogue_commands(&supervisor, &ep, 20);
    panto_e2e::wait_for(
        "without ACL the rogue's commands step the plant (10 steps)",
        Duration::from_secs(20),
        || plant_steps(&supervisor, &ep) >= 10,
    );
    drop(router);

    // The same nodes, now through the access-controlled router on the same endpoint.
    let router = site.start("zenoh/acl/router.json5", "router-acl.log", quic);
    let s = status(&dir);
    assert!(
        s["stats"].as_array().unwrap().len() == 3,
        "the supervisor may query: {s}"
    );
    let before = plant_steps(&supervisor, &ep);
    rogue_commands(&supervisor, &ep, 20);
    // The rogue's puts reached the router, which refused them; the rest followed on the same
    // link.
    wait_denied(
        &dir,
        "supervisor",
        "Put (ingress) on panto/r0/controller/command",
    );
    // Without the ACL the same commands stepped the plant within this window.
    panto_e2e::observation_window(Duration::from_millis(500));
    let after = plant_steps(&supervisor, &ep);
    assert_eq!(
        before, after,
        "a rogue supervisor session stepped the plant"
    );
    // The legitimate path still works under the ACL: a hold makes the real controller step it.
    let out = std::process::Command::new(binary("pantograph"))
        .args([
            "hold",
            "--zenoh",
            "zenoh/tls/supervisor.json5",
            "--connect",
            &ep,
            "--at",
            "15mm,65mm",
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let deadline = Instant::now() + Duration::from_secs(20);
    while plant_steps(&supervisor, &ep) < after + 1000 {
        assert!(
            Instant::now() < deadline,
            "the controller does not step the plant under the ACL"
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    // TLS: a node whose certificate another CA signed, or that has none, cannot join.
    let rogue_ca = session_config(&dir, "rogue-certs", "observer");
    let plain = dir.join("plain.json5");
    std::fs::write(
        &plain,
        "{ mode: \"client\", connect: { timeout_ms: -1, exit_on_failure: false } }",
    )
    .unwrap();
    let mut intruders = Vec::new();
    for (tag, config) in [("rogue-ca", &rogue_ca), ("no-cert", &plain)] {
        intruders.push(spawn_logged(
            &binary("observer"),
            &[
                "--robot",
                "r1",
                "--zenoh",
                &config.display().to_string(),
                "--connect",
                &ep,
            ],
            &dir,
            &[],
            &format!("observer-{tag}.log"),
        ));
    }
    // Both intruders have tried and been turned away once the router logged the handshakes.
    panto_e2e::wait_for(
        "the router refuses the intruders' handshakes",
        Duration::from_secs(30),
        || {
            std::fs::read_to_string(dir.join("router-acl.log"))
                .is_ok_and(|log| log.contains("invalid peer certificate"))
        },
    );
    let out = std::process::Command::new(binary("pantograph"))
        .args([
            "status",
            "--json",
            "--robot",
            "r1",
            "--zenoh",
            "zenoh/tls/supervisor.json5",
            "--connect",
            &ep,
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    let s = json(&out);
    assert_eq!(
        s["alive"].as_array().map_or(99, Vec::len),
        0,
        "an observer without a valid certificate joined: {s}"
    );
    let log = std::fs::read_to_string(dir.join("router-acl.log")).unwrap();
    assert!(
        log.contains("invalid peer certificate"),
        "the router refused the handshake"
    );
    drop(intruders);
    drop(nodes);
    drop(router);
}

#[test]
fn only_the_supervisors_certificate_may_launch_through_an_agent_and_a_refusal_is_logged() {
    let _guard = panto_e2e::side_by_side();
    let Some(site) = TlsRouter::new("agent-acl") else {
        return;
    };
    let (dir, ep) = (site.dir.clone(), site.ep.clone());
    let _router = site.start("zenoh/acl/router.json5", "router-acl.log", "");
    let state = dir.join("state");
    let _agent = spawn_logged(
        &binary("pantograph"),
        &[
            "agent",
            "--host",
            "robot-pc",
            "--zenoh",
            "zenoh/tls/agent.json5",
            "--connect",
            &ep,
            "--state-dir",
            &state.display().to_string(),
        ],
        &dir,
        &[],
        "agent.log",
    );
    wait_agent_ready(&dir.join("agent.log"));
    std::fs::write(
        dir.join("site.toml"),
        format!(
            r#"robot = "r0"
stepping = "lockstep"

[hosts.robot-pc]
nodes = ["plant-sim", "controller", "observer"]
zenoh = "zenoh/tls/{{node}}.json5"
connect = ["{ep}"]
"#
        ),
    )
    .unwrap();
    let launch = |session: &Path, extra: &[&str]| {
        let session = session.display().to_string();
        let mut args = vec![
            "launch",
            "--manifest",
            "site.toml",
            "--zenoh",
            &session,
            "--connect",
            &ep,
            "--json",
        ];
        args.extend(extra);
        std::process::Command::new(binary("pantograph"))
            .args(&args)
            .current_dir(&dir)
            .output()
            .unwrap()
    };

    // A valid certificate of the deployment, but the observer's: the router drops the query.
    let observer = session_config(&dir, "certs", "observer");
    let out = launch(&observer, &["--timeout-s", "3"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("no reply on panto/agent/robot-pc/launch"),
        "a launch with the observer's certificate: {stderr}"
    );
    wait_denied(
        &dir,
        "observer",
        "Query (ingress) on panto/agent/robot-pc/launch",
    );
    let supervisor = session_config(&dir, "certs", "supervisor");
    // From the supervisor, a launch that does not decode: refused with the reason, counted.
    let bus = panto_bus::Bus::open(&panto_bus::BusOptions {
        config_file: Some(supervisor.clone()),
        connect: vec![ep.clone()],
        ..Default::default()
    })
    .unwrap();
    let key = panto_protocol::keys::agent("robot-pc", panto_protocol::keys::AgentService::Launch);
    let replies = bus
        .get_raw(&key, Some(vec![4, 0, 0xff, 0xff]), Duration::from_secs(10))
        .unwrap();
    let payload = replies
        .first()
        .and_then(|r| r.as_ref().ok())
        .unwrap_or_else(|| panic!("a reply, not {replies:?}"));
    let reply: panto_protocol::AgentReply = panto_protocol::decode(payload).unwrap();
    assert!(
        !reply.accepted && reply.reason.starts_with("request: "),
        "{reply:?}"
    );
    drop(bus);
    let nothing = json(&launch(&supervisor, &["--status"]));
    assert_eq!(
        nothing["hosts"][0]["nodes"].as_array().map(Vec::len),
        Some(0),
        "the refused launches started something: {nothing}"
    );
    assert_eq!(nothing["hosts"][0]["bad_requests"], 1, "{nothing}");

    // The supervisor's: launched over TLS under the ACL, ready, then stopped.
    let launched = json(&launch(&supervisor, &[]));
    let pids: Vec<u32> = ["plant-sim", "controller", "observer"]
        .iter()
        .map(|n| pid_of(&launched, n))
        .collect();
    let stopped = json(&launch(&supervisor, &["--stop"]));
    assert_eq!(
        node_run(&stopped, "observer")["state"],
        "stopped",
        "{stopped}"
    );
    for pid in pids {
        assert!(!panto_e2e::process_exists(pid), "pid {pid} still runs");
    }
}

/// The systemd units start the binaries with flags they accept: each ExecStart, with node.env
/// substituted, is run with `--help` appended (clap rejects an unknown flag before the help).
#[test]
fn systemd_units_use_flags_the_binaries_accept() {
    let dir = deploy_dir().join("systemd");
    let env_text = std::fs::read_to_string(dir.join("node.env")).unwrap();
    let env: Vec<(String, String)> = env_text
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let mut checked = 0;
    for unit in [
        "panto-plant-sim",
        "panto-controller",
        "panto-observer",
        "panto-agent",
        "zenohd",
    ] {
        let text = std::fs::read_to_string(dir.join(format!("{unit}.service"))).unwrap();
        assert!(text.contains("\nRestart="), "{unit}: no restart policy");
        let exec = text
            .lines()
            .find_map(|l| l.strip_prefix("ExecStart="))
            .unwrap_or_else(|| panic!("{unit}: no ExecStart"));
        let mut words: Vec<String> = exec.split_whitespace().map(str::to_string).collect();
        for w in &mut words {
            for (k, v) in &env {
                *w = w.replace(&format!("${{{k}}}"), v);
            }
            assert!(!w.contains('$'), "{unit}: {w} is not set in node.env");
        }
        let name = words[0].rsplit('/').next().unwrap().to_string();
        let program = if name == "zenohd" {
            match zenohd() {
                Some(p) => p,
                None => continue,
            }
        } else {
            binary(&name)
        };
        let out = std::process::Command::new(&program)
            .args(&words[1..])
            .arg("--help")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{unit}: {exec}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        checked += 1;
    }
    assert!(checked >= 4);
}
