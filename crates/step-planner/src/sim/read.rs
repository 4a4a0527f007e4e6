//! Reading a request as a model reads it: which question the prompt asks and what it
//! shows. Nothing but the messages' text and images is read — not the request's `stage`
//! label, which never goes over the wire.
//!
//! The question is recognised by the instruction sentence each built-in template
//! (`scenarios/blocks/prompts/`, and the same sentences in a scenario's own templates
//! such as `scenarios/blocksworld/prompts/`) opens with, and its inputs are read from
//! the prompt's last section (`Now …`), the part that differs between hand-overs: steps
//! with [`Scenario::parse_step`], states with [`parse_state_as`], the object asked about
//! by its name in [`Scenario::objects`]. A prompt of another shape (a user's own
//! templates, say) is [`Asked::Unknown`]: the simulated model says it does not
//! understand the question, as a model given an unfamiliar format might.
//!
//! [`read_in`] reads a prompt of any scenario; [`read`] is the block world's, naming
//! the block asked about by its [`BlockId`].

use step_llm::{ChatRequest, Part, Role};
use step_scenario::{Blocks, Scenario};
use step_world::BlockId;

use crate::config::{StateText, stage};
use crate::parse::parse_state_as;

/// What a prompt of scenario `S` asks, with what it shows; `O` names the object a
/// per-object question asks about (its index in [`Scenario::objects`] from
/// [`read_in`], a [`BlockId`] from [`read`]).
#[derive(Debug, Clone)]
pub enum Asked<'a, S: Scenario = Blocks, O = BlockId> {
    /// Task estimation: the tasks listed, the actions so far, the current image.
    Task {
        /// The task names the prompt lists, in order.
        tasks: Vec<String>,
        /// `A_1 .. A_k`.
        history: Vec<S::Step>,
        /// The current image (the prompt's last).
        image: Option<&'a [u8]>,
    },
    /// State generation (a): where each block is in the image.
    Regions {
        /// The current image.
        image: Option<&'a [u8]>,
    },
    /// State generation (b): one object's attributes.
    Block {
        /// The object asked about.
        block: O,
        /// The current image.
        image: Option<&'a [u8]>,
    },
    /// One-call state estimation **\[ext\]**: the whole state straight from the image.
    Direct {
        /// The current image.
        image: Option<&'a [u8]>,
        /// The form asked for.
        text: StateText,
    },
    /// State generation (c): the objects' descriptions as one state.
    Format {
        /// Each object's description, in [`Scenario::objects`] order (as many as the
        /// prompt gives).
        descriptions: Vec<String>,
        /// The form asked for.
        text: StateText,
    },
    /// Action prediction: the task and the actions so far.
    Actions {
        /// The task the prompt names.
        task: String,
        /// The actions so far (the hand-over's, then those kept by earlier rollouts).
        history: Vec<S::Step>,
    },
    /// `step-verified`'s corrective re-ask **\[ext\]**: the task, the actions so far,
    /// the state they led to, and the step the rules rejected there, with the reason.
    Correct {
        /// The task the prompt names.
        task: String,
        /// The actions before the state shown.
        history: Vec<S::Step>,
        /// The state shown, with the hidden part the history implies.
        state: S::State,
        /// The rejected step.
        rejected: S::Step,
        /// Why the rules rejected it, as the prompt says.
        violation: String,
    },
    /// State propagation, in any mode.
    Propagate {
        /// Which propagation query.
        kind: PropagationAsk,
        /// The task the prompt names.
        task: String,
        /// The actions before the state shown.
        history: Vec<S::Step>,
        /// The state shown, with the hidden part the history implies.
        state: S::State,
        /// The next action (all of them, in order, for a batched query).
        actions: Vec<S::Step>,
        /// The form a state is asked in.
        text: StateText,
    },
    /// A recognised question whose inputs cannot be read (a state that does not parse).
    Unreadable {
        /// The stage label of the question.
        stage: &'static str,
        /// What could not be read.
        why: String,
    },
    /// A prompt of no known shape.
    Unknown,
}

