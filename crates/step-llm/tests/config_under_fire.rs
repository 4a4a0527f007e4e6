//! `step.toml` under arbitrary input: the parser never panics, and every error is one
//! short line naming the file and, for a syntax error, the line and column.
//!
//! Bounded work: `toml`'s reader is one pass with a nesting limit; the deep-nesting case
//! below would overflow the stack if it recursed without one.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use step_llm::StepConfig;

const SOURCE: &str = "hostile/step.toml";

fn check(text: &str) -> Result<(), TestCaseError> {
    if let Err(e) = StepConfig::parse(text, SOURCE) {
        let m = e.to_string();
        prop_assert!(m.contains(SOURCE), "{m}");
        prop_assert!(!m.contains('\n'), "multi-line: {m}");
        prop_assert!(m.chars().count() <= 2000, "{} chars", m.len());
    }
    Ok(())
}

fn builtin() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../step.toml")).unwrap()
}

/// TOML's vocabulary and step.toml's keys.
fn soup() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("[".to_string()),
        Just("]".to_string()),
        Just("[[".to_string()),
        Just("=".to_string()),
        Just("\"".to_string()),
        Just("'''".to_string()),
        Just("\n".to_string()),
        Just(".".to_string()),
        Just("{".to_string()),
        Just("}".to_string()),
        Just("profiles".to_string()),
        Just("default".to_string()),
        Just("model".to_string()),
        Just("base_url".to_string()),
        Just("prices".to_string()),
        Just("1e400".to_string()),
        Just("-0".to_string()),
        Just("true".to_string()),
        "[a-z_]{1,6}",
        "\\PC{0,3}",
    ];
    prop::collection::vec(token, 0..60).prop_map(|v| v.concat())
}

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

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn any_text(text in any::<String>()) {
        check(&text)?;
    }

    #[test]
    fn toml_soup(text in soup()) {
        check(&text)?;
    }

    #[test]
    fn the_shipped_config_mutated(text in mutate(builtin())) {
        check(&text)?;
    }
}

#[test]
fn syntax_errors_name_line_and_column_and_a_bom_is_ignored() {
    let e = StepConfig::parse("default = \"x\"\n\n[profiles.a\n", SOURCE)
        .unwrap_err()
        .to_string();
    assert!(e.contains("hostile/step.toml: line 3, column"), "{e}");
    assert!(!e.contains('\n'), "{e}");
    let text = builtin();
    let plain = StepConfig::parse(&text, SOURCE).unwrap();
    let bom = StepConfig::parse(&format!("\u{feff}{text}"), SOURCE).unwrap();
    assert_eq!(format!("{plain:?}"), format!("{bom:?}"));
}

#[test]
fn deep_nesting_is_an_error_not_a_crash() {
    for text in [
        format!("a = {}", "[".repeat(100_000)),
        format!("a = {}", "{b = ".repeat(100_000)),
    ] {
        check(&text).unwrap();
        assert!(StepConfig::parse(&text, SOURCE).is_err());
    }
}
