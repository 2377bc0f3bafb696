//! The delay study as a figure: task-dob error (mean RMS and mean max over the robots) against
//! the estimate delay in milliseconds, one colour per rate, log scale, with each rate's
//! joint-space error divided by 100 as a dashed line (below it, task-space measurement with the
//! observer that far away still beats joint-space measurement 100-fold).

use std::path::Path;

use panto_sim::delay_study::DelayStudy;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::plot::{register_fonts, PlotError};

const COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
];

/// Draws `study` into `path` (.png or .svg).
pub fn draw(study: &DelayStudy, path: &Path, size: (u32, u32)) -> Result<(), PlotError> {
    register_fonts();
    let name = path.display().to_string();
    let failed = |what: String| PlotError::Draw {
        path: name.clone(),
        what,
    };
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("png") => {
            let root = BitMapBackend::new(path, size).into_drawing_area();
            draw_on(&root, study).map_err(failed)?;
            root.present().map_err(|e| failed(e.to_string()))
        }
        Some(e) if e.eq_ignore_ascii_case("svg") => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw_on(&root, study).map_err(failed)?;
            root.present().map_err(|e| failed(e.to_string()))
        }
        _ => Err(PlotError::Format(name)),
    }
}

fn draw_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    study: &DelayStudy,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let found: Vec<_> = study
        .points
        .iter()
        .filter(|p| p.gains.is_some() && p.mean_max_um.is_finite())
        .collect();
    let max_ms = study.points.iter().map(|p| p.delay_ms).fold(0.1, f64::max);
    let low = found
        .iter()
        .map(|p| p.mean_rms_um)
        .fold(f64::INFINITY, f64::min)
        .max(1e-3);
    let high = found
        .iter()
        .map(|p| p.mean_max_um)
        .chain(study.joint_space.iter().map(|j| j.mean_rms_um / 100.0))
        .fold(1e-3, f64::max);
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "task-dob error vs estimate delay ({}, {} robots, gains retuned per delay)",
                study.circle, study.robots
            ),
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_ms * 1.02, (low / 1.5..high * 1.5).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("estimate delay (ms)")
        .y_desc("error (µm)")
        .draw()
        .map_err(err)?;
    let mut rates: Vec<f64> = study.points.iter().map(|p| p.rate_hz).collect();
    rates.dedup();
    for (i, rate) in rates.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let of_rate: Vec<_> = found.iter().filter(|p| p.rate_hz == *rate).collect();
        for (what, pick, width) in [
            (
                "max",
                (|p: &&&panto_sim::delay_study::DelayPoint| p.mean_max_um) as fn(&&&_) -> f64,
                2,
            ),
            ("rms", |p| p.mean_rms_um, 1),
        ] {
            chart
                .draw_series(LineSeries::new(
                    of_rate.iter().map(|p| (p.delay_ms, pick(p))),
                    colour.stroke_width(width),
                ))
                .map_err(err)?
                .label(format!("{:.0} Hz, mean {what}", rate))
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(width))
                });
            chart
                .draw_series(
                    of_rate
                        .iter()
                        .map(|p| Circle::new((p.delay_ms, pick(p)), 3, colour.filled())),
                )
                .map_err(err)?;
        }
        if let Some(joint) = study.joint_space.iter().find(|j| j.rate_hz == *rate) {
            let y = joint.mean_rms_um / 100.0;
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, y), (max_ms, y)],
                    6,
                    4,
                    colour.stroke_width(1),
                ))
                .map_err(err)?
                .label(format!("{:.0} Hz joint-space RMS / 100", rate))
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(1))
                });
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err)?;
    Ok(())
}
