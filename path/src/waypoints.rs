//! Waypoints from a CSV file: a header naming the columns with their units (`x_mm,y_mm`, or
//! `t_s,x_mm,y_mm`; lengths in m, mm or um, times in s or ms), then one waypoint a line.
//! Blank lines and lines starting with `#` are skipped. The waypoints are joined by straight
//! lines with their corners blended; with a time column, the speed each leg's times ask for is
//! a ceiling on that leg (the timing still keeps every limit, and never runs a leg faster than
//! its times say).

use nalgebra::Vector2;

use crate::geometry::{Move, Origin, Segment};
use crate::plan::{Program, Step};
use crate::PathError;

fn length_unit(name: &str) -> Option<f64> {
    match name {
        "m" => Some(1.0),
        "mm" => Some(1e-3),
        "um" | "µm" => Some(1e-6),
        _ => None,
    }
}

fn time_unit(name: &str) -> Option<f64> {
    match name {
        "s" => Some(1.0),
        "ms" => Some(1e-3),
        _ => None,
    }
}

/// Reads waypoints; corners are blended within `tolerance_m`.
pub fn read(text: &str, tolerance_m: f64) -> Result<Program, PathError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (u32::try_from(i + 1).unwrap_or(u32::MAX), l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let Some((header_line, header)) = lines.next() else {
        return Err(PathError::Line {
            line: 1,
            reason: "empty: a header (x_mm,y_mm or t_s,x_mm,y_mm) and waypoints expected".into(),
        });
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let bad_header = |reason: String| PathError::Line {
        line: header_line,
        reason,
    };
    let unit_of = |name: &str, axis: &str| {
        name.strip_prefix(axis)
            .and_then(|rest| rest.strip_prefix('_'))
            .map(str::to_string)
    };
    let (timed, x_col) = match names.as_slice() {
        [x, y] if x.starts_with('x') && y.starts_with('y') => (false, 0),
        [t, x, y] if t.starts_with('t') && x.starts_with('x') && y.starts_with('y') => (true, 1),
        _ => {
            return Err(bad_header(format!(
                "header {header:?}: expected x_<unit>,y_<unit> or t_<unit>,x_<unit>,y_<unit> (units m, mm, um; s, ms)"
            )))
        }
    };
    let mut scales = Vec::new();
    for (k, name) in names.iter().enumerate() {
        let (axis, unit) = if timed && k == 0 {
            ("t", unit_of(name, "t").and_then(|u| time_unit(&u)))
        } else if k == x_col {
            ("x", unit_of(name, "x").and_then(|u| length_unit(&u)))
        } else {
            ("y", unit_of(name, "y").and_then(|u| length_unit(&u)))
        };
        scales.push(unit.ok_or_else(|| {
            bad_header(format!(
                "column {name:?}: expected {axis}_<unit> with a unit ({})",
                if axis == "t" { "s, ms" } else { "m, mm, um" }
            ))
        })?);
    }
    let mut points: Vec<(u32, Option<f64>, Vector2<f64>)> = Vec::new();
    for (line, row) in lines {
        let cells: Vec<&str> = row.split(',').map(str::trim).collect();
        if cells.len() != names.len() {
            return Err(PathError::Line {
                line,
                reason: format!(
                    "{} columns, the header names {} ({})",
                    cells.len(),
                    names.len(),
                    names.join(", ")
                ),
            });
        }
        let mut values = [0.0; 3];
        for (k, cell) in cells.iter().enumerate() {
            let v: f64 = cell.parse().map_err(|_| PathError::Line {
                line,
                reason: format!("column {}: {cell:?} is not a number", names[k]),
            })?;
            if !v.is_finite() {
                return Err(PathError::Line {
                    line,
                    reason: format!("column {}: {cell:?} is not finite", names[k]),
                });
            }
            values[k] = v * scales[k];
        }
        let (t, p) = if timed {
            (Some(values[0]), Vector2::new(values[1], values[2]))
        } else {
            (None, Vector2::new(values[0], values[1]))
        };
        if let (Some(t), Some((_, Some(before), _))) = (t, points.last()) {
            if t <= *before {
                return Err(PathError::Line {
                    line,
                    reason: format!("{}: times must increase", names[0]),
                });
            }
        }
        points.push((line, t, p));
    }
    if points.is_empty() {
        return Err(bad_header("no waypoints after the header".into()));
    }
    let moves = points
        .windows(2)
        .map(|w| {
            let ((_, t0, a), (line, t1, b)) = (w[0], w[1]);
            let feed_m_s = match (t0, t1) {
                (Some(t0), Some(t1)) => (b - a).norm() / (t1 - t0),
                _ => f64::INFINITY,
            };
            Move {
                segment: Segment::Line { from: a, to: b },
                origin: Origin { line },
                feed_m_s,
            }
        })
        .collect();
    Ok(Program {
        start: Some(points[0].2),
        steps: vec![Step::Feed { moves, tolerance_m }],
        notes: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waypoints_read_with_their_units_and_refusals_name_the_line() {
        let square = include_str!("../../examples/paths/square.csv");
        let program = read(square, 0.2e-3).unwrap();
        assert_eq!(program.start, Some(Vector2::new(0.01, 0.06)));
        let timed = read("t_ms,x_um,y_um\n0,15000,65000\n1000,16000,65000\n", 0.0).unwrap();
        let Some(Step::Feed { moves, .. }) = timed.steps.first() else {
            panic!()
        };
        assert!((moves[0].feed_m_s - 1e-3).abs() < 1e-15, "1 mm in 1 s");
        for (text, expected) in [
            (
                "x_mm,y_mm\n1,2\n3\n",
                "line 3: 1 columns, the header names 2 (x_mm, y_mm)",
            ),
            ("x,y\n1,2\n", "line 1: column \"x\": expected x_<unit>"),
            (
                "x_mm,y_mm\n1,abc\n",
                "line 2: column y_mm: \"abc\" is not a number",
            ),
            (
                "t_s,x_mm,y_mm\n1,1,1\n1,2,2\n",
                "line 3: t_s: times must increase",
            ),
        ] {
            let got = read(text, 0.0).unwrap_err().to_string();
            assert!(got.starts_with(expected), "{got}");
        }
    }
}
