//! The controller node's motion requests: trajectories (circle, hold, path, feed, stop), a
//! path upload's parts taken in order, its whole check on a thread of its own (answered when
//! done), and a started path's samples announced for recordings.

use std::sync::Arc;

use panto_bus::{BusError, Request};
use panto_protocol::{
    Ack, ControllerChange, ControllerEvent, Header, PathRequest, RequestError, Stepping,
    TrajectoryCommand, TrajectoryRequest, PATH_CHUNK_POINTS,
};

use super::ControllerNode;
use crate::requests::apply_trajectory;
use crate::upload::{self, Received};

/// A path upload's check, and the request its answer goes to.
pub(super) struct Checked {
    upload: u64,
    request: Request,
    outcome: Result<Arc<panto_path::TimedPath>, RequestError>,
}

impl ControllerNode {
    /// One part of a path's upload: answered at once, except the last, which is answered
    /// when the thread checking the whole path is done ([`Self::answer_checks`]).
    pub(super) fn on_path(
        &mut self,
        request: Request,
        admitted: Result<PathRequest, RequestError>,
    ) -> Result<(), BusError> {
        match admitted.and_then(|r| self.uploads.receive(r)) {
            Ok(Received::Stored) => request.reply(&Ack::of(Header::new(0, 0), Ok(()))),
            Ok(Received::Complete { upload, path }) => {
                let (robot, control, limits) = (
                    self.config.robot,
                    *self.controller.control(),
                    *self.controller.limits(),
                );
                let answers = self.checks.0.clone();
                let spawned =
                    std::thread::Builder::new()
                        .name("path-check".into())
                        .spawn(move || {
                            let outcome = upload::check(&robot, &control, &limits, path);
                            let _ = answers.send(Checked {
                                upload,
                                request,
                                outcome,
                            });
                        });
                if let Err(e) = spawned {
                    let refused = RequestError::new("part", format!("no thread to check it: {e}"));
                    self.uploads.checked(upload, Err(refused));
                    tracing::warn!("path {upload} not checked: no thread: {e}");
                }
                Ok(())
            }
            Err(refused) => request.reply(&Ack::of(Header::new(0, 0), Err(refused))),
        }
    }

    /// Answers the uploads whose check ended.
    pub(super) fn answer_checks(&mut self) -> Result<(), BusError> {
        while let Ok(done) = self.checks.1.try_recv() {
            let reply = match &done.outcome {
                Ok(path) => {
                    tracing::info!(
                        upload = done.upload,
                        samples = path.points.len(),
                        duration_s = path.duration_s(),
                        "path checked"
                    );
                    Ok(())
                }
                Err(refused) => Err(refused.clone()),
            };
            self.uploads.checked(done.upload, done.outcome);
            done.request.reply(&Ack::of(Header::new(0, 0), reply))?;
        }
        Ok(())
    }

    /// A trajectory (circle, hold, stop): only a query of this key carrying a request
    /// ([`Requests::command`]); anything else is refused and changes nothing.
    pub(super) fn on_trajectory(
        &mut self,
        request: &Request,
        admitted: Result<TrajectoryRequest, RequestError>,
    ) -> Result<(), BusError> {
        let seq = self.pending.map_or(self.last_seq, |s| s.header.seq);
        let measured = self
            .last_sensors
            .map(|s| self.controller.measured_position_m(&s));
        let outcome = admitted.and_then(|r| {
            apply_trajectory(&mut self.controller, &r, &self.uploads, measured, seq)?;
            match r.command {
                TrajectoryCommand::Pause
                | TrajectoryCommand::Resume
                | TrajectoryCommand::FeedOverride { .. } => {
                    if let Some(clock) = self.controller.feed() {
                        self.announce(ControllerChange::Feed(clock.into()));
                    }
                }
                TrajectoryCommand::Path { upload } => {
                    self.publish_path(upload, seq);
                    self.announce(ControllerChange::Trajectory(r.command));
                }
                _ => self.announce(ControllerChange::Trajectory(r.command)),
            }
            self.last_command = None;
            Ok(())
        });
        let reply = Ack::of(Header::new(0, 0), outcome);
        request.reply(&reply)?;
        // Lockstep: a plant waiting at step k starts moving at once.
        if reply.accepted && self.stepping == Stepping::Lockstep {
            if let Some(s) = self.pending.take() {
                self.answer(s)?;
            }
        }
        Ok(())
    }

    /// Publishes the samples of the path `upload` starts, in parts, at once (they are data for
    /// recordings, not a change of state; the `Trajectory` change that starts it follows with
    /// the next step).
    fn publish_path(&mut self, upload: u64, seq: u64) {
        let Ok(path) = self.uploads.ready(upload) else {
            return;
        };
        let header = Header::new(seq, 0).in_epoch(self.inbox.run().unwrap_or(0));
        let total = u32::try_from(path.points.len()).unwrap_or(u32::MAX);
        for (i, part) in path.points.chunks(PATH_CHUNK_POINTS).enumerate() {
            let event = ControllerEvent {
                header,
                change: ControllerChange::PathSamples {
                    upload,
                    period_s: path.period_s,
                    total,
                    offset: u32::try_from(i * PATH_CHUNK_POINTS).unwrap_or(u32::MAX),
                    points: part.to_vec(),
                },
            };
            if let Err(e) = self.events.put(&event) {
                self.events_dropped += 1;
                if let Some(suppressed) = self.events_warn.allow() {
                    tracing::warn!(suppressed, "a path's samples not announced: {e}");
                }
            }
        }
    }
}
