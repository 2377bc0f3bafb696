//! A whole deployment from one place, through the host agents (`pantograph agent` on every
//! host): `launch` sends each host its part of the manifest and waits until the robot is
//! ready, `launch --stop` stops it in a safe order, `launch --status` and `logs` ask the
//! agents what runs and what their nodes printed.

use std::sync::Arc;
use std::time::{Duration, Instant};

use panto_bus::{Answer, Bus, BusError, ReplyError};
use panto_protocol::keys::{self, AgentService};
use panto_protocol::{
    AgentLaunch, AgentReply, AgentStatus, AgentStop, Header, LogsReply, LogsRequest, Node,
};

use crate::client::Client;
use crate::manifest::{short, Loaded, Program};

/// Why an agent's answer is missing or negative.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("host {host}: no agent answers on {key} within {timeout:?} (start `pantograph agent --host {host}` there)")]
    NotServed {
        host: String,
        key: String,
        timeout: Duration,
    },
    #[error("host {host}: no reply on {key} within {timeout:?} (under access control, the router drops requests to the agents from any certificate but the supervisor's)")]
    NoReply {
        host: String,
        key: String,
        timeout: Duration,
    },
    #[error("host {host}: {reason}")]
    Refused { host: String, reason: String },
    #[error("host {host}: {reason}")]
    BadReply { host: String, reason: ReplyError },
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Why a deployment did not launch, stop or answer as asked; where some hosts did, what they
/// said comes along (a table of their nodes).
#[derive(Debug, thiserror::Error)]
pub enum DeploymentError {
    #[error(transparent)]
    Manifest(#[from] crate::manifest::ManifestError),
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error("{error}\nlaunched before that (`launch --stop` stops them):\n{launched}")]
    PartlyLaunched { error: AgentError, launched: String },
    #[error("robot {robot} not ready within {within:?}: {reason}\n{statuses}")]
    NotReady {
        robot: String,
        within: Duration,
        reason: Box<crate::client::ClientError>,
        statuses: String,
    },
    #[error("{}{}", join(.errors), .answered.as_ref().map_or(String::new(), |t| format!("\nthe hosts that answered:\n{t}")))]
    Stop {
        errors: Vec<AgentError>,
        answered: Option<String>,
    },
}

fn join(errors: &[AgentError]) -> String {
    let lines: Vec<String> = errors.iter().map(ToString::to_string).collect();
    lines.join("\n")
}

/// The host agents, asked over one session.
pub struct Agents {
    pub bus: Arc<Bus>,
    /// How long each request waits for its agent and its reply.
    pub timeout: Duration,
}

impl Agents {
    fn ask<Req: panto_protocol::Message, Rep: panto_protocol::Message>(
        &self,
        host: &str,
        service: AgentService,
        request: Option<&Req>,
    ) -> Result<Rep, AgentError> {
        let key = keys::agent(host, service);
        let not_answered = |key: String| AgentError::NoReply {
            host: host.to_string(),
            key,
            timeout: self.timeout,
        };
        match self.bus.get::<Req, Rep>(&key, request, self.timeout)? {
            Answer::Unmatched => Err(AgentError::NotServed {
                host: host.to_string(),
                key,
                timeout: self.timeout,
            }),
            Answer::Replies(replies) => match replies.into_iter().next() {
                Some(Ok(reply)) => Ok(reply),
                Some(Err(reason)) => Err(AgentError::BadReply {
                    host: host.to_string(),
                    reason,
                }),
                None => Err(not_answered(key)),
            },
        }
    }

    /// A reply that refuses is an error naming the host and the reason.
    fn accepted(host: &str, reply: AgentReply) -> Result<AgentStatus, AgentError> {
        if reply.accepted {
            Ok(reply.status)
        } else {
            Err(AgentError::Refused {
                host: host.to_string(),
                reason: reply.reason,
            })
        }
    }

    pub fn launch(&self, part: &AgentLaunch) -> Result<AgentStatus, AgentError> {
        let reply =
            self.ask::<AgentLaunch, AgentReply>(&part.host, AgentService::Launch, Some(part))?;
        Agents::accepted(&part.host, reply)
    }

    pub fn stop(&self, host: &str, nodes: &[String]) -> Result<AgentStatus, AgentError> {
        let request = AgentStop {
            header: Header::new(0, 0),
            nodes: nodes.to_vec(),
        };
        let reply = self.ask::<AgentStop, AgentReply>(host, AgentService::Stop, Some(&request))?;
        Agents::accepted(host, reply)
    }

    pub fn status(&self, host: &str) -> Result<AgentStatus, AgentError> {
        let reply = self.ask::<AgentStop, AgentReply>(host, AgentService::Status, None)?;
        Agents::accepted(host, reply)
    }

    /// A node's kept log lines numbered `from` on.
    pub fn logs(&self, host: &str, node: &str, from: u64) -> Result<LogsReply, AgentError> {
        let request = LogsRequest {
            header: Header::new(0, 0),
            node: node.to_string(),
            from,
        };
        let reply = self.ask::<LogsRequest, LogsReply>(host, AgentService::Logs, Some(&request))?;
        if reply.accepted {
            Ok(reply)
        } else {
            Err(AgentError::Refused {
                host: host.to_string(),
                reason: reply.reason,
            })
        }
    }
}