/// The propagation queries.
#[derive(Debug, Clone, PartialEq)]
pub enum PropagationAsk {
    /// The change in words.
    Describe,
    /// The next state, given the change in words.
    NextState {
        /// The description the prompt gives.
        change: String,
    },
    /// The change and the next state in one answer.
    Fused,
    /// Every action's change and state in one answer.
    Batched,
    /// One of the numbered outcomes.
    Choice {
        /// The options' change descriptions, in order.
        options: Vec<String>,
    },
}

impl PropagationAsk {
    /// The stage label of the query.
    fn stage(&self) -> &'static str {
        match self {
            PropagationAsk::Describe => stage::PROPAGATION_DESCRIBE,
            PropagationAsk::NextState { .. } => stage::PROPAGATION_STATE,
            PropagationAsk::Fused => stage::PROPAGATION_FUSED,
            PropagationAsk::Batched => stage::PROPAGATION_BATCHED,
            PropagationAsk::Choice { .. } => stage::PROPAGATION_CHOICE,
        }
    }
}

impl<'a, S: Scenario, O> Asked<'a, S, O> {
    /// The same question with the object of a per-object question renamed by `f` (an
    /// object `f` cannot name makes the question unreadable).
    pub fn with_object<P>(self, f: impl FnOnce(O) -> Option<P>) -> Asked<'a, S, P> {
        match self {
            Asked::Task {
                tasks,
                history,
                image,
            } => Asked::Task {
                tasks,
                history,
                image,
            },
            Asked::Regions { image } => Asked::Regions { image },
            Asked::Block { block, image } => match f(block) {
                Some(block) => Asked::Block { block, image },
                None => Asked::Unreadable {
                    stage: stage::BLOCK_QUESTION,
                    why: "which block is asked about".into(),
                },
            },
            Asked::Direct { image, text } => Asked::Direct { image, text },
            Asked::Format { descriptions, text } => Asked::Format { descriptions, text },
            Asked::Actions { task, history } => Asked::Actions { task, history },
            Asked::Correct {
                task,
                history,
                state,
                rejected,
                violation,
            } => Asked::Correct {
                task,
                history,
                state,
                rejected,
                violation,
            },
            Asked::Propagate {
                kind,
                task,
                history,
                state,
                actions,
                text,
            } => Asked::Propagate {
                kind,
                task,
                history,
                state,
                actions,
                text,
            },
            Asked::Unreadable { stage, why } => Asked::Unreadable { stage, why },
            Asked::Unknown => Asked::Unknown,
        }
    }

    /// The stage label of the question (the simulated model's own name for it; it seeds
    /// the random draws and picks the malformed answer).
    pub fn stage(&self) -> &'static str {
        match self {
            Asked::Task { .. } => stage::TASK_ESTIMATION,
            Asked::Regions { .. } => stage::BLOCK_REGIONS,
            Asked::Block { .. } => stage::BLOCK_QUESTION,
            Asked::Format { .. } => stage::STATE_FORMAT,
            Asked::Direct { .. } => stage::STATE_DIRECT,
            Asked::Actions { .. } => stage::ACTION_PREDICTION,
            Asked::Correct { .. } => stage::ACTION_CORRECTION,
            Asked::Propagate { kind, .. } => kind.stage(),
            Asked::Unreadable { stage, .. } => stage,
            Asked::Unknown => "unknown",
        }
    }
}

/// The first user message's text (each image shown as a line `<image>`) and its images,
/// in order. Re-asks add messages after it; the question is the first one's.
fn first_prompt(req: &ChatRequest) -> (String, Vec<&[u8]>) {
    let mut text = String::new();
    let mut images = Vec::new();
    if let Some(m) = req.messages.iter().find(|m| m.role == Role::User) {
        for p in &m.parts {
            match p {
                Part::Text { text: t } => text.push_str(t),
                Part::Image { png } => {
                    text.push_str("<image>");
                    images.push(png.as_slice());
                }
            }
        }
    }
    (text, images)
}

/// The part of the prompt after its last `Now` heading: the query itself, after the
/// instructions and the examples.
fn now_section(text: &str) -> &str {
    text.rfind("\nNow").map_or(text, |i| &text[i + 1..])
}

