//! The supervisor's view of one robot on the bus: requests to the nodes and their replies.

use std::sync::Arc;
use std::time::Duration;

pub use panto_bus::BusOptions;
use panto_bus::{Bus, BusError};
use panto_protocol::{
    keys, Ack, ConfigReply, ConfigRequest, ControllerStatus, Estimate, Header, Message, NodeStats,
    ResetRequest, TrajectoryCommand, TrajectoryRequest,
};

/// Why a request got no usable answer.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("no reply on {key} within {timeout:?}: is the {node} running? (`pantograph status`)")]
    NoReply {
        key: String,
        node: String,
        timeout: Duration,
    },
    #[error("{key}: {reason}")]
    BadReply { key: String, reason: String },
}

/// A session on the bus, speaking for one robot.
pub struct Client {
    /// Shared by the clients of several robots on one session ([`Client::for_robot`]).
    pub bus: Arc<Bus>,
    pub robot: String,
    pub timeout: Duration,
}

impl Client {
    pub fn connect(options: &BusOptions, robot: &str) -> Result<Client, ClientError> {
        Ok(Client {
            bus: Arc::new(Bus::open(options)?),
            robot: robot.to_string(),
            timeout: Duration::from_secs(3),
        })
    }

    /// A client of another robot on the same session.
    pub fn for_robot(&self, robot: &str) -> Client {
        Client {
            bus: Arc::clone(&self.bus),
            robot: robot.to_string(),
            timeout: self.timeout,
        }
    }

    /// One request, exactly one reply expected.
    fn ask<Req: Message, Rep: Message>(
        &self,
        key: &str,
        node: &str,
        request: Option<&Req>,
    ) -> Result<Rep, ClientError> {
        let replies = self.bus.get::<Req, Rep>(key, request, self.timeout)?;
        match replies.into_iter().next() {
            Some(Ok(reply)) => Ok(reply),
            Some(Err(reason)) => Err(ClientError::BadReply {
                key: key.to_string(),
                reason,
            }),
            None => Err(ClientError::NoReply {
                key: key.to_string(),
                node: node.to_string(),
                timeout: self.timeout,
            }),
        }
    }

    pub fn trajectory(&self, command: TrajectoryCommand) -> Result<Ack, ClientError> {
        let request = TrajectoryRequest {
            header: Header::new(0, 0),
            command,
        };
        self.ask(&keys::trajectory(&self.robot), "controller", Some(&request))
    }

    pub fn config(&self, request: ConfigRequest) -> Result<ConfigReply, ClientError> {
        self.ask(&keys::config(&self.robot), "controller", Some(&request))
    }

    pub fn controller_status(&self) -> Result<ControllerStatus, ClientError> {
        self.ask::<Ack, _>(&keys::status(&self.robot), "controller", None)
    }

    pub fn stats(&self, node: &str) -> Result<NodeStats, ClientError> {
        self.ask::<Ack, _>(&keys::stats(&self.robot, node), node, None)
    }

    pub fn estimate(&self) -> Result<Estimate, ClientError> {
        self.ask::<Ack, _>(&keys::estimate(&self.robot), "observer", None)
    }

    pub fn reset(&self, node: &str, request: &ResetRequest) -> Result<Ack, ClientError> {
        self.ask(&keys::reset(&self.robot, node), node, Some(request))
    }

    /// Names of the nodes whose liveliness tokens are up.
    pub fn alive(&self) -> Result<Vec<String>, ClientError> {
        let prefix = format!("panto/{}/alive/", self.robot);
        let keys = self.bus.alive(
            &keys::alive_all(&self.robot),
            self.timeout.min(Duration::from_secs(1)),
        )?;
        Ok(keys
            .into_iter()
            .filter_map(|k| k.strip_prefix(&prefix).map(str::to_string))
            .collect())
    }

    /// Waits until every node in `nodes` is alive, up to `timeout`.
    pub fn wait_alive(&self, nodes: &[&str], timeout: Duration) -> Result<(), ClientError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let alive = self.alive()?;
            let missing: Vec<&str> = nodes
                .iter()
                .copied()
                .filter(|n| !alive.iter().any(|a| a == n))
                .collect();
            if missing.is_empty() {
                return Ok(());
            }
            if std::time::Instant::now() >= deadline {
                return Err(ClientError::NoReply {
                    key: keys::alive_all(&self.robot),
                    node: missing.join(", "),
                    timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}
