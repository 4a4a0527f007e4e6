//! The block world behind the scenario boundary keeps the trait's contract, and the
//! contract check can fail.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;

use step_scenario::conformance::check;
use step_scenario::{Blocks, Scenario, ScenarioError, Solution};
use step_world::solver::{ArmUse, SolveOptions};
use step_world::task::flat_start;
use step_world::{State, StepAction, Task, TaskSet};

fn blocks() -> Blocks {
    Blocks::new(Arc::new(TaskSet::builtin().unwrap()))
}

#[test]
fn the_block_world_keeps_the_contract_on_every_task() {
    let b = blocks();
    let checked = check(&b, &flat_start(), &SolveOptions::default()).unwrap();
    assert_eq!(checked.plans, 8);
    assert!(checked.steps > 40, "{checked:?}");
}

#[test]
fn every_planned_state_meets_the_strict_schema() {
    let b = blocks();
    let schema = b.state_schema();
    let validator = jsonschema::validator_for(&schema).unwrap();
    for task in b.tasks() {
        let plan = b
            .solve(&flat_start(), task, &SolveOptions::default())
            .unwrap();
        for s in &plan.states {
            let v: serde_json::Value = serde_json::from_str(&b.state_json(s)).unwrap();
            assert!(validator.is_valid(&v), "{}", b.state_json(s));
        }
    }
    // and a state with a wrong value does not
    let mut v: serde_json::Value = serde_json::from_str(&b.state_json(&flat_start())).unwrap();
    v["block 1"]["location"] = "floor".into();
    assert!(!validator.is_valid(&v));
}

#[test]
fn an_unsolvable_start_fails_the_check_naming_the_task() {
    // One arm only, and the right arm holds block 1: no plan can put it down.
    let b = blocks();
    let pick: StepAction = "Left: Idle | Right: Pick block 1".parse().unwrap();
    let held = b.outcomes(&flat_start(), &pick).remove(0).1;
    let one = SolveOptions {
        arms: ArmUse::One,
        ..SolveOptions::default()
    };
    let e = check(&b, &held, &one).unwrap_err();
    assert!(e.contains("Tuning fork") && e.contains("no plan"), "{e}");
}

/// The block world with one fault.
struct LosesTheRightArm(Blocks, Fault);

#[derive(PartialEq)]
enum Fault {
    /// A step's text loses its right arm.
    RightArm,
    /// A change in words does not read back.
    Changes,
}

