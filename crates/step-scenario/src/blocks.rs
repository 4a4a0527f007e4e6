//! The block world of the paper (`step-world`) behind the [`Scenario`] trait: five
//! interchangeable planks, four attributes each, two arms. Every method is a direct call
//! into `step-world`, so the block world keeps its native speed behind the boundary.

use std::sync::Arc;

use step_world::solver::{SolveOptions, best_outcome, solve};
use step_world::{Arms, BlockId, State, StepAction, Task, TaskSet};

use crate::describe::describe_change;
use crate::{Scenario, ScenarioError, Solution};

/// The block world's prompt templates (`scenarios/blocks/prompts/`), embedded.
pub const PROMPTS: [(&str, &str); 13] = [
    (
        "workstation.j2",
        include_str!("../../../scenarios/blocks/prompts/workstation.j2"),
    ),
    (
        "task_estimation.j2",
        include_str!("../../../scenarios/blocks/prompts/task_estimation.j2"),
    ),
    (
        "block_regions.j2",
        include_str!("../../../scenarios/blocks/prompts/block_regions.j2"),
    ),
    (
        "block_question.j2",
        include_str!("../../../scenarios/blocks/prompts/block_question.j2"),
    ),
    (
        "state_format.j2",
        include_str!("../../../scenarios/blocks/prompts/state_format.j2"),
    ),
    (
        "action_prediction.j2",
        include_str!("../../../scenarios/blocks/prompts/action_prediction.j2"),
    ),
    (
        "propagation_describe.j2",
        include_str!("../../../scenarios/blocks/prompts/propagation_describe.j2"),
    ),
    (
        "propagation_state.j2",
        include_str!("../../../scenarios/blocks/prompts/propagation_state.j2"),
    ),
    (
        "propagation_fused.j2",
        include_str!("../../../scenarios/blocks/prompts/propagation_fused.j2"),
    ),
    (
        "propagation_batched.j2",
        include_str!("../../../scenarios/blocks/prompts/propagation_batched.j2"),
    ),
    (
        "propagation_choice.j2",
        include_str!("../../../scenarios/blocks/prompts/propagation_choice.j2"),
    ),
    (
        "action_correction.j2",
        include_str!("../../../scenarios/blocks/prompts/action_correction.j2"),
    ),
    (
        "state_direct.j2",
        include_str!("../../../scenarios/blocks/prompts/state_direct.j2"),
    ),
];

/// The block world with its tasks.
#[derive(Debug, Clone)]
pub struct Blocks {
    tasks: Arc<TaskSet>,
}

impl Blocks {
    /// The block world with `tasks`.
    pub fn new(tasks: Arc<TaskSet>) -> Self {
        Self { tasks }
    }

    /// The block world without tasks: its states, steps and rules only (for reading a
    /// state or a step where no task is involved).
    pub fn without_tasks() -> Self {
        Self::new(Arc::new(TaskSet {
            scenario: "blocks".into(),
            tasks: Vec::new(),
            min_goal_distance: 0,
        }))
    }

    /// The task set.
    pub fn task_set(&self) -> &Arc<TaskSet> {
        &self.tasks
    }
}

impl Scenario for Blocks {
    type State = State;
    type Step = StepAction;
    type Params = step_world::AssistanceParams;
    type Task = Task;
    type SolveOptions = SolveOptions;
    type Target = step_world::Goal;

    fn name(&self) -> &str {
        &self.tasks.scenario
    }

    fn tasks(&self) -> &[Task] {
        &self.tasks.tasks
    }

