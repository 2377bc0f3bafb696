//! Figures of a run: the paper's Fig. 8/9 view (reference and actual path in µm around the
//! circle centre), error over time, joint torques and the disturbance estimate; PNG or SVG by
//! the file's extension.
//!
//! A [`Trace`] is built from a recording ([`trace_of_run`]) or from the in-process loop
//! ([`TraceBuilder`]); both go through the same scoring as the experiment table.

use std::path::Path;
use std::sync::Once;

use panto_controller::{Case, Circle, Mode, Trajectory};
use panto_model::sensors::psd_position;
use panto_model::Config;
use panto_protocol::{ControllerChange, Estimate, Sensors, TrajectoryCommand, Truth};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::recording::RunRecord;
use crate::replay::recorded_config;
use panto_sim::experiment::Scorer;
use panto_sim::metrics::{ErrorStats, ErrorSummary};

/// Why a figure cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlotError {
    #[error("{0}")]
    NoData(String),
    #[error("{path}: {what}")]
    Draw { path: String, what: String },
    #[error("{0}: the figure's file name must end in .png or .svg")]
    Format(String),
}

/// What a figure shows of one circle.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Case name (e.g. task-dob) and circle.
    pub title: String,
    pub center_m: [f64; 2],
    /// Time since the circle started, per sample.
    pub t_s: Vec<f64>,
    pub reference_m: Vec<[f64; 2]>,
    pub truth_m: Vec<[f64; 2]>,
    /// The PSD reading (what task-space measurement sees); empty if not recorded.
    pub psd_m: Vec<[f64; 2]>,
    pub torque_nm: Vec<[f64; 2]>,
    /// The disturbance estimate the case compensates (task F̂ or joint d̂); empty if none.
    pub disturbance: Vec<[f64; 2]>,
    pub disturbance_t_s: Vec<f64>,
    pub disturbance_unit: &'static str,
    /// Scored after the first period, as in the experiment table (a path: on its feed moves).
    pub error: ErrorSummary,
    /// A path's figure is drawn in mm where it is (a circle's in µm about its centre).
    pub absolute: bool,
}

/// How a trace is scored.
enum Score {
    /// The circle's scorer, the reference from the circle.
    Circle(Trajectory, Scorer),
    /// Along a path: the caller gives the reference; feed moves scored, rapids not.
    Path(ErrorStats),
}

/// Collects a trace step by step.
pub struct TraceBuilder {
    trace: Trace,
    score: Score,
    period_s: f64,
    mode: Mode,
    sensor: panto_model::SensorParams,
}

impl TraceBuilder {
    pub fn new(config: &Config, circle: Circle, mode: Mode, label: &str) -> Self {
        let case = Case::ALL
            .into_iter()
            .find(|c| c.mode() == mode)
            .map_or("?", |c| c.name());
        let period_s = config.control.period_s();
        TraceBuilder {
            trace: Trace {
                title: format!("{case}, {label}"),
                center_m: circle.center_m,
                t_s: Vec::new(),
                reference_m: Vec::new(),
                truth_m: Vec::new(),
                psd_m: Vec::new(),
                torque_nm: Vec::new(),
                disturbance: Vec::new(),
                disturbance_t_s: Vec::new(),
                disturbance_unit: if mode.measurement == panto_protocol::Measurement::Task {
                    "task DOB estimate F (mN)"
                } else {
                    "joint DOB estimate d (mN·m)"
                },
                error: ErrorSummary::default(),
                absolute: false,
            },
            score: Score::Circle(Trajectory::Circle(circle), Scorer::new(circle, period_s)),
            period_s,
            mode,
            sensor: config.sensors,
        }
    }

    /// A trace along a path that starts at `start_m`, each step's reference given by the
    /// caller ([`Self::push_along`]).
    pub fn for_path(config: &Config, start_m: [f64; 2], mode: Mode, label: &str) -> Self {
        let mut builder = TraceBuilder::new(
            config,
            Circle {
                center_m: start_m,
                radius_m: 1e-3,
                period_s: 1.0,
                turns: 1.0,
                ramp_s: 0.0,
            },
            mode,
            label,
        );
        builder.trace.absolute = true;
        builder.score = Score::Path(ErrorStats::with_capacity(1 << 16));
        builder
    }

    /// Steps of the circle (k = 0..steps); a path's are the caller's.
    pub fn steps(&self) -> u64 {
        match &self.score {
            Score::Circle(_, scorer) => scorer.steps,
            Score::Path(_) => u64::MAX,
        }
    }

