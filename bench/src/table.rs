//! The bench report as a table for people.

use std::fmt::Write;

use crate::BenchReport;

/// The table for people.
pub fn table(r: &BenchReport) -> String {
    let mut out = String::new();
    let m = &r.machine;
    let _ = writeln!(
        out,
        "machine: {} ({} cores), {}; {}{}",
        m.cpu,
        m.cores,
        m.os,
        m.transport,
        if m.quick { "; --quick" } else { "" }
    );
    let f = &r.floor;
    let _ = writeln!(
        out,
        "\n{:<46} {:>14} {:>22}",
        "part", "rate", "latency p50 / p99 / max"
    );
    let _ = writeln!(
        out,
        "{:<46} {:>10.0} rt/s {:>8.1} / {:.1} / {:.1} µs",
        format!(
            "floor: zenoh ping-pong ({} B / {} B)",
            f.request_bytes, f.reply_bytes
        ),
        f.round_trips_per_s,
        f.rtt_p50_us,
        f.rtt_p99_us,
        f.rtt_max_us
    );
    let _ = writeln!(out, "{:<46} rounds: {}", "", rounds(&f.rounds));
    lockstep_rows(&mut out, r);
    realtime_rows(&mut out, r);
    in_process_rows(&mut out, r);
    out
}

/// A rate per round, as the table lists them.
fn rounds(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.0}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Lockstep across processes at each estimate delay, and on each one-host setup.
fn lockstep_rows(out: &mut String, r: &BenchReport) {
    for l in &r.lockstep {
        let _ = writeln!(
            out,
            "{:<46} {:>7.0} steps/s  {:.2} of the floor{}; rounds: {}",
            format!("lockstep, 3 processes, d = {}", l.d),
            l.steps_per_s,
            l.ratio_to_floor,
            if l.estimates_missing > 0 {
                format!(" ({} steps without estimate)", l.estimates_missing)
            } else {
                String::new()
            },
            rounds(&l.rounds)
        );
    }
    for h in &r.one_host {
        let _ = writeln!(
            out,
            "{:<46} {:>7.0} steps/s  {:.2} of its floor ({:.0} rt/s), ×{:.2} TCP's; rounds: {}",
            format!(
                "one host, lockstep d = 1, {}{}",
                h.transport,
                if h.placement.is_some() {
                    ", placed"
                } else {
                    ""
                }
            ),
            h.lockstep_steps_per_s,
            h.ratio_to_floor,
            h.floor_round_trips_per_s,
            h.ratio_to_tcp,
            rounds(&h.lockstep_rounds)
        );
    }
    if let Some(placement) = r.one_host.iter().find_map(|h| h.placement.as_ref()) {
        let _ = writeln!(
            out,
            "{:<46} {placement}; the floor's ping and pong as the plant and the controller",
            "  placed:"
        );
    }
}

/// Realtime at each rate, and the highest sustained.
fn realtime_rows(out: &mut String, r: &BenchReport) {
    for rt in &r.realtime {
        let _ = writeln!(
            out,
            "{:<46} {:>7.3} % overruns (timer alone {:.3} %) {:>6.1} / {:.1} / {:.1} µs; estimate age {:.0} / {:.0} µs{}",
            match rt.options == Default::default() {
                true => format!("realtime {:.0} Hz, {:.0} s", rt.rate_hz, rt.seconds),
                false => format!(
                    "realtime {:.0} Hz, {:.0} s, {}",
                    rt.rate_hz,
                    rt.seconds,
                    rt.options.describe()
                ),
            },
            100.0 * rt.overrun_fraction,
            100.0 * rt.timer_overrun_fraction,
            rt.latency_p50_us,
            rt.latency_p99_us,
            rt.latency_max_us,
            rt.estimate_age_p50_us,
            rt.estimate_age_p99_us,
            match (rt.sustained, rt.watchdog_trips) {
                (true, _) => String::new(),
                (false, 0) => "  not sustained".into(),
                (false, n) => format!("  not sustained ({n} watchdog trips)"),
            }
        );
    }
    let _ = writeln!(
        out,
        "{:<46} {}",
        "realtime, highest rate sustained",
        r.highest_sustained_hz
            .map_or("none".to_string(), |hz| format!("{hz:.0} Hz"))
    );
}

