//! Every stage's answer parser under arbitrary model output: task names, JSON and compact
//! states, action lists (whole and streamed), fused and batched propagation, option
//! choices, free text and change descriptions. None panics; a rejection keeps the raw
//! answer whole and says what is wrong in one short line.
//!
//! Bounded work: each parser is one pass over the answer's lines or characters
//! (`extract_json` scans once from the first `{`; `find_label` and the batched reader
//! split the answer once; the stream reader looks at each byte once as it arrives), then
//! serde_json's linear reader with its nesting limit. The properties below check what
//! that construction implies without a clock: results are no larger than the answer (a
//! step per line at most, as many sections as actions), and the pathological answers at
//! the end — deep nesting, a megabyte of `{`, tens of thousands of section headers — end
//! in an error rather than a crash or an endless scan.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::OnceLock;

use proptest::prelude::*;
use step_llm::Delta;
use step_planner::describe::read_change;
use step_planner::parse::{
    extract_json, parse_actions, parse_batched, parse_choice, parse_fused, parse_state,
    parse_state_as, parse_task, parse_text,
};
use step_planner::stream::{AgreedSteps, Streamed};
use step_planner::{ParseError, StateText};
use step_scenario::Blocks;
use step_world::{State, StepAction, TaskSet};

fn tasks() -> &'static Blocks {
    static TASKS: OnceLock<Blocks> = OnceLock::new();
    TASKS.get_or_init(|| Blocks::new(std::sync::Arc::new(TaskSet::builtin().unwrap())))
}

fn history() -> Vec<StepAction> {
    StepAction::parse_lines(
        "Left: Pick block 1 | Right: Idle\nLeft: Lie block 1 | Right: Pick block 2\n",
    )
    .unwrap()
}

/// A rejection keeps the answer and says why in one short line.
fn rejected(e: &ParseError, raw: &str) -> Result<(), TestCaseError> {
    prop_assert_eq!(e.raw(), raw);
    let m = e.to_string();
    prop_assert!(!m.contains('\n'), "multi-line: {m}");
    prop_assert!(m.chars().count() <= 1200, "{} chars", m.len());
    Ok(())
}

/// What models write: markdown, JSON, the domain's words, numbers.
fn answer_soup() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("```json\n".to_string()),
        Just("```\n".to_string()),
        Just("{".to_string()),
        Just("}".to_string()),
        Just("\"block 1\": ".to_string()),
        Just("{\"location\": \"table\", \"orientation\": \"stand\", \"top_face\": \"NA\", \"specific_location\": \"NA\"}".to_string()),
        Just(", ".to_string()),
        Just("\n".to_string()),
        Just("**".to_string()),
        Just("Change: ".to_string()),
        Just("Next state:".to_string()),
        Just("Step 1: ".to_string()),
        Just("Step 2: ".to_string()),
        Just("1. ".to_string()),
        Just("- ".to_string()),
        Just("Option ".to_string()),
        Just("Task: ".to_string()),
        Just("Bridge".to_string()),
        Just("Left: Pick block 3 | Right: Idle".to_string()),
        Just("<Stand block 2, Withdraw>".to_string()),
        Just("3: block 1; stand; perpendicular; center".to_string()),
        Just("block 4 is on the table".to_string()),
        "[0-9]{1,3}",
        "\\PC{0,4}",
    ];
    prop::collection::vec(token, 0..50).prop_map(|v| v.concat())
}

fn any_answer() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<String>(),
        answer_soup(),
        prop::collection::vec(any::<u8>(), 0..300)
            .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
    ]
}

