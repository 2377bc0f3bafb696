//! Whether this machine can hold a realtime rate, found out before the nodes start: a short
//! probe of the two things every period needs, as the bench measures them (the timer: how late
//! a loop sleeping to absolute deadlines wakes; the bus: one Zenoh round trip with the nodes'
//! settings, as Sensors(k) out and Command(k) back), and the rate they leave room for.
//!
//! A quarter second of each is enough on a quiet machine, but a virtual machine's host can
//! stall it a few times in a row: one window that would refuse the rate is not the verdict.
//! The probe then looks longer, pooling windows until the pooled figures hold the rate or a
//! second of each has been measured, so a burst is diluted and a machine that cannot hold the
//! rate is still refused.
//!
//! The verdict is pure ([`Probe::check`], [`look_longer`]), so the rule is unit-tested on
//! made-up figures; the measurement ([`measure`]) takes about half a second, two when it has to
//! look longer.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use panto_bus::pingpong::{ping, pong, PingOptions};
use panto_bus::{Bus, BusOptions};
use panto_runtime::meters::LatencyHistogram;
use panto_runtime::process::free_endpoint;

/// What one probe measured.
#[derive(Debug, Clone)]
pub struct Probe {
    /// Round trips over loopback with the nodes' settings.
    pub round_trip: LatencyHistogram,
    /// How late a loop at the asked rate woke, per tick.
    pub lateness: LatencyHistogram,
    /// Ticks of that loop a whole period late (the plant's overrun rule).
    pub overruns: u64,
    /// Windows pooled into these figures.
    pub windows: u32,
}

/// Most windows pooled before the verdict stands: a second of timer and of round trips.
pub const MAX_WINDOWS: u32 = 4;

/// Most overruns of the timer alone, per tick, at a rate that is held.
pub const MAX_OVERRUN_FRACTION: f64 = 0.02;

/// A rate the machine cannot hold, with what it can.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "realtime at {rate_hz:.0} Hz needs a loop closed within {period_us:.0} µs, and this machine \
     takes {round_trip_p90_us:.0} µs for a round trip over the bus (p90) plus {late_p90_us:.0} µs \
     of timer lateness (p90), with {overrun_percent:.1} % of the timer's ticks a whole period \
     late: it holds about {holdable_hz:.0} Hz. Give a configuration with control.rate_hz at \
     most that (with gains that pass its stability check), or --force to run anyway"
)]
pub struct RateRefused {
    pub rate_hz: f64,
    pub period_us: f64,
    pub round_trip_p90_us: f64,
    pub late_p90_us: f64,
    pub overrun_percent: f64,
    pub holdable_hz: f64,
}

impl Probe {
    /// The highest rate whose period fits one round trip after the timer's lateness (both
    /// p90: nine periods in ten close in time, the plant holds the last command through the
    /// others), to two significant digits, rounded down.
    pub fn holdable_hz(&self) -> f64 {
        let budget_us = self.round_trip.quantile_us(0.9) + self.lateness.quantile_us(0.9);
        round_down_2(1e6 / budget_us.max(1e-3))
    }

    /// Overruns per tick of the timer alone at the asked rate.
    pub fn overrun_fraction(&self) -> f64 {
        self.overruns as f64 / self.lateness.count().max(1) as f64
    }

    /// Ok when `rate_hz` (the rate the timer was probed at) can be held; else what can.
    pub fn check(&self, rate_hz: f64) -> Result<(), RateRefused> {
        let holdable_hz = self.holdable_hz();
        let overruns = self.overrun_fraction();
        if rate_hz <= holdable_hz && overruns <= MAX_OVERRUN_FRACTION {
            return Ok(());
        }
        Err(RateRefused {
            rate_hz,
            period_us: 1e6 / rate_hz,
            round_trip_p90_us: self.round_trip.quantile_us(0.9),
            late_p90_us: self.lateness.quantile_us(0.9),
            overrun_percent: 100.0 * overruns,
            // A timer that overruns at the asked rate holds less than it, whatever the bus.
            holdable_hz: match overruns > MAX_OVERRUN_FRACTION {
                true => holdable_hz.min(round_down_2(rate_hz * 0.9)),
                false => holdable_hz,
            },
        })
    }

