//! G-code programs as CAM programs and hand-written parts use them, read with the `gcode`
//! crate's parser; whatever it tolerates (unknown content, parameters, O-words) and every word
//! this planar robot cannot run is refused, naming the line and the word.
//!
//! Accepted: G0, G1, G2, G3 (I/J and R forms, full circles, P turns, modal motion without a G
//! word), G4 P dwell (seconds), G17, G20/G21 (switchable mid-program), G40, G54, G61 (exact
//! stop), G64 [P tolerance], G80, G90/G91, G91.1, G94, F (units per minute: a ceiling on the
//! feed; the timing keeps every limit whatever F asks), N line numbers, comments, `%`, M2/M30
//! (the end: nothing after is run). Z words are ignored (the robot is planar; said once in the
//! notes). Tool words (M3/M4/M5, S, T, M6, M7/M8/M9) are refused unless allowed, then ignored
//! and noted.
//!
//! Arcs: an I/J arc whose end is not on its start circle is followed as LinuxCNC follows it, a
//! spiral whose radius changes linearly with the angle, when the radii differ by at most
//! T = 0.0283 mm (2·0.001·√2 inch under G20), or by at most 0.1 % of the radius and 100·T;
//! beyond, it is refused. Numbers are read from the text in full double precision (the parser's
//! own values are single precision).

use std::f64::consts::TAU;
use std::ops::ControlFlow;

use gcode::core::{
    BlockVisitor, CommandVisitor, Diagnostics, HasDiagnostics, Number, ProgramVisitor, Span,
    TokenType, Value,
};
use nalgebra::Vector2;

use crate::geometry::{Move, Origin, Segment};
use crate::plan::{Program, Step};
use crate::PathError;

/// How a program is read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Corner blending tolerance before any G64 P (m).
    pub tolerance_m: f64,
    /// Accept tool words (spindle, tool change, coolant) and ignore them.
    pub ignore_tool_words: bool,
}

/// LinuxCNC's CENTER_ARC_RADIUS_TOLERANCE (mm and inch) and SPIRAL_RELATIVE_TOLERANCE.
const ARC_TOLERANCE_MM: f64 = 2.0 * 0.01 * std::f64::consts::SQRT_2;
const ARC_TOLERANCE_INCH: f64 = 2.0 * 0.001 * std::f64::consts::SQRT_2;
const ARC_RELATIVE_TOLERANCE: f64 = 0.001;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    G,
    M,
    T,
}

#[derive(Debug, Default)]
struct Block {
    line: u32,
    codes: Vec<(Kind, Number)>,
    words: Vec<(char, f64)>,
}

/// The parser's visitor: blocks with their words in f64, and the first problem.
struct Reader<'a> {
    src: &'a str,
    blocks: Vec<Block>,
    problem: Option<(u32, String)>,
}

fn line_of(span: Span) -> u32 {
    u32::try_from(span.line + 1).unwrap_or(u32::MAX)
}

impl Reader<'_> {
    fn refuse(&mut self, span: Span, reason: String) {
        if self.problem.is_none() {
            self.problem = Some((line_of(span), reason));
        }
    }

    /// The number of a word, from its own text (`X-.25`, `y5.`), in double precision.
    fn number(&mut self, letter: char, value: Value<'_>, span: Span) -> Option<f64> {
        match value {
            Value::Variable(name) => {
                self.refuse(
                    span,
                    format!("{letter}#{name}: parameters and expressions are not supported"),
                );
                None
            }
            Value::Literal(single) => {
                let text = self.src.get(span.start..span.end()).unwrap_or("");
                let digits = text
                    .trim()
                    .trim_start_matches(|c: char| c.is_ascii_alphabetic())
                    .trim();
                Some(digits.parse::<f64>().unwrap_or(f64::from(single)))
            }
        }
    }
}

