//! The live view (`pantograph view`): a bridge from one robot's streams on the bus to the
//! Foxglove WebSocket protocol, served by the official `foxglove` crate, so Foxglove or
//! Lichtblick show a running stack and change it.
//!
//! - The streams keep the recordings' channel names and JSON schemas ([`Stream`]), so one
//!   layout opens a recording and a live run; the view adds `panto/<robot>/view/*`: `error`
//!   and `reference` (the recordings' derived channels), `controller` (the controller's status, DOB weight included,
//!   polled at 10 Hz), `stats` (the bridge's own, 1 Hz) and `linkage` (a `foxglove.SceneUpdate`, [`scene`], which recordings keep too).
//! - Zenoh's receive thread only copies each sample into a bounded queue (full: dropped and
//!   counted, never waited on); one thread runs the [`frames::ViewCore`] and hands frames to the
//!   server, whose per-viewer queue drops the oldest when a viewer stops reading. Nothing the
//!   viewer does reaches back to the plant's loop.
//! - The controller's gains, measurement and DOB switch are parameters, and circle, hold and
//!   stop are services ([`controls`]); each goes through the controller's queryable and its
//!   validation, and a refusal comes back to the viewer as an error status.

pub mod controls;
pub mod frames;
pub mod scene;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, TrySendError};
use std::sync::{Arc, OnceLock, Weak};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use foxglove::messages::{FrameTransform, FrameTransforms, Quaternion, SceneUpdate, Vector3};
use foxglove::websocket::service::{Service, ServiceSchema};
use foxglove::websocket::{
    AnyClient, Capability, GetParametersResponder, Parameter, ParameterHandler,
    SetParametersResponder,
};
use foxglove::{
    Channel, ChannelBuilder, Context, FoxgloveError, RawChannel, Schema, WebSocketServer,
    WebSocketServerHandle,
};
use panto_bus::{BusError, RawSample, RawSubscriber};
use panto_model::Links;
use panto_protocol::{keys, ConfigRequest};
use panto_recording::recording::Stream;
use panto_runtime::logging::RateLimit;

use panto_recording::derived::{derived_channels, schema_of};

use self::frames::{Frame, Rate, ViewCore, ViewStats};
use self::scene::scene;
use crate::client::Client;

/// Samples queued between zenoh's receive thread and the view: a second of every stream at
/// 10 kHz.
pub const QUEUE_DEPTH: usize = 50_000;
/// How often the controller's status is asked for (its DOB weight, motion and time).
const STATUS_PERIOD: Duration = Duration::from_millis(100);
/// How often the bridge's own stats go out.
const STATS_PERIOD: Duration = Duration::from_secs(1);

#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("serving the view on {listen}: {what}")]
    Server { listen: String, what: String },
}

/// What `pantograph view` serves.
#[derive(Debug, Clone)]
pub struct ViewOptions {
    /// Where the WebSocket server listens (port 0: any free port).
    pub host: String,
    pub port: u16,
    pub rate: Rate,
    /// The robot's links, for drawing the linkage.
    pub links: Links,
    /// The control period, until the controller's start event gives it.
    pub period_s: f64,
}

/// A view being served.
pub struct View {
    addr: SocketAddr,
    server: Arc<OnceLock<WebSocketServerHandle>>,
    subscriber: Option<RawSubscriber>,
    stopping: Arc<AtomicBool>,
    /// Returns the final stats when it ends.
    pump: Option<JoinHandle<ViewStats>>,
    status: Option<JoinHandle<()>>,
}

/// The channels a viewer is offered, by topic.
struct Channels {
    json: BTreeMap<String, Arc<RawChannel>>,
    linkage: Channel<SceneUpdate>,
    /// `world` → `pantograph` (identity), so that a 3D panel knows the linkage's frame.
    frames: Channel<FrameTransforms>,
    /// What the channels and the server are registered in: they close when it goes.
    _context: Arc<Context>,
}