    /// One line for the log.
    pub fn summary(&self) -> String {
        format!(
            "round trip p90 {:.0} µs, timer late p90 {:.0} µs, {:.2} % overruns ({} window{}): \
             holds about {:.0} Hz",
            self.round_trip.quantile_us(0.9),
            self.lateness.quantile_us(0.9),
            100.0 * self.overrun_fraction(),
            self.windows,
            if self.windows == 1 { "" } else { "s" },
            self.holdable_hz()
        )
    }

    /// Adds another window's figures to these.
    fn pool(&mut self, other: &Probe) {
        self.round_trip.merge(&other.round_trip);
        self.lateness.merge(&other.lateness);
        self.overruns += other.overruns;
        self.windows += other.windows;
    }
}

/// Why the machine could not be measured (not a verdict on the rate: [`Probe::check`] gives
/// that).
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    #[error("no free loopback port: {0}")]
    NoPort(std::io::Error),
    #[error(transparent)]
    Bus(#[from] panto_bus::BusError),
}

/// Measures windows with `window` and pools them until the pooled figures hold `rate_hz` or
/// [`MAX_WINDOWS`] have been pooled; the pooled figures are returned either way, for
/// [`Probe::check`] to give the verdict.
pub fn look_longer<E>(
    rate_hz: f64,
    mut window: impl FnMut() -> Result<Probe, E>,
) -> Result<Probe, E> {
    let mut pooled = window()?;
    while pooled.check(rate_hz).is_err() && pooled.windows < MAX_WINDOWS {
        pooled.pool(&window()?);
    }
    Ok(pooled)
}

fn round_down_2(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 0.0;
    }
    let scale = 10f64.powi(x.log10().floor() as i32 - 1);
    (x / scale).floor() * scale
}

/// Sleeps to absolute deadlines at `rate_hz` for `window` and records how late each wake-up
/// was (a tick a whole period late restarts the schedule, as the plant's loop does).
fn timer_lateness(rate_hz: f64, window: Duration) -> (LatencyHistogram, u64) {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut late = LatencyHistogram::new();
    let mut overruns = 0;
    let end = Instant::now() + window;
    let mut next = Instant::now() + period;
    while Instant::now() < end {
        if let Some(left) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(left);
        }
        let now = Instant::now();
        late.push(now.saturating_duration_since(next));
        next = if now > next + period {
            overruns += 1;
            now + period
        } else {
            next + period
        };
    }
    (late, overruns)
}

/// Round trips between two sessions of this process over loopback TCP, peer to peer with the
/// nodes' stream settings, for `window` after a short warm-up.
fn round_trips(window: Duration) -> Result<LatencyHistogram, ProbeError> {
    let endpoint = free_endpoint().map_err(ProbeError::NoPort)?;
    let tag = format!("probe{}", std::process::id());
    let pong_bus = Bus::open(&BusOptions {
        listen: vec![endpoint.clone()],
        ..Default::default()
    })?;
    let stop = Arc::new(AtomicBool::new(false));
    let pong_thread = {
        let (tag, stop) = (tag.clone(), Arc::clone(&stop));
        std::thread::spawn(move || pong(&pong_bus, &tag, 32, &stop).map(|_| ()))
    };
    let ping_bus = Bus::open(&BusOptions {
        connect: vec![endpoint],
        ..Default::default()
    })?;
    let measured = ping(
        &ping_bus,
        &PingOptions {
            tag,
            request_bytes: 64,
            reply_bytes: 32,
            warmup: Duration::from_millis(50),
            duration: window,
            connect_timeout: Duration::from_secs(5),
        },
    );
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = pong_thread.join();
    Ok(measured?.rtt)
}