impl Diagnostics for Reader<'_> {
    fn emit_unknown_content(&mut self, text: &str, span: Span) {
        let reason = format!(
            "{:?} cannot be read (parameters, expressions and O-words are not supported)",
            text.trim()
        );
        self.refuse(span, reason);
    }

    fn emit_unexpected(&mut self, actual: &str, _expected: &[TokenType], span: Span) {
        self.refuse(span, format!("unexpected {:?}", actual.trim()));
    }

    fn emit_parse_int_error(&mut self, value: &str, error: std::num::ParseIntError, span: Span) {
        self.refuse(span, format!("bad number {value:?}: {error}"));
    }
}

impl ProgramVisitor for Reader<'_> {
    fn start_block(&mut self) -> ControlFlow<(), impl BlockVisitor + '_> {
        self.blocks.push(Block::default());
        ControlFlow::Continue(BlockReader { reader: self })
    }
}

struct BlockReader<'r, 'a> {
    reader: &'r mut Reader<'a>,
}

impl BlockReader<'_, '_> {
    fn block(&mut self) -> &mut Block {
        // start_block pushed it.
        let last = self.reader.blocks.len() - 1;
        &mut self.reader.blocks[last]
    }

    fn word(&mut self, letter: char, value: Value<'_>, span: Span) {
        if let Some(v) = self.reader.number(letter, value, span) {
            let line = line_of(span);
            let block = self.block();
            block.line = line;
            block.words.push((letter.to_ascii_uppercase(), v));
        }
    }
}

impl HasDiagnostics for BlockReader<'_, '_> {
    fn diagnostics(&mut self) -> &mut dyn Diagnostics {
        &mut *self.reader
    }
}

impl BlockVisitor for BlockReader<'_, '_> {
    fn program_number(&mut self, number: u32, span: Span) {
        self.reader.refuse(
            span,
            format!("O{number}: O-words (subroutines, loops) are not supported"),
        );
    }

    fn word_address(&mut self, letter: char, value: Value<'_>, span: Span) {
        self.word(letter, value, span);
    }

    fn start_general_code(&mut self, number: Number) -> ControlFlow<(), impl CommandVisitor + '_> {
        self.block().codes.push((Kind::G, number));
        ControlFlow::Continue(CommandReader { block: self })
    }

    fn start_miscellaneous_code(
        &mut self,
        number: Number,
    ) -> ControlFlow<(), impl CommandVisitor + '_> {
        self.block().codes.push((Kind::M, number));
        ControlFlow::Continue(CommandReader { block: self })
    }

    fn start_tool_change_code(
        &mut self,
        number: Number,
    ) -> ControlFlow<(), impl CommandVisitor + '_> {
        self.block().codes.push((Kind::T, number));
        ControlFlow::Continue(CommandReader { block: self })
    }

    fn end_line(mut self, span: Span) {
        let line = line_of(span);
        let block = self.block();
        if block.line == 0 {
            block.line = line;
        }
    }
}

struct CommandReader<'b, 'r, 'a> {
    block: &'b mut BlockReader<'r, 'a>,
}

impl HasDiagnostics for CommandReader<'_, '_, '_> {
    fn diagnostics(&mut self) -> &mut dyn Diagnostics {
        self.block.diagnostics()
    }
}

impl CommandVisitor for CommandReader<'_, '_, '_> {
    fn argument(&mut self, letter: char, value: Value<'_>, span: Span) {
        self.block.word(letter, value, span);
    }

    fn end_command(self, span: Span) {
        let line = line_of(span);
        let block = self.block.block();
        if block.line == 0 {
            block.line = line;
        }
    }
}

/// The modal state of the interpreter.
struct State {
    at: Vector2<f64>,
    unit_m: f64,
    inch: bool,
    absolute: bool,
    motion: Option<u32>,
    feed_m_s: f64,
    tolerance_m: f64,
    moves: Vec<Move>,
    program: Program,
    z_noted: bool,
    tools_noted: bool,
}