fn json_channel(
    ctx: &Arc<Context>,
    topic: String,
    name: &str,
    schema: Vec<u8>,
) -> Result<Arc<RawChannel>, FoxgloveError> {
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(name, "jsonschema", schema))
        .build_raw()
}

/// A channel the view offers.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    pub topic: String,
    pub schema_name: String,
    /// The JSON Schema of a JSON channel; None for the linkage and its frame (protobuf, the
    /// `foxglove` crate's own `SceneUpdate` and `FrameTransforms`).
    pub json_schema: Option<Vec<u8>>,
}

/// Every channel the view of `robot` offers: the recordings' streams under their names and
/// schemas, then the view's own.
pub fn channel_specs(robot: &str) -> Vec<ChannelSpec> {
    let mut specs: Vec<ChannelSpec> = Stream::ALL
        .into_iter()
        .map(|stream| ChannelSpec {
            topic: stream.key(robot),
            schema_name: stream.type_name().to_string(),
            json_schema: Some(stream.json_schema()),
        })
        .collect();
    let own = [
        (
            "controller",
            "panto.ControllerStatus",
            schema_of::<panto_protocol::ControllerStatus>(),
        ),
        ("stats", "panto.view.ViewStats", schema_of::<ViewStats>()),
    ];
    for (channel, name, schema) in derived_channels().into_iter().chain(own) {
        specs.push(ChannelSpec {
            topic: keys::view(robot, channel),
            schema_name: name.to_string(),
            json_schema: Some(schema),
        });
    }
    for (channel, name) in [
        ("linkage", "foxglove.SceneUpdate"),
        ("tf", "foxglove.FrameTransforms"),
    ] {
        specs.push(ChannelSpec {
            topic: keys::view(robot, channel),
            schema_name: name.to_string(),
            json_schema: None,
        });
    }
    specs
}

impl Channels {
    fn new(ctx: &Arc<Context>, robot: &str) -> Result<Channels, FoxgloveError> {
        let mut json = BTreeMap::new();
        // The JSON ones; the linkage and its frame are the `foxglove` crate's own types.
        for spec in channel_specs(robot) {
            if let Some(schema) = spec.json_schema {
                let channel = json_channel(ctx, spec.topic.clone(), &spec.schema_name, schema)?;
                json.insert(spec.topic, channel);
            }
        }
        Ok(Channels {
            json,
            linkage: ChannelBuilder::new(keys::view(robot, "linkage"))
                .context(ctx)
                .build::<SceneUpdate>(),
            frames: ChannelBuilder::new(keys::view(robot, "tf"))
                .context(ctx)
                .build::<FrameTransforms>(),
            _context: Arc::clone(ctx),
        })
    }

    /// The linkage's frame, once a second with the stats.
    fn log_frames(&self) {
        if self.frames.has_sinks() {
            self.frames.log(&FrameTransforms {
                transforms: vec![FrameTransform {
                    timestamp: None,
                    parent_frame_id: "world".into(),
                    child_frame_id: "pantograph".into(),
                    translation: Some(Vector3 {
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                    }),
                    rotation: Some(Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                        w: 1.0,
                    }),
                }],
            });
        }
    }

    fn log(&self, frame: &Frame) {
        match frame {
            Frame::Json { topic, json, .. } => {
                if let Some(channel) = self.json.get(topic) {
                    channel.log(json);
                }
            }
            Frame::Linkage(l) => {
                if self.linkage.has_sinks() {
                    self.linkage.log(&scene(l));
                }
            }
        }
    }
}

/// The controller's configuration as Foxglove parameters, read and set through its config
/// queryable on a blocking thread (the server's callbacks must not block).
struct ControllerParameters {
    client: Arc<Client>,
    /// Weak: the server owns this handler, and `View::stop` takes the server's handle back.
    server: Weak<OnceLock<WebSocketServerHandle>>,
}