fn all_parsers(raw: &str) -> Result<(), TestCaseError> {
    let h = history();
    let lines = raw.lines().count();
    match parse_task(tasks(), raw) {
        Ok(t) => prop_assert!(tasks().task_set().get(&t).is_ok()),
        Err(e) => rejected(&e, raw)?,
    }
    if let Some(json) = extract_json(raw) {
        // A slice of the answer, never a copy grown from it.
        prop_assert!(raw.contains(json));
    }
    for text in [StateText::Json, StateText::Compact] {
        match parse_state_as(tasks(), raw, &h, text) {
            Ok(s) => prop_assert!(s.blocks.len() == 5),
            Err(e) => rejected(&e, raw)?,
        }
        match parse_fused(tasks(), raw, &h, text) {
            Ok((d, _)) => prop_assert!(!d.is_empty() && raw.contains(d.as_str())),
            Err(e) => rejected(&e, raw)?,
        }
        let actions = history();
        match parse_batched(tasks(), raw, &[], &actions, text) {
            Ok(v) => prop_assert_eq!(v.len(), actions.len()),
            Err(e) => rejected(&e, raw)?,
        }
    }
    if let Err(e) = parse_state(tasks(), raw, &h) {
        rejected(&e, raw)?;
    }
    match parse_actions(tasks(), raw) {
        Ok(steps) => prop_assert!(steps.len() <= lines),
        Err(e) => rejected(&e, raw)?,
    }
    for count in [1usize, 3, 10] {
        match parse_choice(raw, count) {
            Ok(i) => prop_assert!(i < count),
            Err(e) => rejected(&e, raw)?,
        }
    }
    match parse_text(raw) {
        Ok(t) => prop_assert!(!t.is_empty()),
        Err(e) => rejected(&e, raw)?,
    }
    let before = State::from_compact(
        "1: table; lie on face; parallel; NA\n2: table; lie on face; parallel; NA\n3: table; lie on face; parallel; NA\n4: table; lie on face; parallel; NA\n5: table; lie on face; parallel; NA",
    )
    .unwrap();
    let _ = read_change(&before, raw);
    Ok(())
}

/// The streamed reader, fed `raw` in chunks by `n` identical samples, announces a prefix
/// of what the whole answer parses to, and nothing when the answer is rejected before
/// its first step.
fn streamed(raw: &str, cuts: &[usize], n: usize) -> Result<(), TestCaseError> {
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let reader = AgreedSteps::new(std::sync::Arc::new(tasks().clone()), n, tx);
    let mut bounds: Vec<usize> = cuts
        .iter()
        .map(|c| c % (raw.len() + 1))
        .filter(|&c| raw.is_char_boundary(c))
        .collect();
    bounds.push(0);
    bounds.push(raw.len());
    bounds.sort_unstable();
    bounds.dedup();
    for w in bounds.windows(2) {
        for sample in 0..n {
            reader.push(Delta::Text {
                sample,
                text: &raw[w[0]..w[1]],
            });
        }
    }
    let mut announced = Vec::new();
    while let Ok(s) = rx.try_recv() {
        match s {
            Streamed::Step(step) => announced.push(step),
            Streamed::Restart => announced.clear(),
        }
    }
    // Only complete lines are read: the last line counts once it ends with `\n`.
    let complete = &raw[..raw.rfind('\n').map_or(0, |i| i + 1)];
    let mut whole = Vec::new();
    for line in complete.lines() {
        match step_planner::parse::parse_action_line(tasks(), line) {
            None => {}
            Some(Ok(s)) => whole.push(s),
            Some(Err(_)) => break,
        }
    }
    prop_assert_eq!(announced, whole);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn no_answer_breaks_a_parser(raw in any_answer()) {
        all_parsers(&raw)?;
    }

    #[test]
    fn streamed_steps_are_what_the_whole_answer_says(
        raw in any_answer(),
        cuts in prop::collection::vec(any::<usize>(), 0..8),
        n in 1usize..4,
    ) {
        streamed(&raw, &cuts, n)?;
    }

    #[test]
    fn streamed_valid_plans_announce_every_complete_step(
        steps in prop::collection::vec("Left: (Pick|Stand|Lie) block [1-5] \\| Right: (Idle|Withdraw)", 0..6),
        cuts in prop::collection::vec(any::<usize>(), 0..8),
    ) {
        let raw: String = steps.iter().map(|s| format!("{s}\n")).collect();
        streamed(&raw, &cuts, 3)?;
    }
}

#[test]
fn pathological_answers_end_in_an_error() {
    let h = history();
    let deep = format!("```json\n{}\n```", "[".repeat(200_000));
    let braces = "{".repeat(1 << 20);
    let sections = "Step 1: x\n".repeat(50_000);
    for raw in [&deep, &braces, &sections] {
        for text in [StateText::Json, StateText::Compact] {
            let e = parse_state_as(tasks(), raw, &h, text).unwrap_err();
            assert_eq!(e.raw(), raw.as_str());
            assert!(e.to_string().len() < 1200);
            assert!(parse_batched(tasks(), raw, &[], &h, text).is_err());
            assert!(parse_fused(tasks(), raw, &h, text).is_err());
        }
        assert!(parse_actions(tasks(), raw).is_err());
        assert!(parse_task(tasks(), raw).is_err());
    }
}
