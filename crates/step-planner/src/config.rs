//! The options of the `llm` pipeline: which queries it sends ([`Propagation`],
//! [`StateText`], the ablations), in which order ([`Schedule`]), and with which token
//! budgets ([`DEFAULT_MAX_TOKENS`]). Every option except the schedule changes outputs and
//! is named in [`crate::PlanResult::options`].

use serde::Serialize;
use step_scenario::Scenario;

use crate::text_enum;

/// Stage labels (the `stage` of every request and call record).
pub mod stage {
    /// Task estimation.
    pub const TASK_ESTIMATION: &str = "task_estimation";
    /// State generation (a): block regions in the image.
    pub const BLOCK_REGIONS: &str = "block_regions";
    /// State generation (b): one block's attributes.
    pub const BLOCK_QUESTION: &str = "block_question";
    /// State generation (c): the JSON state.
    pub const STATE_FORMAT: &str = "state_format";
    /// Action prediction.
    pub const ACTION_PREDICTION: &str = "action_prediction";
    /// State propagation (a): the change in words.
    pub const PROPAGATION_DESCRIBE: &str = "propagation_describe";
    /// State propagation (b): the next JSON state.
    pub const PROPAGATION_STATE: &str = "propagation_state";
    /// Fused propagation **\[ext\]**: the change and the next state in one answer.
    pub const PROPAGATION_FUSED: &str = "propagation_fused";
    /// Batched propagation **\[ext\]**: every predicted action's change and state.
    pub const PROPAGATION_BATCHED: &str = "propagation_batched";
    /// Rule-guided propagation **\[ext\]**: one of the rules' outcomes, by number.
    pub const PROPAGATION_CHOICE: &str = "propagation_choice";
    /// `step-verified` **\[ext\]**: the corrective re-ask after a step the rules reject.
    pub const ACTION_CORRECTION: &str = "action_correction";
    /// `hybrid` **\[ext\]**: the symbolic planner from the estimated state (no model
    /// call; a stage only so that an unsolvable estimate is a recorded failure).
    pub const SYMBOLIC_PLANNING: &str = "symbolic_planning";
    /// One-call state estimation **\[ext\]**: the state straight from the image.
    pub const STATE_DIRECT: &str = "state_direct";
}

/// How the state after each predicted action is asked for. Every mode but the paper's
/// [`Self::TwoStep`] changes the queries, hence the outputs, and is named in
/// [`crate::PlanResult::options`]; all of them are off by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Propagation {
    /// The paper's two queries per action: the change in words, then the next state
    /// given that description.
    #[default]
    TwoStep,
    /// **\[ext\]** One query per action whose answer holds both the change in words and
    /// the next state: half the round trips of [`Self::TwoStep`], the same information
    /// in the answer, but the model writes the state without having been shown its own
    /// description as a separate prompt.
    Fused,
    /// **\[ext\]** One query per rollout: every predicted action's change and state in
    /// one answer, each step starting from the previous one's state. One round trip per
    /// rollout; no early stop (everything is generated at once) and no re-ask of a
    /// single step: a malformed answer re-asks the whole batch, and a failed batch keeps
    /// no state of that rollout.
    Batched,
    /// **\[ext\]** The world rules list the states the action can reach
    /// ([`step_world::outcomes`]); the model only picks one by number (a few output
    /// tokens instead of a whole state). An action with one outcome needs no call at all;
    /// an action the rules reject is flagged at once, without a call (its state is
    /// left unchanged, so its assistance parameters are missing and it is flagged if it
    /// is kept). Every predicted state is therefore legal under the rules, which the
    /// paper's free-form propagation does not guarantee.
    RuleGuided,
}

text_enum!(Propagation, "propagation", {
    TwoStep => "two-step",
    Fused => "fused",
    Batched => "batched",
    RuleGuided => "rule-guided",
});

/// How states are written in prompts and asked for in answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StateText {
    /// The paper's pretty-printed JSON object; answers are requested with the strict
    /// JSON schema where the endpoint supports it.
    #[default]
    Json,
    /// **\[ext\]** [`step_scenario::Scenario::state_compact`]: one line per object, about a third of the
    /// tokens of the pretty JSON. Answers are plain text (no JSON schema), so an
    /// endpoint's structured-output guarantee is given up for the shorter answer.
    Compact,
}

text_enum!(StateText, "state text", { Json => "json", Compact => "compact" });

impl StateText {
    /// `state` written in this form.
    pub fn render<S: Scenario>(self, scn: &S, state: &S::State) -> String {
        match self {
            StateText::Json => scn.state_json(state),
            StateText::Compact => scn.state_compact(state),
        }
    }
}

/// How the current state is estimated from the image. [`Self::OneCall`] changes the
/// queries, hence the outputs, is off by default and is named in
/// [`crate::PlanResult::options`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StateEstimation {
    /// The paper's chain of thought: the blocks' regions, then the five block questions
    /// (concurrently), then the JSON state — three calls on the chain.
    #[default]
    Chain,
    /// **\[ext\]** One call: the state straight from the image (with the same example
    /// images and states as the regions query). One round trip instead of three, but
    /// the model no longer reasons block by block before it writes the state.
    OneCall,
}

text_enum!(StateEstimation, "state estimation", {
    Chain => "chain",
    OneCall => "one-call",
});

