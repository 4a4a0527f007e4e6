//! # step-scenario: the scenario boundary
//!
//! STEP's method is not about blocks: it asks a model for a task, a state, the remaining
//! steps and the state after each, and measures the predicted states' distance to the
//! goal. Everything it needs to know about the world is the [`Scenario`] trait:
//!
//! * **tasks** with goals, and `d_T`, the goal distance invariant under the scenario's
//!   interchangeable objects ([`Scenario::goal_distance`]);
//! * **steps** (one action per arm) and their text forms ([`Scenario::step_text`],
//!   [`Scenario::parse_step`]);
//! * **states** as the model reads and writes them: the JSON view with its strict JSON
//!   Schema, a compact one-line-per-object form, the objects asked about one by one, the
//!   change between two states in words; the hidden part of a state (what the arms hold
//!   or have let go) recovered from the action history, as a model cannot see it;
//! * **rules**: [`Scenario::outcomes`] (every next state of a step, with the assistance
//!   parameters that lead to it), [`Scenario::explain`] (why a step cannot be done);
//! * the **symbolic planner** for the oracle and `hybrid`;
//! * the **prompt templates** and the renderer's name;
//! * **what the simulated model knows** (`sim` in step-planner): each object's
//!   attributes and the values they can show, reading a change in words back, `Tp`, the
//!   start the workstation description implies, random and idle steps (the last block
//!   of the trait).
//!
//! The planner works through this trait only. [`Blocks`] is the block world of the
//! paper, `step-world` behind the trait at its native speed; a scenario written as
//! data (a PDDL domain, a task file, a state view and prompts) is the other
//! implementation.

pub mod blocks;
pub mod conformance;
pub mod describe;
pub mod pddl;

use std::fmt::Debug;
use std::hash::Hash;

use serde::Serialize;
use serde::de::DeserializeOwned;

pub use blocks::Blocks;
pub use pddl::PddlWorld;

/// Why a scenario refused a text, a state or a plan. The message is written for the
/// model (it is shown in a re-ask) and for people; the caller keeps the raw answer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScenarioError {
    /// A step text that is not a step of this scenario.
    #[error("{0}")]
    Step(String),
    /// A state that is not a state of this scenario (a missing object, a bad value).
    #[error("{0}")]
    State(String),
    /// A task name that is not in the task file.
    #[error("{0}")]
    Task(String),
    /// The symbolic planner found no plan.
    #[error("{0}")]
    Unsolvable(String),
}

/// A plan of the symbolic planner: the steps, the assistance parameters of each and the
/// states from the start to the goal (one more than the steps).
#[derive(Debug, Clone, PartialEq)]
pub struct Solution<S: Scenario + ?Sized> {
    /// The steps.
    pub steps: Vec<S::Step>,
    /// The assistance parameters of each step.
    pub params: Vec<S::Params>,
    /// The start, then the state after each step.
    pub states: Vec<S::State>,
}