/// The in-process loop, its instructions per step, and the scale part.
fn in_process_rows(out: &mut String, r: &BenchReport) {
    for p in &r.in_process {
        let _ = writeln!(
            out,
            "{:<46} {:>7.0} steps/s  (observer + controller alone {:.0} steps/s)",
            format!("in-process closed loop, {}, one core", p.case),
            p.steps_per_s,
            p.control_steps_per_s
        );
    }
    match &r.instructions {
        Some(i) => {
            let _ = writeln!(
                out,
                "{:<46} {:>7.0} instructions per step ({}; baseline {:.0}), textbook truth {:.0}: ×{:.2}{}",
                "in-process task-dob, callgrind",
                i.per_step,
                i.isa,
                i.baseline_per_step,
                i.textbook_per_step,
                i.ratio_to_textbook,
                if i.same_table {
                    ", same table"
                } else {
                    ", TABLES DIFFER"
                }
            );
        }
        None => {
            let _ = writeln!(
                out,
                "{:<46} not counted (--quick, or valgrind not installed)",
                "in-process task-dob, callgrind"
            );
        }
    }
    for s in &r.scale {
        let low = s
            .per_robot_steps_per_s
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let high = s.per_robot_steps_per_s.iter().copied().fold(0.0, f64::max);
        let _ = writeln!(
            out,
            "{:<46} {:>7.0} steps/s  {}; per robot {:.0}–{:.0}",
            format!("scale: {} robot(s), lockstep, aggregate", s.robots),
            s.aggregate_steps_per_s,
            s.speedup
                .map_or("(no 1-robot run)".to_string(), |x| format!("×{x:.2}")),
            low,
            high
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::*;

    fn report() -> BenchReport {
        BenchReport {
            machine: Machine {
                cpu: "cpu".into(),
                cores: 2,
                os: "linux".into(),
                transport: "loopback".into(),
                zenoh_runtime: "small".into(),
                quick: true,
            },
            floor: Floor {
                round_trips_per_s: 4000.0,
                rtt_p50_us: 200.0,
                rtt_p99_us: 800.0,
                rtt_max_us: 9000.0,
                round_trips: 8000,
                lost: 0,
                request_bytes: 48,
                reply_bytes: 43,
                rounds: vec![3900.0, 4100.0],
            },
            lockstep: vec![Lockstep {
                d: 1,
                steps_per_s: 3400.0,
                ratio_to_floor: 0.85,
                rounds: vec![3300.0, 3500.0],
                estimates_missing: 2,
            }],
            realtime: vec![Realtime {
                rate_hz: 1000.0,
                seconds: 3.0,
                steps: 3000,
                overrun_fraction: 0.002,
                latency_p50_us: 400.0,
                latency_p99_us: 2000.0,
                latency_max_us: 9000.0,
                estimate_age_p50_us: 1000.0,
                estimate_age_p99_us: 2000.0,
                watchdog_trips: 3,
                sustained: false,
                timer_overrun_fraction: 0.001,
                options: Default::default(),
            }],
            highest_sustained_hz: None,
            in_process: vec![InProcess {
                case: "task-dob".into(),
                steps_per_s: 300_000.0,
                control_steps_per_s: 1e6,
            }],
            instructions: Some(Instructions {
                steps: 25_001,
                isa: "x86-64-v3".into(),
                per_step: 18_850.0,
                baseline_per_step: 20_000.0,
                textbook_per_step: 23_100.0,
                ratio_to_textbook: 0.816,
                same_table: true,
            }),
            one_host: vec![
                OneHost {
                    transport: "unix".into(),
                    placement: None,
                    floor_round_trips_per_s: 4100.0,
                    lockstep_steps_per_s: 3500.0,
                    ratio_to_floor: 0.86,
                    ratio_to_tcp: 1.03,
                    floor_rounds: vec![4000.0, 4200.0],
                    lockstep_rounds: vec![3400.0, 3600.0],
                },
                OneHost {
                    transport: "tcp".into(),
                    placement: placement(&[0, 1]).as_ref().map(describe_placement),
                    floor_round_trips_per_s: 4200.0,
                    lockstep_steps_per_s: 4000.0,
                    ratio_to_floor: 0.95,
                    ratio_to_tcp: 1.18,
                    floor_rounds: vec![4100.0, 4300.0],
                    lockstep_rounds: vec![3900.0, 4100.0],
                },
            ],
            scale: vec![Scale {
                robots: 4,
                aggregate_steps_per_s: 9000.0,
                per_robot_steps_per_s: vec![2000.0, 2500.0, 2200.0, 2300.0],
                speedup: None,
            }],
        }
    }

    #[test]
    fn the_table_names_every_part() {
        let t = table(&report());
        for text in [
            "floor: zenoh ping-pong (48 B / 43 B)",
            "rounds: 3900 4100",
            "lockstep, 3 processes, d = 1",
            "0.85 of the floor (2 steps without estimate); rounds: 3300 3500",
            "realtime 1000 Hz, 3 s",
            "0.200 % overruns (timer alone 0.100 %)",
            "not sustained (3 watchdog trips)",
            "highest rate sustained               none",
            "in-process closed loop, task-dob, one core",
            "(observer + controller alone 1000000 steps/s)",
            "one host, lockstep d = 1, unix",
            "0.86 of its floor (4100 rt/s), ×1.03 TCP's; rounds: 3400 3600",
            "one host, lockstep d = 1, tcp, placed",
            "0.95 of its floor (4200 rt/s), ×1.18 TCP's; rounds: 3900 4100",
            "plant CPU 0, controller CPU 1, observer CPU 1 at SCHED_IDLE; the floor's ping and pong as the plant and the controller",
            "18850 instructions per step (x86-64-v3; baseline 20000), textbook truth 23100: ×0.82, same table",
            "scale: 4 robot(s), lockstep, aggregate",
            "(no 1-robot run); per robot 2000–2500",
            "--quick",
        ] {
            assert!(t.contains(text), "{text:?} missing from\n{t}");
        }
    }

    #[test]
    fn placements_follow_the_cpus_there_are() {
        assert_eq!(placement(&[3]), None, "one CPU: nothing to place");
        let two = placement(&[2, 5]).map(|p| describe_placement(&p));
        assert_eq!(
            two.as_deref(),
            Some("plant CPU 2, controller CPU 5, observer CPU 5 at SCHED_IDLE")
        );
        let three = placement(&[0, 1, 2]).map(|p| describe_placement(&p));
        assert_eq!(
            three.as_deref(),
            Some("plant CPU 0, controller CPU 1, observer CPU 2 at SCHED_IDLE")
        );
    }

    #[test]
    fn the_json_has_the_documented_keys() {
        let v = serde_json::to_value(report()).unwrap();
        for key in ["round_trips_per_s", "rtt_p50_us", "rtt_p99_us"] {
            assert!(v["floor"][key].is_number(), "floor.{key}");
        }
        for key in ["d", "steps_per_s", "ratio_to_floor"] {
            assert!(v["lockstep"][0][key].is_number(), "lockstep.{key}");
        }
        for key in [
            "rate_hz",
            "overrun_fraction",
            "latency_p50_us",
            "latency_p99_us",
        ] {
            assert!(v["realtime"][0][key].is_number(), "realtime.{key}");
        }
        assert!(v["in_process"][0]["case"].is_string());
        assert!(v["in_process"][0]["steps_per_s"].is_number());
        assert!(v["scale"][0]["robots"].is_number());
        assert!(v["scale"][0]["aggregate_steps_per_s"].is_number());
    }
}
