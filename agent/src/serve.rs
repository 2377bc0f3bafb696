//! The agent's request loop: one per host, a client of the router, that starts and stops its
//! host's nodes for `pantograph launch` and keeps them running by their manifest policy.
//!
//! It serves four queryables under `panto/@agent/<host>/` (launch, stop, status, logs; keys
//! from [`panto_protocol::keys::agent`], under a verbatim chunk that no wildcard matches) from
//! one thread, which also starts every node (a node's `--exit-with-parent` ties it to that
//! thread), reaps them and starts again the ones whose policy says so ([`crate::slot::Slot`],
//! sans-I/O).
//!
//! A launch carries what it is about ([`crate::part::Part`]: robot, stepping, case, seed, this host's
//! nodes and policies, the robot configuration); [`crate::part::Part::check`] refuses anything else,
//! naming the field, before anything is written. The agent writes the robot configuration
//! into a fresh folder of that launch under its state folder ([`crate::state`]: 0700, never through
//! a symlink; the folder of the launch it replaces is removed) and runs the nodes with the
//! arguments `up --manifest --host` would give them, but with its own host's session
//! ([`crate::part::NodeSession`]: its router endpoint and its certificates folder). Each node's
//! output is kept in a ring ([`crate::logs::LogRing`], lines cut before they are buffered) and
//! appended to `<node>.log` in the launch's folder, rotated at a size.
//!
//! Launch and stop act only on a query of their own key carrying a well-formed request: a
//! wildcard or empty query is refused, naming why. Who may ask at all is the router's access
//! control (`pantograph acl`: only the supervisor's certificate may query the agents, and each
//! agent's certificate may serve its own host's keys only); the agent itself refuses a part
//! for another host, a part whose hash is not its content's, and a second launch while another
//! one runs.

use std::collections::BTreeMap;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use panto_bus::{Bus, BusError, LivelinessToken, Request, Requests};
use panto_protocol::keys::{self, AgentService};
use panto_protocol::{
    AgentLaunch, AgentReply, AgentStatus, AgentStop, Header, LogsReply, LogsRequest, Node,
    RequestError, RunState,
};
use panto_runtime::process::{stop_within, terminate, SMALL_RUNTIME};

use crate::logs::{self, LogRing};
use crate::part::{NodeSession, Part};
use crate::slot::{Exit, Slot};
use crate::state::{self, RotatingLog};
use crate::{short, Process, Program, Programs};

/// How long the agent's thread waits for a request before it looks at its nodes again: a
/// node that dies is seen (and, by its policy, started again) within this.
const LOOK_EVERY: Duration = Duration::from_millis(100);

/// Lines of a log a reply carries at most (a follower asks again for the rest).
const LINES_PER_REPLY: usize = 500;

/// Where and as what the agent runs.
#[derive(Debug, Clone)]
pub struct AgentOptions {
    /// The manifest's name of this host.
    pub host: String,
    pub programs: Programs,
    /// Each launch's files go into a folder of their own under this one (a private folder:
    /// [`crate::state::private_dir`]).
    pub state_dir: PathBuf,
    /// The nodes' working folder.
    pub work_dir: PathBuf,
    /// How the nodes reach the bus: this host's decision, never a launch's.
    pub session: NodeSession,
    /// How long a node gets to stop after SIGTERM before it is killed.
    pub grace: Duration,
}

/// The nodes of the launch an agent runs.
struct Launched {
    robot: String,
    hash: String,
    dir: PathBuf,
    nodes: Vec<Managed>,
}

struct Managed {
    process: Process,
    slot: Slot,
    child: Option<Child>,
}

type Rings = Arc<Mutex<BTreeMap<String, LogRing>>>;

/// A host agent: its launch, its nodes and their logs.
pub struct Agent {
    options: AgentOptions,
    launched: Option<Launched>,
    logs: Rings,
    /// Refused requests are logged at most once an interval (a user looking around with a
    /// wildcard reaches every agent).
    refusals: panto_runtime::logging::RateLimit,
}

/// The agent's presence on the bus: its queryables and liveliness token.
pub struct Served {
    requests: Requests<AgentService>,
    _alive: LivelinessToken,
}

impl Agent {
    pub fn new(options: AgentOptions) -> Agent {
        Agent {
            options,
            launched: None,
            logs: Arc::default(),
            refusals: panto_runtime::logging::RateLimit::new(),
        }
    }