/// A world STEP can plan in. See the [crate docs](crate).
pub trait Scenario: Send + Sync + 'static {
    /// A workstation state: the objects, and the hidden part (the arms).
    type State: Clone
        + PartialEq
        + Eq
        + Ord
        + Hash
        + Debug
        + Send
        + Sync
        + Serialize
        + DeserializeOwned;
    /// One step: one action per arm.
    type Step: Clone + PartialEq + Eq + Hash + Debug + Send + Sync + Serialize + DeserializeOwned;
    /// The assistance parameters of one outcome of a step.
    type Params: Clone + PartialEq + Debug + Send + Sync + Serialize + DeserializeOwned;
    /// A task: a name, a description and a goal.
    type Task: Debug + Send + Sync;
    /// The symbolic planner's bounds.
    type SolveOptions: Clone + Debug + Default + Send + Sync;
    /// Any state as a target of the relabeling-invariant distance (the evaluation's
    /// final-state error to a recorded `S_n`), precomputed.
    type Target: Send + Sync;

    /// The scenario's name, as results name it (`blocks`).
    fn name(&self) -> &str;

    // --- tasks --------------------------------------------------------------------

    /// The tasks, in task-file order.
    fn tasks(&self) -> &[Self::Task];
    /// A task's name.
    fn task_name<'t>(&self, task: &'t Self::Task) -> &'t str;
    /// A task's one-line description.
    fn task_description<'t>(&self, task: &'t Self::Task) -> &'t str;
    /// The task called `name`, ignoring case and spacing; the error lists the names.
    fn find_task(&self, name: &str) -> Result<&Self::Task, ScenarioError>;
    /// `d_T`: the distance of `state` to the task's goal, minimised over the
    /// interchangeable objects' relabelings (0: the goal is met).
    fn goal_distance(&self, task: &Self::Task, state: &Self::State) -> u32;

    /// `d`: how many (object, attribute) values of the visible part differ, exact labels.
    fn distance(&self, a: &Self::State, b: &Self::State) -> u32;
    /// `state` as a target of [`Self::target_distance`]: the relabeling-invariant
    /// distance to it, precomputed.
    fn target(&self, state: &Self::State) -> Result<Self::Target, ScenarioError>;
    /// The distance of `state` to `target`, minimised over the interchangeable objects'
    /// relabelings (0: `state` is the target up to relabeling).
    fn target_distance(&self, target: &Self::Target, state: &Self::State) -> u32;

    /// The task names, in task-file order.
    fn task_names(&self) -> Vec<&str> {
        self.tasks().iter().map(|t| self.task_name(t)).collect()
    }

    // --- steps --------------------------------------------------------------------

    /// A step's text, as prompts and results write it.
    fn step_text(&self, step: &Self::Step) -> String;
    /// A step from its text.
    fn parse_step(&self, text: &str) -> Result<Self::Step, ScenarioError>;

    // --- states as the model reads and writes them --------------------------------

    /// The objects the per-object state questions ask about, as the prompts name them,
    /// in order.
    fn objects(&self) -> Vec<String>;
    /// A state's visible part as the model reads it: pretty JSON.
    fn state_json(&self, state: &Self::State) -> String;
    /// A state from its JSON view; the hidden part follows from `history` (the steps
    /// done so far), as a model cannot see it.
    fn read_state_json(
        &self,
        json: &str,
        history: &[Self::Step],
    ) -> Result<Self::State, ScenarioError>;
    /// A state's visible part in the compact form: one line per object.
    fn state_compact(&self, state: &Self::State) -> String;
    /// Whether `line` is a line of the compact form (a lead-in sentence is not).
    fn is_compact_line(&self, line: &str) -> bool;
    /// A state from compact lines, the hidden part from `history`.
    fn read_state_compact(
        &self,
        lines: &str,
        history: &[Self::Step],
    ) -> Result<Self::State, ScenarioError>;
    /// The JSON Schema of the JSON view, in OpenAI's strict structured-output form.
    fn state_schema(&self) -> serde_json::Value;
    /// Whether two states agree on every object (the hidden part may differ).
    fn same_objects(&self, a: &Self::State, b: &Self::State) -> bool;
    /// `state`'s objects with the hidden part that `history` implies.
    fn with_hidden_after(&self, state: &Self::State, history: &[Self::Step]) -> Self::State;
    /// What changes from `before` to `after`, in words.
    fn describe_change(&self, before: &Self::State, after: &Self::State) -> String;

    /// The compact lines of the objects that change from `before` to `after`, joined
    /// with `; `.
    fn changed_lines(&self, before: &Self::State, after: &Self::State) -> String {
        let all = self.state_compact(after);
        let old = self.state_compact(before);
        all.lines()
            .zip(old.lines())
            .filter(|(a, b)| a != b)
            .map(|(a, _)| a)
            .collect::<Vec<_>>()
            .join("; ")
    }

    // --- rules --------------------------------------------------------------------

    /// Every outcome of `step` from `state`: the assistance parameters and the next
    /// state. Empty: the step cannot be done.
    fn outcomes(&self, state: &Self::State, step: &Self::Step) -> Vec<(Self::Params, Self::State)>;
    /// Why `step` cannot be done from `state`, in the rules' words (None: it can, or
    /// the rules name no single reason).
    fn explain(&self, state: &Self::State, step: &Self::Step) -> Option<String>;
    /// The assistance parameters of a step for a person to read (`step plan`), one line
    /// per arm that takes any.
    fn params_lines(&self, params: &Self::Params) -> Vec<String>;
    /// The outcome of `step` from `state` nearest to the task's goal (a guess of where
    /// a model's propagation goes; None when the step cannot be done).
    fn best_outcome(
        &self,
        task: &Self::Task,
        state: &Self::State,
        step: &Self::Step,
    ) -> Option<Self::State>;

    // --- the symbolic planner -----------------------------------------------------

    /// An optimal plan from `state` to the task's goal (any relabeling).
    fn solve(
        &self,
        state: &Self::State,
        task: &Self::Task,
        options: &Self::SolveOptions,
    ) -> Result<Solution<Self>, ScenarioError>;
    /// The bounds as results name them, e.g. `("arms", "Two")`.
    fn solve_option_texts(&self, options: &Self::SolveOptions) -> Vec<(String, String)>;

    // --- prompts and images -------------------------------------------------------

    /// The prompt templates, by file name.
    fn prompt_sources(&self) -> Vec<(String, String)>;
    /// The renderer that draws this scenario's images (`blocks`, `stacks`).
    fn renderer(&self) -> &str;

    // --- what the simulated model knows ---
    //
    // The simulated model `sim` (step-planner) answers only from its request; these
    // methods are the world knowledge it answers with: each object's attributes and the
    // values they can show (misperception and drift replace a value by another), the
    // start the workstation description implies (the action log is replayed from it),
    // the steps it can hallucinate, and reading its own change descriptions back. An
    // object is named by its index in [`Scenario::objects`].

    /// The attributes of object `object`, in the order its answers give them.
    fn object_attributes(&self, object: usize) -> Vec<String>;
    /// Object `object`'s attribute values in `state`, in [`Scenario::object_attributes`]
    /// order (empty: no such object).
    fn object_values(&self, state: &Self::State, object: usize) -> Vec<String>;
    /// Every value `attribute` of object `object` can show, in a fixed order; a state's
    /// value is one of them.
    fn attribute_values(&self, object: usize, attribute: &str) -> Vec<String>;
    /// `state` with `attribute` of object `object` set to `value`, nothing else changed
    /// and nothing checked against the rules (a misperceived state need not be legal);
    /// None if `value` is not a value of that attribute.
    fn with_value(
        &self,
        state: &Self::State,
        object: usize,
        attribute: &str,
        value: &str,
    ) -> Option<Self::State>;
    /// Object `object`'s key in the JSON view (`block 1`).
    fn object_key(&self, object: usize) -> String;
    /// Object `object`'s key in the compact form (the JSON key unless said otherwise).
    fn compact_key(&self, object: usize) -> String {
        self.object_key(object)
    }
    /// The state [`Scenario::describe_change`]'s text `description` leads to from
    /// `before` (the hidden part as in `before`); None if the text is not of that form.
    fn read_change(&self, before: &Self::State, description: &str) -> Option<Self::State>;
    /// Whether `task` is still possible from `state` (`T ∈ Tp(S)`).
    fn task_consistent(&self, task: &Self::Task, state: &Self::State) -> bool;
    /// The start the prompts' workstation description implies (the block world: every
    /// block lying on its face on the table; a PDDL scenario: its problem's `:init`).
    fn described_start(&self) -> Self::State;
    /// Some step of the scenario, drawn from `rng` (a hallucinated step).
    fn random_step(&self, rng: &mut dyn rand::RngCore) -> Self::Step;
    /// The step in which every arm does nothing, if the scenario has one.
    fn idle_step(&self) -> Option<Self::Step> {
        None
    }
    /// `step` one arm at a time (each arm's action with the others doing nothing), for
    /// replaying a step that cannot be done whole; empty when the scenario cannot split
    /// a step (the default).
    fn single_arm_steps(&self, _step: &Self::Step) -> Vec<Self::Step> {
        Vec::new()
    }
    /// What the action history settles about a perceived state, as a model reading the
    /// log could work out. The default: the hidden part only
    /// ([`Scenario::with_hidden_after`]).
    fn settle_by_history(&self, seen: &Self::State, history: &[Self::Step]) -> Self::State {
        self.with_hidden_after(seen, history)
    }
    /// The attributes of object `object` that drift in a propagated state (every one
    /// unless said otherwise).
    fn drifting_attributes(&self, object: usize) -> Vec<String> {
        self.object_attributes(object)
    }
    /// Where each object is in an image of `state`, one line per object (the answer to
    /// the regions question). The default names a fixed region per object, in order, as
    /// nothing of a scene's layout is known generically.
    fn scene_regions(&self, state: &Self::State) -> String {
        let _ = state;
        (0..self.objects().len())
            .map(|i| {
                let region = REGIONS.get(i % REGIONS.len()).copied().unwrap_or("center");
                format!("{}: {region}", self.object_key(i))
            })
            .collect::<Vec<_>>()
            .join("\n")
    }
    /// The symbolic planner's bounds when a simulated model plans (the default bounds
    /// unless said otherwise).
    fn sim_solve_options(&self) -> Self::SolveOptions {
        Self::SolveOptions::default()
    }
}

/// The nine image regions a regions answer names, in the order
/// [`Scenario::scene_regions`] gives them out by default.
pub const REGIONS: [&str; 9] = [
    "center left",
    "bottom center",
    "center right",
    "top left",
    "top right",
    "center",
    "bottom left",
    "bottom right",
    "top center",
];
