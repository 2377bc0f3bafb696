//! The bench's deployments, started with this crate's launcher: robots on one bus, the
//! supervisor's session the hub (a router, as `pantograph up`).

use std::path::PathBuf;
use std::time::Duration;

use panto_bench::{Deploy, Deployment};
use panto_controller::{Case, Circle};
use panto_model::Config;
use panto_protocol::{Node, NodeStats, Stepping, TrajectoryCommand};
use panto_runtime::args::NodeCommand;

use crate::client::{BusOptions, Client};
use crate::distributed::start_circle;
use crate::launcher::{free_endpoint, LaunchOptions, LocalTransport, NodeSet, Programs};

/// Starts the nodes with `programs` and the Zenoh configuration `zenoh`.
pub struct Launcher {
    pub programs: Programs,
    pub zenoh: PathBuf,
}

struct Robots {
    robots: Vec<Client>,
    nodes: Vec<NodeSet>,
    dir: PathBuf,
}

impl Drop for Robots {
    fn drop(&mut self) {
        // Nodes first (NodeSet's drop), then their configuration file.
        self.nodes.clear();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Deploy for Launcher {
    fn deploy(
        &self,
        config: &Config,
        stepping: Stepping,
        robots: usize,
        transport: LocalTransport,
    ) -> anyhow::Result<Box<dyn Deployment>> {
        self.programs.check().map_err(anyhow::Error::msg)?;
        let dir = std::env::temp_dir().join(format!(
            "pantograph-bench-{}-{}",
            std::process::id(),
            next_id()
        ));
        std::fs::create_dir_all(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        let mut deployment = Robots {
            robots: Vec::new(),
            nodes: Vec::new(),
            dir,
        };
        let config_path = deployment.dir.join("robot.toml");
        let text = toml::to_string(config)?;
        std::fs::write(&config_path, text)
            .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
        let hub = free_endpoint().map_err(|e| anyhow::anyhow!("no free loopback port: {e}"))?;
        let client = Client::connect(
            &BusOptions {
                config_file: Some(self.zenoh.clone()),
                mode: Some("router".into()),
                listen: vec![hub.clone()],
                ..Default::default()
            },
            "r0",
        )?;
        for i in 0..robots {
            let name = format!("r{i}");
            let nodes = NodeSet::launch(&LaunchOptions {
                programs: self.programs.clone(),
                robot: name.clone(),
                stepping,
                config: Some(config_path.clone()),
                zenoh: Some(self.zenoh.clone()),
                hub: hub.clone(),
                transport,
                plant_args: vec![],
                controller_args: NodeCommand {
                    case: Some(Case::TaskDob.name().into()),
                    ..NodeCommand::default()
                }
                .args(),
                observer_args: vec![],
                external: vec![],
            })?;
            deployment.nodes.push(nodes);
            let mut robot = client.for_robot(&name);
            // Eight robots stepping flat out on two cores answer requests late, not never.
            robot.timeout = Duration::from_secs(10);
            deployment.robots.push(robot);
        }
        for robot in &deployment.robots {
            robot
                .wait_alive(&Node::ALL, Duration::from_secs(30))
                .map_err(|e| anyhow::anyhow!("robot {}: {e}", robot.robot))?;
        }
        Ok(Box::new(deployment))
    }
}

impl Deployment for Robots {
    fn robots(&self) -> usize {
        self.robots.len()
    }

    fn start(&self, circle: Circle) -> anyhow::Result<()> {
        for (i, robot) in self.robots.iter().enumerate() {
            start_circle(robot, circle, Case::TaskDob, 1 + i as u64, || Ok(()))
                .map_err(|e| anyhow::anyhow!("robot {}: {e}", robot.robot))?;
        }
        Ok(())
    }

    fn stop(&self) -> anyhow::Result<()> {
        for robot in &self.robots {
            robot
                .trajectory(TrajectoryCommand::Stop)
                .map_err(|e| anyhow::anyhow!("robot {}: {e}", robot.robot))?;
        }
        Ok(())
    }

    fn stats(&self, robot: usize, node: Node) -> anyhow::Result<NodeStats> {
        let client = self
            .robots
            .get(robot)
            .ok_or_else(|| anyhow::anyhow!("no robot r{robot}"))?;
        Ok(client.stats(node)?)
    }
}

fn next_id() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    NEXT.fetch_add(1, Ordering::Relaxed)
}