    /// Declares the agent's queryables and its liveliness token: once this returns, a
    /// launch routed to this host reaches it.
    pub fn declare(&self, bus: &Bus) -> Result<Served, BusError> {
        let host = &self.options.host;
        let services: Vec<(AgentService, String)> = AgentService::ALL
            .iter()
            .map(|&s| (s, keys::agent(host, s)))
            .collect();
        let requests = bus.requests(&services)?;
        let token = bus.liveliness_token(&keys::agent_alive(host))?;
        Ok(Served {
            requests,
            _alive: token,
        })
    }

    /// Serves requests and keeps the nodes by their policies until `stop` is raised, then
    /// stops every node (the controller first).
    pub fn run(&mut self, served: &mut Served, stop: &AtomicBool) {
        while !panto_runtime::signals::is_set(stop) {
            let now = Instant::now();
            let wait = self
                .next_wake()
                .map_or(LOOK_EVERY, |at| at.saturating_duration_since(now))
                .min(LOOK_EVERY);
            if let Some((service, request)) = served.requests.next_timeout(wait) {
                self.serve(service, &request, &mut served.requests);
            }
            self.reap(Instant::now());
            self.start_due(Instant::now());
        }
        let _ = self.stop(&[]);
    }

    /// What runs now; `bad_requests` is what [`Requests::bad_requests`] counted.
    pub fn status(&self, bad_requests: u64) -> AgentStatus {
        let (robot, hash, nodes) = match &self.launched {
            Some(l) => (
                l.robot.clone(),
                l.hash.clone(),
                l.nodes.iter().map(|m| m.slot.run()).collect(),
            ),
            None => (String::new(), String::new(), Vec::new()),
        };
        AgentStatus {
            host: self.options.host.clone(),
            robot,
            hash,
            nodes,
            bad_requests,
        }
    }

    fn serve(
        &mut self,
        service: AgentService,
        request: &Request,
        requests: &mut Requests<AgentService>,
    ) {
        let header = Header::new(0, 0);
        // Launch and stop act only on a query of their own key with a well-formed request
        // (`Requests::command`): a wildcard or empty query is refused and nothing starts or
        // stops. Status and logs only read.
        let outcome = match service {
            AgentService::Launch => requests
                .command::<AgentLaunch>(request)
                .and_then(|part| self.launch(&part)),
            AgentService::Stop => requests
                .command::<AgentStop>(request)
                .and_then(|stop| self.stop(&stop.nodes)),
            AgentService::Status => Ok(()),
            AgentService::Logs => {
                let reply = match requests.decode::<LogsRequest>(request) {
                    Some(Ok(asked)) => self.logs(&asked),
                    Some(Err(e)) => refused_logs(RequestError::request(e.to_string())),
                    None => refused_logs(RequestError::request("no logs request in the query")),
                };
                let _ = request.reply(&reply);
                return;
            }
        };
        if let Err(e) = &outcome {
            if let Some(suppressed) = self.refusals.allow() {
                tracing::warn!(host = %self.options.host, selector = %request.selector(), suppressed, "refused: {e}");
            }
        }
        let (accepted, reason) = match outcome {
            Ok(()) => (true, String::new()),
            Err(e) => (false, e.to_string()),
        };
        let reply = AgentReply {
            header,
            accepted,
            reason,
            status: self.status(requests.bad_requests()),
        };
        let _ = request.reply(&reply);
    }

    /// Takes a launch: the same part again starts whatever of it is down; another part is
    /// refused while a node of the running one is up.
    fn launch(&mut self, part: &AgentLaunch) -> Result<(), RequestError> {
        let host = self.options.host.clone();
        // Every check first, without I/O: a refused part writes nothing, and its refusal
        // names what is wrong with it, whatever runs.
        let checked =
            Part::check(part, &host).map_err(|e| RequestError::new("launch", e.to_string()))?;
        if let Some(running) = &mut self.launched {
            if running.hash == part.hash {
                for m in &mut running.nodes {
                    if !m.slot.state().is_up() {
                        m.slot.relaunch();
                    }
                }
                self.start_due(Instant::now());
                return Ok(());
            }
            if running.nodes.iter().any(|m| m.slot.state().is_up()) {
                return Err(RequestError::new(
                    "hash",
                    format!(
                        "host {host} runs launch {} of robot {}; stop it first (pantograph launch --stop)",
                        short(&running.hash),
                        running.robot
                    ),
                ));
            }
        }
        let state = &self.options.state_dir;
        remove_other_launches(state, &checked.dir(state));
        let unpacked = checked.unpack(state).map_err(|e| {
            RequestError::new("launch", format!("writing the launch's folder: {e}"))
        })?;
        let processes = unpacked.processes(&self.options.session);
        let robot = unpacked.checked.part.robot.clone();
        tracing::info!(host = %host, hash = %short(&part.hash), "launching {} node(s) of robot {robot}", processes.len());
        self.launched = Some(Launched {
            robot,
            dir: unpacked.dir.clone(),
            hash: part.hash.clone(),
            nodes: processes
                .into_iter()
                .map(|(process, policy)| Managed {
                    slot: Slot::new(process.program.name(), policy),
                    process,
                    child: None,
                })
                .collect(),
        });
        self.start_due(Instant::now());
        Ok(())
    }

