//! Echoing input back in messages, at a readable length.
//!
//! An error that names the offending text is only useful if it stays one readable line: a
//! 1 MB attribute value pasted whole into a message hides what the message says. Error
//! types keep the whole text in their fields (callers may want it); their messages show it
//! through [`echo`] (the head of one value) or [`echo_message`] (the head and the tail of a
//! whole message, where a parser puts the position last). Higher layers use the same two
//! helpers for the input they echo.

use std::borrow::Cow;

/// The most characters [`echo`] shows of one value.
pub const ECHO_CHARS: usize = 80;

/// The most characters [`echo_message`] shows of one message.
pub const MESSAGE_CHARS: usize = 400;

/// `text` cut to at most `max` characters: the head of it and `…` when it is longer.
/// Cuts fall on character boundaries; `max` (at least 1) counts characters, the ellipsis
/// included.
pub fn ellipsize(text: &str, max: usize) -> Cow<'_, str> {
    if text.char_indices().nth(max).is_none() {
        return Cow::Borrowed(text);
    }
    let head = prefix(text, max.saturating_sub(1));
    Cow::Owned(format!("{head}…"))
}

/// The first `chars` characters of `text`.
fn prefix(text: &str, chars: usize) -> &str {
    let end = text
        .char_indices()
        .nth(chars)
        .map_or(text.len(), |(i, _)| i);
    text.get(..end).unwrap_or(text)
}

/// `text` cut to at most `max` characters by dropping its middle: the head, ` … `, and the
/// tail. For whole messages, whose end often says where the problem is (`at line 3
/// column 12`). `max` (at least 3) counts characters, the gap included.
pub fn ellipsize_middle(text: &str, max: usize) -> Cow<'_, str> {
    const GAP: &str = " … ";
    let len = text.chars().count();
    if len <= max {
        return Cow::Borrowed(text);
    }
    let room = max.saturating_sub(GAP.chars().count());
    let tail_chars = room / 2;
    let head = prefix(text, room - tail_chars);
    let tail_start = text
        .char_indices()
        .nth(len - tail_chars)
        .map_or(text.len(), |(i, _)| i);
    let tail = text.get(tail_start..).unwrap_or("");
    Cow::Owned(format!("{head}{GAP}{tail}"))
}

/// Characters an echo shows escaped: line breaks and other control characters (they
/// would split or garble a one-line message) and invisible ones (a byte-order mark, a
/// zero-width space), which would make a message name a value the reader cannot see.
fn hidden(c: char) -> bool {
    c.is_control()
        || matches!(
            c,
            '\u{feff}' | '\u{200b}' | '\u{200c}' | '\u{200d}' | '\u{2028}' | '\u{2029}'
        )
}

/// `text` with line breaks, other control characters and invisible ones (a byte-order
/// mark, zero-width spaces) written as escapes (`\n`, `\u{feff}`).
pub fn visible(text: &str) -> Cow<'_, str> {
    if !text.chars().any(hidden) {
        return Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 8);
    for c in text.chars() {
        if hidden(c) {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    Cow::Owned(out)
}

/// One echoed value (a block, an attribute, an action, a task name), at most
/// [`ECHO_CHARS`] characters, on one line with nothing invisible ([`visible`]).
pub fn echo(text: &str) -> Cow<'_, str> {
    match visible(text) {
        Cow::Borrowed(t) => ellipsize(t, ECHO_CHARS),
        Cow::Owned(t) => Cow::Owned(ellipsize(&t, ECHO_CHARS).into_owned()),
    }
}

/// A whole message that may contain echoed input (a parser's), at most [`MESSAGE_CHARS`]
/// characters, on one line with nothing invisible.
pub fn echo_message(text: &str) -> Cow<'_, str> {
    match visible(text) {
        Cow::Borrowed(t) => ellipsize_middle(t, MESSAGE_CHARS),
        Cow::Owned(t) => Cow::Owned(ellipsize_middle(&t, MESSAGE_CHARS).into_owned()),
    }
}

/// An error and its causes as one line, `outer: cause: root`, each cause shown once: a
/// cause whose text its parent's message already contains (a `{0}` or `{source}` in the
/// parent's format and the same error as its `source()`) is not repeated. Lines of a
/// multi-line cause are joined with `; `, so the result is always one line.
pub fn cause_chain(error: &(dyn std::error::Error + 'static)) -> String {
    let mut out = String::new();
    let mut next = Some(error);
    while let Some(e) = next {
        let text = e.to_string();
        let text = text.trim();
        if !text.is_empty() && !out.contains(text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(text);
        }
        next = e.source();
    }
    out.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    enum Inner {
        #[error("instances.jsonl:3: field task: unknown task")]
        Field,
    }

    #[derive(Debug, thiserror::Error)]
    enum Outer {
        #[error("dataset: {0}")]
        Repeats(#[from] Inner),
        #[error("while loading")]
        Adds(#[source] Inner),
    }

    #[test]
    fn a_cause_is_shown_once() {
        let repeated = Outer::Repeats(Inner::Field);
        assert_eq!(
            cause_chain(&repeated),
            "dataset: instances.jsonl:3: field task: unknown task"
        );
        let added = Outer::Adds(Inner::Field);
        assert_eq!(
            cause_chain(&added),
            "while loading: instances.jsonl:3: field task: unknown task"
        );
    }

    #[test]
    fn short_text_is_untouched() {
        assert!(matches!(ellipsize("stand", 10), Cow::Borrowed("stand")));
        assert_eq!(ellipsize("0123456789", 10), "0123456789");
        assert_eq!(ellipsize_middle("0123456789", 10), "0123456789");
    }

    #[test]
    fn long_text_is_cut_on_character_boundaries() {
        assert_eq!(ellipsize("0123456789", 5), "0123…");
        let wide = "é".repeat(100);
        let cut = ellipsize(&wide, 10);
        assert_eq!(cut.chars().count(), 10);
        assert!(cut.ends_with('…'));
        let long = format!("head{}tail", "ü".repeat(1000));
        let m = ellipsize_middle(&long, 20);
        assert_eq!(m.chars().count(), 20);
        assert!(
            m.starts_with("head") && m.ends_with("tail") && m.contains(" … "),
            "{m}"
        );
    }

    #[test]
    fn echoes_are_one_visible_line() {
        assert_eq!(echo("json\n{"), "json\\n{");
        assert_eq!(echo("\u{feff}Left"), "\\u{feff}Left");
        assert_eq!(echo_message("a\r\nb\tc"), "a\\r\\nb\\tc");
        assert!(matches!(echo("plain"), Cow::Borrowed("plain")));
    }

    #[test]
    fn echo_bounds_a_megabyte() {
        let big = "x".repeat(1 << 20);
        assert_eq!(echo(&big).chars().count(), ECHO_CHARS);
        assert_eq!(echo_message(&big).chars().count(), MESSAGE_CHARS);
    }
}
