//! The supervisor's view of one robot on the bus: requests to the nodes and their replies.

use std::sync::Arc;
use std::time::Duration;

pub use panto_bus::BusOptions;
use panto_bus::{Answer, Bus, BusError, ReplyError};
use panto_path::TimedPath;
use panto_protocol::{
    keys, Ack, ConfigReply, ConfigRequest, ControllerStatus, Estimate, Header, Message, Node,
    NodeStats, PathPart, PathRequest, ResetRequest, TrajectoryCommand, TrajectoryRequest,
    PATH_CHUNK_POINTS,
};

/// Why a request got no usable answer.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("no {node} serves {key} (none reached within {timeout:?}): is the {node} running (`pantograph status`)? Under access control, the router also hides what this certificate may not ask")]
    NotServed {
        key: String,
        node: String,
        timeout: Duration,
    },
    #[error("the {node} did not answer on {key} within {timeout:?} (it is reached but busy or stuck: `pantograph status`)")]
    NoReply {
        key: String,
        node: String,
        timeout: Duration,
    },
    #[error("nothing answers at {endpoints}: start `pantograph up --listen {first}` (or zenohd) there, or give the endpoint it printed with --connect")]
    Unreachable { endpoints: String, first: String },
    #[error("{key}: {reason}")]
    BadReply { key: String, reason: ReplyError },
    #[error("no runtime for the queries: {0}")]
    NoRuntime(std::io::Error),
    #[error("{key} refused: {reason}")]
    Refused { key: String, reason: String },
}

/// A robot as `status` sees it.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Nodes alive, in start order.
    pub alive: Vec<Node>,
    /// The stats of each alive node that answered, in the same order.
    pub stats: Vec<NodeStats>,
    /// Alive nodes that did not answer (stopped, hung or overloaded), with what the query got.
    pub silent: Vec<(Node, String)>,
    /// The controller's state, when it is alive and answered.
    pub controller: Option<ControllerStatus>,
    /// The controller's configuration (mode and gains), when it is alive and answered.
    pub config: Option<ConfigReply>,
}

/// A session on the bus, speaking for one robot.
pub struct Client {
    /// Shared by the clients of several robots on one session ([`Client::for_robot`]).
    pub bus: Arc<Bus>,
    pub robot: String,
    pub timeout: Duration,
}

