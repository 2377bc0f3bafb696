//! Whether a running robot performs as designed, from what `status` gathers: which nodes are
//! alive, their stats and the controller's state. Pure, so every reason is unit-tested.

use panto_protocol::{ControllerStatus, MotionState, Node, NodeStats};

/// Why the loop runs below its designed performance (empty when it does not).
pub fn degraded_reasons(
    alive: &[Node],
    silent: &[Node],
    stats: &[NodeStats],
    controller: Option<&ControllerStatus>,
) -> Vec<String> {
    let mut reasons: Vec<String> = Node::ALL
        .iter()
        .filter(|n| !alive.contains(n))
        .map(|n| format!("{n} not alive"))
        .collect();
    reasons.extend(
        silent
            .iter()
            .map(|n| format!("{n} alive but not answering (stopped, hung or overloaded)")),
    );
    let running =
        |c: &&ControllerStatus| matches!(c.motion, MotionState::Moving | MotionState::Holding);
    if let Some(c) = controller
        .filter(|c| c.dob && c.dob_weight < 0.999)
        .filter(running)
    {
        reasons.push(format!(
            "DOB compensation at weight {:.2}: estimates stale or missing, tracking at the non-DOB error",
            c.dob_weight
        ));
    }
    for (s, plant) in stats.iter().filter_map(|s| Some((s, s.plant()?))) {
        if plant.watchdog_trips > 0 {
            let last = plant.last_brake.map_or(String::new(), |b| {
                format!("; last at step {}: {}", b.step, b.reason.describe())
            });
            reasons.push(format!(
                "{}: watchdog tripped {} time(s) (zero torque){last}",
                s.node, plant.watchdog_trips
            ));
        }
        if plant.controllers_alive > 1 {
            reasons.push(format!(
                "{}: {} controllers alive for one plant: following neither, braked",
                s.node, plant.controllers_alive
            ));
        }
    }
    for s in stats.iter().filter(|s| !s.realtime.refused.is_empty()) {
        reasons.push(format!(
            "{}: real-time options refused, running without them: {}",
            s.node,
            s.realtime.refused.join("; ")
        ));
    }
    reasons
}

#[cfg(test)]
mod tests {
    use super::*;
    use panto_protocol::{
        Brake, BrakeReason, Header, Measurement, NodeCounters, PlantCounters, Stepping,
    };

    fn plant(counters: PlantCounters) -> NodeStats {
        NodeStats {
            header: Header::new(0, 0),
            node: Node::Plant,
            stepping: Stepping::Realtime,
            uptime_s: 1.0,
            steps: 1000,
            step_rate_hz: 1000.0,
            decode_errors: 0,
            stale_samples: 0,
            overruns: 0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            latency_max_us: 0.0,
            bad_requests: 0,
            injected: None,
            realtime: Default::default(),
            counters: NodeCounters::Plant(counters),
        }
    }

    fn controller(motion: MotionState, dob_weight: f64) -> ControllerStatus {
        ControllerStatus {
            header: Header::new(0, 0),
            measurement: Measurement::Task,
            dob: true,
            dob_weight,
            motion,
            start_seq: None,
            trajectory_time_s: 0.0,
            trajectory_duration_s: 0.0,
            position_m: None,
            line: 0,
            feed_override: 1.0,
            paused: false,
        }
    }

    #[test]
    fn a_healthy_robot_has_no_reason() {
        let c = controller(MotionState::Moving, 1.0);
        let stats = [plant(PlantCounters {
            controllers_alive: 1,
            ..Default::default()
        })];
        assert!(degraded_reasons(&Node::ALL, &[], &stats, Some(&c)).is_empty());
    }

    #[test]
    fn each_reason_is_named() {
        let c = controller(MotionState::Moving, 0.4);
        let stats = [plant(PlantCounters {
            watchdog_trips: 2,
            controllers_alive: 2,
            last_brake: Some(Brake {
                step: 1234,
                reason: BrakeReason::ControllerSilent,
            }),
            ..Default::default()
        })];
        let reasons = degraded_reasons(&[Node::Plant, Node::Controller], &[], &stats, Some(&c));
        assert_eq!(reasons.len(), 4, "{reasons:#?}");
        assert_eq!(reasons[0], "observer not alive");
        assert!(reasons[1].starts_with("DOB compensation at weight 0.40"));
        assert_eq!(
            reasons[2],
            "plant: watchdog tripped 2 time(s) (zero torque); last at step 1234: the controller \
             is alive but sent no command within the step timeout while moving (hung or stopped?)"
        );
        assert!(reasons[3].starts_with("plant: 2 controllers alive"));
    }

    #[test]
    fn an_alive_node_that_does_not_answer_is_named() {
        let reasons = degraded_reasons(&Node::ALL, &[Node::Controller], &[], None);
        assert_eq!(
            reasons,
            ["controller alive but not answering (stopped, hung or overloaded)"]
        );
    }

    #[test]
    fn refused_realtime_options_are_named() {
        let mut s = plant(PlantCounters::default());
        s.realtime.refused = vec!["SCHED_FIFO 80: Operation not permitted".into()];
        let reasons = degraded_reasons(&Node::ALL, &[], &[s], None);
        assert_eq!(
            reasons,
            ["plant: real-time options refused, running without them: SCHED_FIFO 80: Operation not permitted"]
        );
    }

    #[test]
    fn a_fading_dob_is_not_degraded_while_the_robot_is_stopped() {
        let c = controller(MotionState::Stopped, 0.0);
        assert!(degraded_reasons(&Node::ALL, &[], &[], Some(&c)).is_empty());
    }
}