impl State {
    fn arc_tolerance_m(&self) -> f64 {
        if self.inch {
            ARC_TOLERANCE_INCH * 0.0254
        } else {
            ARC_TOLERANCE_MM * 1e-3
        }
    }

    fn flush(&mut self) {
        if !self.moves.is_empty() {
            let moves = std::mem::take(&mut self.moves);
            self.program.steps.push(Step::Feed {
                moves,
                tolerance_m: self.tolerance_m,
            });
        }
    }
}

/// Reads a program; the robot is at `from` when it starts (G91 moves and a first arc start
/// there).
pub fn read(text: &str, options: &Options, from: Vector2<f64>) -> Result<Program, PathError> {
    let mut reader = Reader {
        src: text,
        blocks: Vec::new(),
        problem: None,
    };
    gcode::core::parse(text, &mut reader);
    if let Some((line, reason)) = reader.problem {
        return Err(PathError::Line { line, reason });
    }
    let mut state = State {
        at: from,
        unit_m: 1e-3,
        inch: false,
        absolute: true,
        motion: None,
        feed_m_s: f64::INFINITY,
        tolerance_m: options.tolerance_m,
        moves: Vec::new(),
        program: Program::default(),
        z_noted: false,
        tools_noted: false,
    };
    for block in &reader.blocks {
        if !run_block(&mut state, block, options)? {
            break;
        }
    }
    state.flush();
    // The program starts where the robot is: its first move goes from there.
    Ok(state.program)
}

fn tool_word(state: &mut State, options: &Options, line: u32, word: &str) -> Result<(), PathError> {
    if !options.ignore_tool_words {
        return Err(PathError::Line {
            line,
            reason: format!(
                "{word} is a tool word (spindle, tool change, coolant): refused; --ignore-tool-words accepts and ignores them"
            ),
        });
    }
    if !state.tools_noted {
        state.tools_noted = true;
        state
            .program
            .notes
            .push(format!("tool words ignored (first: {word} on line {line})"));
    }
    Ok(())
}

