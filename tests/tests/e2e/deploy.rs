//! Deployment tests: the stack across hosts made of network namespaces (zenohd on A with
//! plant-sim and controller, the observer on B, the supervisor on C): over plain TCP (router
//! restart, the live view through the router, a slow link to the observer, a stuck
//! subscriber) and over mutual TLS with the access control generated from the manifest (the
//! host agents launch, restart and stop). The attacks on a secured deployment are attack.rs.
//!
//! They need root (ip netns) and the zenoh project's `zenohd`; without them they skip with a
//! message, unless PANTOGRAPH_REQUIRE_DEPLOY=1 (.ci/run installs both and sets it).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use panto_e2e::netns::{self, DelayRelay, Hosts, A_TO_B, A_TO_C};
use panto_e2e::{binary, deploy_dir, pantograph, skip_or_fail, zenohd};
use panto_model::Config;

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

/// Three hosts with zenohd on A, ready for a manifest.
struct Site {
    hosts: Hosts,
    dir: PathBuf,
    zenohd: PathBuf,
    router: usize,
    router_starts: usize,
    /// zenohd's configuration (relative to `dir` when secured).
    router_config: String,
    /// How the supervisor on C reaches the router: `--connect` and, secured, `--tls`.
    session: Vec<String>,
}

/// The supervisor on C reaches the router at A's address on the A–C link.
fn router_from_c() -> String {
    format!("tcp/{A_TO_C}:7447")
}

/// The secured manifest of the three hosts: plant-sim and controller on A (with zenohd), the
/// observer on B, the supervisor on C; every host with its own certificates folder.
fn secured_manifest(extra: &str) -> String {
    format!(
        r#"robot = "r0"
stepping = "lockstep"
robot_config = "robot.toml"
case = "task-dob"

[hosts.a]
nodes = ["zenohd", "plant-sim", "controller"]
router_zenoh = "acl-router.json5"
tls = "certs/a"
connect = ["quic/localhost:7447"]

[hosts.b]
nodes = ["observer"]
tls = "certs/b"
connect = ["quic/{A_TO_B}:7447"]

[hosts.c]
tls = "certs/c"
connect = ["quic/{A_TO_C}:7447"]
roles = ["supervisor"]
{extra}"#
    )
}

impl Site {
    /// Over plain TCP: zenohd with deploy/zenoh/insecure-router.json5.
    fn new(tag: &str) -> Option<Site> {
        let config = deploy_dir()
            .join("zenoh/insecure-router.json5")
            .display()
            .to_string();
        Site::with_router(
            tag,
            config,
            vec!["--connect".into(), router_from_c()],
            |_| {},
        )
    }

    /// Over mutual TLS with access control, as a user secures the deployment: `pantograph
    /// certs` and `pantograph acl` from `manifest` (written to site.toml with the robot's
    /// configuration), zenohd on A with the generated router configuration.
    fn secured(tag: &str, config: &Config, manifest: &str) -> Option<Site> {
        let manifest = manifest.to_string();
        let config = toml::to_string(config).unwrap();
        Site::with_router(
            tag,
            "acl-router.json5".into(),
            vec![
                "--tls".into(),
                "certs/c".into(),
                "--connect".into(),
                format!("quic/{A_TO_C}:7447"),
            ],
            move |dir| {
                std::fs::write(dir.join("site.toml"), &manifest).unwrap();
                std::fs::write(dir.join("robot.toml"), &config).unwrap();
                std::fs::write(dir.join("acl-router.json5"), "{}").unwrap();
                panto_e2e::secure::certs(dir, &["site.toml"], "certs");
                panto_e2e::secure::acl_router(
                    dir,
                    &["site.toml"],
                    "certs",
                    "a",
                    "acl-router.json5",
                );
            },
        )
    }

    fn with_router(
        tag: &str,
        router_config: String,
        session: Vec<String>,
        prepare: impl FnOnce(&Path),
    ) -> Option<Site> {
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
        let dir = scratch(tag);
        prepare(&dir);
        let mut site = Site {
            hosts,
            dir,
            zenohd,
            router: 0,
            router_starts: 0,
            router_config,
            session,
        };
        site.start_router();
        Some(site)
    }

