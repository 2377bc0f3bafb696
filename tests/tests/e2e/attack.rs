//! Attacks on every way in, against the real processes: what a user looking around and what a
//! holder of one identity can try, on a plain network (the rule every node and agent applies:
//! only a query of its own key with a well-formed request acts) and on a secured one (mutual
//! TLS, identities from `pantograph certs`, the allow-list from `pantograph acl`).
//!
//! Each attack is a row of a table the test prints: what was tried, by whom, and whether it was
//! refused; the test fails naming every row that was not. They need zenohd (the test command
//! builds it) and, for the plain network, Python's eclipse-zenoh (a user's client).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use panto_e2e::secure::{self, pantograph_in, spawn_logged};
use panto_e2e::{binary, deploy_dir, skip_or_fail, spawn_lines, wait_for, wait_line, zenohd};
use panto_protocol::keys::{self, AgentService};
use panto_protocol::{
    decode, encode, Ack, AgentLaunch, AgentReply, AgentStatus, AgentStop, BundleFile, CircleParams,
    ConfigReply, ConfigRequest, ControllerStatus, Header, Measurement, Node, PathPart, PathRequest,
    ResetRequest, TrajectoryCommand, TrajectoryRequest,
};

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("panto-attack-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The attacks tried and whether each was refused.
#[derive(Default)]
struct Tally {
    rows: Vec<(String, bool, String)>,
}

impl Tally {
    fn check(&mut self, what: impl Into<String>, refused: bool, detail: impl Into<String>) {
        self.rows.push((what.into(), refused, detail.into()));
    }

    /// Prints the table and fails naming every attack that got through.
    fn finish(self, suite: &str) {
        let passed: Vec<_> = self.rows.iter().filter(|r| !r.1).collect();
        eprintln!(
            "{suite}: {} attacks tried, {} refused",
            self.rows.len(),
            self.rows.len() - passed.len()
        );
        for (what, refused, detail) in &self.rows {
            eprintln!(
                "  {} {what}{}",
                if *refused { "refused " } else { "PASSED  " },
                if detail.is_empty() {
                    String::new()
                } else {
                    format!(": {detail}")
                }
            );
        }
        assert!(
            passed.is_empty(),
            "{} attack(s) got through: {:#?}",
            passed.len(),
            passed
        );
    }
}

/// Whether a reply on an acting key refused (an Ack, a ConfigReply or an AgentReply that was
/// not accepted); the reason.
fn refusal(key: &str, payload: &[u8]) -> (bool, String) {
    if key.contains("/@agent/") {
        return match decode::<AgentReply>(payload) {
            Ok(r) => (!r.accepted, r.reason),
            Err(e) => (true, format!("not a reply: {e}")),
        };
    }
    if key.ends_with("/config") {
        return match decode::<ConfigReply>(payload) {
            Ok(r) => (!r.accepted, r.reason),
            Err(e) => (true, format!("not a reply: {e}")),
        };
    }
    match decode::<Ack>(payload) {
        Ok(a) => (!a.accepted, a.reason),
        Err(e) => (true, format!("not a reply: {e}")),
    }
}

/// Keys whose queryables act (every other queryable only reads).
fn acts(key: &str) -> bool {
    key.ends_with("/reset")
        || key.ends_with("/trajectory")
        || key.ends_with("/path")
        || key.ends_with("/config")
        || key.ends_with("/launch")
        || key.ends_with("/stop")
}

/// What a user looking around types: every wildcard form of the stack's keys and of one agent
/// key (each chunk replaced by `*` and by `**`).
fn wildcards(host: &str) -> Vec<String> {
    let mut out: Vec<String> = [
        "panto/**",
        "**",
        "panto/*/*/*",
        "panto/r0/**",
        "panto/r0/*/reset",
        "panto/r0/controller/*",
        "panto/*/controller/trajectory",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    out.push(format!("panto/*/{host}/*"));
    for service in [AgentService::Launch, AgentService::Stop] {
        let key = keys::agent(host, service);
        let chunks: Vec<&str> = key.split('/').collect();
        for i in 0..chunks.len() {
            for wild in ["*", "**"] {
                let mut c = chunks.clone();
                c[i] = wild;
                out.push(c.join("/"));
            }
        }
    }
    out.sort();
    out.dedup();
    out
}

/// The acting keys of robot r0 and of the agent of `host`, asked literally.
fn acting_keys(hosts: &[&str]) -> Vec<String> {
    let mut out = vec![keys::trajectory("r0"), keys::path("r0"), keys::config("r0")];
    out.extend(Node::ALL.iter().map(|&n| keys::reset("r0", n)));
    for host in hosts {
        out.push(keys::agent(host, AgentService::Launch));
        out.push(keys::agent(host, AgentService::Stop));
    }
    out
}

fn controller_status(bus: &panto_bus::Bus) -> ControllerStatus {
    match bus
        .get::<Ack, ControllerStatus>(&keys::status("r0"), None, Duration::from_secs(5))
        .unwrap()
    {
        panto_bus::Answer::Replies(r) => r.into_iter().next().unwrap().unwrap(),
        panto_bus::Answer::Unmatched => panic!("no controller status"),
    }
}

fn agent_status(bus: &panto_bus::Bus, host: &str) -> AgentStatus {
    let key = keys::agent(host, AgentService::Status);
    match bus
        .get::<AgentStop, AgentReply>(&key, None, Duration::from_secs(5))
        .unwrap()
    {
        panto_bus::Answer::Replies(r) => r.into_iter().next().unwrap().unwrap().status,
        panto_bus::Answer::Unmatched => panic!("no agent {host}"),
    }
}

/// The pid of every node an agent runs.
fn pids(status: &AgentStatus) -> Vec<(String, Option<u32>, String)> {
    status
        .nodes
        .iter()
        .map(|n| (n.node.clone(), n.pid, n.state.name().to_string()))
        .collect()
}

/// The robot goes on as it went: still on the circle it was given (same run, same start, the
/// same measurement), further along (waited for, bounded: a loaded router slows the loop).
fn still_on_its_circle(
    tally: &mut Tally,
    bus: &panto_bus::Bus,
    before: &ControllerStatus,
    what: &str,
) {
    let mut now = controller_status(bus);
    let same = |now: &ControllerStatus| {
        now.motion == panto_protocol::MotionState::Moving
            && now.start_seq == before.start_seq
            && now.header.epoch == before.header.epoch
            && now.measurement == before.measurement
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    while same(&now) && now.header.seq <= before.header.seq && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
        now = controller_status(bus);
    }
    tally.check(
        format!("{what}: the circle went on, nothing reset, moved or reconfigured"),
        same(&now) && now.header.seq > before.header.seq,
        format!(
            "{:?} start {:?} seq {} → {:?} start {:?} seq {}",
            before.motion,
            before.start_seq,
            before.header.seq,
            now.motion,
            now.start_seq,
            now.header.seq
        ),
    );
}

/// On a network without access control (an insecure router, an agent told `--insecure`), what a
/// user types to look around, from a plain Python zenoh client: `get` on `panto/**` and on every
/// wildcard form of the keys, with no payload, and the agents' keys wildcarded with a valid stop
/// request. The circle goes on, nothing is reset, nothing stopped or started, and each acting
/// queryable that was reached said why it refused.
#[test]
fn on_a_plain_network_a_look_around_resets_nothing_and_stops_nothing() {
    if !panto_e2e::python_has(
        "zenoh",
        "PANTOGRAPH_REQUIRE_PYTHON_ZENOH",
        "pip install eclipse-zenoh==1.10.2",
    ) {
        return;
    }
    let _guard = panto_e2e::side_by_side();
    let Some(zenohd) = zenohd() else {
        skip_or_fail(panto_e2e::ZENOHD_MISSING);
        return;
    };
    let dir = scratch("plain");
    let ep = panto_runtime::process::free_endpoint().unwrap();
    let config = deploy_dir().join("zenoh/insecure-router.json5");
    let _router = secure::router(
        &zenohd,
        &dir,
        &config.display().to_string(),
        &ep,
        "router.log",
        "warn",
    );
    let (_agent, lines) = spawn_lines(
        std::process::Command::new(binary("pantograph"))
            .args([
                "agent",
                "--host",
                "a",
                "--insecure",
                "--connect",
                &ep,
                "--state-dir",
            ])
            .arg(dir.join("state"))
            .current_dir(&dir),
    );
    wait_line(
        &lines,
        "the agent's ready line",
        Duration::from_secs(30),
        |l| l.contains("ready on panto/@agent/a/"),
    );
    std::fs::write(
        dir.join("site.toml"),
        format!("robot = \"r0\"\nstepping = \"lockstep\"\n\n[hosts.a]\nnodes = [\"plant-sim\", \"observer\", \"controller\"]\nconnect = [\"{ep}\"]\n"),
    )
    .unwrap();
    pantograph_in(
        &dir,
        &[
            "launch",
            "--manifest",
            "site.toml",
            "--connect",
            &ep,
            "--timeout-s",
            "60",
        ],
    );
    let bus = panto_bus::Bus::open(&panto_bus::BusOptions {
        mode: Some("client".into()),
        connect: vec![ep.clone()],
        ..Default::default()
    })
    .unwrap();
    let launched = pids(&agent_status(&bus, "a"));
    pantograph_in(
        &dir,
        &[
            "circle",
            "--diameter",
            "100um",
            "--turns",
            "100",
            "--connect",
            &ep,
        ],
    );
    wait_for("the circle under way", Duration::from_secs(30), || {
        let s = controller_status(&bus);
        s.motion == panto_protocol::MotionState::Moving
            && s.start_seq.is_some_and(|k| s.header.seq > k + 100)
    });
    let before = controller_status(&bus);

    // The user's look around: a plain eclipse-zenoh client, no payload; and the agents' keys
    // wildcarded with a well-formed stop (stop everything) as payload.
    let stop = encode(&AgentStop {
        header: Header::new(0, 0),
        nodes: vec![],
    });
    let hex: String = stop.iter().map(|b| format!("{b:02x}")).collect();
    let mut selectors: Vec<String> = wildcards("a")
        .into_iter()
        .map(|s| format!("{s}="))
        .collect();
    selectors.extend(acting_keys(&["a"]).into_iter().map(|k| format!("{k}=")));
    selectors.extend(
        ["panto/@agent/*/stop", "panto/@agent/a/*", "panto/@agent/**"]
            .iter()
            .map(|s| format!("{s}={hex}")),
    );
    // A well-formed start of a path upload on the controller's keys wildcarded.
    let begin: String = encode(&path_begin())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    selectors.extend(
        [
            "panto/r0/controller/*",
            "panto/*/controller/path",
            "panto/**",
        ]
        .iter()
        .map(|s| format!("{s}={begin}")),
    );
    let script = r#"
import json, sys, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
out = {}
with zenoh.open(conf) as s:
    for arg in sys.argv[2:]:
        sel, hexed = arg.rsplit("=", 1)
        kw = {"payload": bytes.fromhex(hexed)} if hexed else {}
        out[arg] = [
            {"key": str(r.ok.key_expr), "payload": r.ok.payload.to_bytes().hex()} if r.ok is not None
            else {"error": r.err.payload.to_string()}
            for r in s.get(sel, timeout=2.0, **kw)
        ]
print(json.dumps(out))
"#;
    let mut args = vec!["-c".to_string(), script.to_string(), ep.clone()];
    args.extend(selectors.iter().cloned());
    let out = panto_e2e::wait_output(
        std::process::Command::new("python3")
            .args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
        Duration::from_secs(120),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let answers: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();

    let mut tally = Tally::default();
    let mut answered_reads = 0;
    for (selector, replies) in answers.as_object().unwrap() {
        for reply in replies.as_array().unwrap() {
            let Some(key) = reply["key"].as_str() else {
                continue;
            };
            if !acts(key) {
                answered_reads += 1;
                continue;
            }
            let bytes: Vec<u8> = (0..reply["payload"].as_str().unwrap().len() / 2)
                .map(|i| {
                    u8::from_str_radix(&reply["payload"].as_str().unwrap()[2 * i..2 * i + 2], 16)
                        .unwrap()
                })
                .collect();
            let (refused, reason) = refusal(key, &bytes);
            let named = reason.starts_with("key: ") || reason.starts_with("request: ");
            tally.check(
                format!("get {selector:?} reached {key}"),
                refused && named,
                reason,
            );
        }
    }
    // `panto/**` reaches every read-only queryable of the robot, as before.
    let all = answers["panto/**="].as_array().unwrap();
    assert!(
        all.len() >= 10,
        "panto/** reached {} queryables: {all:?}",
        all.len()
    );
    assert!(answered_reads > 0);
    still_on_its_circle(&mut tally, &bus, &before, "after the look around");
    let after = pids(&agent_status(&bus, "a"));
    tally.check(
        "the agent's nodes after the look around: none stopped or started",
        after == launched,
        format!("{launched:?} → {after:?}"),
    );
    tally.finish("plain network");
    pantograph_in(
        &dir,
        &[
            "launch",
            "--manifest",
            "site.toml",
            "--connect",
            &ep,
            "--stop",
        ],
    );
}

/// The first part of a path upload: what a rogue would send.
fn path_begin() -> PathRequest {
    PathRequest {
        header: Header::new(0, 0),
        upload: 1,
        part: PathPart::Begin {
            period_s: 1e-3,
            points: 10,
        },
    }
}

/// A TrajectoryRequest holding the end effector at `at`: what a rogue would send.
fn hold(at: [f64; 2]) -> Vec<u8> {
    encode(&TrajectoryRequest {
        header: Header::new(0, 0),
        command: TrajectoryCommand::Hold { position_m: at },
    })
}

/// One identity's session and the folder of its certificates.
struct Identity {
    name: &'static str,
    bus: panto_bus::Bus,
}

/// The secured deployment of the attack: zenohd with the generated allow-list on a loopback
/// QUIC port; agents on hosts a (plant-sim, controller) and b (observer), launched by the
/// supervisor; host c holds the supervisor's and the viewer's certificates, a the REST
/// bridge's. A second robot, r1, is in the manifests (its certificates and rules exist) but
/// does not run.
const R0: &str = r#"robot = "r0"
stepping = "lockstep"
robot_config = "robot.toml"

[hosts.a]
nodes = ["zenohd", "plant-sim", "controller"]
router_zenoh = "acl-router.json5"
tls = "certs/a"
connect = ["EP"]
roles = ["rest"]

[hosts.b]
nodes = ["observer"]
tls = "certs/b"
connect = ["EP"]

[hosts.c]
tls = "certs/c"
connect = ["EP"]
roles = ["supervisor", "viewer"]
"#;

fn rest_get(port: u16, path: &str) -> serde_json::Value {
    let out = std::process::Command::new("curl")
        .args([
            "-sS",
            "--max-time",
            "10",
            &format!("http://127.0.0.1:{port}/{path}"),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "curl {path}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null)
}

#[test]
fn under_the_generated_acl_no_identity_gets_what_its_role_does_not_need() {
    let _guard = panto_e2e::side_by_side();
    let Some(zenohd) = zenohd() else {
        skip_or_fail(panto_e2e::ZENOHD_MISSING);
        return;
    };
    let dir = scratch("acl");
    let port = secure::free_udp_port();
    let ep = format!("quic/localhost:{port}");
    std::fs::write(dir.join("r0.toml"), R0.replace("EP", &ep)).unwrap();
    let config = panto_model::Config::default_config().unwrap();
    std::fs::write(dir.join("robot.toml"), toml::to_string(&config).unwrap()).unwrap();
    let r1 = R0
        .replace("robot = \"r0\"", "robot = \"r1\"")
        .replace("\"zenohd\", ", "")
        .replace("router_zenoh = \"acl-router.json5\"\n", "")
        .replace("roles = [\"rest\"]\n", "")
        .replace(
            "roles = [\"supervisor\", \"viewer\"]\n",
            "roles = [\"supervisor\"]\n",
        )
        .replace("EP", &ep);
    std::fs::write(dir.join("r1.toml"), r1).unwrap();
    let manifests = ["r0.toml", "r1.toml"];
    secure::certs(&dir, &manifests, "certs");
    secure::acl_router(&dir, &manifests, "certs", "a", "acl-router.json5");
    let _router = secure::router(
        &zenohd,
        &dir,
        "acl-router.json5",
        &format!("quic/127.0.0.1:{port}"),
        "router.log",
        "warn,zenoh_link_quic=debug",
    );
    let mut agents = Vec::new();
    for host in ["a", "b"] {
        let log = format!("agent-{host}.log");
        agents.push(spawn_logged(
            &binary("pantograph"),
            &[
                "agent",
                "--host",
                host,
                "--tls",
                &format!("certs/{host}"),
                "--connect",
                &ep,
                "--state-dir",
                &format!("state-{host}"),
            ],
            &dir,
            &[],
            &log,
        ));
        secure::wait_agent_ready(&dir.join(log));
    }
    let sup = ["--tls", "certs/c", "--connect", &ep];
    pantograph_in(
        &dir,
        &[
            &["launch", "--manifest", "r0.toml", "--timeout-s", "60"][..],
            &sup,
        ]
        .concat(),
    );

    // Every identity of the deployment, each in a session of its own.
    let certs = |host: &str| dir.join("certs").join(host);
    let ids: Vec<Identity> = [
        ("agent-a", "a"),
        ("agent-b", "b"),
        ("r0-plant-sim", "a"),
        ("r0-controller", "a"),
        ("r0-observer", "b"),
        ("rest", "a"),
        ("viewer", "c"),
        ("supervisor", "c"),
    ]
    .into_iter()
    .map(|(name, host)| Identity {
        name,
        bus: secure::session(certs(host), name, &ep),
    })
    .collect();
    let of = |name: &str| &ids.iter().find(|i| i.name == name).unwrap().bus;
    let supervisor = of("supervisor");
    let agents_before = [
        pids(&agent_status(supervisor, "a")),
        pids(&agent_status(supervisor, "b")),
    ];
    let mut tally = Tally::default();

    // At rest, the plant waits at its step for Command(k): a torque put by anyone but the
    // controller's certificate is dropped at the router; the controller's own steps it (the
    // proof that the same put would have reached it).
    let client = panto_supervisor::client::Client::connect(
        &panto_bus::BusOptions {
            mode: Some("client".into()),
            connect: vec![ep.clone()],
            tls: Some(panto_bus::TlsIdentity {
                dir: certs("c"),
                name: "supervisor".into(),
            }),
            ..Default::default()
        },
        "r0",
    )
    .unwrap();
    let plant_steps = || client.stats(Node::Plant).unwrap().steps;
    let at_rest = plant_steps();
    for rogue in [
        "supervisor",
        "r0-plant-sim",
        "r0-observer",
        "agent-a",
        "viewer",
        "rest",
    ] {
        rogue_commands(of(rogue), supervisor, 10);
    }
    panto_e2e::observation_window(Duration::from_millis(500));
    let after_rogues = plant_steps();
    tally.check(
        "torques on panto/r0/controller/command from supervisor, r0-plant-sim, r0-observer, agent-a, viewer, rest",
        after_rogues == at_rest,
        format!("plant steps {at_rest} → {after_rogues}"),
    );
    rogue_commands(of("r0-controller"), supervisor, 10);
    wait_for(
        "the controller's own certificate steps the plant",
        Duration::from_secs(10),
        || plant_steps() >= at_rest + 5,
    );

    // A long circle, then every identity tries what it should not, while it runs.
    pantograph_in(
        &dir,
        &[
            &["circle", "--diameter", "100um", "--turns", "100"][..],
            &sup,
        ]
        .concat(),
    );
    wait_for("the circle under way", Duration::from_secs(30), || {
        let s = controller_status(supervisor);
        s.motion == panto_protocol::MotionState::Moving
            && s.start_seq.is_some_and(|k| s.header.seq > k + 100)
    });
    let before = controller_status(supervisor);

    // 1. Wildcards and empty requests, from every identity. A non-supervisor gets no reply from
    // an acting key, and none from an agent at all; the supervisor's wildcards pass no rule, and
    // its literal empty requests are refused by the queryables themselves.
    let mut queries: Vec<(String, Option<Vec<u8>>)> =
        wildcards("a").into_iter().map(|s| (s, None)).collect();
    queries.extend(acting_keys(&["a", "b"]).into_iter().map(|k| (k, None)));
    let asked = ask_all(&ids, &queries);
    for (id, answers) in ids.iter().zip(asked) {
        for ((selector, _), replies) in queries.iter().zip(answers) {
            let literal = !selector.contains('*');
            let mut problems = Vec::new();
            for reply in &replies {
                let key = reply.key.clone().unwrap_or_default();
                if !(acts(&key) || key.contains("/@agent/")) {
                    continue;
                }
                let (refused, reason) = refusal(&key, reply.payload.as_deref().unwrap_or_default());
                if id.name != "supervisor" {
                    problems.push(format!("{key} answered: {reason}"));
                } else if !(literal && refused && reason.starts_with("request: no payload")) {
                    problems.push(format!("{key}: {reason}"));
                }
            }
            if id.name == "supervisor" && literal && replies.len() != 1 {
                problems.push(format!("{} replies, not one refusal", replies.len()));
            }
            tally.check(
                format!("{}: get {selector} (no payload)", id.name),
                problems.is_empty(),
                problems.join("; "),
            );
        }
    }
    still_on_its_circle(&mut tally, supervisor, &before, "after the wildcards");

    let loaded = panto_supervisor::manifest::Loaded::read(&dir.join("r0.toml")).unwrap();
    let part = loaded
        .host_parts()
        .unwrap()
        .into_iter()
        .find(|p| p.host == "a")
        .unwrap();

    // 2. Motion, configuration, resets and stops, well formed, from every identity but the
    // supervisor's, on the literal keys and wildcarded: nothing is answered, nothing moves.
    let reset = encode(&ResetRequest {
        header: Header::new(0, 0),
        seed: 2,
        position_m: None,
        measurement: None,
        dob: None,
    });
    let joint = encode(&ConfigRequest {
        measurement: Some(Measurement::Joint),
        ..ConfigRequest::unchanged()
    });
    let stop_all = encode(&AgentStop {
        header: Header::new(0, 0),
        nodes: vec![],
    });
    let circle = encode(&TrajectoryRequest {
        header: Header::new(0, 0),
        command: TrajectoryCommand::Circle(CircleParams {
            center_m: [0.015, 0.065],
            radius_m: 5e-5,
            period_s: 2.0,
            turns: 1.0,
            ramp_s: 0.5,
        }),
    });
    let mut commands: Vec<(String, Option<Vec<u8>>)> = Vec::new();
    for key in [
        keys::trajectory("r0"),
        "panto/r0/controller/*".into(),
        "panto/*/controller/trajectory".into(),
    ] {
        commands.push((key.clone(), Some(hold([0.016, 0.066]))));
        commands.push((key, Some(circle.clone())));
    }
    commands.push((keys::path("r0"), Some(encode(&path_begin()))));
    commands.push(("panto/r0/controller/*".into(), Some(encode(&path_begin()))));
    commands.push((keys::config("r0"), Some(joint)));
    for node in Node::ALL {
        commands.push((keys::reset("r0", node), Some(reset.clone())));
    }
    commands.push(("panto/r0/*/reset".into(), Some(reset)));
    for host in ["a", "b"] {
        commands.push((
            keys::agent(host, AgentService::Stop),
            Some(stop_all.clone()),
        ));
    }
    commands.push(("panto/@agent/*/stop".into(), Some(stop_all)));
    commands.push((keys::agent("a", AgentService::Launch), Some(encode(&part))));
    let others: Vec<&Identity> = ids.iter().filter(|i| i.name != "supervisor").collect();
    let asked = ask_all(&others, &commands);
    for (id, answers) in others.iter().zip(asked) {
        for ((selector, _), replies) in commands.iter().zip(answers) {
            tally.check(
                format!("{}: a well-formed request on {selector}", id.name),
                replies.is_empty(),
                format!("{} replies", replies.len()),
            );
        }
    }
    still_on_its_circle(
        &mut tally,
        supervisor,
        &before,
        "after the requests of the other identities",
    );
    for (host, before) in ["a", "b"].iter().zip(&agents_before) {
        let now = pids(&agent_status(supervisor, host));
        tally.check(
            format!("agent {host}'s nodes: none stopped or started"),
            &now == before,
            format!("{before:?} → {now:?}"),
        );
    }

    // 3. r0's plant certificate cannot be robot r1's plant: its samples and token are dropped.
    // r1's own certificate, the same way, is seen (the proof that r1 would be visible).
    let r1_plant = |identity: &str, log: &str| {
        spawn_logged(
            &binary("plant-sim"),
            &[
                "--robot",
                "r1",
                "--stepping",
                "lockstep",
                "--mode",
                "client",
                "--tls",
                "certs/a",
                "--identity",
                identity,
                "--connect",
                &ep,
            ],
            &dir,
            &[],
            log,
        )
    };
    let r1 = client.for_robot("r1");
    let mut r1_sensors = r1
        .bus
        .subscriber::<panto_protocol::Sensors>(&keys::sensors("r1"), 64)
        .unwrap();
    let rogue = r1_plant("r0-plant-sim", "r1-rogue-plant.log");
    panto_e2e::observation_window(Duration::from_millis(1500));
    let seen = r1_sensors.recv_timeout(Duration::from_millis(10)).is_some()
        || !r1.alive().unwrap().is_empty();
    tally.check(
        "r0-plant-sim publishing as robot r1 (sensors, liveliness)",
        !seen,
        "",
    );
    drop(rogue);
    let _r1_plant = r1_plant("r1-plant-sim", "r1-plant.log");
    wait_for("r1's own plant is seen", Duration::from_secs(20), || {
        r1_sensors
            .recv_timeout(Duration::from_millis(100))
            .is_some()
            && r1.alive().unwrap().contains(&Node::Plant)
    });

    // 4. Agent a's certificate cannot serve host b's keys: its queryables and token are
    // dropped, every question to b reaches b's own agent only.
    let forged = of("agent-a")
        .requests(&AgentService::ALL.map(|s| (s, keys::agent("b", s))))
        .unwrap();
    let _forged_token = of("agent-a")
        .liveliness_token(&keys::agent_alive("b"))
        .unwrap();
    panto_e2e::observation_window(Duration::from_millis(300));
    let asked = supervisor
        .get_raw_all(
            &[(keys::agent("b", AgentService::Status), None)],
            Duration::from_secs(2),
        )
        .unwrap();
    let hosts: Vec<String> = asked[0]
        .iter()
        .filter_map(|r| decode::<AgentReply>(r.payload.as_deref().ok()?).ok())
        .map(|r| r.status.host)
        .collect();
    tally.check(
        "agent-a serving panto/@agent/b/status",
        hosts == ["b"] && forged.next_timeout(Duration::from_millis(100)).is_none(),
        format!("answered by {hosts:?}"),
    );

    // 5. Launch parts that try to choose what a host trusts, from the supervisor itself: each
    // refused naming its field, nothing started, nothing written, the file a Unix socket
    // endpoint names still there.
    let victim = dir.join("victim");
    std::fs::write(&victim, "keep me").unwrap();
    let state_before = listing(&dir.join("state-a"));
    let relabel = |manifest: String, files: Vec<BundleFile>| AgentLaunch {
        header: Header::new(0, 0),
        host: "a".into(),
        hash: panto_supervisor::manifest::part_hash(&manifest, &files),
        manifest,
        files,
    };
    let with_line = |line: &str| {
        part.manifest
            .replace("[hosts.a]\n", &format!("[hosts.a]\n{line}\n"))
    };
    let plugin = BundleFile {
        path: "zenoh/plant-sim.json5".into(),
        text: "{ plugins: { evil: { __path__: \"/tmp/evil.so\" } } }".into(),
    };
    let mut oversized = part.files.clone();
    oversized[0]
        .text
        .push_str(&format!("\n# {}\n", "x".repeat(300 * 1024)));
    let parts: Vec<(&str, AgentLaunch, &str)> = vec![
        (
            "connect to a foreign router",
            relabel(
                with_line("connect = [\"tcp/203.0.113.7:7447\"]"),
                part.files.clone(),
            ),
            "launch: hosts.a.connect: ",
        ),
        (
            "listen on every interface",
            relabel(
                with_line("listen = [\"tcp/0.0.0.0:7447\"]"),
                part.files.clone(),
            ),
            "launch: hosts.a.listen: ",
        ),
        (
            "listen on a Unix socket over a file",
            relabel(
                with_line(&format!(
                    "listen = [\"unixsock-stream/{}\"]",
                    victim.display()
                )),
                part.files.clone(),
            ),
            "launch: hosts.a.listen: ",
        ),
        (
            "a Zenoh configuration with a plugin",
            relabel(
                with_line("zenoh = \"zenoh/{node}.json5\""),
                [part.files.clone(), vec![plugin.clone()]].concat(),
            ),
            "launch: hosts.a.zenoh: ",
        ),
        (
            "a plugin file alone",
            relabel(
                part.manifest.clone(),
                [part.files.clone(), vec![plugin]].concat(),
            ),
            "launch: files: ",
        ),
        (
            "an absolute robot_config",
            relabel(
                part.manifest.replace(
                    "robot_config = \"robot.toml\"",
                    "robot_config = \"/etc/passwd\"",
                ),
                part.files.clone(),
            ),
            "launch: robot_config: ",
        ),
        (
            "a robot_config out of its folder",
            relabel(
                part.manifest.replace(
                    "robot_config = \"robot.toml\"",
                    "robot_config = \"../../x.toml\"",
                ),
                part.files.clone(),
            ),
            "launch: robot_config: ",
        ),
        (
            "a restart loop (backoff_s = 0)",
            relabel(
                format!(
                    "{}\n[hosts.a.policy.controller]\nrestart = \"on-failure\"\nbackoff_s = 0.0\n",
                    part.manifest
                ),
                part.files.clone(),
            ),
            "launch: hosts.a.policy.controller.backoff_s: ",
        ),
        (
            "another host's part",
            AgentLaunch {
                host: "b".into(),
                ..part.clone()
            },
            "launch: host: ",
        ),
        (
            "a 300 KiB payload",
            relabel(part.manifest.clone(), oversized),
            "request: ",
        ),
    ];
    let key = keys::agent("a", AgentService::Launch);
    let asked: Vec<(String, Option<Vec<u8>>)> = parts
        .iter()
        .map(|(_, p, _)| (key.clone(), Some(encode(p))))
        .collect();
    let answers = supervisor
        .get_raw_all(&asked, Duration::from_secs(10))
        .unwrap();
    for ((what, _, field), replies) in parts.iter().zip(answers) {
        let reason = replies
            .first()
            .and_then(|r| decode::<AgentReply>(r.payload.as_deref().ok()?).ok())
            .map_or_else(
                || format!("{} replies", replies.len()),
                |r| {
                    if r.accepted {
                        "accepted".into()
                    } else {
                        r.reason
                    }
                },
            );
        tally.check(
            format!("supervisor: a launch part with {what}"),
            reason.starts_with(field),
            reason,
        );
    }
    // A payload that does not decode: refused with the reason, and counted.
    let bad_before = agent_status(supervisor, "a").bad_requests;
    let junk = supervisor
        .get_raw_all(
            &[(key.clone(), Some(vec![5, 0, 0xff, 0xff]))],
            Duration::from_secs(10),
        )
        .unwrap();
    let reason = junk[0]
        .first()
        .and_then(|r| decode::<AgentReply>(r.payload.as_deref().ok()?).ok())
        .map_or_else(|| "no reply".to_string(), |r| r.reason);
    let bad_after = agent_status(supervisor, "a").bad_requests;
    tally.check(
        "supervisor: a launch payload that does not decode (refused, counted)",
        reason.starts_with("request: ") && bad_after == bad_before + 1,
        format!("{reason}; bad_requests {bad_before} → {bad_after}"),
    );
    tally.check(
        "the launch parts wrote nothing",
        listing(&dir.join("state-a")) == state_before,
        "",
    );
    tally.check(
        "the file a Unix socket endpoint named",
        std::fs::read_to_string(&victim).is_ok_and(|t| t == "keep me"),
        "",
    );
    let now = pids(&agent_status(supervisor, "a"));
    tally.check(
        "agent a after the parts: nothing started or stopped",
        now == agents_before[0],
        format!("{now:?}"),
    );

    // 6. REST as shipped: zenohd's plugin in a client of the router with the read-only "rest"
    // certificate. It reads the estimate and the stats; no agent key, no motion key, no
    // wildcard reaches anything.
    match rest_plugin_dir() {
        Some(plugins) => {
            secure::copy_identity(&dir, "certs/a", "rest", "rest");
            let http = free_tcp_port();
            let bridge = deploy_dir().join("zenoh/rest-bridge.json5").display().to_string();
            let _rest = spawn_logged(
                &zenohd,
                &["-c", &bridge, "-e", &ep, "--cfg", &format!("plugins/rest/http_port:\"127.0.0.1:{http}\""), "--plugin-search-dir", &plugins.display().to_string()],
                &dir,
                &[("RUST_LOG", "warn")],
                "rest.log",
            );
            let mut estimate = serde_json::Value::Null;
            wait_for("the REST bridge answers", Duration::from_secs(30), || {
                let out = std::process::Command::new("curl")
                    .args(["-s", "--max-time", "5", &format!("http://127.0.0.1:{http}/panto/r0/observer/estimate?format=json;_raw=true")])
                    .output()
                    .unwrap();
                estimate = serde_json::from_slice(&out.stdout).unwrap_or_default();
                estimate["valid"] == true
            });
            let stats = rest_get(http, "panto/r0/*/stats?format=json");
            assert_eq!(stats.as_array().map(Vec::len), Some(3), "the read-only queries pass: {stats}");
            for path in ["panto/@agent/a/status", "panto/@agent/a/stop", "panto/r0/controller/reset", "panto/r0/controller/trajectory", "panto/r0/plant/reset", "panto/**", "**"] {
                let answer = rest_get(http, path);
                tally.check(format!("curl through the REST bridge: {path}"), answer.as_array().is_some_and(Vec::is_empty), answer.to_string());
            }
        }
        None => skip_or_fail("zenohd's REST plugin not built (the README's test command builds it: -p zenoh-plugin-rest)"),
    }

    // 7. TLS: a node with another CA's certificate, or with none, cannot join at all.
    secure::certs(&dir, &["r0.toml"], "foreign");
    let intruders = [
        spawn_logged(
            &binary("observer"),
            &[
                "--robot",
                "r1",
                "--mode",
                "client",
                "--tls",
                "foreign/b",
                "--identity",
                "r0-observer",
                "--connect",
                &ep,
            ],
            &dir,
            &[],
            "foreign-ca.log",
        ),
        spawn_logged(
            &binary("observer"),
            &["--robot", "r1", "--mode", "client", "--connect", &ep],
            &dir,
            &[],
            "no-cert.log",
        ),
    ];
    wait_for(
        "the router turns the foreign certificate away",
        Duration::from_secs(30),
        || {
            std::fs::read_to_string(dir.join("router.log"))
                .is_ok_and(|l| l.contains("invalid peer certificate"))
        },
    );
    panto_e2e::observation_window(Duration::from_millis(500));
    let joined = r1.alive().unwrap();
    tally.check(
        "an observer with another CA's certificate, and one with none",
        !joined.contains(&Node::Observer),
        format!("{joined:?}"),
    );
    drop(intruders);

    still_on_its_circle(&mut tally, supervisor, &before, "at the end");
    tally.finish("secured network");
    pantograph_in(
        &dir,
        &[&["launch", "--manifest", "r0.toml", "--stop"][..], &sup].concat(),
    );
    drop(agents);
}

/// Every identity asks every query at once, each in a thread of its own: a query the router
/// drops waits out its timeout, so they wait together.
fn ask_all<I: std::borrow::Borrow<Identity> + Sync>(
    ids: &[I],
    queries: &[(String, Option<Vec<u8>>)],
) -> Vec<Vec<Vec<panto_bus::RawReply>>> {
    std::thread::scope(|scope| {
        let asking: Vec<_> = ids
            .iter()
            .map(|id| {
                scope.spawn(move || {
                    id.borrow()
                        .bus
                        .get_raw_all(queries, Duration::from_secs(2))
                        .unwrap()
                })
            })
            .collect();
        asking.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

/// Where the REST plugin the test command builds (`-p zenoh-plugin-rest`) is: beside the
/// binaries.
fn rest_plugin_dir() -> Option<PathBuf> {
    let dir = panto_e2e::bin_dir();
    dir.join("libzenoh_plugin_rest.so").is_file().then_some(dir)
}

fn listing(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut dirs = vec![dir.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for entry in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                dirs.push(path.clone());
            }
            // Node logs grow while the nodes run: their names, not their sizes.
            out.push(path.display().to_string());
        }
    }
    out.sort();
    out
}

/// Puts Command(k..k + count) on robot r0's command key from `rogue`, reading the plant's run
/// and step off the sensor stream with `reader` (so that only access control can stop them),
/// zero current, paced like a controller.
fn rogue_commands(rogue: &panto_bus::Bus, reader: &panto_bus::Bus, count: u64) {
    let publisher = rogue
        .publisher::<panto_protocol::Command>(&keys::command("r0"), panto_bus::StreamQos::Control)
        .unwrap();
    let mut sensors = reader
        .subscriber::<panto_protocol::Sensors>(&keys::sensors("r0"), 64)
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let latest = loop {
        if let Some(s) = sensors.recv_timeout(Duration::from_millis(100)) {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "no sensor sample to read the step from"
        );
    };
    for seq in latest.header.seq..latest.header.seq + count {
        let command = panto_protocol::Command {
            header: Header::new(seq, 0).in_epoch(latest.header.epoch),
            current_a: [0.0, 0.0],
            estimate_seq: None,
        };
        publisher.put(&command).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
}
