//! Faults injected into the real processes on loopback: a controller killed during a circle
//! (realtime and lockstep), an observer killed and restarted, a supervisor killed. Each test
//! asserts the outcome on positions, torques and counters.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use panto_e2e::stack::{
    assert_at_rest, circle, circle_wait, is_at_rest, max_error, newest, realtime_dob_config, start,
    start_with, words, Flags,
};
use panto_model::Config;
use panto_protocol::{keys, sensor_flags, BrakeReason, Command, Sensors, Truth};
use panto_protocol::{Node, Stepping};

#[test]
fn controller_killed_in_realtime_the_watchdog_cuts_the_torque_and_the_robot_stops() {
    let _guard = panto_e2e::alone();
    // 1 kHz with the paper's gains (the shipped ones are tuned for 10 kHz).
    let mut config = Config::paper_gains().unwrap();
    config.control.rate_hz = 1000.0;
    config.trajectory.turns = 10.0;
    let watchdog = u64::from(config.plant.watchdog_periods);
    let stack = start("fault-rt", &config, Stepping::Realtime, "task-pd");
    // Every period of the plant and every command, drained all along (an undrained queue
    // would push back on the plant).
    let mut sensors = stack
        .client
        .bus
        .subscriber::<Sensors>(&keys::sensors("r0"), 1 << 16)
        .unwrap();
    let mut truth = stack
        .client
        .bus
        .subscriber::<Truth>(&keys::truth("r0"), 1 << 16)
        .unwrap();
    let mut commands = stack
        .client
        .bus
        .subscriber::<Command>(&keys::command("r0"), 1 << 16)
        .unwrap();
    let mut last_command = None;
    fn drain_commands(
        commands: &mut panto_bus::Subscriber<Command>,
        last: &mut Option<(u32, u64)>,
    ) {
        while let Some(c) = commands.try_recv() {
            *last = Some((c.header.epoch, c.header.seq));
        }
    }
    circle(&stack, "10");
    // Moving within 15 s (the circle lasts 20 s); on a loaded machine the start can lag.
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        drain_commands(&mut commands, &mut last_command);
        while sensors.try_recv().is_some() {}
        let mut newest = truth.recv_timeout(Duration::from_millis(100));
        while let Some(t) = truth.try_recv() {
            newest = Some(t);
        }
        if newest.is_some_and(|t| t.qd_rad_s.iter().any(|w| w.abs() > 1e-4)) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "not moving 15 s after the circle\nplant: {:?}\ncontroller: {:?}",
            stack.client.stats(Node::Plant),
            stack.client.stats(Node::Controller)
        );
    }
    while sensors.try_recv().is_some() {}
    while truth.try_recv().is_some() {}

    stack.sigkill(Node::Controller);
    // What the plant did from here on: 500 periods past the last command, and until the
    // mechanism has coasted to rest on friction (bounded: 10 s).
    let (mut flags, mut torques, mut newest_truth) = (Vec::new(), Vec::new(), None);
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        drain_commands(&mut commands, &mut last_command);
        while let Some(s) = sensors.try_recv() {
            flags.push((s.header.epoch, s.header.seq, s.flags));
        }
        if let Some(t) = truth.recv_timeout(Duration::from_millis(50)) {
            torques.push((t.header.epoch, t.header.seq, t.torque_nm));
            newest_truth = Some(t);
        }
        let past = match (last_command, &newest_truth) {
            (Some((_, last)), Some(t)) => t.header.seq > last + 500,
            _ => false,
        };
        let resting = newest_truth.as_ref().is_some_and(is_at_rest);
        if past && resting {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "not at rest 500 periods after the last command {last_command:?} within 10 s; \
             newest truth {newest_truth:?}"
        );
    }
    drop(commands);
    while let Some(s) = sensors.try_recv() {
        flags.push((s.header.epoch, s.header.seq, s.flags));
    }
    let rest = newest_truth.expect("truth samples after the kill");
    // Under load commands can come late and trip the watchdog while the controller lives,
    // so the assertion is not a count of trips: it is that no period after the last command
    // has been driven past the watchdog, each one seen (the streams are lossless), with zero
    // torque and the brake flag. The last command answers Sensors(last); the plant drives at
    // most the steps k < last + watchdog, and a sample carries the index after its step, so
    // from Sensors(last + watchdog + 1) on every period is braked. One period of slack: a
    // command killed halfway through its put may have reached the plant and not this session.
    let (epoch, last) = last_command.expect("the controller commanded the circle");
    let cut = last + watchdog + 2;
    let after: Vec<_> = flags
        .iter()
        .filter(|(e, k, _)| *e == epoch && *k >= cut)
        .collect();
    assert!(
        after.len() > 100,
        "{} periods seen after step {cut} (last command {last})",
        after.len()
    );
    assert!(
        after.windows(2).all(|w| w[1].1 == w[0].1 + 1),
        "every period after the cut is seen once"
    );
    let unbraked: Vec<_> = after
        .iter()
        .filter(|(_, _, f)| f & sensor_flags::WATCHDOG_BRAKE == 0)
        .collect();
    assert!(
        unbraked.is_empty(),
        "Sensors flag the brake in every period from step {cut} (last command {last}): \
         not in {unbraked:?}"
    );
    let driven: Vec<_> = torques
        .iter()
        .filter(|(e, k, tau)| *e == epoch && *k >= cut && *tau != [0.0, 0.0])
        .collect();
    assert!(
        driven.is_empty(),
        "zero torque in every period from step {cut}: {driven:?}"
    );
    assert_at_rest(&rest);
    // And it stays there.
    let later = panto_e2e::stack::observe_for(&mut truth, Duration::from_millis(300))
        .expect("the plant publishes while braked");
    assert_at_rest(&later);
    let moved = ((later.position_m[0] - rest.position_m[0]).powi(2)
        + (later.position_m[1] - rest.position_m[1]).powi(2))
    .sqrt();
    assert!(
        moved < 1e-7,
        "the end effector rests: moved {moved} m in 300 ms"
    );
}

