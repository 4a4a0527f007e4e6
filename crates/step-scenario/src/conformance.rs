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
//! * every task is found by its own name, in any case;
//! * what the simulated model knows ([`Scenario::object_values`] and the methods after
//!   it): every object's values are among those its attributes can show, setting a value
//!   it has changes nothing, each change in words reads back as the next state, a goal
//!   state is consistent with its task, the described start reads back, random steps
//!   read back, and the idle step (if any) changes nothing.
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
        for (i, state) in plan.states.iter().enumerate() {
            knowledge(scn, state, plan.states.get(i + 1))
                .map_err(|e| format!("task {name}, state {i}: {e}"))?;
        }
        if let Some(goal) = plan.states.last()
            && !scn.task_consistent(task, goal)
        {
            return Err(format!("task {name}: its goal is not consistent with it"));
        }
        out.plans += 1;
    }
    let begin = scn.described_start();
    let json = scn.state_json(&begin);
    if scn.read_state_json(&json, &[]).ok().as_ref() != Some(&begin) {
        return Err(format!(
            "the described start's JSON view does not read back\n{json}"
        ));
    }
    let mut rng = SplitMix(7);
    for _ in 0..RANDOM_STEPS {
        let step = scn.random_step(&mut rng);
        let text = scn.step_text(&step);
        if scn.parse_step(&text).ok().as_ref() != Some(&step) {
            return Err(format!(
                "a random step's text {text:?} reads back as another step"
            ));
        }
    }
    if let Some(idle) = scn.idle_step() {
        let outcomes = scn.outcomes(start, &idle);
        if outcomes.is_empty() || outcomes.iter().any(|(_, s)| !scn.same_objects(s, start)) {
            return Err("the idle step changes the start or cannot be done".into());
        }
    }
    Ok(out)
}

/// Random steps [`check`] reads back.
const RANDOM_STEPS: usize = 200;

/// What the simulated model's knowledge promises about `state` (and the plan's next
/// state): every object's values are values its attributes can show, in attribute
/// order; setting a value it has changes nothing; the change to `next` in words reads
/// back as `next`'s objects.
fn knowledge<S: Scenario>(
    scn: &S,
    state: &S::State,
    next: Option<&S::State>,
) -> Result<(), String> {
    for (object, label) in scn.objects().iter().enumerate() {
        let attributes = scn.object_attributes(object);
        let values = scn.object_values(state, object);
        if attributes.is_empty() || values.len() != attributes.len() {
            return Err(format!(
                "object {label}: {} values for the attributes {attributes:?}",
                values.len()
            ));
        }
        for (a, v) in attributes.iter().zip(&values) {
            if !scn.attribute_values(object, a).contains(v) {
                return Err(format!(
                    "object {label}: its {a} `{v}` is not among the values {a} can show"
                ));
            }
            if scn.with_value(state, object, a, v).as_ref() != Some(state) {
                return Err(format!(
                    "object {label}: setting its {a} to its own value `{v}` changes the state"
                ));
            }
        }
        if scn
            .drifting_attributes(object)
            .iter()
            .any(|a| !attributes.contains(a))
        {
            return Err(format!(
                "object {label}: a drifting attribute it does not have"
            ));
        }
    }
    if let Some(next) = next {
        let words = scn.describe_change(state, next);
        match scn.read_change(state, &words) {
            Some(back) if scn.same_objects(&back, next) => {}
            _ => return Err(format!("the change {words:?} does not read back")),
        }
    }
    Ok(())
}

/// A small deterministic random source for the random-step check (splitmix64).
struct SplitMix(u64);

impl rand::RngCore for SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    fn fill_bytes(&mut self, dest: &mut [u8]) {
        for chunk in dest.chunks_mut(8) {
            let bytes = self.next_u64().to_le_bytes();
            chunk.copy_from_slice(bytes.get(..chunk.len()).unwrap_or(&[]));
        }
    }
}
