//! The plant role: the kit is the controller (and the observer the plant does not need).

use super::*;

/// The plant role: the kit is the controller (and the observer it does not need).
impl Kit<'_> {
    pub(super) fn plant(&mut self) -> Result<(), BusError> {
        let probe = self.bus.encoding_probe(&keys::sensors(&self.robot))?;
        let mut sensors = self
            .bus
            .subscriber::<Sensors>(&keys::sensors(&self.robot), 4096)?;
        let commands = self
            .bus
            .publisher::<Command>(&keys::command(&self.robot), StreamQos::Control)?;
        let reset = self.reset(Some(&mut sensors));
        let reset_ok = self.record("reset", HEADERS, reset);
        let answer = match (reset_ok, self.target.stepping) {
            (false, _) => Err("not checked: the reset failed".into()),
            (true, Stepping::Lockstep) => self.lockstep_answers(&mut sensors, &commands),
            (true, Stepping::Realtime) => self.realtime_answers(&mut sensors, &commands),
        };
        self.record("answer", STEPPING, answer);
        let encoding = declared::<Sensors>(&probe);
        self.record("encoding", ENCODING, encoding);
        let stale = self.stale_run(&mut sensors, &commands);
        self.record("stale-run", HEADERS, stale);
        let last = sensors.latest().0.map_or(Header::new(0, 0), |s| s.header);
        let wrong = self.wrong_version(&Command {
            header: last,
            current_a: [0.0; 2],
            estimate_seq: None,
        });
        self.record("wrong-version", VERSIONS, wrong);
        let malformed = self.malformed();
        self.record("malformed", ENCODING, malformed);
        let refusals = self.reset_refusals();
        self.record("reset-refusals", REQUESTS, refusals);
        match self.target.stepping {
            Stepping::Lockstep => {
                let timeout = self.step_timeout(&mut sensors, &commands);
                self.record("step-timeout", SAFETY, timeout);
            }
            Stepping::Realtime => {
                let watchdog = self.watchdog(&mut sensors, &commands);
                self.record("watchdog", SAFETY, watchdog);
            }
        }
        self.readiness();
        Ok(())
    }

    /// Lockstep: each Command(k) of the run gets Sensors(k + 1), and nothing steps without it.
    fn lockstep_answers(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        let mut stale = 0;
        for k in 0..STEPS {
            let s = match sensors.wait_for(self.epoch, k, ANSWER, &mut stale) {
                panto_bus::Waited::Found(s) => s,
                panto_bus::Waited::Ahead(s) => {
                    return Err(format!(
                        "waiting for Sensors({k}), got Sensors({}): it stepped without a command",
                        s.header.seq
                    ))
                }
                panto_bus::Waited::TimedOut => {
                    return Err(format!(
                        "no Sensors({k}) within {ANSWER:?} of Command({})",
                        k.saturating_sub(1)
                    ))
                }
            };
            commands
                .put(&answer_to(&s, [0.2, -0.2]))
                .map_err(|e| e.to_string())?;
        }
        match sensors.wait_for(self.epoch, STEPS, ANSWER, &mut stale) {
            panto_bus::Waited::Found(_) => Ok(format!(
                "{STEPS} commands, {STEPS} steps, each after its command"
            )),
            _ => Err(format!("no Sensors({STEPS}) after the last command")),
        }
    }

    /// Realtime: a sample every period on its own deadline, commands answered as they come.
    fn realtime_answers(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        let rate = self.target.config.control.rate_hz;
        let watch = Duration::from_millis(500);
        let start = Instant::now();
        let (mut first, mut last, mut count, mut gaps) = (None, 0u64, 0u64, 0u64);
        while start.elapsed() < watch {
            let Some(s) = sensors.recv_timeout(ANSWER) else {
                return Err(format!("no sample within {ANSWER:?}"));
            };
            if s.header.epoch != self.epoch {
                continue;
            }
            if first.is_some() && s.header.seq != last + 1 {
                gaps += 1;
            }
            first.get_or_insert(s.header.seq);
            last = s.header.seq;
            count += 1;
            commands
                .put(&answer_to(&s, [0.0, 0.0]))
                .map_err(|e| e.to_string())?;
        }
        let steps = last - first.unwrap_or(last);
        let measured = steps as f64 / start.elapsed().as_secs_f64();
        let detail = format!(
            "{count} samples, steps at {measured:.0} Hz (configured {rate:.0} Hz), {gaps} gaps"
        );
        if (measured - rate).abs() <= 0.25 * rate {
            Ok(detail)
        } else {
            Err(detail)
        }
    }

    /// Commands of another run are never applied: counted as stale, and (lockstep) no step.
    fn stale_run(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        let s = current(sensors)?;
        let mut other = answer_to(&s, [0.5, 0.5]);
        other.header.epoch ^= 1;
        let counted = self.counted(
            "a Command of another run",
            |s| s.stale_samples,
            |_| commands.put(&other),
        )?;
        if self.target.stepping == Stepping::Lockstep {
            if let Some(next) = sensors
                .recv_timeout(QUIET)
                .filter(|n| n.header.seq > s.header.seq)
            {
                return Err(format!(
                    "stepped to {} on a command of another run",
                    next.header.seq
                ));
            }
            // Go on in the kit's run.
            commands
                .put(&answer_to(&s, [0.2, -0.2]))
                .map_err(|e| e.to_string())?;
        }
        Ok(counted)
    }

    /// Lockstep: with the mechanism moving and no command for `plant.step_timeout_s`, the plant
    /// brakes to rest on its own, flags it and records the brake.
    fn step_timeout(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        // Push the mechanism for a while so that it moves when the commands stop.
        let mut stale = 0;
        let now = current(sensors)?;
        let mut k = now.header.seq;
        for _ in 0..STEPS {
            match sensors.wait_for(self.epoch, k, ANSWER, &mut stale) {
                panto_bus::Waited::Found(s) => {
                    commands
                        .put(&answer_to(&s, [1.0, -1.0]))
                        .map_err(|e| e.to_string())?;
                    k += 1;
                }
                _ => return Err(format!("no Sensors({k}) while pushing the mechanism")),
            }
        }
        let timeout = Duration::from_secs_f64(self.target.config.plant.step_timeout_s);
        let deadline = Instant::now() + timeout + 3 * ANSWER;
        while let Some(s) = sensors.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            if s.header.epoch == self.epoch
                && s.header.seq > k
                && s.flags & sensor_flags::WATCHDOG_BRAKE != 0
            {
                let brake = match self.ask_stats()?.counters {
                    NodeCounters::Plant(p) => p.last_brake,
                    _ => None,
                };
                return match brake {
                    Some(b)
                        if matches!(
                            b.reason,
                            BrakeReason::ControllerGone | BrakeReason::ControllerSilent
                        ) =>
                    {
                        Ok(format!(
                            "braked on its own from step {} ({})",
                            b.step,
                            b.reason.describe()
                        ))
                    }
                    other => Err(format!("braked, but the stats' last_brake is {other:?}")),
                };
            }
        }
        Err(format!(
            "no braked sample within {:.1} s of the last command",
            (timeout + 3 * ANSWER).as_secs_f64()
        ))
    }

    /// Realtime: with no fresh command for `plant.watchdog_periods`, zero torque and
    /// `WATCHDOG_BRAKE`, and a trip counted.
    fn watchdog(
        &self,
        sensors: &mut Subscriber<Sensors>,
        commands: &panto_bus::Publisher<Command>,
    ) -> Outcome {
        // Commands first, so that one is held when they stop.
        for _ in 0..20 {
            if let Some(s) = sensors.recv_timeout(ANSWER) {
                commands
                    .put(&answer_to(&s, [0.1, -0.1]))
                    .map_err(|e| e.to_string())?;
            }
        }
        let trips = |stats: &NodeStats| match &stats.counters {
            NodeCounters::Plant(p) => p.watchdog_trips,
            _ => 0,
        };
        let before = trips(&self.ask_stats()?);
        let deadline = Instant::now() + ANSWER;
        while let Some(s) = sensors.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            if s.flags & sensor_flags::WATCHDOG_BRAKE != 0 {
                if s.applied_current_a != [0.0; 2] {
                    return Err(format!(
                        "WATCHDOG_BRAKE at step {} with current {:?}",
                        s.header.seq, s.applied_current_a
                    ));
                }
                let after = trips(&self.ask_stats()?);
                return if after > before {
                    Ok(format!(
                        "zero torque and WATCHDOG_BRAKE from step {}; trips {before} → {after}",
                        s.header.seq
                    ))
                } else {
                    Err(format!(
                        "braked at step {} but no trip counted",
                        s.header.seq
                    ))
                };
            }
        }
        Err(format!(
            "no WATCHDOG_BRAKE within {ANSWER:?} of the last command"
        ))
    }
}