/// A controller that hangs keeps its liveliness token: the plant must not wait for it
/// forever. Stopped with SIGSTOP while moving, it is treated like a dead one after the step
/// timeout (and `status` says why); continued, it rejoins and the next circle tracks; told to
/// `stop` mid-circle, it is silent on purpose: the plant coasts to rest at once, no trip;
/// killed, the same brake as a hung one.
#[test]
fn controller_stopped_or_killed_in_lockstep_the_plant_brakes_to_rest_after_its_step_timeout() {
    let _guard = panto_e2e::side_by_side();
    let mut config = Config::default_config().unwrap();
    config.plant.step_timeout_s = 0.5;
    let timeout = Duration::from_secs_f64(config.plant.step_timeout_s);
    let stack = start("fault-ls", &config, Stepping::Lockstep, "task-dob");
    circle(&stack, "3");
    stack.wait_plant("the circle under way", Duration::from_secs(180), |s| {
        s.steps > 8000
    });
    assert_eq!(stack.plant().watchdog_trips, 0, "no trip while controlled");

    stack.signal(Node::Controller, Signal::SIGSTOP);
    let stopped = Instant::now();
    stack.wait_plant("the step timeout trips", Duration::from_secs(20), |s| {
        s.plant().is_some_and(|c| c.watchdog_trips == 1)
    });
    let tripped_after = stopped.elapsed();
    // The timeout counts from the last command (just before the signal); the margin is the
    // plant's 20 ms poll and this test's stats queries.
    assert!(
        tripped_after >= timeout.mul_f64(0.9) && tripped_after <= timeout + Duration::from_secs(1),
        "braked {tripped_after:?} after SIGSTOP (timeout {timeout:?})"
    );
    let brake = stack.plant().last_brake.unwrap();
    assert_eq!(brake.reason, BrakeReason::ControllerSilent);
    assert!(stack.plant().braked_steps > 0);
    assert_at_rest(&newest(&mut stack.truth()));
    let status = stack.status();
    assert!(
        status["alive"].to_string().contains("controller"),
        "its token stays: {status}"
    );
    let degraded = status["degraded"].to_string();
    assert!(
        degraded.contains("controller alive but not answering")
            && degraded.contains("the controller is alive but sent no command"),
        "{status}"
    );

    stack.signal(Node::Controller, Signal::SIGCONT);
    let at_brake = stack.stats(Node::Plant).steps;
    stack.wait_plant(
        "the controller answers again",
        Duration::from_secs(20),
        |s| s.steps > at_brake + 100,
    );
    let rejoined = max_error(circle_wait(&stack, "1.25"));
    assert!(rejoined <= 2.0, "max {rejoined} µm after SIGCONT");
    assert_eq!(
        stack.plant().watchdog_trips,
        1,
        "no trip while controlled again"
    );

    // `stop` mid-circle means zero current. The silent controller says it stopped, so the
    // plant coasts to rest on its behalf, long before the step timeout, and counts no trip.
    let at_circle = stack.stats(Node::Plant).steps;
    circle(&stack, "3");
    stack.wait_plant(
        "the circle under way again",
        Duration::from_secs(180),
        |s| s.steps > at_circle + 8000,
    );
    let mut truth = stack.truth();
    let before = stack.plant();
    let out = stack.cli(&["stop"]).output().unwrap();
    assert!(out.status.success(), "{out:?}");
    let stopped = Instant::now();
    let rest = panto_runtime::process::wait_until(Duration::from_secs(20), || {
        is_at_rest(&newest(&mut truth)).then_some(stopped.elapsed())
    });
    let rest = rest.expect("at rest after the stop");
    // An undrained subscriber's full queue would hold up this client's receive thread.
    drop(truth);
    let after = stack.plant();
    assert_eq!(
        (after.watchdog_trips, after.braked_steps, after.last_brake),
        (
            before.watchdog_trips,
            before.braked_steps,
            before.last_brake
        ),
        "a stop is no trip (at rest {rest:?} after it)"
    );
    eprintln!("lockstep stop mid-circle: at rest {rest:?} after it (step timeout {timeout:?})");

    let at_next = stack.stats(Node::Plant).steps;
    circle(&stack, "3");
    stack.wait_plant("the next circle under way", Duration::from_secs(180), |s| {
        s.steps > at_next + 8000
    });
    stack.sigkill(Node::Controller);
    stack.wait_plant(
        "the step timeout trips again",
        Duration::from_secs(20),
        |s| s.plant().is_some_and(|c| c.watchdog_trips == 2),
    );
    assert_eq!(
        stack.plant().last_brake.map(|b| b.reason),
        Some(BrakeReason::ControllerGone)
    );
    let steps = stack.stats(Node::Plant).steps;
    panto_e2e::observation_window(Duration::from_millis(500));
    assert_eq!(
        stack.stats(Node::Plant).steps,
        steps,
        "at rest, the plant waits again"
    );
    // The plant republishes its last sample while it waits.
    assert_at_rest(&newest(&mut stack.truth()));
    assert_eq!(stack.plant().watchdog_trips, 2, "one trip, one log line");
}

