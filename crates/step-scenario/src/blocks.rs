//! The block world of the paper (`step-world`) behind the [`Scenario`] trait: five
//! interchangeable planks, four attributes each, two arms. Every method is a direct call
//! into `step-world`, so the block world keeps its native speed behind the boundary.

use std::sync::Arc;

use std::str::FromStr;

use rand::Rng;
use step_world::action::PlaceTarget;
use step_world::solver::{SolveOptions, best_outcome, solve};
use step_world::task::flat_start;
use step_world::{
    ArmAction, ArmMode, Arms, BlockId, BlockState, Location, Orientation, Side, SpecificLocation,
    State, StepAction, Task, TaskSet, TopFace,
};

use crate::describe::{describe_change, read_change};
use crate::{REGIONS, Scenario, ScenarioError, Solution};

/// A block's four attributes, in the order its answers give them.
const ATTRIBUTES: [&str; 4] = ["location", "orientation", "top_face", "specific_location"];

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

    fn params_lines(&self, params: &Self::Params) -> Vec<String> {
        params
            .given()
            .map(|(side, p)| format!("{side}: {p}"))
            .collect()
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

    // --- what the simulated model knows ---

    fn object_attributes(&self, _object: usize) -> Vec<String> {
        ATTRIBUTES.iter().map(|a| (*a).to_string()).collect()
    }

    fn object_values(&self, state: &State, object: usize) -> Vec<String> {
        let Some(&b) = BlockId::ALL.get(object) else {
            return Vec::new();
        };
        let bs = state.block(b);
        vec![
            bs.location.to_string(),
            bs.orientation.to_string(),
            bs.top_face.to_string(),
            bs.specific_location.to_string(),
        ]
    }

    /// The attribute's values in step-world's fixed order ([`Location::all`],
    /// [`Orientation::ALL`], …), the same for every block.
    fn attribute_values(&self, _object: usize, attribute: &str) -> Vec<String> {
        fn texts<T: ToString>(all: &[T]) -> Vec<String> {
            all.iter().map(ToString::to_string).collect()
        }
        match attribute {
            "location" => texts(&Location::all()),
            "orientation" => texts(Orientation::ALL),
            "top_face" => texts(TopFace::ALL),
            "specific_location" => texts(SpecificLocation::ALL),
            _ => Vec::new(),
        }
    }

    fn with_value(
        &self,
        state: &State,
        object: usize,
        attribute: &str,
        value: &str,
    ) -> Option<State> {
        let b = *BlockId::ALL.get(object)?;
        let mut next = *state;
        let bs = next.block_mut(b);
        match attribute {
            "location" => bs.location = Location::from_str(value).ok()?,
            "orientation" => bs.orientation = Orientation::from_str(value).ok()?,
            "top_face" => bs.top_face = TopFace::from_str(value).ok()?,
            "specific_location" => {
                bs.specific_location = SpecificLocation::from_str(value).ok()?;
            }
            _ => return None,
        }
        Some(next)
    }

    /// `block N`.
    fn object_key(&self, object: usize) -> String {
        format!("block {}", object + 1)
    }

    /// `N`.
    fn compact_key(&self, object: usize) -> String {
        (object + 1).to_string()
    }

    fn read_change(&self, before: &State, description: &str) -> Option<State> {
        read_change(before, description)
    }

    fn task_consistent(&self, task: &Task, state: &State) -> bool {
        task.relabeled.consistent(state)
    }

    /// Every block lying on its face on the table ([`flat_start`]).
    fn described_start(&self) -> State {
        flat_start()
    }

    /// One arm's action, any of [`ArmAction::all`], the other arm idle.
    fn random_step(&self, rng: &mut dyn rand::RngCore) -> StepAction {
        let all = ArmAction::all();
        let a = all
            .get(rng.random_range(0..all.len()))
            .copied()
            .unwrap_or(ArmAction::Idle);
        if rng.random_bool(0.5) {
            StepAction::new(a, ArmAction::Idle)
        } else {
            StepAction::new(ArmAction::Idle, a)
        }
    }

    fn idle_step(&self) -> Option<StepAction> {
        Some(StepAction::IDLE)
    }

    /// The left arm's action with the right idle, then the right's with the left idle
    /// (an arm that idles anyway gives no step).
    fn single_arm_steps(&self, step: &StepAction) -> Vec<StepAction> {
        [
            StepAction::new(step.left, ArmAction::Idle),
            StepAction::new(ArmAction::Idle, step.right),
        ]
        .into_iter()
        .filter(|s| *s != StepAction::IDLE)
        .collect()
    }

    /// A block the log shows held is in that gripper; a block's last placement verb
    /// fixes its orientation and, for a table placement, that it is on the table.
    fn settle_by_history(&self, seen: &State, history: &[StepAction]) -> State {
        let mut seen = *seen;
        let arms = Arms::after(history);
        for b in BlockId::ALL {
            let held_by = [Side::Left, Side::Right]
                .into_iter()
                .find(|side| arms.get(*side) == ArmMode::Holding(b));
            if let Some(side) = held_by {
                *seen.block_mut(b) = BlockState::held(side);
                continue;
            }
            let last = history
                .iter()
                .rev()
                .flat_map(|s| [s.left, s.right])
                .find(|a| a.block() == Some(b) && !matches!(a, ArmAction::Pick(_)));
            if let Some((_, orientation, target)) = last.and_then(ArmAction::placement) {
                let bs = seen.block_mut(b);
                bs.orientation = orientation;
                if target == PlaceTarget::Table {
                    bs.location = Location::Table;
                    bs.specific_location = SpecificLocation::Na;
                }
            }
        }
        seen
    }

    /// A block's location does not drift (a propagated block stays where the step put
    /// it); its orientation, top face and spot on its base do.
    fn drifting_attributes(&self, _object: usize) -> Vec<String> {
        ATTRIBUTES
            .iter()
            .skip(1)
            .map(|a| (*a).to_string())
            .collect()
    }

    /// A table block by a fixed region per block, a held block by its gripper, a placed
    /// one "on the structure".
    fn scene_regions(&self, state: &State) -> String {
        let mut lines = Vec::new();
        for (b, bs) in state.iter() {
            let r = match bs.location {
                Location::Gripper(side) => format!("in the {side} gripper"),
                Location::Table => REGIONS
                    .get(b.index())
                    .copied()
                    .unwrap_or("center")
                    .to_string(),
                Location::On(_) => "center, on the structure".to_string(),
            };
            lines.push(format!("block {b}: {r}"));
        }
        lines.join("\n")
    }

    /// At most 60 000 expansions: a model's plan is a quick one.
    fn sim_solve_options(&self) -> SolveOptions {
        SolveOptions {
            max_expansions: 60_000,
            ..SolveOptions::default()
        }
    }
}