    /// Step k of the circle (counted from its start).
    pub fn push(
        &mut self,
        k: u64,
        truth: &Truth,
        sensors: Option<&Sensors>,
        estimate: Option<&Estimate>,
    ) {
        let t = k as f64 * self.period_s;
        let reference = match &mut self.score {
            Score::Circle(trajectory, scorer) => {
                scorer.push(k, truth.position_m);
                trajectory.sample(t).position_m.into()
            }
            Score::Path(_) => return,
        };
        self.record(t, reference, truth, sensors, estimate);
    }

    /// Step k along a path, its reference there and whether it is a rapid (not scored).
    pub fn push_along(
        &mut self,
        k: u64,
        reference: [f64; 2],
        rapid: bool,
        truth: &Truth,
        sensors: Option<&Sensors>,
        estimate: Option<&Estimate>,
    ) {
        if let Score::Path(errors) = &mut self.score {
            if !rapid {
                let e = [
                    truth.position_m[0] - reference[0],
                    truth.position_m[1] - reference[1],
                ];
                errors.push(e.into());
            }
        }
        self.record(
            k as f64 * self.period_s,
            reference,
            truth,
            sensors,
            estimate,
        );
    }

    fn record(
        &mut self,
        t: f64,
        reference: [f64; 2],
        truth: &Truth,
        sensors: Option<&Sensors>,
        estimate: Option<&Estimate>,
    ) {
        let trace = &mut self.trace;
        trace.t_s.push(t);
        trace.reference_m.push(reference);
        trace.truth_m.push(truth.position_m);
        trace.torque_nm.push(truth.torque_nm);
        if let Some(s) = sensors {
            trace
                .psd_m
                .push(psd_position(&self.sensor, s.psd_counts).into());
        }
        if let Some(e) = estimate.filter(|e| e.valid && self.mode.dob) {
            let d = if self.mode.measurement == panto_protocol::Measurement::Task {
                e.task_disturbance_n
            } else {
                e.joint_disturbance_nm
            };
            trace.disturbance_t_s.push(t);
            trace.disturbance.push(d);
        }
    }

    pub fn finish(mut self) -> Trace {
        self.trace.error = match &self.score {
            Score::Circle(_, scorer) => scorer.summary(),
            Score::Path(errors) => errors.summary(),
        };
        let e = &self.trace.error;
        self.trace.title = format!(
            "{}: RMS {:.2} µm, max {:.2} µm",
            self.trace.title, e.rms_um, e.max_um
        );
        self.trace
    }
}

/// The last circle or path of a recorded run, with the mode it ran in; `config` (None: the
/// one the controller announced) gives the PSD's resolution and the rate. A path is drawn when
/// the recording holds its samples (it was recording when the path started).
pub fn trace_of_run(run: &RunRecord, config: Option<&Config>) -> Result<Trace, PlotError> {
    let mut mode = None;
    let mut last = None;
    let mut paths = crate::derived::RecordedPaths::default();
    for (i, e) in run.events.iter().enumerate() {
        match &e.change {
            ControllerChange::Fresh {
                measurement, dob, ..
            } => {
                mode = Some(Mode {
                    measurement: *measurement,
                    dob: *dob,
                });
            }
            ControllerChange::Config(r) => {
                if let Some(m) = mode.as_mut() {
                    m.measurement = r.measurement.unwrap_or(m.measurement);
                    m.dob = r.dob.unwrap_or(m.dob);
                }
            }
            ControllerChange::Trajectory(TrajectoryCommand::Circle(c)) => {
                last = mode.map(|m| (Some(Circle::from(*c)), None, e.header.seq, m, i));
            }
            ControllerChange::PathSamples { .. } => paths.take(&e.change),
            ControllerChange::Trajectory(TrajectoryCommand::Path { upload }) => {
                if let Some(path) = paths.path(*upload) {
                    last = mode.map(|m| (None, Some(path), e.header.seq, m, i));
                }
            }
            ControllerChange::Trajectory(_) | ControllerChange::Feed(_) => {}
        }
    }
    let Some((circle, path, start, mode, from_event)) = last else {
        return Err(PlotError::NoData(format!(
            "run {}: no circle or path commanded in the recording (with the controller's start before it)",
            run.epoch
        )));
    };
    let config = match config {
        Some(c) => *c,
        None => recorded_config(run).map_err(|e| PlotError::NoData(e.to_string()))?,
    };
    let delay = u64::from(config.control.estimate_delay_steps);
    let estimate_of = |seq: u64| seq.checked_sub(delay).and_then(|e| run.estimates.get(&e));
    let builder = match (circle, path) {
        (Some(circle), _) => {
            let label = format!("circle r = {:.0} µm", circle.radius_m * 1e6);
            let mut builder = TraceBuilder::new(&config, circle, mode, &label);
            for (&seq, truth) in run.truth.range(start..start + builder.steps()) {
                builder.push(seq - start, truth, run.sensors.get(&seq), estimate_of(seq));
            }
            builder
        }
        (None, Some(path)) => {
            let first = path.points.first().map_or([0.0; 2], |p| p.position_m);
            let label = format!("path of {:.2} s", path.duration_s());
            let mut builder = TraceBuilder::for_path(&config, first, mode, &label);
            // The events from the controller's start to the path's, then each as it comes.
            let mut tracker = crate::derived::Tracker::new(None);
            let fresh = run.events[..=from_event]
                .iter()
                .rposition(|e| matches!(e.change, ControllerChange::Fresh { .. }))
                .unwrap_or(0);
            let mut next = fresh;
            for (&seq, truth) in run.truth.range(start..) {
                while let Some(e) = run.events.get(next).filter(|e| e.header.seq <= seq) {
                    tracker.event(e);
                    next += 1;
                }
                let (Some(reference), Some((point, ended))) = (
                    tracker.reference(&truth.header),
                    tracker.along_path(&truth.header),
                ) else {
                    break;
                };
                if ended {
                    break;
                }
                let k = seq - start;
                builder.push_along(
                    k,
                    reference,
                    point.rapid,
                    truth,
                    run.sensors.get(&seq),
                    estimate_of(seq),
                );
            }
            builder
        }
        (None, None) => return Err(PlotError::NoData("nothing commanded".into())),
    };
    if builder.trace.t_s.is_empty() {
        return Err(PlotError::NoData(format!(
            "run {}: the ground truth (panto/<robot>/plant/truth) of its last circle or path is not in the recording",
            run.epoch
        )));
    }
    Ok(builder.finish())
}