/// Runs one block; false at the program's end (M2, M30).
fn run_block(state: &mut State, block: &Block, options: &Options) -> Result<bool, PathError> {
    let line = block.line;
    let refuse = |reason: String| PathError::Line { line, reason };
    let mut dwell = false;
    let mut end = false;
    let mut g64 = false;
    for &(kind, number) in &block.codes {
        let (major, minor) = (number.major(), number.minor().map_or(0, |m| m.get()));
        match (kind, major, minor) {
            (Kind::G, 0..=3, 0) => state.motion = Some(major),
            (Kind::G, 4, 0) => dwell = true,
            (Kind::G, 17 | 40 | 54 | 80 | 94, 0) | (Kind::G, 91, 1) => {}
            (Kind::G, 20, 0) => {
                state.unit_m = 0.0254;
                state.inch = true;
            }
            (Kind::G, 21, 0) => {
                state.unit_m = 1e-3;
                state.inch = false;
            }
            (Kind::G, 61, 0) => state.tolerance_m = 0.0,
            (Kind::G, 64, 0) => g64 = true,
            (Kind::G, 90, 0) => state.absolute = true,
            (Kind::G, 91, 0) => state.absolute = false,
            (Kind::G, 18 | 19, _) => {
                return Err(refuse(format!(
                    "G{number}: only the XY plane (G17) is supported"
                )))
            }
            (Kind::G, 41 | 42, _) => {
                return Err(refuse(format!(
                    "G{number}: cutter radius compensation is not supported"
                )))
            }
            (Kind::G, 73 | 76 | 81..=89, _) => {
                return Err(refuse(format!(
                    "G{number}: canned cycles are not supported"
                )))
            }
            (Kind::G, ..) => return Err(refuse(format!("G{number} is not supported"))),
            (Kind::M, 2 | 30, 0) => end = true,
            (Kind::M, 3..=9, 0) => tool_word(state, options, line, &format!("M{number}"))?,
            (Kind::M, ..) => return Err(refuse(format!("M{number} is not supported"))),
            (Kind::T, ..) => tool_word(state, options, line, &format!("T{number}"))?,
        }
    }
    let (mut x, mut y, mut i, mut j, mut r, mut p) = (None, None, None, None, None, None);
    let mut q_noted = false;
    for &(letter, value) in &block.words {
        if !value.is_finite() {
            return Err(refuse(format!("{letter}{value} is not a finite number")));
        }
        match letter {
            'X' => x = Some(value),
            'Y' => y = Some(value),
            'I' => i = Some(value),
            'J' => j = Some(value),
            'R' => r = Some(value),
            'P' => p = Some(value),
            'F' => {
                if value <= 0.0 {
                    return Err(refuse(format!("F{value}: a feed is > 0")));
                }
                state.feed_m_s = value * state.unit_m / 60.0;
            }
            'Z' => {
                if !state.z_noted {
                    state.z_noted = true;
                    state.program.notes.push(format!(
                        "Z words ignored: the robot is planar (first on line {line})"
                    ));
                }
            }
            'S' => tool_word(state, options, line, &format!("S{value}"))?,
            // G64's naive-CAM tolerance: the blending already keeps within P.
            'Q' if g64 => {
                if !q_noted {
                    q_noted = true;
                    state.program.notes.push(format!(
                        "G64 Q{value} ignored (line {line}): corners blend within P"
                    ));
                }
            }
            'N' => {}
            other => {
                return Err(refuse(format!(
                    "{other}{value}: the word {other} is not supported"
                )))
            }
        }
    }
    if g64 {
        if let Some(tolerance) = p {
            if tolerance < 0.0 {
                return Err(refuse(format!("G64 P{tolerance}: a tolerance is >= 0")));
            }
            state.tolerance_m = tolerance * state.unit_m;
        } else {
            state.tolerance_m = options.tolerance_m;
        }
        // The tolerance applies to the contours that follow.
        state.flush();
    }
    if dwell {
        let seconds = p.ok_or_else(|| refuse("G4 needs P, the dwell in seconds".into()))?;
        if !(0.0..=3600.0).contains(&seconds) {
            return Err(refuse(format!("G4 P{seconds}: a dwell is 0 to 3600 s")));
        }
        state.flush();
        state.program.steps.push(Step::Dwell { seconds, line });
        return Ok(!end);
    }
    let moves = x.is_some() || y.is_some() || i.is_some() || j.is_some() || r.is_some();
    if moves {
        let motion = state
            .motion
            .ok_or_else(|| refuse("a coordinate without a motion mode (G0, G1, G2, G3)".into()))?;
        let unit = state.unit_m;
        let target = |v: Option<f64>, axis: usize| match (v, state.absolute) {
            (Some(v), true) => v * unit,
            (Some(v), false) => state.at[axis] + v * unit,
            (None, _) => state.at[axis],
        };
        let to = Vector2::new(target(x, 0), target(y, 1));
        let origin = Origin { line };
        match motion {
            0 => {
                state.flush();
                state.program.steps.push(Step::Rapid { to, line });
            }
            1 => state.moves.push(Move {
                segment: Segment::Line { from: state.at, to },
                origin,
                feed_m_s: state.feed_m_s,
            }),
            _ => {
                let clockwise = motion == 2;
                let segment = arc(state, to, clockwise, i, j, r, p).map_err(refuse)?;
                state.moves.push(Move {
                    segment,
                    origin,
                    feed_m_s: state.feed_m_s,
                });
            }
        }
        state.at = to;
    }
    Ok(!end)
}