#[test]
fn observer_killed_the_dob_fades_out_and_comes_back_with_a_new_observer() {
    let _guard = panto_e2e::side_by_side();
    let config = Config::default_config().unwrap();
    let stack = start("fault-obs", &config, Stepping::Lockstep, "task-dob");
    let run = circle_wait(&stack, "1.75");
    // Past the unscored first period, so the fade-out is in the score.
    stack.wait_plant("a period into the circle", Duration::from_secs(180), |s| {
        s.steps > 25_000
    });
    stack.sigkill(Node::Observer);
    // Its liveliness goes, and the controller fades the DOB out.
    let mut status = serde_json::Value::Null;
    panto_e2e::wait_for(
        "the observer's loss and the DOB fade in status",
        Duration::from_secs(20),
        || {
            status = stack.status();
            let degraded = status["degraded"].to_string();
            degraded.contains("observer not alive")
                && degraded.contains("DOB compensation at weight 0.00")
        },
    );
    let without = max_error(run);
    // The non-DOB (task-pd) error is 42 µm rms / 45 µm max here: the DOB is gone, the loop is
    // stable and still tracks.
    assert!(
        without > 5.0 && without < 100.0,
        "max {without} µm without the observer"
    );

    let observer = stack.restart_observer();
    stack
        .client
        .wait_alive(&[Node::Observer], Duration::from_secs(20))
        .unwrap();
    let with = max_error(circle_wait(&stack, "1.25"));
    assert!(with <= 2.0, "max {with} µm with the restarted observer");
    let status = stack.status();
    assert_eq!(status["degraded"], serde_json::json!([]), "{status}");
    drop(observer);
}