pub(crate) fn register_fonts() {
    static FONTS: Once = Once::new();
    FONTS.call_once(|| {
        // The embedded DejaVu Sans: figures render the same on a machine without fonts.
        if plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .is_err()
        {
            tracing::warn!("the embedded font did not load: figures have no text");
        }
    });
}

/// Draws `traces` side by side (one column each) at `size` pixels into `path` (.png or .svg).
pub fn draw(traces: &[&Trace], path: &Path, size: (u32, u32)) -> Result<(), PlotError> {
    register_fonts();
    let name = path.display().to_string();
    let failed = |what: String| PlotError::Draw {
        path: name.clone(),
        what,
    };
    if traces.is_empty() {
        return Err(PlotError::NoData("nothing to plot".into()));
    }
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("png") => {
            let root = BitMapBackend::new(path, size).into_drawing_area();
            draw_on(&root, traces).map_err(failed)?;
            root.present().map_err(|e| failed(e.to_string()))
        }
        Some(e) if e.eq_ignore_ascii_case("svg") => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw_on(&root, traces).map_err(failed)?;
            root.present().map_err(|e| failed(e.to_string()))
        }
        _ => Err(PlotError::Format(name)),
    }
}

/// Points drawn per series: longer runs are thinned (paths) or drawn as their min/max
/// envelope (time series), so that figures stay small and every peak stays visible.
const MAX_POINTS: usize = 4000;

const REFERENCE: RGBColor = RGBColor(0, 0, 0);
const TRUTH: RGBColor = RGBColor(214, 39, 40);
const PSD: RGBColor = RGBColor(31, 119, 180);
const FIRST: RGBColor = RGBColor(31, 119, 180);
const SECOND: RGBColor = RGBColor(255, 127, 14);

fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

fn draw_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    traces: &[&Trace],
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let columns = root.split_evenly((1, traces.len()));
    for (trace, column) in traces.iter().zip(&columns) {
        let column = column
            .titled(&trace.title, ("sans-serif", 18))
            .map_err(err)?;
        let (path_area, rest) = column.split_vertically(column.dim_in_pixel().1 / 2);
        let panels = rest.split_evenly((3, 1));
        path_panel(&path_area, trace).map_err(err)?;
        let t = &trace.t_s;
        let error: Vec<[f64; 2]> = trace
            .truth_m
            .iter()
            .zip(&trace.reference_m)
            .map(|(p, r)| [(p[0] - r[0]) * 1e6, (p[1] - r[1]) * 1e6])
            .collect();
        time_panel(&panels[0], t, &error, "error (µm)", ["ex", "ey"]).map_err(err)?;
        let torque: Vec<[f64; 2]> = trace
            .torque_nm
            .iter()
            .map(|v| [v[0] * 1e3, v[1] * 1e3])
            .collect();
        time_panel(&panels[1], t, &torque, "torque (mN·m)", ["τ1", "τ4"]).map_err(err)?;
        let scaled: Vec<[f64; 2]> = trace
            .disturbance
            .iter()
            .map(|v| [v[0] * 1e3, v[1] * 1e3])
            .collect();
        let label = if scaled.is_empty() {
            "no DOB in this case"
        } else {
            trace.disturbance_unit
        };
        time_panel(
            &panels[2],
            &trace.disturbance_t_s,
            &scaled,
            label,
            ["1", "2"],
        )
        .map_err(err)?;
    }
    Ok(())
}

