//! Keeping started nodes running: the loop behind `up`, on tokio. It waits on two kinds of
//! event at once, a stop signal (SIGINT, SIGTERM) and a child's exit (SIGCHLD), with no
//! polling; when one comes, the other nodes are stopped in order.
//!
//! The control loops themselves never run here: they are plain threads on absolute deadlines
//! in their own processes (ARCHITECTURE.md says why).

use std::time::Duration;

use tokio::signal::unix::{signal, Signal, SignalKind};

use crate::launcher::NodeSet;

/// Why supervision ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ended {
    /// SIGINT or SIGTERM: a requested stop.
    Stopped,
    /// A node exited on its own (its name and status).
    Exited(String),
}

/// What the nodes' shutdown left.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcome {
    pub ended: Ended,
    /// Nodes that did not stop within the grace period and were killed.
    pub killed: Vec<String>,
}

/// The signals supervision waits on, registered from the moment this exists: a Ctrl-C while
/// the nodes are still starting is not lost (nor does it kill the supervisor outright).
pub struct Signals {
    term: Signal,
    int: Signal,
    child: Signal,
}

impl Signals {
    /// Registers SIGTERM, SIGINT and SIGCHLD; needs a tokio runtime with signals enabled.
    pub fn register() -> std::io::Result<Signals> {
        Ok(Signals {
            term: signal(SignalKind::terminate())?,
            int: signal(SignalKind::interrupt())?,
            child: signal(SignalKind::child())?,
        })
    }
}

/// Waits until a stop signal or until a node exits, then stops every node (SIGTERM, SIGKILL
/// after `grace`).
pub async fn supervise(nodes: &mut NodeSet, signals: &mut Signals, grace: Duration) -> Outcome {
    let ended = loop {
        // A child may have exited before its SIGCHLD was awaited: look first.
        if let Some(exited) = nodes.exited() {
            break Ended::Exited(exited);
        }
        tokio::select! {
            _ = signals.term.recv() => break Ended::Stopped,
            _ = signals.int.recv() => break Ended::Stopped,
            _ = signals.child.recv() => continue,
        }
    };
    let killed = nodes.shutdown(grace);
    Outcome { ended, killed }
}

/// Supervision for a caller that is not async: a one-thread runtime and the signals,
/// registered when this is made (before the nodes start).
pub struct Supervisor {
    runtime: tokio::runtime::Runtime,
    signals: Signals,
}

impl Supervisor {
    pub fn new() -> std::io::Result<Supervisor> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let signals = {
            let _entered = runtime.enter();
            Signals::register()?
        };
        Ok(Supervisor { runtime, signals })
    }

    /// [`supervise`] until it ends.
    pub fn run(&mut self, nodes: &mut NodeSet, grace: Duration) -> Outcome {
        self.runtime
            .block_on(supervise(nodes, &mut self.signals, grace))
    }

    /// Waits for SIGINT or SIGTERM, for at most `limit` (None: no limit). True when a stop
    /// was asked (also one that came before this call).
    pub fn wait_stop(&mut self, limit: Option<Duration>) -> bool {
        let Signals { term, int, .. } = &mut self.signals;
        self.runtime.block_on(async {
            let stop = async {
                tokio::select! {
                    _ = term.recv() => {}
                    _ = int.recv() => {}
                }
            };
            match limit {
                Some(limit) => tokio::time::timeout(limit, stop).await.is_ok(),
                None => {
                    stop.await;
                    true
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    /// `sleep 30` itself, not a shell around it: SIGTERM must reach the process that holds
    /// the test's output.
    fn sleeper() -> std::process::Child {
        Command::new("sleep").arg("30").spawn().unwrap()
    }

    fn exits_with_3() -> std::process::Child {
        Command::new("sh")
            .args(["-c", "sleep 0.05; exit 3"])
            .spawn()
            .unwrap()
    }

    /// Both ends in one test: a SIGTERM raised here would reach a second supervision
    /// running beside it in the same process.
    #[test]
    fn a_node_exit_or_a_sigterm_ends_supervision_and_the_nodes_are_stopped() {
        let mut nodes = NodeSet::from_children(vec![
            ("plant".into(), sleeper()),
            ("controller".into(), exits_with_3()),
        ]);
        let mut supervisor = Supervisor::new().unwrap();
        let outcome = supervisor.run(&mut nodes, Duration::from_secs(2));
        match &outcome.ended {
            Ended::Exited(what) => assert!(what.starts_with("controller exited"), "{what}"),
            other => panic!("{other:?}"),
        }
        assert!(
            outcome.killed.is_empty(),
            "sleep stops on SIGTERM: {outcome:?}"
        );
        assert!(nodes.pids().is_empty());
        assert!(
            !supervisor.wait_stop(Some(Duration::from_millis(10))),
            "no stop asked yet"
        );

        let mut nodes = NodeSet::from_children(vec![("plant".into(), sleeper())]);
        let Supervisor {
            runtime,
            mut signals,
        } = supervisor;
        let outcome = runtime.block_on(async {
            let supervised = supervise(&mut nodes, &mut signals, Duration::from_secs(2));
            let raise = async {
                tokio::time::sleep(Duration::from_millis(50)).await;
                // SIGTERM to this test process: tokio's handler, installed by now, takes it.
                let me = std::process::id().to_string();
                let _ = tokio::process::Command::new("kill")
                    .args(["-TERM", &me])
                    .status()
                    .await;
                std::future::pending::<()>().await
            };
            tokio::select! {
                outcome = supervised => outcome,
                _ = raise => unreachable!(),
            }
        });
        assert_eq!(outcome.ended, Ended::Stopped);
        assert!(nodes.pids().is_empty());
    }
}