impl ParameterHandler for ControllerParameters {
    fn get(
        &self,
        _viewer: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        let client = Arc::clone(&self.client);
        tokio::task::spawn_blocking(move || match client.config(ConfigRequest::unchanged()) {
            Ok(reply) => {
                responder.respond(controls::named(controls::parameters_of(&reply), &names))
            }
            Err(e) => {
                responder.client().send_error(format!("parameters: {e}"));
                responder.respond(vec![]);
            }
        });
    }

    fn set(
        &self,
        _viewer: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        let client = Arc::clone(&self.client);
        let server = Weak::clone(&self.server);
        tokio::task::spawn_blocking(move || {
            let viewer = responder.client();
            // What to send back when nothing changed: the values as they are.
            let current = |client: &Client| {
                client
                    .config(ConfigRequest::unchanged())
                    .map(|r| controls::parameters_of(&r))
                    .unwrap_or_default()
            };
            let request = match controls::request_of(&parameters) {
                Ok(r) => r,
                Err(e) => {
                    tracing::warn!("view: parameters refused: {e}");
                    viewer.send_error(format!("refused: {e}"));
                    return responder.respond(current(&client));
                }
            };
            match client.config(request) {
                Ok(reply) if reply.accepted => {
                    let values = controls::parameters_of(&reply);
                    if let Some(server) = server.upgrade() {
                        if let Some(server) = server.get() {
                            server.publish_parameter_values(values.clone());
                        }
                    }
                    responder.respond(values);
                }
                Ok(reply) => {
                    tracing::warn!(
                        "view: the controller refused {parameters:?}: {}",
                        reply.reason
                    );
                    viewer.send_error(format!("refused by the controller: {}", reply.reason));
                    responder.respond(controls::parameters_of(&reply));
                }
                Err(e) => {
                    viewer.send_error(format!("parameters: {e}"));
                    responder.respond(vec![]);
                }
            }
        });
    }
}