fn path_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    trace: &Trace,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    // A circle in µm about its centre; a path in mm where it is.
    let (c, scale, unit) = match trace.absolute {
        false => (trace.center_m, 1e6, ["x − x_c (µm)", "y − y_c (µm)"]),
        true => ([0.0, 0.0], 1e3, ["x (mm)", "y (mm)"]),
    };
    let at = move |p: [f64; 2]| ((p[0] - c[0]) * scale, (p[1] - c[1]) * scale);
    let all = trace
        .reference_m
        .iter()
        .chain(&trace.truth_m)
        .chain(&trace.psd_m)
        .map(|&p| at(p));
    let xs: Vec<(f64, f64)> = all.collect();
    let (x_lo, x_hi) = bounds(xs.iter().map(|p| p.0));
    let (y_lo, y_hi) = bounds(xs.iter().map(|p| p.1));
    // The same scale on both axes: the shape as it is.
    let half = 0.5 * (x_hi - x_lo).max(y_hi - y_lo);
    let (xm, ym) = (0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi));
    let (lo, hi, y_lo, y_hi) = (xm - half, xm + half, ym - half, ym + half);
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, y_lo..y_hi)?;
    chart
        .configure_mesh()
        .x_desc(unit[0])
        .y_desc(unit[1])
        .label_style(("sans-serif", 13))
        .draw()?;
    // The noisy PSD reading underneath, the reference on top.
    let series: [(&str, &[[f64; 2]], RGBAColor); 3] = [
        ("PSD reading", &trace.psd_m, PSD.mix(0.45)),
        ("actual (ground truth)", &trace.truth_m, TRUTH.to_rgba()),
        ("reference", &trace.reference_m, REFERENCE.to_rgba()),
    ];
    for (name, points, color) in series {
        if points.is_empty() {
            continue;
        }
        let stride = points.len().div_ceil(MAX_POINTS).max(1);
        chart
            .draw_series(LineSeries::new(
                points.iter().step_by(stride).map(|&p| at(p)),
                color,
            ))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
}

/// Channel `i` of `values` over `t`, as at most [`MAX_POINTS`] points: the min and max of each
/// bucket of samples, in time order.
fn envelope(t: &[f64], values: &[[f64; 2]], i: usize) -> Vec<(f64, f64)> {
    let n = t.len().min(values.len());
    let bucket = (2 * n).div_ceil(MAX_POINTS).max(1);
    if bucket <= 2 {
        return (0..n).map(|k| (t[k], values[k][i])).collect();
    }
    let mut points = Vec::with_capacity(2 * n / bucket + 2);
    for start in (0..n).step_by(bucket) {
        let end = (start + bucket).min(n);
        let (mut lo, mut hi) = (start, start);
        for k in start..end {
            if values[k][i] < values[lo][i] {
                lo = k;
            }
            if values[k][i] > values[hi][i] {
                hi = k;
            }
        }
        for k in [lo.min(hi), lo.max(hi)] {
            points.push((t[k], values[k][i]));
        }
    }
    points
}

fn time_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    t: &[f64],
    values: &[[f64; 2]],
    y_desc: &str,
    names: [&str; 2],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (t0, t1) = (
        t.first().copied().unwrap_or(0.0),
        t.last().copied().unwrap_or(1.0),
    );
    let (lo, hi) = bounds(values.iter().flat_map(|v| [v[0], v[1]]));
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(t0..t1.max(t0 + 1e-9), lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_desc)
        .label_style(("sans-serif", 12))
        .draw()?;
    if values.is_empty() {
        return Ok(());
    }
    for (i, color) in [FIRST, SECOND].into_iter().enumerate() {
        chart
            .draw_series(LineSeries::new(envelope(t, values, i), &color))?
            .label(names[i])
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 12))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
}
