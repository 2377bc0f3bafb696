//! How a controller node starts: one controller per plant. It refuses to start while another
//! controller of the robot is alive and answering; the token of one that does not answer (a
//! controller killed over QUIC keeps its token at the router until its lease runs out) is waited
//! out, so that a controller an agent restarts after a crash comes up. The rule itself is
//! [`crate::inbox::peers`], sans-I/O; here the looking and asking.

use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use panto_bus::{Bus, BusError};
use panto_protocol::{keys, Ack, ControllerStatus};
use panto_runtime::signals::is_set;

use crate::inbox::{peers, Peers, STALE_PEER_GRACE};

/// Why the controller did not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(
        "another controller is alive for robot {robot} ({others}): refusing to start, one \
         controller per plant; stop the other first"
    )]
    AnotherController { robot: String, others: String },
}

/// How long to look for another controller of the robot at start.
const PEER_CHECK: Duration = Duration::from_secs(1);
/// How long a starting controller waits for another one's status: a live controller answers
/// within a poll of its loop.
const STATUS_ASK: Duration = Duration::from_millis(500);

/// One controller per plant: refuses to start while another controller of the robot is
/// alive and answering. The token of one that does not answer (killed over QUIC, whose link
/// the router drops only when its lease runs out) is waited out, up to [`STALE_PEER_GRACE`],
/// so that a controller an agent restarts after a crash comes up.
pub(crate) fn refuse_a_second_controller(
    bus: &Bus,
    robot: &str,
    shutdown: &AtomicBool,
) -> Result<(), StartError> {
    let key = keys::controller_instances(robot);
    // A client (a deployment's node) reaches everything through its router: once linked, a
    // liveliness query is answered with every token, in a round trip. A peer learns of the
    // other peers as its links come up (the router does not answer for them): it watches for
    // the whole look.
    let linked = bus.is_client() && bus.wait_router(PEER_CHECK);
    let mut watch = match linked {
        true => None,
        false => {
            let mut watch = bus.liveliness_watch(&key)?;
            let deadline = Instant::now() + PEER_CHECK;
            while watch.alive().is_empty() && Instant::now() < deadline && !is_set(shutdown) {
                std::thread::sleep(Duration::from_millis(10));
                watch.poll();
            }
            Some(watch)
        }
    };
    let mut others = || -> Result<Vec<String>, BusError> {
        match &mut watch {
            None => bus.alive(&key, PEER_CHECK),
            Some(watch) => {
                watch.poll();
                Ok(watch.alive().iter().cloned().collect())
            }
        }
    };
    let began = Instant::now();
    let mut said = false;
    loop {
        let alive = others()?;
        let answers = !alive.is_empty()
            && matches!(
                bus.get::<Ack, ControllerStatus>(&keys::status(robot), None, STATUS_ASK),
                Ok(panto_bus::Answer::Replies(r)) if r.iter().any(Result::is_ok)
            );
        match peers(alive.len(), answers, began.elapsed()) {
            Peers::Start => return Ok(()),
            Peers::Wait if !is_set(shutdown) => {
                if !said {
                    tracing::info!(
                        others = ?alive,
                        "another controller's token is alive but it does not answer (killed: the router drops its link when the lease runs out): waiting up to {STALE_PEER_GRACE:?} for it to go"
                    );
                    said = true;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            Peers::Wait | Peers::Refuse => {
                return Err(StartError::AnotherController {
                    robot: robot.to_string(),
                    others: alive.join(", "),
                })
            }
        }
    }
}
