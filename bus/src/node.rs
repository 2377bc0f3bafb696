//! What every node program does around its loop with the bus: its session from the node's
//! flags, and its state shared with the receive callbacks that step it. The flags, signals,
//! logging and meters themselves are the node runtime's (`panto_runtime`), free of zenoh.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use panto_runtime::args::{node_identity, NodeArgs};
use panto_runtime::signals::{exit_with_parent, shutdown_flag};

use crate::{BusError, BusOptions};

/// The session of `program` (plant-sim, observer, controller) with the node's flags.
pub fn bus_options(args: &NodeArgs, program: &str) -> BusOptions {
    let client = args.mode.as_deref() == Some("client");
    BusOptions {
        config_file: args.zenoh.clone(),
        mode: args.mode.clone(),
        connect: args.connect.clone(),
        listen: args.listen.clone(),
        faults: args.inject_faults.clone(),
        wait_for_router: client,
        tls: args.tls.as_ref().map(|dir| crate::TlsIdentity {
            dir: dir.clone(),
            name: args
                .identity
                .clone()
                .unwrap_or_else(|| node_identity(&args.robot, program)),
        }),
    }
}

/// Why a node could not start its session.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Bus(#[from] crate::BusError),
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        source: std::io::Error,
    },
}

/// What every node program does around its loop: checks the robot id, `prepare`s (loads the
/// configuration), opens the session from the flags, runs `node` until SIGINT/SIGTERM and closes
/// the session. Any error is one line `<program>: error: …` on stderr and exit code 1.
pub fn run_program<C, E: std::fmt::Display>(
    program: &str,
    args: &NodeArgs,
    prepare: impl FnOnce() -> Result<C, E>,
    node: impl FnOnce(&crate::Bus, C, &AtomicBool) -> Result<(), E>,
) -> std::process::ExitCode {
    let fail = |e: &dyn std::fmt::Display| {
        eprintln!("{program}: error: {e:#}");
        std::process::ExitCode::FAILURE
    };
    if let Err(e) = panto_protocol::keys::validate_robot_id(&args.robot) {
        return fail(&e);
    }
    let prepared = match prepare() {
        Ok(prepared) => prepared,
        Err(e) => return fail(&e),
    };
    let (bus, shutdown) = match open_session(program, args) {
        Ok(opened) => opened,
        Err(e) => return fail(&e),
    };
    if let Err(e) = node(&bus, prepared, &shutdown) {
        return fail(&e);
    }
    match bus.close() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => fail(&e),
    }
}

/// Opens the node's session, then installs the shutdown flag (and `--exit-with-parent`).
/// The handlers come after the session on purpose: a client still waiting for its router
/// (the deploy configs retry forever) dies of SIGTERM like any program.
pub fn open_session(
    program: &str,
    args: &NodeArgs,
) -> Result<(crate::Bus, Arc<AtomicBool>), StartError> {
    let bus = crate::Bus::open(&bus_options(args, program))?;
    let shutdown = shutdown_flag().map_err(|source| StartError::Io {
        what: "installing signal handlers",
        source,
    })?;
    if args.exit_with_parent {
        exit_with_parent(&shutdown).map_err(|source| StartError::Io {
            what: "--exit-with-parent",
            source,
        })?;
    }
    Ok((bus, shutdown))
}

/// A node's state, shared by the zenoh receive callbacks that step it
/// ([`crate::Bus::subscribe_inline`]) and the node's own thread (requests, timeouts). A step
/// that fails on a receive thread leaves its error here for the node's thread to return.
pub struct Shared<N> {
    state: Arc<Mutex<N>>,
    failure: Arc<Mutex<Option<BusError>>>,
}

impl<N: Send + 'static> Shared<N> {
    pub fn new(state: N) -> Self {
        Shared {
            state: Arc::new(Mutex::new(state)),
            failure: Arc::new(Mutex::new(None)),
        }
    }

    /// The state (after a panic elsewhere, as that left it).
    pub fn lock(&self) -> MutexGuard<'_, N> {
        lock(&self.state)
    }

    /// A callback for [`crate::Bus::subscribe_inline`] that runs `step` under the lock; the
    /// first error it returns is kept for [`Self::take_failure`].
    pub fn step_with<M: 'static>(
        &self,
        step: fn(&mut N, M) -> Result<(), BusError>,
    ) -> impl Fn(M) + Send + Sync + 'static {
        let (state, failure) = (Arc::clone(&self.state), Arc::clone(&self.failure));
        move |message| {
            let outcome = step(&mut lock(&state), message);
            if let Err(e) = outcome {
                lock(&failure).get_or_insert(e);
            }
        }
    }

    /// Why a step on a receive thread failed, if one did.
    pub fn take_failure(&self) -> Option<BusError> {
        lock(&self.failure).take()
    }
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}
