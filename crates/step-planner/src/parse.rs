//! Parsing and validating model answers.
//!
//! * **Task**: the answer (or, failing that, its last non-empty line) with an optional
//!   `Task:` prefix, quotes, `*` emphasis and a trailing `.` removed, matched against the
//!   task list ignoring case and spacing ([`step_world::TaskSet::get`]). Anything else
//!   is rejected — never mapped to the nearest name.
//! * **State**: the JSON object inside the first ```` ```json ```` (or bare ```` ``` ````)
//!   code fence, else the text from the first `{` to its matching `}`; parsed with
//!   [`step_world::State::from_json`] (blocks 1..5, the attribute values of SPEC §2.1, all four
//!   attributes of all five blocks). The arms' modes come from the action history.
//! * **Actions**: one step per non-empty line, `Left: <action> | Right: <action>` or
//!   `<left, right>`. A line may start with a list marker — `1.`, `1)`, `-`, `*` or
//!   `Step 3:` — which is stripped; code-fence lines are skipped. Every other line must
//!   be a step: a line that is not is an error naming it (no line is silently dropped).
//! * **Compact state** **\[ext\]** ([`StateText::Compact`]): the lines that start with
//!   `N:` or `block N:` (inside a code fence, or anywhere), parsed with
//!   [`step_world::State::from_compact`]; other lines (a lead-in sentence) are ignored, as the text
//!   around a JSON object is.
//! * **Fused propagation** **\[ext\]**: `Change: <description>` then `Next state:` then
//!   the state in the requested form.
//! * **Batched propagation** **\[ext\]**: one section per predicted action, in order,
//!   each starting with a line `Step j: <description>` and holding that step's state;
//!   exactly as many sections as actions.
//! * **Option choice** **\[ext\]** (rule-guided propagation): one number from 1 to the
//!   number of options, optionally written `Option 2`, `2.` or `**2**`.

use step_scenario::Scenario;

use crate::config::StateText;

use crate::error::ParseError;

/// The canonical task name the answer names.
pub fn parse_task<S: Scenario>(scn: &S, raw: &str) -> Result<String, ParseError> {
    let clean = |s: &str| -> String {
        let mut t = s.trim();
        for p in ["task:", "Task:", "TASK:", "the task is", "The task is"] {
            if let Some(rest) = t.strip_prefix(p) {
                t = rest.trim();
            }
        }
        t.trim_matches(|c: char| c == '"' || c == '\'' || c == '*' || c == '`' || c == '.')
            .trim()
            .to_string()
    };
    let candidates = [
        clean(raw),
        clean(
            raw.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .unwrap_or(""),
        ),
    ];
    for c in &candidates {
        if let Ok(t) = scn.find_task(c) {
            return Ok(scn.task_name(t).to_string());
        }
    }
    if raw.trim().is_empty() {
        return Err(ParseError::Empty {
            raw: raw.to_string(),
        });
    }
    let message = match scn.find_task(&candidates[0]) {
        Err(e) => e.to_string(),
        Ok(_) => String::new(),
    };
    Err(ParseError::UnknownTask {
        message: format!("{message}; answer with exactly one task name from the list"),
        raw: raw.to_string(),
    })
}

/// The JSON object in an answer: inside a code fence, else the first balanced `{ … }`.
pub fn extract_json(raw: &str) -> Option<&str> {
    if let Some(start) = raw.find("```") {
        let after = &raw[start + 3..];
        let body_start = after.find('\n').map(|i| i + 1).unwrap_or(0);
        let body = &after[body_start..];
        if let Some(end) = body.find("```") {
            let inner = body[..end].trim();
            if inner.starts_with('{') {
                return Some(inner);
            }
        }
    }
    let start = raw.find('{')?;
    let mut depth = 0usize;
    let mut in_str = false;
    let mut escaped = false;
    for (i, c) in raw[start..].char_indices() {
        if in_str {
            match c {
                _ if escaped => escaped = false,
                '\\' => escaped = true,
                '"' => in_str = false,
                _ => {}
            }
            continue;
        }
        match c {
            '"' => in_str = true,
            '{' => depth += 1,
            '}' => {
                depth = depth.saturating_sub(1);
                if depth == 0 {
                    return Some(&raw[start..start + i + 1]);
                }
            }
            _ => {}
        }
    }
    None
}