    /// zenohd on A.
    fn start_router(&mut self) {
        let log = self.dir.join(format!("zenohd-{}.log", self.router_starts));
        self.router_starts += 1;
        let a = self.hosts.a.clone();
        let zenohd = self.zenohd.clone();
        let config = self.router_config.clone();
        self.router = self
            .hosts
            .spawn(&a, &zenohd, &["-c", &config], &self.dir, &[], &log);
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
        let client = deploy_dir().join("zenoh/insecure-client.json5");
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

    /// `pantograph <args> --json` with the site's session (`--connect`, and `--tls` when
    /// secured) run on host C.
    fn supervisor(&self, args: &[&str], timeout: Duration) -> serde_json::Value {
        let mut all: Vec<&str> = args.to_vec();
        all.push("--json");
        all.extend(self.session.iter().map(String::as_str));
        json(&self.hosts.run(
            &self.hosts.c,
            &binary("pantograph"),
            &all,
            &self.dir,
            timeout,
        ))
    }

    /// Waits (bounded) until `status` on C lists all three nodes alive and answering (a node
    /// killed over QUIC keeps its token until the router's lease for it runs out, and does
    /// not answer); returns that status.
    fn wait_all_alive(&self, within: Duration) -> serde_json::Value {
        let deadline = Instant::now() + within;
        let mut args = vec!["status", "--json"];
        args.extend(self.session.iter().map(String::as_str));
        loop {
            let out = self.hosts.run(
                &self.hosts.c,
                &binary("pantograph"),
                &args,
                &self.dir,
                Duration::from_secs(20),
            );
            if out.status.success() {
                let status = json(&out);
                let alive = status["alive"].as_array().map_or(0, Vec::len);
                let answering = status["stats"].as_array().map_or(0, Vec::len);
                if alive == 3 && answering == 3 {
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

/// The host agents over mutual TLS with the access control generated from the manifest: each
/// agent presents its host's certificate (agent-<host>) and gives its nodes theirs
/// (<robot>-<node>); the supervisor's on C launches, restarts follow the policy, and a stop
/// leaves nothing.
#[test]
fn agents_launch_the_manifest_from_the_supervisor_host_restart_by_policy_and_stop_everything() {
    let _guard = panto_e2e::side_by_side();
    let manifest = secured_manifest(
        "\n[hosts.a.policy.controller]\nrestart = \"on-failure\"\nbackoff_s = 0.5\n",
    );
    let Some(mut site) = Site::secured("ag", &config(3.0), &manifest) else {
        return;
    };
    let path = site.dir.join("site.toml").display().to_string();
    // An agent on each host that runs nodes, a client of the router on A over TLS with its
    // host's certificates, started as a user would.
    let pg = binary("pantograph");
    let (a, b, c) = (
        site.hosts.a.clone(),
        site.hosts.b.clone(),
        site.hosts.c.clone(),
    );
    let mut logs = Vec::new();
    for (name, ns, ep) in [
        ("a", &a, "quic/localhost:7447".to_string()),
        ("b", &b, format!("quic/{A_TO_B}:7447")),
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
                "--tls",
                &format!("certs/{name}"),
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
        panto_e2e::secure::wait_agent_ready(log);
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
    // The launched loop runs: a hold steps the plant through the controller (tracking is
    // the three-host test's; over QUIC with access control a lockstep step costs about 1 ms
    // here, so one circle, after the restart, is enough).
    let mut hold = vec!["hold"];
    hold.extend(site.session.iter().map(String::as_str));
    let out = site
        .hosts
        .run(&c, &pg, &hold, &site.dir, Duration::from_secs(30));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    panto_e2e::wait_for("the launched loop steps", Duration::from_secs(30), || {
        let status = site.supervisor(&["status"], t);
        status["stats"]
            .as_array()
            .and_then(|s| s.iter().find(|s| s["node"] == "plant"))
            .is_some_and(|p| p["steps"].as_u64().unwrap_or(0) >= 1000)
    });
    let circle = ["circle", "--diameter", "100um", "--turns", "1.25", "--wait"];

    // restart = "on-failure": a SIGKILLed controller is started again by its agent, which a
    // follower of its log on C sees as it happens.
    let mut controller_log = vec!["logs", "--host", "a", "--node", "controller"];
    controller_log.extend(site.session.iter().map(String::as_str));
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
    // Over QUIC the killed controller's token and queryables stay at the router until its
    // lease runs out (10 s); the restarted one waits for them to go, then answers.
    site.wait_all_alive(Duration::from_secs(60));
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

/// The shipped units are secure by default and hardened: TLS for every node and the agent,
/// the router with access control under a user of its own (the nodes cannot read its key),
/// no privilege gained, the system read-only, bounded memory and tasks, realtime limits only
/// where the inner loop runs.
#[test]
fn systemd_units_run_tls_hardened_with_realtime_only_where_the_loop_runs() {
    let dir = deploy_dir().join("systemd");
    let env = std::fs::read_to_string(dir.join("node.env")).unwrap();
    assert!(
        env.contains("\nPANTO_CONNECT=quic/"),
        "node.env: the router over QUIC"
    );
    for (unit, user, realtime) in [
        ("panto-plant-sim", "pantograph", true),
        ("panto-controller", "pantograph", true),
        ("panto-agent", "pantograph", true),
        ("panto-observer", "pantograph", false),
        ("zenohd", "zenohd", false),
    ] {
        let text = std::fs::read_to_string(dir.join(format!("{unit}.service"))).unwrap();
        let has = |line: &str| text.lines().any(|l| l.trim() == line);
        let set = |key: &str| text.lines().any(|l| l.starts_with(&format!("{key}=")));
        assert!(has(&format!("User={user}")), "{unit}: runs as {user}");
        for line in [
            "NoNewPrivileges=yes",
            "ProtectSystem=strict",
            "ProtectHome=yes",
            "PrivateTmp=yes",
        ] {
            assert!(has(line), "{unit}: {line}");
        }
        assert!(set("MemoryMax") && set("TasksMax"), "{unit}: bounded");
        assert_eq!(set("LimitRTPRIO"), realtime, "{unit}: realtime limits");
        let exec = text
            .lines()
            .find_map(|l| l.strip_prefix("ExecStart="))
            .unwrap();
        if unit == "zenohd" {
            let config = exec.split_whitespace().nth(2).unwrap();
            let shipped = config.replace("/etc/pantograph/", "");
            let text = std::fs::read_to_string(deploy_dir().join(&shipped)).unwrap();
            assert!(
                panto_bus::session::access_control_enabled(&text).unwrap(),
                "{unit}: {shipped} has access control"
            );
        } else {
            assert!(exec.contains("--tls ${PANTO_TLS}"), "{unit}: TLS: {exec}");
            assert!(!exec.contains("--insecure"), "{unit}: {exec}");
        }
    }
}