impl Scenario for LosesTheRightArm {
    type State = State;
    type Step = StepAction;
    type Params = step_world::AssistanceParams;
    type Task = Task;
    type SolveOptions = SolveOptions;
    type Target = step_world::Goal;
    fn distance(&self, a: &State, b: &State) -> u32 {
        self.0.distance(a, b)
    }
    fn target(&self, s: &State) -> Result<step_world::Goal, ScenarioError> {
        self.0.target(s)
    }
    fn target_distance(&self, t: &step_world::Goal, s: &State) -> u32 {
        self.0.target_distance(t, s)
    }
    fn name(&self) -> &str {
        self.0.name()
    }
    fn tasks(&self) -> &[Task] {
        self.0.tasks()
    }
    fn task_name<'t>(&self, t: &'t Task) -> &'t str {
        self.0.task_name(t)
    }
    fn task_description<'t>(&self, t: &'t Task) -> &'t str {
        self.0.task_description(t)
    }
    fn find_task(&self, name: &str) -> Result<&Task, ScenarioError> {
        self.0.find_task(name)
    }
    fn goal_distance(&self, t: &Task, s: &State) -> u32 {
        self.0.goal_distance(t, s)
    }
    fn step_text(&self, step: &StepAction) -> String {
        if self.1 == Fault::RightArm {
            format!("Left: {} | Right: Idle", step.left)
        } else {
            self.0.step_text(step)
        }
    }
    fn parse_step(&self, text: &str) -> Result<StepAction, ScenarioError> {
        self.0.parse_step(text)
    }
    fn objects(&self) -> Vec<String> {
        self.0.objects()
    }
    fn state_json(&self, s: &State) -> String {
        self.0.state_json(s)
    }
    fn read_state_json(&self, j: &str, h: &[StepAction]) -> Result<State, ScenarioError> {
        self.0.read_state_json(j, h)
    }
    fn state_compact(&self, s: &State) -> String {
        self.0.state_compact(s)
    }
    fn is_compact_line(&self, l: &str) -> bool {
        self.0.is_compact_line(l)
    }
    fn read_state_compact(&self, l: &str, h: &[StepAction]) -> Result<State, ScenarioError> {
        self.0.read_state_compact(l, h)
    }
    fn state_schema(&self) -> serde_json::Value {
        self.0.state_schema()
    }
    fn same_objects(&self, a: &State, b: &State) -> bool {
        self.0.same_objects(a, b)
    }
    fn with_hidden_after(&self, s: &State, h: &[StepAction]) -> State {
        self.0.with_hidden_after(s, h)
    }
    fn describe_change(&self, a: &State, b: &State) -> String {
        self.0.describe_change(a, b)
    }
    fn outcomes(&self, s: &State, a: &StepAction) -> Vec<(Self::Params, State)> {
        self.0.outcomes(s, a)
    }
    fn params_lines(&self, p: &step_world::AssistanceParams) -> Vec<String> {
        self.0.params_lines(p)
    }
    fn explain(&self, s: &State, a: &StepAction) -> Option<String> {
        self.0.explain(s, a)
    }
    fn best_outcome(&self, t: &Task, s: &State, a: &StepAction) -> Option<State> {
        self.0.best_outcome(t, s, a)
    }
    fn solve(
        &self,
        s: &State,
        t: &Task,
        o: &SolveOptions,
    ) -> Result<Solution<Self>, ScenarioError> {
        let p = self.0.solve(s, t, o)?;
        Ok(Solution {
            steps: p.steps,
            params: p.params,
            states: p.states,
        })
    }
    fn solve_option_texts(&self, o: &SolveOptions) -> Vec<(String, String)> {
        self.0.solve_option_texts(o)
    }
    fn prompt_sources(&self) -> Vec<(String, String)> {
        self.0.prompt_sources()
    }
    fn renderer(&self) -> &str {
        self.0.renderer()
    }
    fn object_attributes(&self, o: usize) -> Vec<String> {
        self.0.object_attributes(o)
    }
    fn object_values(&self, s: &State, o: usize) -> Vec<String> {
        self.0.object_values(s, o)
    }
    fn attribute_values(&self, o: usize, a: &str) -> Vec<String> {
        self.0.attribute_values(o, a)
    }
    fn with_value(&self, s: &State, o: usize, a: &str, v: &str) -> Option<State> {
        self.0.with_value(s, o, a, v)
    }
    fn object_key(&self, o: usize) -> String {
        self.0.object_key(o)
    }
    fn compact_key(&self, o: usize) -> String {
        self.0.compact_key(o)
    }
    fn read_change(&self, s: &State, d: &str) -> Option<State> {
        (self.1 != Fault::Changes)
            .then(|| self.0.read_change(s, d))
            .flatten()
    }
    fn task_consistent(&self, t: &Task, s: &State) -> bool {
        self.0.task_consistent(t, s)
    }
    fn described_start(&self) -> State {
        self.0.described_start()
    }
    fn random_step(&self, rng: &mut dyn rand::RngCore) -> StepAction {
        self.0.random_step(rng)
    }
}

#[test]
fn a_step_text_that_does_not_read_back_fails_the_check() {
    let e = check(
        &LosesTheRightArm(blocks(), Fault::RightArm),
        &flat_start(),
        &SolveOptions::default(),
    )
    .unwrap_err();
    assert!(e.contains("reads back as another step"), "{e}");
}

#[test]
fn a_change_that_does_not_read_back_fails_the_check() {
    let e = check(
        &LosesTheRightArm(blocks(), Fault::Changes),
        &flat_start(),
        &SolveOptions::default(),
    )
    .unwrap_err();
    assert!(e.contains("does not read back"), "{e}");
}