#[test]
fn supervisor_killed_mid_circle_leaves_control_unaffected() {
    let _guard = panto_e2e::side_by_side();
    let mut config = Config::default_config().unwrap();
    config.trajectory.turns = 0.5;
    let stack = start("fault-sup", &config, Stepping::Lockstep, "task-dob");
    let mut supervisor = circle_wait(&stack, "0.5");
    stack.wait_plant("the circle under way", Duration::from_secs(180), |s| {
        s.steps > 3000
    });
    supervisor.kill().unwrap();
    supervisor.wait().unwrap();
    // The circle runs to its end without the supervisor.
    let deadline = Instant::now() + Duration::from_secs(120);
    let duration_s = loop {
        let c = stack.client.controller_status().unwrap();
        if c.motion == panto_protocol::MotionState::Done {
            assert!(
                c.trajectory_time_s >= c.trajectory_duration_s - 1e-9,
                "{c:?}"
            );
            break c.trajectory_duration_s;
        }
        assert!(
            Instant::now() < deadline,
            "the circle did not finish: {c:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let steps = stack.stats(Node::Plant).steps;
    let circle_steps = (duration_s * config.control.rate_hz).round() as u64;
    assert!(
        steps >= circle_steps,
        "the plant ran the whole circle: {steps} steps of {circle_steps}"
    );
    assert_eq!(stack.status()["degraded"], serde_json::json!([]));
}

/// Realtime 1 kHz with the DOB (gain and age limit as for a remote observer), every node
/// dropping and reordering what it receives.
fn lossy_realtime_config() -> Config {
    let mut config = realtime_dob_config();
    config.trajectory.turns = 2.0;
    config
}

#[test]
fn sample_loss_and_reordering_in_realtime_are_counted_and_late_samples_never_used() {
    let _guard = panto_e2e::alone();
    let inject = |seed: u32| {
        words(&format!(
            "--inject-faults drop=0.03,reorder=0.03,seed={seed}"
        ))
    };
    let flags = Flags {
        plant: inject(1),
        controller: [words("--case task-dob"), inject(2)].concat(),
        observer: inject(3),
    };
    let stack = start_with(
        "fault-loss-rt",
        &lossy_realtime_config(),
        Stepping::Realtime,
        &flags,
    );
    // The commands as they leave the controller (the test's session injects nothing).
    let mut commands = stack
        .client
        .bus
        .subscriber::<panto_protocol::Command>(&keys::command("r0"), 1 << 16)
        .unwrap();
    let max = max_error(circle_wait(&stack, "2"));
    let mut seqs = Vec::new();
    while let Some(c) = commands.try_recv() {
        seqs.push((c.header.epoch, c.header.seq));
    }
    drop(commands);
    // Never a command for an older sample than one already answered.
    assert!(seqs.len() > 3000, "{} commands seen", seqs.len());
    let backwards = seqs
        .windows(2)
        .filter(|w| w[0].0 == w[1].0 && w[1].1 <= w[0].1)
        .count();
    assert_eq!(backwards, 0, "commands answered a late sample");

    // One snapshot: the realtime loop runs on between two stats queries.
    let snapshot = stack.stats(Node::Controller);
    let c = *snapshot.controller().unwrap();
    let injected = snapshot.injected.unwrap();
    let (dropped, late) = (injected.dropped, injected.late);
    assert!(
        dropped > 50 && late > 50,
        "injected {dropped} drops, {late} late"
    );
    // What the controller saw: every held-back sample is a gap and then a late arrival.
    let seen_late = c.sensors_late + c.estimates_late;
    let seen_lost = c.sensors_lost + c.estimates_lost;
    assert!(c.sensors_late > 0 && c.estimates_late > 0, "late seen");
    assert!(c.sensors_lost > 0 && c.estimates_lost > 0, "loss seen");
    assert!(seen_late <= late, "{seen_late} late seen, {late} injected");
    assert!(
        seen_lost >= dropped,
        "{seen_lost} lost seen, {dropped} dropped"
    );
    let o = stack.observer();
    assert!(stack.injected(Node::Observer).dropped > 0 && o.sensors_lost > 0 && o.sensors_late > 0);
    assert!(stack.injected(Node::Plant).late > 0);
    assert!(
        stack.plant().commands_late > 0,
        "late commands seen by the plant"
    );
    // The loop still tracks: the realtime DOB at 1 kHz, a few samples missing.
    assert!(
        max.is_finite() && max < 100.0,
        "max {max} µm under 3 % loss"
    );
    eprintln!("realtime, 3 % drop + 3 % reorder on every stream: max {max:.2} µm");
}

#[test]
fn a_restarted_plant_or_controller_rejoins_without_restarting_the_others() {
    let _guard = panto_e2e::side_by_side();
    let mut config = Config::default_config().unwrap();
    config.plant.step_timeout_s = 0.5;
    let mut stack = start("fault-restart", &config, Stepping::Lockstep, "task-dob");
    let observer_pid = stack.pid(Node::Observer);

    // The plant dies mid-circle and a new one starts: a new run the others follow.
    circle(&stack, "3");
    stack.wait_plant("the circle under way", Duration::from_secs(180), |s| {
        s.steps > 5000
    });
    stack.sigkill(Node::Plant);
    let plant = panto_e2e::Reaped::new(stack.spawn("plant-sim", &[]).spawn().unwrap());
    stack
        .client
        .wait_alive(&[Node::Plant], Duration::from_secs(20))
        .unwrap();
    stack.wait_plant("the new plant answers", Duration::from_secs(20), |s| {
        s.steps == 0
    });
    // The controller noticed the new run and stopped: a new plant is not steered by the
    // trajectory of the old one.
    let deadline = Instant::now() + Duration::from_secs(20);
    while stack.controller().plant_restarts == 0 {
        assert!(Instant::now() < deadline, "the controller saw the restart");
        std::thread::sleep(Duration::from_millis(50));
    }
    let status = stack.client.controller_status().unwrap();
    assert_eq!(
        status.motion,
        panto_protocol::MotionState::Stopped,
        "{status:?}"
    );
    let with_new_plant = max_error(circle_wait(&stack, "1.25"));
    assert!(
        with_new_plant <= 2.0,
        "max {with_new_plant} µm after the plant restart"
    );

    // The controller dies and a new one starts, once the dead one's liveliness is gone (a
    // controller does not start while another is alive).
    stack.sigkill(Node::Controller);
    let deadline = Instant::now() + Duration::from_secs(20);
    while stack.client.alive().unwrap().contains(&Node::Controller) {
        assert!(
            Instant::now() < deadline,
            "the dead controller's token stays"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let controller = panto_e2e::Reaped::new(
        stack
            .spawn("controller", &["--case", "task-dob"])
            .spawn()
            .unwrap(),
    );
    stack
        .client
        .wait_alive(&[Node::Controller], Duration::from_secs(20))
        .unwrap();
    let with_new_controller = max_error(circle_wait(&stack, "1.25"));
    assert!(
        with_new_controller <= 2.0,
        "max {with_new_controller} µm after the controller restart"
    );
    assert_eq!(stack.pid(Node::Observer), observer_pid);
    assert!(panto_e2e::process_exists(observer_pid), "observer kept");
    // All three alive again. (The kill, with the mechanism still settling after the circle,
    // may have tripped the new plant's step timeout: that is reported, and is right.)
    let status = stack.status();
    assert!(
        !status["degraded"].to_string().contains("not alive"),
        "{status}"
    );
    drop((controller, plant));
    stack.nodes.shutdown(Duration::from_secs(5));
}

#[test]
fn a_second_controller_is_refused_and_two_alive_stop_the_plant() {
    let _guard = panto_e2e::side_by_side();
    let config = Config::default_config().unwrap();
    let stack = start("fault-second", &config, Stepping::Lockstep, "task-dob");
    // Started like the first: it sees the first one's liveliness and refuses.
    let child = stack
        .spawn("controller", &["--case", "task-pd"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let out = panto_e2e::wait_output(child, Duration::from_secs(30));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("another controller is alive for robot r0"),
        "{stderr}"
    );
    assert_eq!(stack.plant().controller_conflicts, 0);

    // One that skips the check (two started at once would race past it): the plant follows
    // neither and brings the robot to rest.
    circle(&stack, "3");
    stack.wait_plant("the circle under way", Duration::from_secs(180), |s| {
        s.steps > 5000
    });
    let second = panto_e2e::Reaped::new(
        stack
            .spawn(
                "controller",
                &["--case", "task-pd", "--allow-second-controller"],
            )
            .spawn()
            .unwrap(),
    );
    stack.wait_plant("the conflict is seen", Duration::from_secs(20), |s| {
        s.plant().is_some_and(|c| c.controller_conflicts == 1)
    });
    // Braked to rest, then no step while two are alive.
    let mut truth = stack.truth();
    panto_e2e::wait_for("braked to rest", Duration::from_secs(20), || {
        is_at_rest(&newest(&mut truth))
    });
    drop(truth);
    let steps = stack.stats(Node::Plant).steps;
    panto_e2e::observation_window(Duration::from_millis(500));
    assert_eq!(
        stack.stats(Node::Plant).steps,
        steps,
        "no step with two controllers"
    );
    assert_at_rest(&newest(&mut stack.truth()));
    let s = newest(
        &mut stack
            .client
            .bus
            .subscriber::<Sensors>(&keys::sensors("r0"), 4096)
            .unwrap(),
    );
    assert_ne!(s.flags & sensor_flags::CONTROLLER_CONFLICT, 0, "{s:?}");
    let status = stack.status();
    assert!(
        status["degraded"]
            .to_string()
            .contains("2 controllers alive for one plant"),
        "{status}"
    );
    // The second goes: the first controls again. SIGKILL: after a clean exit of this peer,
    // queries through the hub wait for a final reply that never comes (a Zenoh routing
    // problem, noted in the README; the class of eclipse-zenoh/zenoh#2454).
    let mut second = second;
    second
        .child()
        .map(std::process::Child::kill)
        .transpose()
        .unwrap();
    drop(second);
    stack.wait_plant("one controller again", Duration::from_secs(20), |s| {
        s.plant().is_some_and(|c| c.controllers_alive == 1)
    });
    let max = max_error(circle_wait(&stack, "1.25"));
    assert!(max <= 2.0, "max {max} µm after the conflict");
}

/// The e-stop input (`plant-sim --estop-file`) brakes whatever the controller commands, in
/// every sample from the press on; it stays latched after the release until a reset, and a
/// reset while it is pressed is refused naming it.
#[test]
fn an_estop_brakes_whatever_the_bus_says_until_released_and_reset() {
    let _guard = panto_e2e::side_by_side();
    let config = Config::default_config().unwrap();
    let estop = std::env::temp_dir().join(format!("panto-estop-{}", std::process::id()));
    let _ = std::fs::remove_file(&estop);
    let stack = start_with(
        "estop",
        &config,
        Stepping::Lockstep,
        &Flags {
            plant: vec!["--estop-file".into(), estop.display().to_string()],
            controller: words("--case task-dob"),
            ..Flags::default()
        },
    );
    circle(&stack, "3");
    stack.wait_plant("the circle under way", Duration::from_secs(120), |s| {
        s.steps > 5000
    });
    let mut sensors = stack
        .client
        .bus
        .subscriber::<Sensors>(&keys::sensors("r0"), 1 << 16)
        .unwrap();
    std::fs::write(&estop, "1").unwrap();
    stack.wait_plant("the e-stop latched", Duration::from_secs(10), |s| {
        s.plant()
            .and_then(|p| p.last_brake)
            .is_some_and(|b| b.reason == BrakeReason::EStop)
    });
    // Released: still latched. Every sample from the first flagged one on is braked at zero
    // current, whatever the controller still commands.
    std::fs::remove_file(&estop).unwrap();
    let mut samples = Vec::new();
    let until = Instant::now() + Duration::from_millis(400);
    while let Some(left) = until.checked_duration_since(Instant::now()) {
        samples.extend(sensors.recv_timeout(left));
    }
    let first = samples
        .iter()
        .position(|s| s.flags & sensor_flags::ESTOP != 0)
        .unwrap_or_else(|| panic!("no ESTOP sample among {}", samples.len()));
    for s in &samples[first..] {
        assert!(
            s.flags & sensor_flags::ESTOP != 0 && s.applied_current_a == [0.0, 0.0],
            "after the press: {s:?}"
        );
    }
    assert_at_rest(&newest(&mut stack.truth()));
    // A reset while pressed is refused; after the release it clears the latch.
    let request = |epoch| panto_protocol::ResetRequest {
        header: panto_protocol::Header::new(0, 0).in_epoch(epoch),
        seed: 1,
        position_m: None,
        measurement: None,
        dob: None,
    };
    std::fs::write(&estop, "1").unwrap();
    let ack = stack.client.reset(Node::Plant, &request(77)).unwrap();
    assert!(!ack.accepted && ack.reason.starts_with("estop:"), "{ack:?}");
    std::fs::write(&estop, "0").unwrap();
    let ack = stack.client.reset(Node::Plant, &request(78)).unwrap();
    assert!(ack.accepted, "{ack:?}");
    let fresh = panto_e2e::stack::observe_for(&mut sensors, Duration::from_millis(300))
        .expect("the new run's samples");
    assert_eq!(
        (fresh.header.epoch, fresh.flags & sensor_flags::ESTOP),
        (78, 0)
    );
    let _ = std::fs::remove_file(&estop);
}