impl Client {
    /// Opens a session; in client mode, a router that cannot be reached is one line naming
    /// the endpoints and what to start there.
    pub fn connect(options: &BusOptions, robot: &str) -> Result<Client, ClientError> {
        let bus = Bus::open(options).map_err(|e| match e {
            BusError::Zenoh { reason, .. }
                if options.mode.as_deref() == Some("client")
                    && reason.contains("Unable to connect") =>
            {
                ClientError::Unreachable {
                    endpoints: options.connect.join(", "),
                    first: options.connect.first().cloned().unwrap_or_default(),
                }
            }
            e => ClientError::Bus(e),
        })?;
        Ok(Client {
            bus: Arc::new(bus),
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
        node: Node,
        request: Option<&Req>,
    ) -> Result<Rep, ClientError> {
        match self.bus.get::<Req, Rep>(key, request, self.timeout)? {
            Answer::Replies(replies) => self.first(key, node, replies),
            Answer::Unmatched => Err(ClientError::NotServed {
                key: key.to_string(),
                node: node.name().to_string(),
                timeout: self.timeout,
            }),
        }
    }

    /// The one reply expected, or why there is none.
    fn first<Rep>(
        &self,
        key: &str,
        node: Node,
        replies: Vec<Result<Rep, ReplyError>>,
    ) -> Result<Rep, ClientError> {
        match replies.into_iter().next() {
            Some(Ok(reply)) => Ok(reply),
            Some(Err(reason)) => Err(ClientError::BadReply {
                key: key.to_string(),
                reason,
            }),
            None => Err(ClientError::NoReply {
                key: key.to_string(),
                node: node.name().to_string(),
                timeout: self.timeout,
            }),
        }
    }

    /// [`Client::ask`] on the caller's task: several wait together.
    async fn ask_async<Req: Message, Rep: Message>(
        &self,
        key: &str,
        node: Node,
        request: Option<&Req>,
    ) -> Result<Rep, ClientError> {
        let replies = self
            .bus
            .get_async::<Req, Rep>(key, request, self.timeout)
            .await?;
        self.first(key, node, replies)
    }

    /// [`Client::ask_async`] of `node` when it is in `alive`; None (asked nothing) otherwise.
    async fn ask_if_alive<Req: Message, Rep: Message>(
        &self,
        alive: &[Node],
        node: Node,
        key: String,
        request: Option<&Req>,
    ) -> Option<Result<Rep, ClientError>> {
        match alive.contains(&node) {
            true => Some(self.ask_async::<Req, Rep>(&key, node, request).await),
            false => None,
        }
    }

    /// What `status` shows: the alive nodes, each one's stats and the controller's state,
    /// asked of every node at once (a node that does not answer costs one timeout, not one
    /// per node, and is listed as silent: a stopped controller is reported, not an error).
    pub fn snapshot(&self) -> Result<Snapshot, ClientError> {
        let alive = self.alive()?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(ClientError::NoRuntime)?;
        let unchanged = ConfigRequest::unchanged();
        let (plant, observer, controller, status, config) = runtime.block_on(async {
            let stats_of = |node: Node| {
                self.ask_if_alive::<Ack, NodeStats>(
                    &alive,
                    node,
                    keys::stats(&self.robot, node),
                    None,
                )
            };
            let controller = |key| {
                self.ask_if_alive::<Ack, ControllerStatus>(&alive, Node::Controller, key, None)
            };
            tokio::join!(
                stats_of(Node::Plant),
                stats_of(Node::Observer),
                stats_of(Node::Controller),
                controller(keys::status(&self.robot)),
                self.ask_if_alive::<ConfigRequest, ConfigReply>(
                    &alive,
                    Node::Controller,
                    keys::config(&self.robot),
                    Some(&unchanged)
                )
            )
        });
        let mut stats = Vec::new();
        let mut silent = Vec::new();
        for (node, answer) in [
            (Node::Plant, plant),
            (Node::Observer, observer),
            (Node::Controller, controller),
        ] {
            match answer {
                Some(Ok(s)) => stats.push(s),
                Some(Err(e @ (ClientError::NoReply { .. } | ClientError::NotServed { .. }))) => {
                    silent.push((node, e.to_string()))
                }
                // A reply that does not decode (another protocol version) is said as such.
                Some(Err(e)) => return Err(e),
                None => {}
            }
        }
        Ok(Snapshot {
            alive,
            stats,
            silent,
            controller: answered(status)?,
            config: answered(config)?,
        })
    }
}

/// A reply of a node that may be silent: None when it did not answer (it is listed in
/// [`Snapshot::silent`] from its stats query); any other failure is an error.
fn answered<Rep>(answer: Option<Result<Rep, ClientError>>) -> Result<Option<Rep>, ClientError> {
    match answer {
        Some(Ok(reply)) => Ok(Some(reply)),
        Some(Err(ClientError::NoReply { .. } | ClientError::NotServed { .. })) | None => Ok(None),
        Some(Err(e)) => Err(e),
    }
}

impl Client {
    pub fn trajectory(&self, command: TrajectoryCommand) -> Result<Ack, ClientError> {
        let request = TrajectoryRequest {
            header: Header::new(0, 0),
            command,
        };
        self.ask(
            &keys::trajectory(&self.robot),
            Node::Controller,
            Some(&request),
        )
    }

    /// Sends a timed path to the controller in parts of [`PATH_CHUNK_POINTS`] samples (each
    /// under the request size limit) and waits until it has checked every sample; the number
    /// returned starts it ([`TrajectoryCommand::Path`]). `progress` sees (samples sent, all).
    pub fn upload_path(
        &self,
        path: &TimedPath,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<u64, ClientError> {
        let key = keys::path(&self.robot);
        let upload =
            u64::from(panto_runtime::epoch::next_epoch()) << 32 | u64::from(std::process::id());
        let total = path.points.len();
        let send = |client: &Client, part: PathPart| -> Result<(), ClientError> {
            let request = PathRequest {
                header: Header::new(0, 0),
                upload,
                part,
            };
            let ack: Ack = client.ask(&key, Node::Controller, Some(&request))?;
            match ack.accepted {
                true => Ok(()),
                false => Err(ClientError::Refused {
                    key: key.clone(),
                    reason: ack.reason,
                }),
            }
        };
        let points = u32::try_from(total).unwrap_or(u32::MAX);
        send(
            self,
            PathPart::Begin {
                period_s: path.period_s,
                points,
            },
        )?;
        for (i, chunk) in path.points.chunks(PATH_CHUNK_POINTS).enumerate() {
            let offset = i * PATH_CHUNK_POINTS;
            send(
                self,
                PathPart::Points {
                    offset: u32::try_from(offset).unwrap_or(u32::MAX),
                    points: chunk.to_vec(),
                },
            )?;
            progress(offset + chunk.len(), total);
        }
        // The whole check runs before the answer: about a second per million samples here,
        // given ten times that.
        let checking = Client {
            bus: Arc::clone(&self.bus),
            robot: self.robot.clone(),
            timeout: self.timeout + Duration::from_secs_f64(10.0 * total as f64 / 1e6),
        };
        send(&checking, PathPart::End)?;
        Ok(upload)
    }

    pub fn config(&self, request: ConfigRequest) -> Result<ConfigReply, ClientError> {
        self.ask(&keys::config(&self.robot), Node::Controller, Some(&request))
    }

    pub fn controller_status(&self) -> Result<ControllerStatus, ClientError> {
        self.ask::<Ack, _>(&keys::status(&self.robot), Node::Controller, None)
    }

    pub fn stats(&self, node: Node) -> Result<NodeStats, ClientError> {
        self.ask::<Ack, _>(&keys::stats(&self.robot, node), node, None)
    }

    pub fn estimate(&self) -> Result<Estimate, ClientError> {
        self.ask::<Ack, _>(&keys::estimate(&self.robot), Node::Observer, None)
    }

    pub fn reset(&self, node: Node, request: &ResetRequest) -> Result<Ack, ClientError> {
        self.ask(&keys::reset(&self.robot, node), node, Some(request))
    }

    /// The nodes whose liveliness tokens are up, in start order.
    pub fn alive(&self) -> Result<Vec<Node>, ClientError> {
        let prefix = format!("panto/{}/alive/", self.robot);
        let keys = self.bus.alive(
            &keys::alive_all(&self.robot),
            self.timeout.min(Duration::from_secs(1)),
        )?;
        let mut nodes: Vec<Node> = keys
            .iter()
            .filter_map(|k| k.strip_prefix(&prefix)?.parse().ok())
            .collect();
        nodes.sort();
        nodes.dedup();
        Ok(nodes)
    }

    /// The readiness contract: waits (up to `timeout`) until every node in `nodes` is alive
    /// and answers a stats request through this session, the observer answers with an estimate
    /// and the controller's trajectory queryable is matched here. A router session that passes
    /// this routes a client's first request as well.
    pub fn wait_ready(&self, nodes: &[Node], timeout: Duration) -> Result<(), ClientError> {
        let deadline = std::time::Instant::now() + timeout;
        let left = || deadline.saturating_duration_since(std::time::Instant::now());
        self.wait_alive(nodes, timeout)?;
        for &node in nodes {
            self.retry_until(deadline, |c| c.stats(node).map(|_| ()))?;
            // What clients ask first: the observer's estimate answered with one (it has
            // seen a sensor sample), the controller's trajectory served.
            match node {
                Node::Observer => self.retry_until(deadline, |c| c.estimate().map(|_| ()))?,
                Node::Controller => {
                    let key = keys::trajectory(&self.robot);
                    if !self.bus.wait_matched(&key, left())? {
                        return Err(ClientError::NotServed {
                            key,
                            node: node.name().to_string(),
                            timeout,
                        });
                    }
                }
                Node::Plant => {}
            }
        }
        Ok(())
    }

    /// Asks `request` until it succeeds or `deadline` passes: a node declared but not yet
    /// serving (no reply, nothing matched, an error reply such as "no estimate yet") is asked
    /// again; each try waits on zenoh (matching, then the reply), never on a fixed sleep.
    fn retry_until(
        &self,
        deadline: std::time::Instant,
        request: impl Fn(&Client) -> Result<(), ClientError>,
    ) -> Result<(), ClientError> {
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let attempt = Client {
                bus: Arc::clone(&self.bus),
                robot: self.robot.clone(),
                timeout: left.min(self.timeout),
            };
            match request(&attempt) {
                Ok(()) => return Ok(()),
                Err(e @ ClientError::Bus(_)) => return Err(e),
                Err(e) if left.is_zero() => return Err(e),
                Err(ClientError::BadReply { .. }) => {
                    // An error reply comes at once: pace the next try by the node's loop.
                    std::thread::sleep(Duration::from_millis(5).min(left));
                }
                Err(_) => {}
            }
        }
    }

    /// Waits until every node in `nodes` is alive, up to `timeout`.
    pub fn wait_alive(&self, nodes: &[Node], timeout: Duration) -> Result<(), ClientError> {
        let mut missing: Vec<&str> = Vec::new();
        let mut failed = None;
        let done = panto_runtime::process::wait_until(timeout, || match self.alive() {
            Ok(alive) => {
                missing = nodes
                    .iter()
                    .filter(|n| !alive.contains(n))
                    .map(|n| n.name())
                    .collect();
                missing.is_empty().then_some(())
            }
            Err(e) => {
                failed = Some(e);
                Some(())
            }
        });
        if let Some(e) = failed {
            return Err(e);
        }
        match done {
            Some(()) => Ok(()),
            None => Err(ClientError::NoReply {
                key: keys::alive_all(&self.robot),
                node: missing.join(", "),
                timeout,
            }),
        }
    }
}
