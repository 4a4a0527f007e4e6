//! The trait's contract, checked on any implementation: what the planner relies on.
//!
//! [`check`] plans from a start state to every task's goal with the scenario's own
//! planner and checks, along every plan:
//!
//! * each step's text reads back as the step;
//! * each state's JSON view and compact form read back as the same objects, and the
//!   hidden part read back from the history is the state's own;
//! * each step has the next state among its outcomes, with the plan's parameters, and
//!   the rules give no reason against it;
//! * `d_T` is 0 at the end of the plan and nowhere before it the plan could have stopped
//!   (a plan is optimal, so no earlier state meets the goal);
//! * the change between consecutive states is described in words (not empty);
//! * a state is at distance 0 from itself, exact and up to relabeling;
//! * every task is found by its own name, in any case.
//!
//! A team writing a scenario runs it on theirs (the block world's and the PDDL
//! scenarios' tests do).

use crate::Scenario;

/// What [`check`] went over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Checked {
    /// Plans made (one per task).
    pub plans: usize,
    /// Steps checked.
    pub steps: usize,
}

/// Checks `scn` along an optimal plan from `start` to each task's goal (see the module
/// docs). The error names the task, the step and what broke.
pub fn check<S: Scenario>(
    scn: &S,
    start: &S::State,
    options: &S::SolveOptions,
) -> Result<Checked, String> {
    let mut out = Checked::default();
    if scn.tasks().is_empty() {
        return Err("the scenario has no tasks".into());
    }
    for task in scn.tasks() {
        let name = scn.task_name(task);
        let found = scn
            .find_task(&name.to_uppercase())
            .map_err(|e| format!("task {name}: not found by its name in capitals: {e}"))?;
        if scn.task_name(found) != name {
            return Err(format!(
                "task {name}: its name finds {}",
                scn.task_name(found)
            ));
        }
        if scn.task_description(task).trim().is_empty() {
            return Err(format!("task {name}: no description"));
        }
        let plan = scn
            .solve(start, task, options)
            .map_err(|e| format!("task {name}: no plan from the start: {e}"))?;
        if plan.states.len() != plan.steps.len() + 1 || plan.params.len() != plan.steps.len() {
            return Err(format!(
                "task {name}: a plan of {} steps has {} states and {} parameters",
                plan.steps.len(),
                plan.states.len(),
                plan.params.len()
            ));
        }
        let mut history = Vec::new();
        for (i, state) in plan.states.iter().enumerate() {
            let at = |what: String| format!("task {name}, state {i}: {what}");
            let json = scn.state_json(state);
            let back = scn
                .read_state_json(&json, &history)
                .map_err(|e| at(format!("its JSON view does not read back: {e}\n{json}")))?;
            if &back != state {
                return Err(at(format!(
                    "its JSON view reads back as another state\n{json}"
                )));
            }
            let compact = scn.state_compact(state);
            if let Some(line) = compact.lines().find(|l| !scn.is_compact_line(l)) {
                return Err(at(format!("compact line not recognised: {line:?}")));
            }
            let back = scn.read_state_compact(&compact, &history).map_err(|e| {
                at(format!(
                    "its compact form does not read back: {e}\n{compact}"
                ))
            })?;
            if !scn.same_objects(&back, state) {
                return Err(at(format!(
                    "its compact form reads back as other objects\n{compact}"
                )));
            }
            let itself = scn
                .target(state)
                .map_err(|e| at(format!("not a target of the final-state distance: {e}")))?;
            if scn.target_distance(&itself, state) != 0 || scn.distance(state, state) != 0 {
                return Err(at("a state is at a distance from itself".into()));
            }
            let d = scn.goal_distance(task, state);
            let last = i + 1 == plan.states.len();
            if last && d != 0 {
                return Err(at(format!("the plan ends at d_T = {d}, not 0")));
            }
            if !last && d == 0 {
                return Err(at("an optimal plan meets the goal before its end".into()));
            }
            let (Some(step), Some(next), Some(params)) = (
                plan.steps.get(i),
                plan.states.get(i + 1),
                plan.params.get(i),
            ) else {
                continue;
            };
            let text = scn.step_text(step);
            let read = scn
                .parse_step(&text)
                .map_err(|e| at(format!("step text {text:?} does not read back: {e}")))?;
            if &read != step {
                return Err(at(format!("step text {text:?} reads back as another step")));
            }
            let outcomes = scn.outcomes(state, step);
            if !outcomes.iter().any(|(p, s)| p == params && s == next) {
                return Err(at(format!(
                    "{text}: the plan's next state and parameters are not among its {} outcomes",
                    outcomes.len()
                )));
            }
            if let Some(why) = scn.explain(state, step) {
                return Err(at(format!(
                    "{text}: the rules object to a planned step: {why}"
                )));
            }
            if scn.describe_change(state, next).trim().is_empty() {
                return Err(at(format!(
                    "{text}: the change is described by an empty text"
                )));
            }
            history.push(step.clone());
            if scn.with_hidden_after(next, &history) != *next {
                return Err(at(format!(
                    "{text}: the hidden part after the history differs from the plan's"
                )));
            }
            out.steps += 1;
        }
        out.plans += 1;
    }
    Ok(out)
}