    /// Stops `nodes` (all when empty): the controller first, so that the plant brakes on its
    /// watchdog, then the others together; each gets the grace period before SIGKILL.
    fn stop(&mut self, nodes: &[String]) -> Result<(), RequestError> {
        let host = self.options.host.clone();
        let grace = self.options.grace;
        let Some(launched) = &mut self.launched else {
            return Ok(());
        };
        for node in nodes {
            if !launched
                .nodes
                .iter()
                .any(|m| m.process.program.name() == node)
            {
                return Err(RequestError::new(
                    "nodes",
                    format!("{node:?} is not a node of host {host}"),
                ));
            }
        }
        let chosen =
            |m: &Managed| nodes.is_empty() || nodes.iter().any(|n| n == m.process.program.name());
        let controller = Program::Node(Node::Controller);
        for first in [true, false] {
            let group: Vec<&mut Managed> = launched
                .nodes
                .iter_mut()
                .filter(|m| chosen(m) && (m.process.program == controller) == first)
                .collect();
            for m in &group {
                if let Some(child) = &m.child {
                    terminate(child);
                }
            }
            let deadline = Instant::now() + grace;
            for m in group {
                if let Some(mut child) = m.child.take() {
                    if stop_within(&mut child, deadline) {
                        tracing::warn!(node = %m.process.program, "did not stop within {grace:?}: killed");
                    }
                }
                m.slot.stopped();
                note(
                    &self.logs,
                    m.process.program.name(),
                    "[agent] stopped on request",
                );
            }
        }
        Ok(())
    }

    fn logs(&self, asked: &LogsRequest) -> LogsReply {
        let rings = self.logs.lock().unwrap_or_else(PoisonError::into_inner);
        let Some(ring) = rings.get(&asked.node) else {
            let known: Vec<&str> = rings.keys().map(String::as_str).collect();
            return refused_logs(RequestError::new(
                "node",
                format!(
                    "no log of {:?} on host {} (nodes with logs: {})",
                    asked.node,
                    self.options.host,
                    if known.is_empty() {
                        "none".to_string()
                    } else {
                        known.join(", ")
                    }
                ),
            ));
        };
        let slice = ring.from(asked.from, LINES_PER_REPLY);
        LogsReply {
            header: Header::new(0, 0),
            accepted: true,
            reason: String::new(),
            first: slice.first,
            lines: slice.lines,
            next: slice.next,
            dropped: slice.dropped,
        }
    }

    /// The earliest restart due.
    fn next_wake(&self) -> Option<Instant> {
        self.launched
            .as_ref()?
            .nodes
            .iter()
            .filter_map(|m| m.slot.wake_at())
            .min()
    }

    /// Notes the nodes that ended by themselves.
    fn reap(&mut self, now: Instant) {
        let Some(launched) = &mut self.launched else {
            return;
        };
        for m in &mut launched.nodes {
            let Some(child) = &mut m.child else { continue };
            let Ok(Some(status)) = child.try_wait() else {
                continue;
            };
            m.child = None;
            let exit = if status.success() {
                Exit::Clean
            } else {
                Exit::Failed(status.to_string())
            };
            m.slot.ended(exit, now);
            let then = match (m.slot.state(), m.slot.wake_at()) {
                (RunState::Restarting, Some(at)) => format!(
                    "restarting in {:.1} s",
                    at.saturating_duration_since(now).as_secs_f64()
                ),
                (RunState::GaveUp, _) => format!(
                    "failed {} times in a row: stays down",
                    m.slot.policy.limit + 1
                ),
                _ => "stays down".to_string(),
            };
            tracing::warn!(node = %m.process.program, "ended ({status}); {then}");
            note(
                &self.logs,
                m.process.program.name(),
                &format!("[agent] ended ({status}); {then}"),
            );
        }
    }

