//! The world's text parsers under arbitrary input: states (JSON and compact) and step
//! lists. None panics; each either reads or fails with one line that says where.
//!
//! Bounded work: every parser here is one pass over the input's lines (steps, compact
//! states) or serde_json's linear reader with its nesting limit (JSON states). The tests
//! check what that construction implies and can be observed without a clock: a result is
//! no larger than its input (at most one step per line), an error names a line that
//! exists, and an error message stays short however long the input is. The deep-nesting
//! and megabyte cases would overflow the stack or never finish if a parser recursed
//! without a limit or rescanned its input per character.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use step_world::{State, StepAction, TaskSet};

/// A message is one line and short: input is echoed at a bounded length.
fn bounded(message: &str) -> Result<(), TestCaseError> {
    prop_assert!(!message.contains('\n'), "multi-line: {message}");
    prop_assert!(
        message.chars().count() <= 600,
        "long: {} chars",
        message.len()
    );
    Ok(())
}

/// Text from the steps' own vocabulary, so the parser gets past its first word.
fn step_soup() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("Left:".to_string()),
        Just("Right:".to_string()),
        Just(" | ".to_string()),
        Just("|".to_string()),
        Just("<".to_string()),
        Just(">".to_string()),
        Just(", ".to_string()),
        Just("Pick".to_string()),
        Just("Stand-on-block".to_string()),
        Just("Side-lie".to_string()),
        Just("block".to_string()),
        Just("Idle".to_string()),
        Just("Withdraw".to_string()),
        Just(" ".to_string()),
        Just("\n".to_string()),
        Just("\r\n".to_string()),
        Just("#".to_string()),
        Just("\u{feff}".to_string()),
        "[0-9]{1,3}",
        "\\PC{0,3}",
    ];
    prop::collection::vec(token, 0..60).prop_map(|v| v.concat())
}

/// Text from the states' vocabulary (JSON and compact).
fn state_soup() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("{".to_string()),
        Just("}".to_string()),
        Just("\"block 1\"".to_string()),
        Just("\"block 9\"".to_string()),
        Just(":".to_string()),
        Just(",".to_string()),
        Just(";".to_string()),
        Just("\"location\"".to_string()),
        Just("\"table\"".to_string()),
        Just("\"blocks 1,2\"".to_string()),
        Just("\"orientation\"".to_string()),
        Just("\"stand\"".to_string()),
        Just("\"top_face\"".to_string()),
        Just("\"NA\"".to_string()),
        Just("\"specific_location\"".to_string()),
        Just("block 3: table; lie on face; parallel; NA".to_string()),
        Just("\n".to_string()),
        Just("```".to_string()),
        Just("\\u0000".to_string()),
        "[0-9]{1,3}",
        "\\PC{0,3}",
    ];
    prop::collection::vec(token, 0..60).prop_map(|v| v.concat())
}

/// A valid text with a range cut or replaced.
fn mutate(text: String) -> impl Strategy<Value = String> {
    let n = text.len().max(1);
    (0..n, 0..30usize, "\\PC{0,4}").prop_map(move |(at, len, with)| {
        let mut s = text.clone();
        let start = (0..=at.min(s.len()))
            .rev()
            .find(|i| s.is_char_boundary(*i))
            .unwrap_or(0);
        let mut end = (start + len).min(s.len());
        while !s.is_char_boundary(end) {
            end += 1;
        }
        s.replace_range(start..end, &with);
        s
    })
}

fn goal_json() -> String {
    TaskSet::builtin().unwrap().tasks[2].goal.to_json_pretty()
}

fn goal_compact() -> String {
    TaskSet::builtin().unwrap().tasks[2].goal.to_compact()
}

fn lines(text: &str) -> usize {
    text.lines().count()
}

fn check_steps(text: &str) -> Result<(), TestCaseError> {
    match StepAction::parse_lines(text) {
        Ok(steps) => prop_assert!(steps.len() <= lines(text)),
        Err(e) => {
            let m = e.to_string();
            bounded(&m)?;
            let line: usize = m
                .strip_prefix("line ")
                .and_then(|r| r.split(':').next())
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("no line in {m}"));
            prop_assert!(line >= 1 && line <= lines(text), "{m}");
        }
    }
    Ok(())
}

fn check_json_state(text: &str) -> Result<(), TestCaseError> {
    if let Err(e) = State::from_json(text) {
        bounded(&e.to_string())?;
    }
    Ok(())
}

fn check_compact_state(text: &str) -> Result<(), TestCaseError> {
    if let Err(e) = State::from_compact(text) {
        let m = e.to_string();
        bounded(&m)?;
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn steps_from_any_text(text in any::<String>()) {
        check_steps(&text)?;
    }

    #[test]
    fn steps_from_step_soup(text in step_soup()) {
        check_steps(&text)?;
    }

    #[test]
    fn steps_from_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        check_steps(&String::from_utf8_lossy(&bytes))?;
    }

    #[test]
    fn json_states_from_any_text(text in any::<String>()) {
        check_json_state(&text)?;
    }

    #[test]
    fn json_states_from_soup(text in state_soup()) {
        check_json_state(&text)?;
    }

    #[test]
    fn json_states_mutated(text in mutate(goal_json())) {
        check_json_state(&text)?;
    }

    #[test]
    fn compact_states_from_any_text(text in any::<String>()) {
        check_compact_state(&text)?;
    }

    #[test]
    fn compact_states_from_soup(text in state_soup()) {
        check_compact_state(&text)?;
    }

    #[test]
    fn compact_states_mutated(text in mutate(goal_compact())) {
        check_compact_state(&text)?;
    }

    #[test]
    fn a_bom_changes_nothing(steps in prop::collection::vec("(Pick|Stand|Lie) block [1-5]", 1..5)) {
        let text: String = steps
            .iter()
            .map(|a| format!("Left: {a} | Right: Idle\n"))
            .collect();
        let plain = StepAction::parse_lines(&text).unwrap();
        let with_bom = StepAction::parse_lines(&format!("\u{feff}{text}")).unwrap();
        prop_assert_eq!(plain, with_bom);
    }
}

#[test]
fn a_bom_before_a_state_is_ignored() {
    let json = goal_json();
    assert_eq!(
        State::from_json(&format!("\u{feff}{json}")).unwrap(),
        State::from_json(&json).unwrap()
    );
    let compact = goal_compact();
    assert_eq!(
        State::from_compact(&format!("\u{feff}{compact}")).unwrap(),
        State::from_compact(&compact).unwrap()
    );
}

#[test]
fn pathological_inputs_end_with_a_short_error() {
    let deep = "[".repeat(200_000) + &"]".repeat(200_000);
    let deep_obj = "{\"block 1\":".repeat(100_000);
    let megabyte_line = "Left: Pick block 1 | Right: ".to_string() + &"x".repeat(1 << 20);
    let many_lines = "Left: Idle | Right: Idle\n".repeat(40_000) + "nonsense\n";
    for text in [&deep, &deep_obj] {
        let e = State::from_json(text).unwrap_err().to_string();
        assert!(e.len() < 600 && !e.contains('\n'), "{e}");
        let e = State::from_compact(text).unwrap_err().to_string();
        assert!(e.len() < 600 && !e.contains('\n'), "{e}");
    }
    let e = StepAction::parse_lines(&megabyte_line)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("line 1:") && e.len() < 600, "{e}");
    let e = StepAction::parse_lines(&many_lines)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("line 40001:"), "{e}");
}
