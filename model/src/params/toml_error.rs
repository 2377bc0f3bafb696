//! One line for a TOML error, naming the key or the table.

use super::ConfigError;

/// One line for a TOML error: where, what, and for a missing key the table it belongs in.
pub(super) fn parse_error(text: &str, origin: &str, e: &toml::de::Error) -> ConfigError {
    let mut message = e.message().trim().replace('\n', " ");
    let Some(span) = e.span() else {
        return ConfigError::Parse {
            path: origin.to_string(),
            message,
        };
    };
    let start = span.start.min(text.len());
    let line = 1 + text[..start].matches('\n').count();
    // A missing key is reported on its table's header line: name the table.
    let header = text.lines().nth(line - 1).unwrap_or("").trim();
    if message.starts_with("missing field") && header.starts_with('[') {
        if let Some(end) = header.find(']') {
            message = format!("{message} in {}", &header[..=end]);
        }
    } else if let Some(key) = key_at(text, line) {
        // A value of the wrong type or unit (`rate_hz = "10kHz"`): name the key in full.
        message = format!("{key}: {message}");
    }
    ConfigError::Parse {
        path: format!("{origin} line {line}"),
        message,
    }
}

/// The dotted key assigned on line `line` (1-based), e.g. `control.rate_hz`, from the last
/// table header above it; None when the line assigns nothing.
fn key_at(text: &str, line: usize) -> Option<String> {
    let lines: Vec<&str> = text.lines().collect();
    let assigned = lines.get(line.checked_sub(1)?)?.trim();
    let (key, _) = assigned.split_once('=')?;
    let key = key.trim();
    if key.is_empty() || key.starts_with('[') || key.starts_with('#') {
        return None;
    }
    let table = lines[..line - 1]
        .iter()
        .rev()
        .map(|l| l.trim())
        .find(|l| l.starts_with('['))
        .and_then(|h| h.split(']').next())
        .map(|h| h.trim_start_matches('[').trim().to_string());
    Some(match table {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key.to_string(),
    })
}