    /// Starts every node that is due (first start, or restart after its back-off).
    fn start_due(&mut self, now: Instant) {
        let Some(launched) = &mut self.launched else {
            return;
        };
        for m in &mut launched.nodes {
            if m.child.is_some() || !m.slot.is_due(now) {
                continue;
            }
            match spawn(&self.options, &launched.dir, &m.process, &self.logs) {
                Ok(child) => {
                    note(
                        &self.logs,
                        m.process.program.name(),
                        &format!("[agent] started, pid {}", child.id()),
                    );
                    m.slot.started(child.id(), now);
                    m.child = Some(child);
                }
                Err(e) => {
                    tracing::warn!(node = %m.process.program, "could not start: {e}");
                    note(
                        &self.logs,
                        m.process.program.name(),
                        &format!("[agent] could not start: {e}"),
                    );
                    m.slot
                        .ended(Exit::Failed(format!("could not start: {e}")), now);
                }
            }
        }
    }
}

/// Removes every launch folder in `state` but `keep` (the launches it replaced: their nodes
/// are down), so the state folder holds one launch. Anything else there is left alone.
fn remove_other_launches(state: &Path, keep: &Path) {
    let Ok(entries) = std::fs::read_dir(state) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let is_launch = entry.file_type().is_ok_and(|t| t.is_dir())
            && path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.rsplit_once('-'))
                .is_some_and(|(_, hash)| {
                    hash.len() == 12 && hash.bytes().all(|b| b.is_ascii_hexdigit())
                });
        if is_launch && path != keep {
            if let Err(e) = std::fs::remove_dir_all(&path) {
                tracing::warn!(
                    "removing the replaced launch folder {}: {e}",
                    path.display()
                );
            }
        }
    }
}

impl Drop for Agent {
    fn drop(&mut self) {
        let _ = self.stop(&[]);
    }
}

/// Starts one node with its output going to its ring and its log file.
fn spawn(
    options: &AgentOptions,
    dir: &std::path::Path,
    process: &Process,
    rings: &Rings,
) -> std::io::Result<Child> {
    let program = process.program;
    let node = program.node().ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{program} is not a node"),
        )
    })?;
    let mut cmd: Command = options.programs.command(node);
    cmd.arg("--exit-with-parent")
        .args(&process.args)
        .current_dir(&options.work_dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        cmd.env("ZENOH_RUNTIME", SMALL_RUNTIME);
    }
    let mut child = cmd.spawn()?;
    let file = match RotatingLog::open(dir.join(format!("{program}.log"))) {
        Ok(log) => Some(Arc::new(Mutex::new(log))),
        Err(e) => {
            tracing::warn!(node = %program, "no log file: {e}");
            None
        }
    };
    if let Some(out) = child.stdout.take() {
        follow(out, program.name(), rings, file.clone());
    }
    if let Some(err) = child.stderr.take() {
        follow(err, program.name(), rings, file);
    }
    Ok(child)
}

/// A thread that moves a node's output into its ring (and file) line by line, each cut at
/// [`crate::logs::MAX_LINE`] before it is buffered, until the stream closes with the process.
fn follow(
    stream: impl std::io::Read + Send + 'static,
    node: &str,
    rings: &Rings,
    file: Option<Arc<Mutex<RotatingLog>>>,
) {
    let name = node.to_string();
    let rings = Arc::clone(rings);
    let spawned = std::thread::Builder::new()
        .name(format!("log-{node}"))
        .spawn(move || {
            let mut reader = BufReader::new(stream);
            let mut buf = Vec::new();
            while let Ok(true) = state::read_bounded_line(&mut reader, &mut buf, logs::MAX_LINE) {
                if let Some(file) = &file {
                    file.lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .write_line(&buf);
                }
                note(&rings, &name, &String::from_utf8_lossy(&buf));
            }
        });
    if let Err(e) = spawned {
        tracing::warn!(node = %node, "no thread to read its output: {e}");
    }
}

/// Appends one line to a node's ring.
fn note(rings: &Rings, node: &str, line: &str) {
    rings
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .entry(node.to_string())
        .or_default()
        .push(line);
}

fn refused_logs(e: RequestError) -> LogsReply {
    LogsReply {
        header: Header::new(0, 0),
        accepted: false,
        reason: e.to_string(),
        first: 0,
        lines: Vec::new(),
        next: 0,
        dropped: 0,
    }
}