/// Measures the timer at `rate_hz` and the bus's round trip, about a quarter second each, and
/// up to [`MAX_WINDOWS`] times that while the figures refuse the rate ([`look_longer`]).
pub fn measure(rate_hz: f64) -> Result<Probe, ProbeError> {
    let window = Duration::from_millis(250);
    look_longer(rate_hz, || {
        let (lateness, overruns) = timer_lateness(rate_hz, window);
        Ok(Probe {
            lateness,
            overruns,
            round_trip: round_trips(window)?,
            windows: 1,
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn probe(round_trip_us: u64, late_us: u64) -> Probe {
        let mut p = Probe {
            round_trip: LatencyHistogram::new(),
            lateness: LatencyHistogram::new(),
            overruns: 0,
            windows: 1,
        };
        for _ in 0..100 {
            p.round_trip.push(Duration::from_micros(round_trip_us));
            p.lateness.push(Duration::from_micros(late_us));
        }
        p
    }

    #[test]
    fn a_rate_is_held_when_a_round_trip_and_the_lateness_fit_in_a_period() {
        // 150 µs + 60 µs: about 4.7 kHz.
        let p = probe(150, 60);
        let holdable = p.holdable_hz();
        assert!((4000.0..=4800.0).contains(&holdable), "{holdable}");
        assert_eq!(p.check(1000.0), Ok(()));
        let refused = p.check(10_000.0).unwrap_err();
        assert_eq!(refused.holdable_hz, holdable);
        let text = refused.to_string();
        assert!(
            text.contains("10000 Hz") && text.contains("--force") && text.contains("holds about"),
            "{text}"
        );
    }

    #[test]
    fn a_timer_that_overruns_refuses_the_rate_whatever_the_bus() {
        let mut p = probe(10, 10);
        assert_eq!(p.check(1000.0), Ok(()));
        p.overruns = 5; // of 100 ticks
        let refused = p.check(1000.0).unwrap_err();
        assert_eq!(refused.holdable_hz, 900.0);
        assert!(refused.to_string().contains("5.0 %"), "{refused}");
    }

    #[test]
    fn a_burst_of_overruns_in_one_window_is_diluted_by_looking_longer() {
        // 100 ticks a window: 5 overruns refuse 1 kHz alone (the CI host's 2.5 % was six).
        let mut overruns = [5, 0, 0, 0].into_iter();
        let mut measured = 0;
        let pooled = look_longer(1000.0, || {
            measured += 1;
            let mut p = probe(150, 60);
            p.overruns = overruns.next().unwrap_or(0);
            Ok::<_, String>(p)
        })
        .unwrap();
        // 5 of 300 ticks: held after the third window, and no more windows measured.
        assert_eq!((measured, pooled.windows), (3, 3));
        assert_eq!(pooled.lateness.count(), 300);
        assert_eq!(pooled.check(1000.0), Ok(()));
        assert!(
            pooled.summary().contains("(3 windows)"),
            "{}",
            pooled.summary()
        );
    }

    #[test]
    fn a_machine_that_overruns_in_every_window_is_refused_after_a_second() {
        let mut measured = 0;
        let pooled = look_longer(1000.0, || {
            measured += 1;
            let mut p = probe(150, 60);
            p.overruns = 3;
            Ok::<_, String>(p)
        })
        .unwrap();
        assert_eq!((measured, pooled.windows), (MAX_WINDOWS, MAX_WINDOWS));
        let refused = pooled.check(1000.0).unwrap_err();
        assert!(refused.to_string().contains("3.0 %"), "{refused}");
        // A held rate takes one window; a failed measurement is the error, not a verdict.
        let mut measured = 0;
        let held = look_longer(1000.0, || {
            measured += 1;
            Ok::<_, String>(probe(150, 60))
        });
        assert_eq!((measured, held.map(|p| p.windows)), (1, Ok(1)));
        assert_eq!(
            look_longer(1000.0, || Err("no free loopback port".to_string())).map(|p| p.windows),
            Err("no free loopback port".to_string())
        );
    }

    #[test]
    fn a_stalling_machine_holds_little_and_says_so() {
        let p = probe(20_000, 5_000);
        assert!(p.holdable_hz() <= 40.0, "{}", p.holdable_hz());
        assert!(p.check(1000.0).is_err());
    }

    #[test]
    fn rates_round_down_to_two_digits() {
        assert_eq!(round_down_2(4761.9), 4700.0);
        assert_eq!(round_down_2(99.9), 99.0);
        assert_eq!(round_down_2(f64::INFINITY), 0.0);
    }
}
