//! API keys: held in a type that never prints, and scrubbed from outside texts.

use std::fmt;

/// An API key. `Debug` and `Display` print `[redacted]`; it is not `Serialize`.
#[derive(Clone, PartialEq, Eq)]
pub struct ApiKey(String);

impl ApiKey {
    /// Wraps a key; an empty or blank string is no key.
    pub fn new(key: impl Into<String>) -> Option<Self> {
        let key = key.into();
        let key = key.trim();
        (!key.is_empty()).then(|| Self(key.to_owned()))
    }

    /// The key itself, for the `Authorization` header only.
    pub(crate) fn expose(&self) -> &str {
        &self.0
    }
}

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey([redacted])")
    }
}

impl fmt::Display for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[redacted]")
    }
}

/// Replaces every occurrence of the key in `text` (a server may echo headers back) and
/// truncates the text to `max_chars` characters.
pub(crate) fn redact(text: &str, key: Option<&ApiKey>, max_chars: usize) -> String {
    let scrubbed = match key {
        Some(k) if !k.0.is_empty() => text.replace(&k.0, "[redacted]"),
        _ => text.to_owned(),
    };
    if scrubbed.chars().count() > max_chars {
        let mut s: String = scrubbed.chars().take(max_chars).collect();
        s.push_str("…[truncated]");
        s
    } else {
        scrubbed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_never_prints() {
        let k = ApiKey::new("sk-secret-123").unwrap();
        assert!(!format!("{k:?} {k}").contains("sk-secret"));
        assert_eq!(
            redact("echo sk-secret-123 x", Some(&k), 100),
            "echo [redacted] x"
        );
        assert!(ApiKey::new("  ").is_none());
    }

    #[test]
    fn truncates() {
        assert_eq!(redact("abcdef", None, 3), "abc…[truncated]");
    }
}