/// The state an answer gives, with the hidden part (the arms) implied by `history`.
pub fn parse_state<S: Scenario>(
    scn: &S,
    raw: &str,
    history: &[S::Step],
) -> Result<S::State, ParseError> {
    let json = extract_json(raw).ok_or_else(|| ParseError::NoJson {
        raw: raw.to_string(),
    })?;
    scn.read_state_json(json, history)
        .map_err(|e| ParseError::BadState {
            message: e.to_string(),
            raw: raw.to_string(),
        })
}

/// The state an answer gives in the form `text`, with the arms' modes implied by
/// `history`.
pub fn parse_state_as<S: Scenario>(
    scn: &S,
    raw: &str,
    history: &[S::Step],
    text: StateText,
) -> Result<S::State, ParseError> {
    match text {
        StateText::Json => parse_state(scn, raw, history),
        StateText::Compact => {
            let lines: Vec<&str> = raw.lines().filter(|l| scn.is_compact_line(l)).collect();
            if lines.is_empty() {
                return Err(ParseError::BadFormat {
                    message: format!(
                        "no state lines found (expected one line per object: {})",
                        scn.objects().join(", ")
                    ),
                    raw: raw.to_string(),
                });
            }
            scn.read_state_compact(&lines.join("\n"), history)
                .map_err(|e| ParseError::BadState {
                    message: e.to_string(),
                    raw: raw.to_string(),
                })
        }
    }
}

/// Finds `label` (case-insensitive) at the start of a line, after optional emphasis or
/// heading marks; returns the byte offsets of the line's start and of the text after
/// the label.
fn find_label(raw: &str, label: &str) -> Option<(usize, usize)> {
    let mut offset = 0;
    for line in raw.split_inclusive('\n') {
        let t = line.trim_start_matches(['*', '#', ' ', '\t']);
        if t.get(..label.len())
            .is_some_and(|p| p.eq_ignore_ascii_case(label))
        {
            let after = offset + (line.len() - t.len()) + label.len();
            return Some((offset, after));
        }
        offset += line.len();
    }
    None
}

/// A fused propagation answer: the change description and the next state.
pub fn parse_fused<S: Scenario>(
    scn: &S,
    raw: &str,
    history: &[S::Step],
    text: StateText,
) -> Result<(String, S::State), ParseError> {
    let bad = |message: &str| ParseError::BadFormat {
        message: message.to_string(),
        raw: raw.to_string(),
    };
    let (_, after_change) = find_label(raw, "change:")
        .ok_or_else(|| bad("no `Change:` line (expected `Change: <description>`, then `Next state:` and the state)"))?;
    let rest = &raw[after_change..];
    let (state_line, after_state) = find_label(rest, "next state:")
        .ok_or_else(|| bad("no `Next state:` line after the change description"))?;
    let description = rest[..state_line]
        .trim()
        .trim_matches('*')
        .trim()
        .to_string();
    if description.is_empty() {
        return Err(bad("the change description after `Change:` is empty"));
    }
    let state = parse_state_as(scn, &rest[after_state..], history, text).map_err(|e| {
        ParseError::BadState {
            message: format!("next state: {e}"),
            raw: raw.to_string(),
        }
    })?;
    Ok((description, state))
}