/// The order in which STEP's independent queries are sent. It never changes a
/// [`crate::PlanResult`] (same requests, same answers), only how long a hand-over takes, so it is
/// not among [`crate::PlanResult::options`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// The paper's order, one call at a time: task estimation; then state estimation
    /// (regions, the five block questions one after another, the JSON state); then the
    /// rollouts of action prediction and propagation.
    Sequential,
    /// Independent queries in flight together: task estimation ∥ state estimation, and
    /// the five block questions together. The same requests as [`Self::Sequential`].
    #[default]
    Concurrent,
    /// [`Self::Concurrent`], and the first action prediction starts as soon as the task
    /// is known (it needs no state), alongside state estimation. If state estimation
    /// then fails, or the estimated state is already the goal, that prediction is
    /// discarded unused: one call more than the other schedules, the same result.
    Pipelined,
    /// [`Self::Pipelined`], and propagation is speculative: for the actions still to
    /// propagate, the states the world rules predict (the outcome closest to the goal;
    /// the state unchanged for an action the rules reject) are guessed and every
    /// propagation query along that path is sent at once; an
    /// answer is kept only if the state it was asked about is the state the model
    /// actually predicted, i.e. exactly the request the sequential schedule would send.
    /// From the first wrong guess on, the path is guessed again from the model's state.
    /// The next rollout's action prediction is sent at the same time, for the history
    /// the guessed states would keep (used only if the kept history is exactly that).
    /// Answers after a wrong guess are paid for and discarded; a rollout's propagation
    /// takes about two round trips when the guesses hold.
    Speculative,
    /// [`Self::Speculative`], and the action predictions made during the rollouts are
    /// streamed: as soon as every sample has completed the same next step
    /// ([`crate::stream`]), that step's propagation is sent, along the guessed states,
    /// while the model is still generating the later steps. (The first rollout's
    /// prediction is made early, during state estimation, so there is no state to
    /// propagate from while it streams.)
    Streaming,
}

text_enum!(Schedule, "schedule", {
    Sequential => "sequential",
    Concurrent => "concurrent",
    Pipelined => "pipelined",
    Speculative => "speculative",
    Streaming => "streaming",
});

impl Schedule {
    pub(crate) fn early_prediction(self) -> bool {
        matches!(
            self,
            Schedule::Pipelined | Schedule::Speculative | Schedule::Streaming
        )
    }

    pub(crate) fn speculative(self) -> bool {
        matches!(self, Schedule::Speculative | Schedule::Streaming)
    }
}

/// Options of the `llm` pipeline. Every field except [`Self::schedule`] changes outputs
/// and is named in [`crate::PlanResult::options`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PipelineConfig {
    /// Samples per query (paper: 5).
    pub n: u32,
    /// Sampling temperature (None: the endpoint's default).
    pub temperature: Option<f32>,
    /// Re-asks after a rejected answer (with the validation error appended).
    pub reask: u32,
    /// Rollouts of action prediction + propagation (paper: `max_rollout`, default 3).
    pub max_rollouts: u32,
    /// Task-estimation examples, round-robin across tasks (default 8: one per task).
    pub task_examples: usize,
    /// Example images (with their JSON state) in the block-region query.
    pub state_examples: usize,
    /// `performed -> future` examples of the estimated task for action prediction.
    pub action_examples: usize,
    /// Transition examples of the estimated task for state propagation.
    pub propagation_examples: usize,
    /// Stop propagating at the first predicted state with `d_T = 0` (identical results:
    /// truncation keeps nothing after the first minimum; saves calls).
    pub early_stop: bool,
    /// One token limit for every query instead of the per-stage defaults
    /// ([`DEFAULT_MAX_TOKENS`]); reasoning models count their reasoning against it.
    pub max_tokens: Option<u32>,
    /// The order of the queries (time only; outputs are identical).
    pub schedule: Schedule,
    /// Ablation **\[ext\]**: take the task from the hand-over's ground truth instead of
    /// estimating it (`step eval --gt-task`), to isolate the later stages.
    pub given_task: bool,
    /// Ablation **\[ext\]**: take the current state from the ground truth instead of
    /// estimating it (`step eval --gt-state`).
    pub given_state: bool,
    /// How each predicted action's next state is asked for (default: the paper's
    /// two-step propagation).
    pub propagation: Propagation,
    /// How states are written in prompts and answers (default: the paper's JSON).
    pub state_text: StateText,
    /// How the current state is estimated (default: the paper's chain of questions).
    pub state_estimation: StateEstimation,
}

/// The per-stage token limits used when [`PipelineConfig::max_tokens`] is None.
pub const DEFAULT_MAX_TOKENS: [(&str, u32); 12] = [
    (stage::TASK_ESTIMATION, 20),
    (stage::BLOCK_REGIONS, 200),
    (stage::BLOCK_QUESTION, 120),
    (stage::STATE_FORMAT, 600),
    (stage::ACTION_PREDICTION, 800),
    (stage::PROPAGATION_DESCRIBE, 200),
    (stage::PROPAGATION_STATE, 600),
    (stage::PROPAGATION_FUSED, 800),
    (stage::PROPAGATION_BATCHED, 8000),
    (stage::PROPAGATION_CHOICE, 10),
    (stage::ACTION_CORRECTION, 800),
    (stage::STATE_DIRECT, 600),
];

pub(crate) fn default_max_tokens(stage_name: &str) -> u32 {
    DEFAULT_MAX_TOKENS
        .iter()
        .find(|(s, _)| *s == stage_name)
        .map_or(800, |(_, t)| *t)
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            n: 5,
            temperature: None,
            reask: 1,
            max_rollouts: 3,
            task_examples: 8,
            state_examples: 1,
            action_examples: 3,
            propagation_examples: 2,
            early_stop: true,
            max_tokens: None,
            schedule: Schedule::Concurrent,
            given_task: false,
            given_state: false,
            propagation: Propagation::TwoStep,
            state_text: StateText::Json,
            state_estimation: StateEstimation::Chain,
        }
    }
}