/// The circle, hold and stop services, each a trajectory request to the controller.
fn services(client: &Arc<Client>) -> Vec<Service> {
    let request_schema = |name: &str, schema: Vec<u8>| {
        ServiceSchema::new(format!("panto.view.{name}")).with_request(
            "json",
            Schema::new(format!("panto.view.{name}Call"), "jsonschema", schema),
        )
    };
    [
        (
            "circle",
            request_schema("Circle", schema_of::<controls::CircleCall>()),
        ),
        (
            "hold",
            request_schema("Hold", schema_of::<controls::HoldCall>()),
        ),
        (
            "stop",
            request_schema("Stop", schema_of::<controls::StopCall>()),
        ),
    ]
    .into_iter()
    .map(|(name, schema)| {
        let client = Arc::clone(client);
        Service::builder(name, schema).blocking_handler_fn(move |request| {
            let command = controls::service_command(request.service_name(), request.payload())
                .map_err(|e| e.to_string())?;
            let ack = client.trajectory(command).map_err(|e| e.to_string())?;
            if !ack.accepted {
                tracing::warn!("view: {} refused: {}", request.service_name(), ack.reason);
                return Err(format!("refused by the controller: {}", ack.reason));
            }
            Ok::<_, String>(br#"{"accepted":true}"#.to_vec())
        })
    })
    .collect()
}

impl View {
    /// Serves `client`'s robot on `options.host:port`, on `runtime`; returns once the server
    /// listens and the robot's streams are subscribed.
    pub fn start(
        client: Client,
        options: &ViewOptions,
        runtime: &tokio::runtime::Handle,
    ) -> Result<View, ViewError> {
        let listen = format!("{}:{}", options.host, options.port);
        let server_error = |what: String| ViewError::Server {
            listen: listen.clone(),
            what,
        };
        let client = Arc::new(client);
        let robot = client.robot.clone();
        let ctx = Context::new();
        let channels = Channels::new(&ctx, &robot).map_err(|e| server_error(e.to_string()))?;
        let server_slot = Arc::new(OnceLock::new());
        let handle = WebSocketServer::new()
            .name(format!("pantograph {robot}"))
            .bind(options.host.clone(), options.port)
            .context(&ctx)
            .tokio_runtime(runtime)
            .capabilities([Capability::Parameters])
            .supported_encodings(["json"])
            .parameter_handler(Arc::new(ControllerParameters {
                client: Arc::clone(&client),
                server: Arc::downgrade(&server_slot),
            }))
            .services(services(&client))
            .start_blocking()
            .map_err(|e| server_error(e.to_string()))?;
        let addr = SocketAddr::new(
            options.host.parse().unwrap_or([127, 0, 0, 1].into()),
            handle.port(),
        );
        let _ = server_slot.set(handle);

        let (tx, rx) = sync_channel::<RawSample>(QUEUE_DEPTH);
        let dropped = Arc::new(AtomicU64::new(0));
        let drops = Arc::clone(&dropped);
        let subscriber = client
            .bus
            .subscribe_raw(&keys::all(&robot), move |sample| {
                if let Err(TrySendError::Full(_)) = tx.try_send(sample) {
                    drops.fetch_add(1, Ordering::Relaxed);
                }
            })?;
        let stopping = Arc::new(AtomicBool::new(false));
        let core = ViewCore::new(&robot, options.links, Some(options.period_s), options.rate);
        let pump = Pump {
            core,
            channels,
            rx,
            dropped,
            stopping: Arc::clone(&stopping),
            server: Arc::clone(&server_slot),
            stats_topic: keys::view(&robot, "stats"),
        };
        let controller_topic = keys::view(&robot, "controller");
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(|e| server_error(format!("starting the {name} thread: {e}")))
        };
        let status_channel = pump.channels.json.get(&controller_topic).cloned();
        let poll_stop = Arc::clone(&stopping);
        let mut status_client = client.for_robot(&robot);
        status_client.timeout = STATUS_PERIOD * 5;
        let status = spawn(
            "view-status",
            Box::new(move || poll_status(&status_client, status_channel, &poll_stop)),
        )?;
        let pump = std::thread::Builder::new()
            .name("view".into())
            .spawn(move || pump.run())
            .map_err(|e| server_error(format!("starting the view thread: {e}")))?;
        Ok(View {
            addr,
            server: server_slot,
            subscriber: Some(subscriber),
            stopping,
            pump: Some(pump),
            status: Some(status),
        })
    }

    /// Where viewers connect.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops serving; returns the final stats.
    pub fn stop(mut self) -> ViewStats {
        self.subscriber.take();
        self.stopping.store(true, Ordering::Relaxed);
        if let Some(status) = self.status.take() {
            let _ = status.join();
        }
        let stats = self
            .pump
            .take()
            .and_then(|pump| pump.join().ok())
            .unwrap_or_default();
        if let Some(server) = Arc::into_inner(self.server).and_then(OnceLock::into_inner) {
            let _ = server.stop();
        }
        stats
    }
}

/// The view's one thread of work: samples from the queue through the core to the server.
struct Pump {
    core: ViewCore,
    channels: Channels,
    rx: Receiver<RawSample>,
    dropped: Arc<AtomicU64>,
    stopping: Arc<AtomicBool>,
    server: Arc<OnceLock<WebSocketServerHandle>>,
    stats_topic: String,
}