/// A batched propagation answer for `actions` after `history`: one (description, state)
/// per action, in order.
pub fn parse_batched<S: Scenario>(
    scn: &S,
    raw: &str,
    history: &[S::Step],
    actions: &[S::Step],
    text: StateText,
) -> Result<Vec<(String, S::State)>, ParseError> {
    let bad = |message: String| ParseError::BadFormat {
        message,
        raw: raw.to_string(),
    };
    // Section starts: lines `Step j:` (after optional emphasis or heading marks).
    let mut starts: Vec<(usize, usize, usize)> = Vec::new(); // (j, line start, text start)
    let mut offset = 0;
    for line in raw.split_inclusive('\n') {
        let t = line.trim_start_matches(['*', '#', ' ', '\t']);
        if t.get(..5).is_some_and(|p| p.eq_ignore_ascii_case("step ")) {
            let after = &t[5..];
            let digits = after.chars().take_while(char::is_ascii_digit).count();
            if digits > 0
                && let Ok(j) = after[..digits].parse::<usize>()
            {
                let tail = after[digits..].trim_start_matches(['*', ' ']);
                if let Some(desc) = tail.strip_prefix(':') {
                    let text_start = offset + line.len() - desc.len();
                    starts.push((j, offset, text_start));
                }
            }
        }
        offset += line.len();
    }
    if starts.len() != actions.len() {
        return Err(bad(format!(
            "expected {} sections `Step 1:` … `Step {}:`, one per action, found {}",
            actions.len(),
            actions.len(),
            starts.len()
        )));
    }
    let mut out = Vec::with_capacity(actions.len());
    let mut hist = history.to_vec();
    for (i, &(j, _, text_start)) in starts.iter().enumerate() {
        if j != i + 1 {
            return Err(bad(format!("section {} is numbered `Step {j}:`", i + 1)));
        }
        let end = starts.get(i + 1).map_or(raw.len(), |&(_, s, _)| s);
        let section = &raw[text_start..end];
        let (first, body) = section.split_once('\n').unwrap_or((section, ""));
        let description = first.trim().trim_matches('*').trim().to_string();
        if description.is_empty() {
            return Err(bad(format!("step {j}: the change description is empty")));
        }
        if let Some(a) = actions.get(i) {
            hist.push(a.clone());
        }
        let state = parse_state_as(scn, body, &hist, text).map_err(|e| ParseError::BadState {
            message: format!("step {j}: {e}"),
            raw: raw.to_string(),
        })?;
        out.push((description, state));
    }
    Ok(out)
}

/// The option an answer picks, 0-based, from `count` options numbered from 1.
pub fn parse_choice(raw: &str, count: usize) -> Result<usize, ParseError> {
    let bad = |message: String| ParseError::BadFormat {
        message,
        raw: raw.to_string(),
    };
    let t = raw.trim().trim_matches(['*', '`', '"', ' ']);
    let t = match t.get(..6) {
        Some(p) if p.eq_ignore_ascii_case("option") => t[6..].trim_start(),
        _ => t,
    };
    let digits = t.chars().take_while(char::is_ascii_digit).count();
    let rest = t[digits..].trim().trim_matches(['*', '`', '.', ')', ' ']);
    if digits == 0 || !rest.is_empty() {
        return Err(bad(format!(
            "expected one option number from 1 to {count} and nothing else"
        )));
    }
    match t[..digits].parse::<usize>() {
        Ok(k) if (1..=count).contains(&k) => Ok(k - 1),
        _ => Err(bad(format!(
            "option {} does not exist (options 1 to {count})",
            &t[..digits]
        ))),
    }
}

/// Strips a list marker (`1.`, `1)`, `-`, `*`, `Step 3:`) from the start of a line.
fn strip_marker(line: &str) -> &str {
    let t = line.trim();
    if let Some(rest) = t.strip_prefix("- ").or_else(|| t.strip_prefix("* ")) {
        return rest.trim();
    }
    let lower = t.to_ascii_lowercase();
    let t2 = if lower.starts_with("step ") {
        t[5..].trim_start()
    } else {
        t
    };
    let digits = t2.chars().take_while(char::is_ascii_digit).count();
    if digits > 0 {
        let rest = &t2[digits..];
        for m in [".", ")", ":"] {
            if let Some(r) = rest.strip_prefix(m) {
                return r.trim();
            }
        }
    }
    t
}

/// One line of an action list: None for a line that is skipped (blank, a code fence, a
/// heading), else the step or why the line is not one. [`parse_actions`] is this, line
/// by line; a streamed answer is read with it as its lines complete.
pub fn parse_action_line<S: Scenario>(
    scn: &S,
    line: &str,
) -> Option<Result<S::Step, step_scenario::ScenarioError>> {
    let t = line.trim();
    if t.is_empty() || t.starts_with("```") || t.starts_with('#') {
        return None;
    }
    Some(scn.parse_step(strip_marker(t)))
}

