//! Dataset lines and `dataset.json` under arbitrary input: the parsers never panic, and
//! every error names the file, the line (one that exists) and the field, in one line.
//!
//! Bounded work: a line is parsed once by serde_json (linear, with a nesting limit) and
//! then field by field; a line over `step_io::DATASET_LINE_CAP` is refused before it is
//! parsed at all. The deep-nesting and over-cap cases below check both without a clock.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::OnceLock;

use proptest::prelude::*;
use step_sim::dataset::{
    DatasetError, GenerateConfig, generate, parse_instance_line, parse_meta_text,
};
use step_world::TaskSet;

/// One generated dataset (no images): its `dataset.json` and first line.
fn sample() -> &'static (String, String) {
    static SAMPLE: OnceLock<(String, String)> = OnceLock::new();
    SAMPLE.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let config = GenerateConfig {
            seed: 2,
            instances: 2,
            images: false,
            ..GenerateConfig::default()
        };
        generate(&config, tmp.path(), false).unwrap();
        let meta = std::fs::read_to_string(tmp.path().join("dataset.json")).unwrap();
        let lines = std::fs::read_to_string(tmp.path().join("instances.jsonl")).unwrap();
        (meta, lines.lines().next().unwrap().to_string())
    })
}

fn tasks() -> &'static TaskSet {
    static TASKS: OnceLock<TaskSet> = OnceLock::new();
    TASKS.get_or_init(|| TaskSet::builtin().unwrap())
}

fn check_line(raw: &str) -> Result<(), TestCaseError> {
    if let Err(e) = parse_instance_line(raw, 7, tasks()) {
        let m = e.to_string();
        prop_assert!(
            matches!(&e, DatasetError::Field { file, line: 7, .. } if file == "instances.jsonl"),
            "{m}"
        );
        prop_assert!(m.starts_with("instances.jsonl:7: field "), "{m}");
        prop_assert!(!m.contains('\n'), "multi-line: {m}");
        prop_assert!(m.chars().count() <= 2000, "{} chars", m.len());
    }
    Ok(())
}

fn check_meta(text: &str) -> Result<(), TestCaseError> {
    if let Err(e) = parse_meta_text(text, tasks()) {
        let m = e.to_string();
        prop_assert!(m.starts_with("dataset.json:"), "{m}");
        prop_assert!(!m.contains('\n'), "multi-line: {m}");
        if let DatasetError::Field { line, .. } = e {
            prop_assert!(line >= 1 && line <= text.split('\n').count(), "{m}");
        }
    }
    Ok(())
}

fn mutate(text: String) -> impl Strategy<Value = String> {
    let n = text.len().max(1);
    (0..n, 0..40usize, "[\\PC\"{}\\[\\],:0-9]{0,4}").prop_map(move |(at, len, with)| {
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
    fn lines_from_any_text(raw in any::<String>()) {
        check_line(&raw)?;
    }

    #[test]
    fn lines_from_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        check_line(&String::from_utf8_lossy(&bytes))?;
    }

    #[test]
    fn a_recorded_line_mutated(raw in mutate(sample().1.clone())) {
        check_line(&raw)?;
    }

    #[test]
    fn meta_from_any_text(text in any::<String>()) {
        check_meta(&text)?;
    }

    #[test]
    fn a_recorded_meta_mutated(text in mutate(sample().0.clone())) {
        check_meta(&text)?;
    }
}

#[test]
fn the_sample_itself_parses() {
    let (meta, line) = sample();
    parse_meta_text(meta, tasks()).unwrap();
    parse_instance_line(line, 1, tasks()).unwrap();
}

#[test]
fn deep_and_oversized_lines_are_refused_with_their_line() {
    let deep = "[".repeat(300_000);
    let e = parse_instance_line(&deep, 3, tasks())
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("instances.jsonl:3: field -:"), "{e}");
    let huge = format!("{{\"id\": \"{}\"}}", "x".repeat(step_io::DATASET_LINE_CAP));
    let e = parse_instance_line(&huge, 9, tasks())
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("instances.jsonl:9: field -: the line is") && e.contains("4 MiB cap"),
        "{e}"
    );
}
