//! Quantities with units on the command line: `100um`, `15mm`, `2s`, `10kHz`, `15mm,65mm`.
//!
//! A bare number is refused for lengths and times: "100" could mean 100 µm or 100 m, and on a
//! precision stage that difference is a crash.

/// A quantity that could not be read, with the text and what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot read {text:?} as {expected}")]
pub struct UnitError {
    pub text: String,
    pub expected: &'static str,
}

fn split_number(text: &str) -> Option<(f64, &str)> {
    let t = text.trim();
    let end = t
        .char_indices()
        .find(|&(i, c)| {
            !(c.is_ascii_digit()
                || c == '.'
                || c == '-'
                || c == '+'
                || ((c == 'e' || c == 'E') && is_exponent(t, i)))
        })
        .map_or(t.len(), |(i, _)| i);
    let value: f64 = t[..end].parse().ok()?;
    value.is_finite().then_some((value, t[end..].trim()))
}

/// 'e' followed by a digit or sign is an exponent, not the start of a unit.
fn is_exponent(t: &str, i: usize) -> bool {
    i > 0 && t[i + 1..].starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '+')
}

/// `units` maps a unit to (multiplier, divisor): dividing by 1e6 rather than multiplying by
/// 1e-6 keeps `100um` exactly equal to the literal `100e-6`.
fn scaled(
    text: &str,
    expected: &'static str,
    units: &[(&str, f64, f64)],
) -> Result<f64, UnitError> {
    let err = || UnitError {
        text: text.to_string(),
        expected,
    };
    let (value, unit) = split_number(text).ok_or_else(err)?;
    let (_, mul, div) = units.iter().find(|(u, _, _)| *u == unit).ok_or_else(err)?;
    let v = value * mul / div;
    v.is_finite().then_some(v).ok_or_else(err)
}

/// A length in metres from `m`, `mm`, `um`/`µm` or `nm`.
pub fn parse_length_m(text: &str) -> Result<f64, UnitError> {
    scaled(
        text,
        "a length with a unit (m, mm, um, nm), e.g. 100um",
        &[
            ("m", 1.0, 1.0),
            ("mm", 1.0, 1e3),
            ("um", 1.0, 1e6),
            ("µm", 1.0, 1e6),
            ("μm", 1.0, 1e6),
            ("nm", 1.0, 1e9),
        ],
    )
}

/// A duration in seconds from `s`, `ms`, `us`/`µs` or `min`.
pub fn parse_time_s(text: &str) -> Result<f64, UnitError> {
    scaled(
        text,
        "a time with a unit (s, ms, us, min), e.g. 2s",
        &[
            ("s", 1.0, 1.0),
            ("ms", 1.0, 1e3),
            ("us", 1.0, 1e6),
            ("µs", 1.0, 1e6),
            ("μs", 1.0, 1e6),
            ("min", 60.0, 1.0),
        ],
    )
}

/// A frequency in hertz from `Hz` or `kHz`.
pub fn parse_frequency_hz(text: &str) -> Result<f64, UnitError> {
    scaled(
        text,
        "a frequency with a unit (Hz, kHz), e.g. 10kHz",
        &[
            ("Hz", 1.0, 1.0),
            ("kHz", 1e3, 1.0),
            ("hz", 1.0, 1.0),
            ("khz", 1e3, 1.0),
        ],
    )
}

/// A point `x,y` of two lengths, e.g. `15mm,65mm`.
pub fn parse_point_m(text: &str) -> Result<[f64; 2], UnitError> {
    let err = || UnitError {
        text: text.to_string(),
        expected: "a point x,y of lengths, e.g. 15mm,65mm",
    };
    let (x, y) = text.split_once(',').ok_or_else(err)?;
    Ok([
        parse_length_m(x).map_err(|_| err())?,
        parse_length_m(y).map_err(|_| err())?,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths() {
        assert_eq!(parse_length_m("100um").unwrap(), 100e-6);
        assert_eq!(parse_length_m("100µm").unwrap(), 100e-6);
        assert_eq!(parse_length_m("15mm").unwrap(), 15e-3);
        assert_eq!(parse_length_m(" 0.5 mm ").unwrap(), 0.5e-3);
        assert_eq!(parse_length_m("1e-4m").unwrap(), 1e-4);
        assert_eq!(parse_length_m("-0.2mm").unwrap(), -0.2e-3);
        for bad in ["100", "100 furlongs", "", "mm", "nanmm", "1e400m"] {
            let err = parse_length_m(bad).unwrap_err();
            assert!(err.to_string().contains("length"), "{bad}: {err}");
        }
    }

    #[test]
    fn times_frequencies_points() {
        assert_eq!(parse_time_s("2s").unwrap(), 2.0);
        assert_eq!(parse_time_s("250ms").unwrap(), 0.25);
        assert!(parse_time_s("2").is_err());
        assert_eq!(parse_frequency_hz("10kHz").unwrap(), 10_000.0);
        assert_eq!(parse_frequency_hz("1000Hz").unwrap(), 1000.0);
        assert_eq!(parse_point_m("15mm,65mm").unwrap(), [15e-3, 65e-3]);
        assert!(parse_point_m("15mm").is_err());
    }
}