/// The steps of an answer, one per line (see the module docs for what a line may be).
pub fn parse_actions<S: Scenario>(scn: &S, raw: &str) -> Result<Vec<S::Step>, ParseError> {
    let mut out = Vec::new();
    for (i, line) in raw.lines().enumerate() {
        match parse_action_line(scn, line) {
            None => {}
            Some(Ok(step)) => out.push(step),
            Some(Err(e)) => {
                return Err(ParseError::BadActions {
                    message: format!("line {}: {e}", i + 1),
                    raw: raw.to_string(),
                });
            }
        }
    }
    Ok(out)
}

/// Accepts any non-empty free-text answer (the chain-of-thought stages).
pub fn parse_text(raw: &str) -> Result<String, ParseError> {
    if raw.trim().is_empty() {
        Err(ParseError::Empty {
            raw: raw.to_string(),
        })
    } else {
        Ok(raw.trim().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use step_scenario::Blocks;
    use step_world::{Arms, State, StepAction, TaskSet};

    fn bw() -> Blocks {
        Blocks::new(std::sync::Arc::new(TaskSet::builtin().unwrap()))
    }

    #[test]
    fn tasks_case_and_space_insensitive_else_rejected() {
        let ts = bw();
        assert_eq!(
            parse_task(&ts, "  low BASE   tuning fork ").unwrap(),
            "Low base tuning fork"
        );
        assert_eq!(parse_task(&ts, "Task: Bridge.").unwrap(), "Bridge");
        assert_eq!(parse_task(&ts, "I think so.\n**Arch**").unwrap(), "Arch");
        let e = parse_task(&ts, "Tower").unwrap_err();
        assert!(matches!(e, ParseError::UnknownTask { .. }));
        assert_eq!(e.raw(), "Tower");
        assert!(e.to_string().contains("Stacking"), "{e}");
        assert!(matches!(
            parse_task(&ts, " "),
            Err(ParseError::Empty { .. })
        ));
    }

    #[test]
    fn json_from_fences_or_plain_text() {
        let s = step_world::task::flat_start();
        let j = s.to_json_pretty();
        for raw in [
            j.clone(),
            format!("Here it is:\n```json\n{j}\n```\nDone."),
            format!("The state is {j} as requested"),
        ] {
            assert_eq!(
                parse_state(&bw(), &raw, &[]).unwrap().blocks,
                s.blocks,
                "{raw}"
            );
        }
        assert!(matches!(
            parse_state(&bw(), "no json", &[]),
            Err(ParseError::NoJson { .. })
        ));
        let bad = j.replace("\"lie on face\"", "\"floating\"");
        let e = parse_state(&bw(), &bad, &[]).unwrap_err();
        assert!(matches!(e, ParseError::BadState { .. }) && e.raw() == bad);
        let missing = j.replace("\"block 5\"", "\"block 6\"");
        assert!(parse_state(&bw(), &missing, &[]).is_err());
    }

    #[test]
    fn action_lines_with_markers() {
        let raw = "```\n1. Left: Pick block 1 | Right: Idle\n- Left: Lie block 1 | Right: Pick block 2\n\
                   Step 3: <Withdraw, Stand block 2>\n2) Left: Idle | Right: Withdraw\n```";
        let steps = parse_actions(&bw(), raw).unwrap();
        assert_eq!(steps.len(), 4);
        assert_eq!(
            steps[2].to_string(),
            "Left: Withdraw | Right: Stand block 2"
        );
        let e =
            parse_actions(&bw(), "Left: Pick block 1 | Right: Idle\nthen stack them").unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        assert_eq!(parse_actions(&bw(), "").unwrap(), vec![]);
    }

    fn two_states() -> (State, State) {
        let a = step_world::task::flat_start();
        let mut b = a;
        *b.block_mut(step_world::BlockId::ALL[1]) = step_world::BlockState::on_table(
            step_world::Orientation::Stand,
            step_world::TopFace::Perpendicular,
        );
        (a, State::from_blocks(b.blocks))
    }

    #[test]
    fn compact_states_with_or_without_fence_and_chatter() {
        let (a, _) = two_states();
        let c = a.to_compact();
        for raw in [
            c.clone(),
            format!("Next state:\n```\n{c}\n```"),
            format!("Sure.\n{c}\nThat is all."),
        ] {
            assert_eq!(
                parse_state_as(&bw(), &raw, &[], StateText::Compact)
                    .unwrap()
                    .blocks,
                a.blocks,
                "{raw}"
            );
        }
        let e = parse_state_as(&bw(), "no state here", &[], StateText::Compact).unwrap_err();
        assert!(matches!(e, ParseError::BadFormat { .. }), "{e}");
        let e = parse_state_as(
            &bw(),
            &c.replace("5: ", "5: floor; "),
            &[],
            StateText::Compact,
        )
        .unwrap_err();
        assert!(e.to_string().contains("line 5"), "{e}");
        // the JSON form goes through the JSON parser
        let j = a.to_json_pretty();
        assert_eq!(
            parse_state_as(&bw(), &j, &[], StateText::Json)
                .unwrap()
                .blocks,
            a.blocks
        );
    }

    #[test]
    fn fused_answers_need_both_parts() {
        let (_, b) = two_states();
        for text in [StateText::Json, StateText::Compact] {
            let raw = format!(
                "**Change:** block 2 now stands.\nNext state:\n```\n{}\n```",
                text.render(&bw(), &b)
            );
            let (d, s) = parse_fused(&bw(), &raw, &[], text).unwrap();
            assert_eq!(d, "block 2 now stands.");
            assert_eq!(s.blocks, b.blocks);
        }
        let e = parse_fused(&bw(), "block 2 stands", &[], StateText::Json).unwrap_err();
        assert!(e.to_string().contains("Change:"), "{e}");
        let e = parse_fused(&bw(), "Change: it stands", &[], StateText::Json).unwrap_err();
        assert!(e.to_string().contains("Next state:"), "{e}");
        let e = parse_fused(&bw(), "Change:\nNext state:\n{}", &[], StateText::Json).unwrap_err();
        assert!(e.to_string().contains("empty"), "{e}");
    }

    #[test]
    fn batched_answers_have_one_section_per_action_in_order() {
        let (a, b) = two_states();
        let acts: Vec<StepAction> = [
            "Left: Pick block 2 | Right: Idle",
            "Left: Stand block 2 | Right: Idle",
        ]
        .iter()
        .map(|t| t.parse().unwrap())
        .collect();
        let raw = format!(
            "Step 1: block 2 is picked.\n{}\nStep 2: block 2 stands.\n{}",
            a.to_compact(),
            b.to_compact()
        );
        let out = parse_batched(&bw(), &raw, &[], &acts, StateText::Compact).unwrap();
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].0, "block 2 is picked.");
        assert_eq!(out[1].1.blocks, b.blocks);
        // the arms follow the history up to each step
        assert_eq!(out[0].1.arms, Arms::after(&acts[..1]));
        let e = parse_batched(&bw(), &raw, &[], &acts[..1], StateText::Compact).unwrap_err();
        assert!(e.to_string().contains("expected 1 sections"), "{e}");
        let swapped = raw.replace("Step 1:", "Step 9:");
        let e = parse_batched(&bw(), &swapped, &[], &acts, StateText::Compact).unwrap_err();
        assert!(e.to_string().contains("Step 9"), "{e}");
        let broken = raw.replace("2: table; stand", "2: table");
        let e = parse_batched(&bw(), &broken, &[], &acts, StateText::Compact).unwrap_err();
        assert!(e.to_string().starts_with("step 2:"), "{e}");
    }

    #[test]
    fn choices_are_one_number_in_range() {
        for (raw, want) in [("2", 1), (" Option 3.", 2), ("**1**", 0), ("option 2)", 1)] {
            assert_eq!(parse_choice(raw, 3).unwrap(), want, "{raw}");
        }
        for raw in ["4", "0", "two", "2 or 3", ""] {
            let e = parse_choice(raw, 3).unwrap_err();
            assert!(
                matches!(e, ParseError::BadFormat { .. }) && e.raw() == raw,
                "{raw}"
            );
        }
    }
}
