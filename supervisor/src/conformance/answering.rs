//! The observer and controller roles: the kit is the plant (and, for a controller, the
//! observer), publishing samples of a simulated robot.

use super::*;

/// The observer and controller roles: the kit is the plant (and, for a controller, the
/// observer), publishing samples of a simulated robot.
impl Kit<'_> {
    pub(super) fn answering(&mut self, role: Node) -> Result<(), BusError> {
        let robot = self.robot.clone();
        let sensors = self
            .bus
            .publisher::<Sensors>(&keys::sensors(&robot), StreamQos::Control)?;
        let estimates = self
            .bus
            .publisher::<Estimate>(&keys::estimate(&robot), StreamQos::Control)?;
        let answer_key = match role {
            Node::Observer => keys::estimate(&robot),
            _ => keys::command(&robot),
        };
        let probe = self.bus.encoding_probe(&answer_key)?;
        let mut answers = match role {
            Node::Observer => Answers::Estimates(
                self.bus
                    .subscriber::<Estimate>(&keys::estimate(&robot), 4096)?,
            ),
            _ => Answers::Commands(
                self.bus
                    .subscriber::<Command>(&keys::command(&robot), 4096)?,
            ),
        };
        let reset = self.reset(None);
        let mut reset_ok = self.record("reset", HEADERS, reset);
        if role == Node::Controller {
            // A stopped controller sends nothing in lockstep: it is told to hold first.
            let hold = self.hold();
            reset_ok &= self.record("trajectory", LIVELINESS, hold);
        }
        let answer = if reset_ok {
            self.answers(&sensors, &estimates, &mut answers)
        } else {
            Err("not checked: the reset (or the hold) failed".into())
        };
        self.record("answer", STEPPING, answer);
        let encoding = match role {
            Node::Observer => declared::<Estimate>(&probe),
            _ => declared::<Command>(&probe),
        };
        self.record("encoding", ENCODING, encoding);
        let wrong = self.wrong_version(&Sensors {
            header: Header::new(STEPS + 1, 0).in_epoch(self.epoch),
            encoder_counts: [0; 2],
            psd_counts: [0; 2],
            applied_current_a: [0.0; 2],
            flags: 0,
        });
        self.record("wrong-version", VERSIONS, wrong);
        let malformed = self.malformed();
        self.record("malformed", ENCODING, malformed);
        let refusals = self.reset_refusals();
        self.record("reset-refusals", REQUESTS, refusals);
        self.readiness();
        Ok(())
    }

    /// The controller's trajectory queryable is served (the readiness contract) and takes a
    /// hold at the configured centre.
    fn hold(&self) -> Outcome {
        let key = keys::trajectory(&self.robot);
        let at = self.target.config.trajectory.center_m;
        let request = TrajectoryRequest {
            header: Header::new(0, 0).in_epoch(self.epoch),
            command: TrajectoryCommand::Hold { position_m: at },
        };
        match self
            .bus
            .get::<TrajectoryRequest, Ack>(&key, Some(&request), ANSWER)
        {
            Ok(Answer::Replies(r)) => match r.into_iter().next() {
                Some(Ok(ack)) if ack.accepted => {
                    Ok(format!("{key} served; a hold at {at:?} accepted"))
                }
                Some(Ok(ack)) => Err(format!("a hold at {at:?} refused: {}", ack.reason)),
                Some(Err(e)) => Err(format!("{key}: {e}")),
                None => Err(format!("{key}: no reply within {ANSWER:?}")),
            },
            Ok(Answer::Unmatched) => Err(format!("{key} is not served")),
            Err(e) => Err(e.to_string()),
        }
    }

    /// Each Sensors(k) of a simulated robot gets its answer with the same header.
    fn answers(
        &self,
        sensors: &panto_bus::Publisher<Sensors>,
        estimates: &panto_bus::Publisher<Estimate>,
        answers: &mut Answers,
    ) -> Outcome {
        let config = &self.target.config;
        let mut drive =
            SimDrive::new(config, config.trajectory.center_m, 1).map_err(|e| e.to_string())?;
        let period = Duration::from_secs_f64(config.control.period_s());
        for k in 0..STEPS {
            let stamp = match self.target.stepping {
                Stepping::Lockstep => (k as f64 * config.control.period_s() * 1e9).round() as u64,
                Stepping::Realtime => panto_plant_sim::node::wall_clock_ns(),
            };
            let header = Header::new(k, stamp).in_epoch(self.epoch);
            let r = drive.read();
            let sample = Sensors {
                header,
                encoder_counts: r.raw_encoder_counts,
                psd_counts: r.psd_counts,
                applied_current_a: r.applied_current_a,
                flags: r.flags,
            };
            sensors.put(&sample).map_err(|e| e.to_string())?;
            if let Answers::Commands(_) = answers {
                // The observer's part, so that the controller has the estimate it waits for.
                estimates
                    .put(&Estimate {
                        header,
                        valid: true,
                        joint_disturbance_nm: [0.0; 2],
                        task_disturbance_n: [0.0; 2],
                    })
                    .map_err(|e| e.to_string())?;
            }
            let started = Instant::now();
            let answered = answers.wait(header, ANSWER)?;
            drive.write(answered);
            if self.target.stepping == Stepping::Realtime {
                std::thread::sleep(period.saturating_sub(started.elapsed()));
            }
        }
        Ok(format!(
            "{STEPS} samples, each answered with its own header"
        ))
    }
}

/// What the node under test answers with.
enum Answers {
    Estimates(Subscriber<Estimate>),
    Commands(Subscriber<Command>),
}

impl Answers {
    /// The answer to the sample of `header` (its currents, for a command), within `timeout`.
    fn wait(&mut self, header: Header, timeout: Duration) -> Result<[f64; 2], String> {
        let deadline = Instant::now() + timeout;
        let (name, found) = match self {
            Answers::Estimates(sub) => (
                "Estimate",
                answer_of(sub, header, deadline).map(|e| (e.header, [0.0; 2])),
            ),
            Answers::Commands(sub) => (
                "Command",
                answer_of(sub, header, deadline).map(|c| (c.header, c.current_a)),
            ),
        };
        match found {
            Some((h, current)) if h == header => Ok(current),
            Some((h, _)) => Err(format!(
                "{name}({}) carries {h:?}, not the sample's {header:?}",
                header.seq
            )),
            None => Err(format!("no {name}({}) within {timeout:?}", header.seq)),
        }
    }
}

/// The first message of the sample's run and step before `deadline`.
fn answer_of<M: Message>(sub: &mut Subscriber<M>, header: Header, deadline: Instant) -> Option<M> {
    while let Some(m) = sub.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        let h = m.header();
        if h.epoch == header.epoch && h.seq == header.seq {
            return Some(m);
        }
    }
    None
}