/// The lines after the line `header` (trimmed) up to the first line starting with one of
/// `stops` (or the end).
fn lines_after<'t>(section: &'t str, header: &str, stops: &[&str]) -> Vec<&'t str> {
    let mut lines = section.lines();
    if !lines.by_ref().any(|l| l.trim() == header) {
        return Vec::new();
    }
    lines
        .take_while(|l| !stops.iter().any(|s| l.trim_start().starts_with(s)))
        .collect()
}

/// Steps, one per line; `(none yet)` is no step.
fn steps<S: Scenario>(scn: &S, lines: &[&str]) -> Result<Vec<S::Step>, String> {
    lines
        .iter()
        .map(|l| l.trim())
        .filter(|l| !l.is_empty() && *l != "(none yet)")
        .map(|l| {
            scn.parse_step(l)
                .map_err(|e| format!("the action `{l}`: {e}"))
        })
        .collect()
}

/// The text between `open` and the next `close` after it.
fn between<'t>(text: &'t str, open: &str, close: &str) -> Option<&'t str> {
    let start = text.find(open)? + open.len();
    let len = text[start..].find(close)?;
    Some(&text[start..start + len])
}

/// Reads what a block-world prompt `req` asks.
pub fn read(req: &ChatRequest) -> Asked<'_> {
    read_in(&Blocks::without_tasks(), req).with_object(|i| BlockId::ALL.get(i).copied())
}

/// Reads what `req`, a prompt of scenario `scn`, asks.
pub fn read_in<'r, S: Scenario>(scn: &S, req: &'r ChatRequest) -> Asked<'r, S, usize> {
    let (text, images) = first_prompt(req);
    let image = images.last().copied();
    let now = now_section(&text);
    let compact = text.contains("in the compact form");
    let state_text = if compact {
        StateText::Compact
    } else {
        StateText::Json
    };
    let unreadable = |stage: &'static str, why: String| Asked::Unreadable { stage, why };

    if text.contains("estimate which structure the operator is building") {
        let tasks = lines_after(
            &text,
            "The operator is building one of these structures:",
            &[],
        )
        .iter()
        .take_while(|l| l.starts_with("- "))
        .filter_map(|l| l.trim_start_matches("- ").split_once(':'))
        .map(|(name, _)| name.trim().to_string())
        .collect();
        return match steps(scn, &lines_after(now, "Actions:", &["Image:", "->"])) {
            Ok(history) => Asked::Task {
                tasks,
                history,
                image,
            },
            Err(why) => unreadable(stage::TASK_ESTIMATION, why),
        };
    }
    if text.contains("Look at the image of the workstation and give its state directly") {
        return Asked::Direct {
            image,
            text: state_text,
        };
    }
    if text.contains("say where each of the five blocks is in the image") {
        return Asked::Regions { image };
    }
    if text.contains("Describe one block of the image") {
        let objects = scn.objects();
        let block = between(now, "Describe block ", ".")
            .or_else(|| between(&text, "Describe block ", "."))
            .and_then(|n| {
                objects
                    .iter()
                    .position(|o| o.eq_ignore_ascii_case(n.trim()))
            });
        return match block {
            Some(block) => Asked::Block { block, image },
            None => unreadable(stage::BLOCK_QUESTION, "which block is asked about".into()),
        };
    }
    if text.contains("Format the description of the workstation below") {
        let mut descriptions = Vec::new();
        for n in scn.objects() {
            let lines = lines_after(&text, &format!("Block {n}:"), &["Block "]);
            let d: Vec<&str> = lines
                .iter()
                .map(|l| l.trim())
                .filter(|l| !l.is_empty())
                .collect();
            if d.is_empty() {
                break;
            }
            descriptions.push(d.join("\n"));
        }
        return Asked::Format {
            descriptions,
            text: state_text,
        };
    }
    if text.contains("A step of the plan for the structure breaks the rules") {
        return read_correction(scn, now, state_text);
    }
    if text.contains("list the future actions needed to complete the structure") {
        let task = between(now, "the operator is building ", ".\n").map(str::trim);
        return match (
            task,
            steps(scn, &lines_after(now, "Performed actions:", &["->"])),
        ) {
            (Some(task), Ok(history)) => Asked::Actions {
                task: task.to_string(),
                history,
            },
            (None, _) => unreadable(stage::ACTION_PREDICTION, "the task".into()),
            (_, Err(why)) => unreadable(stage::ACTION_PREDICTION, why),
        };
    }
    let kind = if text.contains("go through the next actions in order") {
        PropagationAsk::Batched
    } else if text.contains("Pick the outcome the operator's next action has") {
        let options = lines_after(now, "Options:", &["->"])
            .iter()
            .filter_map(|l| l.trim().split_once(". "))
            .map(|(_, rest)| {
                // `description (changed lines)`: the description is before the last ` (`.
                rest.rfind(" (")
                    .map_or(rest, |i| &rest[..i])
                    .trim()
                    .to_string()
            })
            .collect();
        PropagationAsk::Choice { options }
    } else if text.contains("Answer in exactly this form: a line `Change:") {
        PropagationAsk::Fused
    } else if text.contains("give the state after the next action") {
        let change = now
            .lines()
            .find_map(|l| l.strip_prefix("Change: "))
            .unwrap_or_default()
            .trim()
            .to_string();
        PropagationAsk::NextState { change }
    } else if text.contains("describe in plain language how the state of the blocks changes") {
        PropagationAsk::Describe
    } else {
        return Asked::Unknown;
    };
    read_propagation(scn, now, kind, state_text)
}