impl Pump {
    /// Runs until stopped; returns the final stats.
    fn run(mut self) -> ViewStats {
        let mut frames = Vec::new();
        let mut warn = RateLimit::new();
        let mut next_stats = Instant::now() + STATS_PERIOD;
        while !self.stopping.load(Ordering::Relaxed) {
            match self.rx.recv_timeout(Duration::from_millis(50)) {
                Ok(sample) => {
                    if let Err(e) = self.core.push(&sample.key, &sample.payload, &mut frames) {
                        if let Some(n) = warn.allow() {
                            tracing::warn!("view: {}: {e} ({n} malformed so far)", sample.key);
                        }
                    }
                    for frame in frames.drain(..) {
                        self.channels.log(&frame);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if Instant::now() >= next_stats {
                next_stats += STATS_PERIOD;
                self.publish_stats();
            }
        }
        self.publish_stats();
        self.core.stats().clone()
    }

    fn publish_stats(&mut self) {
        let viewers = self.server.get().map_or(0, |s| s.client_count() as u64);
        let stats = self.core.stats_mut();
        stats.queue_dropped = self.dropped.load(Ordering::Relaxed);
        stats.viewers = viewers;
        let json = serde_json::to_vec(stats).unwrap_or_default();
        if let Some(channel) = self.channels.json.get(&self.stats_topic) {
            channel.log(&json);
        }
        self.channels.log_frames();
    }
}

/// The controller's status on `panto/<robot>/view/controller`, while a viewer subscribes.
fn poll_status(client: &Client, channel: Option<Arc<RawChannel>>, stopping: &AtomicBool) {
    let Some(channel) = channel else { return };
    let mut next = Instant::now();
    let mut warn = RateLimit::new();
    while !stopping.load(Ordering::Relaxed) {
        if channel.has_sinks() {
            match client.controller_status() {
                Ok(status) => {
                    let mut value = serde_json::to_value(status).unwrap_or_default();
                    channel.log(&panto_recording::schema::viewer_json(&mut value, &[]));
                }
                Err(e) => {
                    if let Some(n) = warn.allow() {
                        tracing::warn!("view: controller status: {e} ({n} so far)");
                    }
                }
            }
        }
        next += STATUS_PERIOD;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAYOUT: &str = include_str!("../../../deploy/foxglove/pantograph-layout.json");

    /// Every message path of the shipped layout names a channel the view offers and a field
    /// of its schema; every 3D topic and every service is one the view serves.
    #[test]
    fn the_shipped_layout_names_only_channels_fields_and_services_the_view_serves() {
        let layout: serde_json::Value = serde_json::from_str(LAYOUT).unwrap();
        let specs = channel_specs("r0");
        let mut paths = Vec::new();
        fn collect(v: &serde_json::Value, out: &mut Vec<String>) {
            match v {
                serde_json::Value::Object(m) => {
                    for (k, v) in m {
                        match (k.as_str(), v) {
                            ("value", serde_json::Value::String(s)) => out.push(s.clone()),
                            _ => collect(v, out),
                        }
                    }
                }
                serde_json::Value::Array(a) => a.iter().for_each(|v| collect(v, out)),
                _ => {}
            }
        }
        collect(&layout["configById"], &mut paths);
        assert!(paths.len() >= 10, "{paths:?}");
        for path in &paths {
            let (topic, rest) = path.split_once('.').unwrap();
            let field = rest.split(['[', '.']).next().unwrap();
            let spec = specs
                .iter()
                .find(|s| s.topic == topic)
                .unwrap_or_else(|| panic!("{path}: the view has no channel {topic}"));
            let schema: serde_json::Value =
                serde_json::from_slice(spec.json_schema.as_ref().unwrap()).unwrap();
            assert!(
                schema["properties"].get(field).is_some(),
                "{path}: {} has no field {field}",
                spec.schema_name
            );
        }
        for (id, config) in layout["configById"].as_object().unwrap() {
            if id.starts_with("3D!") {
                for topic in config["topics"].as_object().unwrap().keys() {
                    assert!(specs.iter().any(|s| &s.topic == topic), "{id}: {topic}");
                }
            }
            if id.starts_with("CallService!") {
                let name = config["serviceName"].as_str().unwrap();
                let payload = config["requestPayload"].as_str().unwrap();
                controls::service_command(name, payload.as_bytes())
                    .unwrap_or_else(|e| panic!("{id}: {e}"));
            }
        }
    }
}
