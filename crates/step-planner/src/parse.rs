//! Parsing and validating model answers.
//!
//! * **Task**: the answer (or, failing that, its last non-empty line) with an optional
//!   `Task:` prefix, quotes, `*` emphasis and a trailing `.` removed, matched against the
//!   task list ignoring case and spacing ([`step_world::TaskSet::get`]). Anything else
//!   is rejected — never mapped to the nearest name.
//! * **State**: the JSON object inside the first ```` ```json ```` (or bare ```` ``` ````)
//!   code fence, else the text from the first `{` to its matching `}`; parsed with
//!   [`State::from_json`] (blocks 1..5, the attribute values of SPEC §2.1, all four
//!   attributes of all five blocks). The arms' modes come from the action history.
//! * **Actions**: one step per non-empty line, `Left: <action> | Right: <action>` or
//!   `<left, right>`. A line may start with a list marker — `1.`, `1)`, `-`, `*` or
//!   `Step 3:` — which is stripped; code-fence lines are skipped. Every other line must
//!   be a step: a line that is not is an error naming it (no line is silently dropped).

use step_world::{Arms, State, StepAction, TaskSet};

use crate::error::ParseError;

/// The canonical task name the answer names.
pub fn parse_task(tasks: &TaskSet, raw: &str) -> Result<String, ParseError> {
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
        if let Ok(t) = tasks.get(c) {
            return Ok(t.name.clone());
        }
    }
    if raw.trim().is_empty() {
        return Err(ParseError::Empty {
            raw: raw.to_string(),
        });
    }
    let message = match tasks.get(&candidates[0]) {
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

/// The state an answer gives, with the arms' modes implied by `history`.
pub fn parse_state(raw: &str, history: &[StepAction]) -> Result<State, ParseError> {
    let json = extract_json(raw).ok_or_else(|| ParseError::NoJson {
        raw: raw.to_string(),
    })?;
    let state = State::from_json(json).map_err(|e| ParseError::BadState {
        message: e.to_string(),
        raw: raw.to_string(),
    })?;
    Ok(state.with_arms(Arms::after(history)))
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

/// The steps of an answer, one per line (see the module docs for what a line may be).
pub fn parse_actions(raw: &str) -> Result<Vec<StepAction>, ParseError> {
    let mut out = Vec::new();
    for (i, line) in raw.lines().enumerate() {
        let t = line.trim();
        if t.is_empty() || t.starts_with("```") || t.starts_with('#') {
            continue;
        }
        let step: StepAction = strip_marker(t)
            .parse()
            .map_err(|e| ParseError::BadActions {
                message: format!("line {}: {e}", i + 1),
                raw: raw.to_string(),
            })?;
        out.push(step);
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

    #[test]
    fn tasks_case_and_space_insensitive_else_rejected() {
        let ts = TaskSet::builtin().unwrap();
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
            assert_eq!(parse_state(&raw, &[]).unwrap().blocks, s.blocks, "{raw}");
        }
        assert!(matches!(
            parse_state("no json", &[]),
            Err(ParseError::NoJson { .. })
        ));
        let bad = j.replace("\"lie on face\"", "\"floating\"");
        let e = parse_state(&bad, &[]).unwrap_err();
        assert!(matches!(e, ParseError::BadState { .. }) && e.raw() == bad);
        let missing = j.replace("\"block 5\"", "\"block 6\"");
        assert!(parse_state(&missing, &[]).is_err());
    }

    #[test]
    fn action_lines_with_markers() {
        let raw = "```\n1. Left: Pick block 1 | Right: Idle\n- Left: Lie block 1 | Right: Pick block 2\n\
                   Step 3: <Withdraw, Stand block 2>\n2) Left: Idle | Right: Withdraw\n```";
        let steps = parse_actions(raw).unwrap();
        assert_eq!(steps.len(), 4);
        assert_eq!(
            steps[2].to_string(),
            "Left: Withdraw | Right: Stand block 2"
        );
        let e = parse_actions("Left: Pick block 1 | Right: Idle\nthen stack them").unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        assert_eq!(parse_actions("").unwrap(), vec![]);
    }
}