    fn task_name<'t>(&self, task: &'t Task) -> &'t str {
        &task.name
    }

    fn task_description<'t>(&self, task: &'t Task) -> &'t str {
        &task.description
    }

    fn find_task(&self, name: &str) -> Result<&Task, ScenarioError> {
        self.tasks
            .get(name)
            .map_err(|e| ScenarioError::Task(e.to_string()))
    }

    fn goal_distance(&self, task: &Task, state: &State) -> u32 {
        task.distance(state)
    }

    fn distance(&self, a: &State, b: &State) -> u32 {
        step_world::distance(a, b)
    }

    fn target(&self, state: &State) -> Result<step_world::Goal, ScenarioError> {
        Ok(step_world::Goal::new(state))
    }

    fn target_distance(&self, target: &step_world::Goal, state: &State) -> u32 {
        target.distance(state)
    }

    fn step_text(&self, step: &StepAction) -> String {
        step.to_string()
    }

    fn parse_step(&self, text: &str) -> Result<StepAction, ScenarioError> {
        text.parse()
            .map_err(|e: step_world::WorldError| ScenarioError::Step(e.to_string()))
    }

    fn objects(&self) -> Vec<String> {
        BlockId::ALL
            .iter()
            .map(|b| b.number().to_string())
            .collect()
    }

    fn state_json(&self, state: &State) -> String {
        state.to_json_pretty()
    }

    fn read_state_json(&self, json: &str, history: &[StepAction]) -> Result<State, ScenarioError> {
        State::from_json(json)
            .map(|s| s.with_arms(Arms::after(history)))
            .map_err(|e| ScenarioError::State(e.to_string()))
    }

    fn state_compact(&self, state: &State) -> String {
        state.to_compact()
    }

    /// `N:` or `block N:` with N a number.
    fn is_compact_line(&self, line: &str) -> bool {
        let t = line.trim_start();
        let t = match t.get(..6) {
            Some(p) if p.eq_ignore_ascii_case("block ") => t[6..].trim_start(),
            _ => t,
        };
        let digits = t.chars().take_while(char::is_ascii_digit).count();
        digits > 0 && t[digits..].trim_start().starts_with(':')
    }

    fn read_state_compact(
        &self,
        lines: &str,
        history: &[StepAction],
    ) -> Result<State, ScenarioError> {
        State::from_compact(lines)
            .map(|s| s.with_arms(Arms::after(history)))
            .map_err(|e| ScenarioError::State(e.to_string()))
    }

    fn state_schema(&self) -> serde_json::Value {
        step_world::schema::state_schema()
    }

    fn same_objects(&self, a: &State, b: &State) -> bool {
        a.blocks == b.blocks
    }

    fn with_hidden_after(&self, state: &State, history: &[StepAction]) -> State {
        state.with_arms(Arms::after(history))
    }

    fn describe_change(&self, before: &State, after: &State) -> String {
        describe_change(before, after)
    }

    fn outcomes(&self, state: &State, step: &StepAction) -> Vec<(Self::Params, State)> {
        step_world::outcomes(state, step)
    }

    fn explain(&self, state: &State, step: &StepAction) -> Option<String> {
        step_world::rules::explain(state, step).map(|v| v.to_string())
    }

    fn best_outcome(&self, task: &Task, state: &State, step: &StepAction) -> Option<State> {
        best_outcome(&task.relabeled, state, step)
    }

    fn solve(
        &self,
        state: &State,
        task: &Task,
        options: &SolveOptions,
    ) -> Result<Solution<Self>, ScenarioError> {
        let plan = solve(state, &task.relabeled, options)
            .map_err(|e| ScenarioError::Unsolvable(e.to_string()))?;
        Ok(Solution {
            steps: plan.steps,
            params: plan.params,
            states: plan.states,
        })
    }

    fn solve_option_texts(&self, options: &SolveOptions) -> Vec<(String, String)> {
        vec![
            ("arms".to_string(), format!("{:?}", options.arms)),
            (
                "max_expansions".to_string(),
                options.max_expansions.to_string(),
            ),
        ]
    }

    fn prompt_sources(&self) -> Vec<(String, String)> {
        PROMPTS
            .iter()
            .map(|(n, s)| ((*n).to_string(), (*s).to_string()))
            .collect()
    }

    fn renderer(&self) -> &str {
        "blocks"
    }
}