/// The host whose nodes include `node`.
fn host_of(loaded: &Loaded, node: Node) -> Option<String> {
    loaded
        .manifest
        .hosts
        .iter()
        .find(|(_, h)| h.nodes.contains(&Program::Node(node)))
        .map(|(name, _)| name.clone())
}

/// Sends every host its part, then waits until the robot is ready (every node alive and
/// answering: [`Client::wait_ready`]); returns each agent's status. The parts are all checked
/// and cut out before the first is sent: a manifest with a problem starts nothing.
pub fn launch(
    loaded: &Loaded,
    agents: &Agents,
    robot: &Client,
    within: Duration,
) -> Result<Vec<AgentStatus>, DeploymentError> {
    let deadline = Instant::now() + within;
    let parts = loaded.host_parts()?;
    let mut started = Vec::new();
    for part in &parts {
        match agents.launch(part) {
            Ok(status) => started.push(status),
            // Nothing is taken back: a host may have run this launch before (the same part is
            // a no-op there), and stopping it is the user's call. They see what runs.
            Err(e) if started.is_empty() => return Err(e.into()),
            Err(error) => {
                return Err(DeploymentError::PartlyLaunched {
                    error,
                    launched: table(&started),
                })
            }
        }
    }
    let left = deadline.saturating_duration_since(Instant::now());
    let ready = robot.wait_ready(&Node::ALL, left);
    let statuses = status(loaded, agents)?;
    match ready {
        Ok(()) => Ok(statuses),
        Err(reason) => Err(DeploymentError::NotReady {
            robot: loaded.manifest.robot.clone(),
            within,
            reason: Box::new(reason),
            statuses: table(&statuses),
        }),
    }
}

/// Stops the deployment: the controller first (the plant brakes on its watchdog), then every
/// host's other nodes. Every agent is asked even when one fails; the errors come together.
pub fn stop(loaded: &Loaded, agents: &Agents) -> Result<Vec<AgentStatus>, DeploymentError> {
    let mut errors = Vec::new();
    if let Some(host) = host_of(loaded, Node::Controller) {
        if let Err(e) = agents.stop(&host, &[Node::Controller.binary().to_string()]) {
            errors.push(e);
        }
    }
    let mut statuses = Vec::new();
    for host in loaded.agent_hosts() {
        match agents.stop(&host, &[]) {
            Ok(s) => statuses.push(s),
            Err(e) => errors.push(e),
        }
    }
    match (errors.is_empty(), statuses.is_empty()) {
        (true, _) => Ok(statuses),
        (false, true) => Err(DeploymentError::Stop {
            errors,
            answered: None,
        }),
        (false, false) => Err(DeploymentError::Stop {
            errors,
            answered: Some(table(&statuses)),
        }),
    }
}

/// Every agent's status, in the manifest's order.
pub fn status(loaded: &Loaded, agents: &Agents) -> Result<Vec<AgentStatus>, DeploymentError> {
    loaded
        .agent_hosts()
        .iter()
        .map(|host| Ok(agents.status(host)?))
        .collect()
}

/// One row per node: host, node, pid, state, restarts and policy, the launch's hash, how it
/// last ended.
pub fn table(statuses: &[AgentStatus]) -> String {
    let mut out = format!(
        "{:<14} {:<11} {:>8} {:<11} {:>8} {:<11} {:<12} {}\n",
        "host", "node", "pid", "state", "restarts", "restart", "config", "last exit"
    );
    for s in statuses {
        if s.nodes.is_empty() {
            out.push_str(&format!("{:<14} (nothing launched)\n", s.host));
        }
        for n in &s.nodes {
            let pid = n.pid.map_or("-".to_string(), |p| p.to_string());
            let last = if n.last_exit.is_empty() {
                "-"
            } else {
                &n.last_exit
            };
            out.push_str(&format!(
                "{:<14} {:<11} {:>8} {:<11} {:>8} {:<11} {:<12} {}\n",
                s.host,
                n.node,
                pid,
                n.state.name(),
                n.restarts,
                n.restart,
                short(&s.hash),
                last
            ));
        }
    }
    out
}

/// A line a node printed, as a terminal may show it: control characters (escape sequences
/// that would move the cursor, retitle the window or rewrite what is on screen, a carriage
/// return that would hide the line) are written as escapes, `\u{1b}`; tabs stay.
pub fn printable(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    for c in line.chars() {
        if c.is_control() && c != '\t' {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_remote_line_cannot_drive_the_terminal() {
        let line = "ok\tdone \u{1b}]0;owned\u{7}\u{1b}[2J\rfake\u{9b}31m";
        let shown = printable(line);
        assert!(
            !shown.chars().any(|c| c.is_control() && c != '\t'),
            "{shown:?}"
        );
        assert_eq!(
            shown,
            "ok\tdone \\u{1b}]0;owned\\u{7}\\u{1b}[2J\\rfake\\u{9b}31m"
        );
    }
}