/// The inputs of a propagation query from its `Now (task).` section.
fn read_propagation<S: Scenario>(
    scn: &S,
    now: &str,
    kind: PropagationAsk,
    text: StateText,
) -> Asked<'static, S, usize> {
    let stage_name = kind.stage();
    let fail = |why: String| Asked::Unreadable {
        stage: stage_name,
        why,
    };
    let Some(task) = between(now, "Now (", ").") else {
        return fail("the task".into());
    };
    let history = match steps(
        scn,
        &lines_after(now, "Performed actions:", &["Current state:"]),
    ) {
        Ok(h) => h,
        Err(why) => return fail(why),
    };
    let state_lines = lines_after(now, "Current state:", &["Next action"]);
    let state = match parse_state_as(scn, &state_lines.join("\n"), &history, text) {
        Ok(s) => s,
        Err(e) => return fail(format!("the current state: {e}")),
    };
    let actions = if kind == PropagationAsk::Batched {
        let lines: Vec<&str> = lines_after(now, "Next actions:", &["->"])
            .into_iter()
            .map(|l| l.trim().split_once(". ").map_or(l, |(_, a)| a))
            .collect();
        steps(scn, &lines)
    } else {
        let line: Vec<&str> = now
            .lines()
            .filter_map(|l| l.strip_prefix("Next action: "))
            .take(1)
            .collect();
        steps(scn, &line)
    };
    match actions {
        Ok(actions) if !actions.is_empty() => Asked::Propagate {
            kind,
            task: task.trim().to_string(),
            history,
            state,
            actions,
            text,
        },
        Ok(_) => fail("the next action".into()),
        Err(why) => fail(why),
    }
}

/// The inputs of a corrective re-ask from its `Now: …` section.
fn read_correction<S: Scenario>(scn: &S, now: &str, text: StateText) -> Asked<'static, S, usize> {
    let fail = |why: String| Asked::Unreadable {
        stage: stage::ACTION_CORRECTION,
        why,
    };
    let Some(task) = between(now, "the operator is building ", ".\n").map(str::trim) else {
        return fail("the task".into());
    };
    let history = match steps(
        scn,
        &lines_after(now, "Performed actions:", &["Current state:"]),
    ) {
        Ok(h) => h,
        Err(why) => return fail(why),
    };
    let state_lines = lines_after(now, "Current state:", &["Rejected step:"]);
    let state = match parse_state_as(scn, &state_lines.join("\n"), &history, text) {
        Ok(s) => s,
        Err(e) => return fail(format!("the current state: {e}")),
    };
    let line = |prefix: &str| {
        now.lines()
            .find_map(|l| l.strip_prefix(prefix))
            .map(str::trim)
    };
    let rejected = match line("Rejected step: ").map(|l| scn.parse_step(l)) {
        Some(Ok(a)) => a,
        Some(Err(e)) => return fail(format!("the rejected step: {e}")),
        None => return fail("the rejected step".into()),
    };
    Asked::Correct {
        task: task.to_string(),
        history,
        state,
        rejected,
        violation: line("Why: ").unwrap_or_default().to_string(),
    }
}
