//! Which queries may change something: the rule every queryable that acts (a launch, a stop, a
//! trajectory, a configuration, a reset) applies before it decodes the payload.
//!
//! A query acts only when its key expression is exactly the queryable's own key and it carries
//! a request, of at most [`MAX_REQUEST_BYTES`]. What a user types to look around (`get
//! panto/**`, a `*` in place of a chunk, no payload) reaches the read-only queryables as it
//! always did, and is refused, naming why, by every queryable that acts: nothing moves, stops
//! or resets because someone looked.

/// The largest request payload any queryable decodes (a launch with its robot configuration
/// is a few kB); a larger one is refused before it is decoded.
pub const MAX_REQUEST_BYTES: usize = 256 * 1024;

/// Why a query was not taken as a command.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The query's key expression is not the queryable's own key (a wildcard, or a key that
    /// merely intersects it).
    #[error("key: {asked} is not {own}; a request acts only on a query of its own key, never on a wildcard")]
    NotOwnKey { asked: String, own: String },
    /// The query carries no payload.
    #[error("request: no payload; this queryable acts only on a request")]
    Empty,
    /// The payload is larger than [`MAX_REQUEST_BYTES`].
    #[error("request: {len} bytes, more than the {max} a request may have")]
    TooLarge { len: usize, max: usize },
}

impl Refusal {
    /// The field a refusal names (`key` or `request`), as [`crate::RequestError`] does.
    pub fn field(&self) -> &'static str {
        match self {
            Refusal::NotOwnKey { .. } => "key",
            Refusal::Empty | Refusal::TooLarge { .. } => "request",
        }
    }

    /// The refusal as the error a request handler replies with.
    pub fn to_request_error(&self) -> crate::RequestError {
        let text = self.to_string();
        let prefix = format!("{}: ", self.field());
        crate::RequestError::new(
            self.field(),
            text.strip_prefix(&prefix).unwrap_or(&text).to_string(),
        )
    }
}

/// Checks a query before its payload is decoded as a command: `asked` is the query's key
/// expression as received, `own` the queryable's key, `payload` what the query carries.
pub fn admit_command<'a>(asked: &str, own: &str, payload: &'a [u8]) -> Result<&'a [u8], Refusal> {
    if asked != own {
        return Err(Refusal::NotOwnKey {
            asked: asked.to_string(),
            own: own.to_string(),
        });
    }
    check_size(payload)?;
    if payload.is_empty() {
        return Err(Refusal::Empty);
    }
    Ok(payload)
}

/// Checks only the size (a read-only query that carries a request, e.g. a log read).
pub fn check_size(payload: &[u8]) -> Result<(), Refusal> {
    if payload.len() > MAX_REQUEST_BYTES {
        return Err(Refusal::TooLarge {
            len: payload.len(),
            max: MAX_REQUEST_BYTES,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const OWN: &str = "panto/r0/controller/reset";

    #[test]
    fn only_the_own_key_with_a_request_acts() {
        assert_eq!(admit_command(OWN, OWN, b"\x05\x00"), Ok(&b"\x05\x00"[..]));
    }

    #[test]
    fn a_wildcard_or_an_intersecting_key_never_acts() {
        for asked in [
            "panto/**",
            "**",
            "panto/*/controller/reset",
            "panto/r0/*/reset",
            "panto/r0/controller/*",
            "panto/r0/controller/res$*",
            "panto/r0/**",
            "*/r0/controller/reset",
        ] {
            let refused = admit_command(asked, OWN, b"\x05\x00").unwrap_err();
            assert_eq!(refused.field(), "key", "{asked}");
            assert!(refused.to_string().contains(asked), "{refused}");
        }
    }

    #[test]
    fn an_empty_or_oversized_request_never_acts() {
        assert_eq!(admit_command(OWN, OWN, b""), Err(Refusal::Empty));
        let big = vec![0u8; MAX_REQUEST_BYTES + 1];
        assert_eq!(
            admit_command(OWN, OWN, &big),
            Err(Refusal::TooLarge {
                len: MAX_REQUEST_BYTES + 1,
                max: MAX_REQUEST_BYTES
            })
        );
        let e = Refusal::Empty.to_request_error();
        assert_eq!(e.field, "request");
        assert_eq!(
            e.to_string(),
            "request: no payload; this queryable acts only on a request"
        );
    }
}