fn arc(
    state: &State,
    to: Vector2<f64>,
    clockwise: bool,
    i: Option<f64>,
    j: Option<f64>,
    r: Option<f64>,
    p: Option<f64>,
) -> Result<Segment, String> {
    let from = state.at;
    let g = if clockwise { "G2" } else { "G3" };
    let turns = match p {
        None => 1.0,
        Some(p) if p >= 1.0 && p.fract() == 0.0 && p <= 1000.0 => p,
        Some(p) => {
            return Err(format!(
                "{g} P{p}: the turns of an arc are a whole number >= 1"
            ))
        }
    };
    let center = match (i.is_some() || j.is_some(), r) {
        (true, Some(_)) => return Err(format!("{g}: give I/J or R, not both")),
        (false, None) => return Err(format!("{g}: an arc needs I/J (its centre) or R")),
        (true, None) => from + Vector2::new(i.unwrap_or(0.0), j.unwrap_or(0.0)) * state.unit_m,
        (false, Some(radius)) => {
            let radius_m = radius * state.unit_m;
            let chord = to - from;
            let d = chord.norm();
            if d < 1e-12 {
                return Err(format!("{g} R: a full circle needs I/J"));
            }
            let half = 0.5 * d;
            if half > radius_m.abs() + state.arc_tolerance_m() {
                return Err(format!(
                    "{g} R{radius}: the end is {:.4} mm away, more than the diameter",
                    d * 1e3
                ));
            }
            let h = (radius_m * radius_m - half * half).max(0.0).sqrt();
            let left = Vector2::new(-chord[1], chord[0]) / d;
            // CCW with R > 0 (the short arc): the centre on the chord's left.
            let side = if clockwise { -1.0 } else { 1.0 } * radius_m.signum();
            from + chord * 0.5 + left * (side * h)
        }
    };
    let (r0, r1) = ((from - center).norm(), (to - center).norm());
    let tolerance = state.arc_tolerance_m();
    let error = (r1 - r0).abs();
    if error > 100.0 * tolerance
        || (error > tolerance && error / r0.max(r1) > ARC_RELATIVE_TOLERANCE)
    {
        return Err(format!(
            "{g}: the end's radius ({:.4} mm) differs from the start's ({:.4} mm) by more than LinuxCNC's tolerance",
            r1 * 1e3,
            r0 * 1e3
        ));
    }
    if r0.is_nan() || r0 <= 1e-9 {
        return Err(format!("{g}: the arc's radius is zero"));
    }
    let start = (from - center)[1].atan2((from - center)[0]);
    let end = (to - center)[1].atan2((to - center)[0]);
    let mut sweep = end - start;
    if clockwise {
        while sweep >= 0.0 {
            sweep -= TAU;
        }
        if sweep < -TAU {
            sweep += TAU;
        }
    } else {
        while sweep <= 0.0 {
            sweep += TAU;
        }
        if sweep > TAU {
            sweep -= TAU;
        }
    }
    // An end on the start (to rounding) is a full circle.
    if (to - from).norm() < 1e-12 {
        sweep = if clockwise { -TAU } else { TAU };
    }
    sweep += (turns - 1.0) * if clockwise { -TAU } else { TAU };
    Ok(Segment::Arc {
        center,
        r0,
        r1,
        start,
        sweep,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPTIONS: Options = Options {
        tolerance_m: 0.2e-3,
        ignore_tool_words: false,
    };

    fn read_at(text: &str, options: &Options) -> Result<Program, PathError> {
        read(text, options, Vector2::new(0.015, 0.065))
    }

    fn refusal(text: &str) -> String {
        read_at(text, &OPTIONS).unwrap_err().to_string()
    }

    #[test]
    fn the_sample_part_reads_as_cam_programs_write_it() {
        let part = include_str!("../../examples/paths/part.ngc");
        let program = read_at(part, &OPTIONS).unwrap();
        // The outline (one tangent-continuous contour, G64 P0.05), the bore, the inch move.
        let feeds: Vec<usize> = program
            .steps
            .iter()
            .filter_map(|s| match s {
                Step::Feed { moves, .. } => Some(moves.len()),
                _ => None,
            })
            .collect();
        assert_eq!(feeds, [8, 1, 1]);
        assert!(program
            .steps
            .iter()
            .any(|s| matches!(s, Step::Dwell { seconds, .. } if *seconds == 0.2)));
        let Some(Step::Feed { moves, tolerance_m }) = program.steps.get(1) else {
            panic!("{:?}", program.steps)
        };
        assert!((tolerance_m - 0.05e-3).abs() < 1e-15);
        // The R arc's centre, the lower-case I/J arc, the full circle.
        assert!(matches!(moves[0].segment, Segment::Line { .. }));
        assert_eq!(moves[0].feed_m_s, 0.01);
        let arcs: Vec<f64> = program
            .steps
            .iter()
            .flat_map(|s| match s {
                Step::Feed { moves, .. } => moves.clone(),
                _ => vec![],
            })
            .filter_map(|m| match m.segment {
                Segment::Arc { sweep, r0, .. } => Some(sweep * r0),
                _ => None,
            })
            .collect();
        assert_eq!(arcs.len(), 5);
        assert!(
            (arcs[4] + TAU * 1.5e-3).abs() < 1e-12,
            "the bore is a clockwise full circle"
        );
        // G20 G91: half a millimetre to the left, back in mm after.
        assert_eq!(program.end(), Some(Vector2::new(0.015, 0.065)));
        assert!(program.notes.iter().any(|n| n.contains("Z words ignored")));
    }

    #[test]
    fn what_the_robot_cannot_run_is_refused_naming_the_line_and_the_word() {
        let cases = [
            (
                "G1 X15 Y65 F100\nG1 X16 A5\n",
                "line 2: A5: the word A is not supported",
            ),
            ("G41 D1\n", "line 1: G41: cutter radius compensation"),
            ("G81 X15 Y65 R1 Z-1\n", "line 1: G81: canned cycles"),
            ("O100 sub\n", "line 1: O100"),
            // Parameters: the parser stops at the word, refused on its line.
            ("G1 X#1 Y65\n", "line 1:"),
            ("G1 X[1+2] Y65\n", "line 1:"),
            ("G18\n", "line 1: G18: only the XY plane"),
            ("G1 F100 X15 Y65\nM3 S1000\n", "line 2: M3 is a tool word"),
            ("G28\n", "line 1: G28 is not supported"),
            // The end radius 0.1 mm off a 2 mm arc: beyond LinuxCNC's 0.0283 mm and 0.1 %.
            (
                "G0 X13 Y65\nG3 X17.1 Y65 I2 J0\n",
                "line 2: G3: the end's radius",
            ),
        ];
        for (text, expected) in cases {
            let got = refusal(text);
            assert!(got.starts_with(expected), "{text:?}: {got}");
            assert_eq!(got.lines().count(), 1);
        }
        // Tool words accepted and ignored on request, and said so once.
        let allowed = Options {
            ignore_tool_words: true,
            ..OPTIONS
        };
        let program = read_at("T1 M6\nM3 S1000\nG1 X16 Y65 F100\nM5\n", &allowed).unwrap();
        assert_eq!(program.notes, ["tool words ignored (first: T1 on line 1)"]);
        // Within the tolerance: followed as a spiral from one radius to the other.
        let spiral = read_at("G0 X13 Y65\nG3 X17.002 Y65 I2 J0\n", &OPTIONS).unwrap();
        let Some(Step::Feed { moves, .. }) = spiral.steps.get(1) else {
            panic!()
        };
        assert!(
            matches!(moves[0].segment, Segment::Arc { r0, r1, .. } if (r1 - r0 - 2e-6).abs() < 1e-12)
        );
        assert!((moves[0].segment.end() - Vector2::new(0.017002, 0.065)).norm() < 1e-12);
        // After M2 nothing is run, not even a refused word.
        assert!(read_at("G1 X16 Y65 F100\nM2\nG41\n", &OPTIONS).is_ok());
    }
}
