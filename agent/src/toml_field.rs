//! A TOML error as one line naming the field: `hosts.a.nodes: unknown node "sh"; one of ...`.
//!
//! The `toml` crate reports where in the text a value failed (a byte span), not the key it
//! belongs to; [`describe`] walks the text up to that span, following table headers and
//! multi-line arrays, to name the dotted key a user would look for.

/// `error` (from parsing `text`) as one line, `<field>: <message>` when the field is known.
pub fn describe(text: &str, error: &toml::de::Error) -> String {
    match locate(text, error) {
        (Some(field), message) => format!("{field}: {message}"),
        (None, message) => message,
    }
}

/// The field `error` (from parsing `text`) is about, when known, and its message on one line.
pub fn locate(text: &str, error: &toml::de::Error) -> (Option<String>, String) {
    let field = error.span().and_then(|span| field_at(text, span.start));
    (field, crate::one_line(error.message()))
}

/// The dotted key whose value holds byte `offset` of `text`; None outside any value (a
/// header, a comment, past the end).
pub fn field_at(text: &str, offset: usize) -> Option<String> {
    let mut table = String::new();
    let mut key: Option<String> = None;
    // Brackets and braces open within the current value (an array or inline table spanning
    // lines).
    let mut depth = 0usize;
    let mut at = 0usize;
    for line in text.split_inclusive('\n') {
        let end = at + line.len();
        let code = without_comment(line);
        let trimmed = code.trim();
        if depth == 0 {
            if trimmed.starts_with('[') {
                table = header(trimmed);
                key = None;
            } else if let Some((name, value)) = trimmed.split_once('=') {
                key = Some(join(&table, &unquote(name)));
                depth = nesting(value);
            }
        } else {
            depth = depth.saturating_add_signed(nesting_change(trimmed));
        }
        if offset < end {
            return key;
        }
        at = end;
    }
    None
}

/// `[a.b]` or `[[a.b]]` as `a.b`.
fn header(line: &str) -> String {
    let inner = line.trim_start_matches('[');
    let inner = inner.split(']').next().unwrap_or_default();
    inner.split('.').map(unquote).collect::<Vec<_>>().join(".")
}

/// A key as written, bare or quoted, dotted parts trimmed.
fn unquote(key: &str) -> String {
    key.split('.')
        .map(|part| part.trim().trim_matches('"').trim_matches('\''))
        .collect::<Vec<_>>()
        .join(".")
}

fn join(table: &str, key: &str) -> String {
    if table.is_empty() {
        key.to_string()
    } else {
        format!("{table}.{key}")
    }
}

/// How many brackets a value leaves open at the end of its first line.
fn nesting(value: &str) -> usize {
    usize::try_from(nesting_change(value).max(0)).unwrap_or(0)
}

/// Brackets and braces opened minus closed, outside strings.
fn nesting_change(code: &str) -> isize {
    let mut change = 0isize;
    let mut quote: Option<char> = None;
    for c in code.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '"' | '\'') => quote = Some(c),
            (None, '[' | '{') => change += 1,
            (None, ']' | '}') => change -= 1,
            _ => {}
        }
    }
    change
}

/// The line up to a `#` that is not inside a string.
fn without_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    for (i, c) in line.char_indices() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '"' | '\'') => quote = Some(c),
            (None, '#') => return &line[..i],
            _ => {}
        }
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(text: &str, needle: &str) -> Option<String> {
        field_at(text, text.find(needle).unwrap())
    }

    #[test]
    fn names_the_dotted_key_of_a_value() {
        let text = "robot = \"r0\" # the id\ncase = \"x\"\n\n[hosts.a]\nnodes = [\n  \"plant-sim\",\n  \"sh\",\n]\n[hosts.\"b\".policy.controller]\nlimit = 9\n";
        assert_eq!(field_of(text, "\"r0\"").as_deref(), Some("robot"));
        assert_eq!(field_of(text, "\"x\"").as_deref(), Some("case"));
        assert_eq!(field_of(text, "\"sh\"").as_deref(), Some("hosts.a.nodes"));
        assert_eq!(
            field_of(text, "9").as_deref(),
            Some("hosts.b.policy.controller.limit")
        );
        assert_eq!(field_of(text, "[hosts.a]"), None);
        assert_eq!(field_at(text, text.len() + 1), None);
    }

    #[test]
    fn a_bracket_in_a_string_or_comment_opens_nothing() {
        let text = "a = \"[\" # [\nb = 1\n";
        assert_eq!(field_of(text, "1").as_deref(), Some("b"));
    }

    #[test]
    fn a_type_error_is_one_line_naming_its_field() {
        #[derive(Debug, serde::Deserialize)]
        #[allow(dead_code)]
        struct T {
            seed: u64,
        }
        let text = "seed = \"one\"\n";
        let error = toml::from_str::<T>(text).unwrap_err();
        let line = describe(text, &error);
        assert!(line.starts_with("seed: "), "{line}");
        assert!(!line.contains('\n'), "{line}");
    }
}
