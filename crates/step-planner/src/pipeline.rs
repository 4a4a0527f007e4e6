//! The `llm` estimator family: STEP (paper §III) and the AntGPT-style baseline, for any
//! [`ChatModel`] behind a [`ModelRunner`].
//!
//! ```text
//!            ┌─ task_estimation ──────────────────────────────┐
//! hand-over ─┤                                                ├─▶ rollouts (≤ max_rollouts):
//!            └─ block_regions → 5 × block_question → state_format ┘   action_prediction
//!                                                                  → per action: propagation_describe
//!                                                                               → propagation_state
//!                                                                  → d_T, keep to the first minimum
//! ```
//!
//! Under the default [`Schedule::Concurrent`], task and state estimation run
//! concurrently, and so do the five block questions; the rest is a chain.
//! [`Schedule::Pipelined`] also starts the first rollout's action prediction, which needs
//! the task but no state, as soon as the task is known, alongside state estimation.
//! [`Schedule::Speculative`] also sends the propagation queries of a whole rollout at
//! once, along the states the world rules predict, and keeps each answer only where the
//! model's own state matched the guess. [`Schedule::Streaming`] also streams the later
//! rollouts' action predictions and starts propagating each step as soon as every sample
//! has written it ([`crate::stream`]). [`Schedule::Sequential`] is the paper's
//! one-call-at-a-time order. All give the same [`PlanResult`] for a model that answers
//! the same request the same way (the `sim` model, a cache); only the time, and for the
//! last three the number of calls, differ.
//!
//! [`Propagation`] and [`StateText`] are different: they change the queries, hence the
//! outputs, are off by default (the paper's two-step propagation of JSON states), and
//! are named in [`PlanResult::options`] when on. `fused` asks for the change and the
//! state in one answer per action, `batched` for every action's change and state in one
//! answer per rollout, `rule-guided` **\[ext\]** lets the world rules list the outcomes
//! and asks the model only to pick one (no call when there is one; a rejected action is
//! flagged without a call); `compact` writes states one line per block. Every query draws `n` samples and the runner's [`step_llm::Selection`]
//! keeps one; an answer that fails validation is asked again (`reask` times) with the
//! error appended to the conversation, then recorded as a [`StageFailure`] — never
//! replaced by a default.

use std::collections::BTreeMap;
use std::sync::Arc;

use futures_util::StreamExt;
use futures_util::future::{BoxFuture, join_all};
use futures_util::stream::FuturesUnordered;
use serde::Serialize;
use serde_json::json;
use step_llm::{ChatRequest, Delta, DeltaSink, Message, ModelRunner, Payload};
use step_world::rules::explain;
use step_world::{Arms, BlockId, State, StepAction, Task, TaskSet, outcomes, schema};

use crate::describe::describe_change;
use crate::error::{ParseError, PlannerError};
use crate::input::{Example, ExamplePool, HandOver};
use crate::parse::{
    parse_actions, parse_batched, parse_choice, parse_fused, parse_state_as, parse_task, parse_text,
};
use crate::prompts::Prompts;
use crate::result::{PlanResult, RolloutTrace, StageFailure};
use crate::rollout::{keep_until_first_min, params_between};
use crate::sim::{SIM_ENDPOINT, SimPayload};
use crate::stream::{AgreedSteps, Streamed};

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
}

/// How the state after each predicted action is asked for. Every mode but the paper's
/// [`Self::TwoStep`] changes the queries, hence the outputs, and is named in
/// [`PlanResult::options`]; all of them are off by default.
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

impl std::fmt::Display for Propagation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Propagation::TwoStep => "two-step",
            Propagation::Fused => "fused",
            Propagation::Batched => "batched",
            Propagation::RuleGuided => "rule-guided",
        })
    }
}

impl std::str::FromStr for Propagation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().replace('_', "-").as_str() {
            "two-step" => Ok(Propagation::TwoStep),
            "fused" => Ok(Propagation::Fused),
            "batched" => Ok(Propagation::Batched),
            "rule-guided" => Ok(Propagation::RuleGuided),
            other => Err(format!(
                "unknown propagation `{other}` (expected two-step, fused, batched or rule-guided)"
            )),
        }
    }
}

/// How states are written in prompts and asked for in answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StateText {
    /// The paper's pretty-printed JSON object; answers are requested with the strict
    /// JSON schema where the endpoint supports it.
    #[default]
    Json,
    /// **\[ext\]** [`State::to_compact`]: one line per block, about a third of the
    /// tokens of the pretty JSON. Answers are plain text (no JSON schema), so an
    /// endpoint's structured-output guarantee is given up for the shorter answer.
    Compact,
}

impl std::fmt::Display for StateText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StateText::Json => "json",
            StateText::Compact => "compact",
        })
    }
}

impl std::str::FromStr for StateText {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "json" => Ok(StateText::Json),
            "compact" => Ok(StateText::Compact),
            other => Err(format!(
                "unknown state text `{other}` (expected json or compact)"
            )),
        }
    }
}

impl StateText {
    /// `state` written in this form.
    pub fn render(self, state: &State) -> String {
        match self {
            StateText::Json => state.to_json_pretty(),
            StateText::Compact => state.to_compact(),
        }
    }
}

/// The order in which STEP's independent queries are sent. It never changes a
/// [`PlanResult`] (same requests, same answers), only how long a hand-over takes, so it is
/// not among [`PlanResult::options`].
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

impl Schedule {
    fn early_prediction(self) -> bool {
        matches!(
            self,
            Schedule::Pipelined | Schedule::Speculative | Schedule::Streaming
        )
    }

    fn speculative(self) -> bool {
        matches!(self, Schedule::Speculative | Schedule::Streaming)
    }
}

impl std::fmt::Display for Schedule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Schedule::Sequential => "sequential",
            Schedule::Concurrent => "concurrent",
            Schedule::Pipelined => "pipelined",
            Schedule::Speculative => "speculative",
            Schedule::Streaming => "streaming",
        })
    }
}

impl std::str::FromStr for Schedule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "sequential" => Ok(Schedule::Sequential),
            "concurrent" => Ok(Schedule::Concurrent),
            "pipelined" => Ok(Schedule::Pipelined),
            "speculative" => Ok(Schedule::Speculative),
            "streaming" => Ok(Schedule::Streaming),
            other => Err(format!(
                "unknown schedule `{other}` (expected sequential, concurrent, pipelined, \
                 speculative or streaming)"
            )),
        }
    }
}

/// Options of the `llm` pipeline. Every field except [`Self::schedule`] changes outputs
/// and is named in [`PlanResult::options`].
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
}

/// The per-stage token limits used when [`PipelineConfig::max_tokens`] is None.
pub const DEFAULT_MAX_TOKENS: [(&str, u32); 10] = [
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
];

/// The failure of a stage asked to take the ground truth from a hand-over that has none.
fn no_ground_truth(stage_name: &str) -> StageFailure {
    StageFailure {
        stage: stage_name.to_string(),
        error:
            "the ground truth was to be given (--gt-task / --gt-state), but this hand-over has none"
                .into(),
        raw_output: None,
        attempts: 0,
    }
}

fn default_max_tokens(stage_name: &str) -> u32 {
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
        }
    }
}

/// The `llm` estimator: prompts, a model runner, the tasks and the example pool.
#[derive(Clone)]
pub struct Pipeline {
    runner: ModelRunner,
    prompts: Arc<Prompts>,
    tasks: Arc<TaskSet>,
    pool: Arc<ExamplePool>,
    config: PipelineConfig,
}

struct Ask<'a, T> {
    stage: &'static str,
    message: Message,
    payload: SimPayload,
    schema: bool,
    parse: &'a (dyn Fn(&str) -> Result<T, ParseError> + Sync),
    /// Streams the answer here as it is generated (each attempt starts with a
    /// [`Delta::Restart`] after the first).
    sink: Option<DeltaSink<'a>>,
}

impl Pipeline {
    /// A pipeline.
    pub fn new(
        runner: ModelRunner,
        prompts: Arc<Prompts>,
        tasks: Arc<TaskSet>,
        pool: Arc<ExamplePool>,
        config: PipelineConfig,
    ) -> Self {
        Self {
            runner,
            prompts,
            tasks,
            pool,
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// The model runner (its recorder holds the call records).
    pub fn runner(&self) -> &ModelRunner {
        &self.runner
    }

    /// `simulated model` for the `sim` model, else the model id.
    pub fn label(&self) -> String {
        let id = self.runner.model().id();
        if id.endpoint == SIM_ENDPOINT {
            "simulated model".to_string()
        } else {
            id.to_string()
        }
    }

    /// Every option that changes the outputs of `method`.
    pub fn options(&self, method: &str) -> BTreeMap<String, String> {
        let c = &self.config;
        let mut o = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            o.insert(k.to_string(), v);
        };
        put("method", method.to_string());
        put("model", self.runner.model().id().to_string());
        put("selection", self.runner.selection().to_string());
        put("n", c.n.to_string());
        put(
            "temperature",
            c.temperature
                .map_or("default".to_string(), |t| t.to_string()),
        );
        put("reask", c.reask.to_string());
        put("task_examples", c.task_examples.to_string());
        put("action_examples", c.action_examples.to_string());
        put("prompts", self.prompts.digest().to_string());
        put(
            "max_tokens",
            c.max_tokens
                .map_or("per stage (defaults)".to_string(), |t| t.to_string()),
        );
        put("tasks", self.tasks.scenario.clone());
        // Named only when set, so results of the unablated method keep their options.
        if c.given_task {
            put("given_task", "ground truth".into());
        }
        if c.given_state && method == "step" {
            put("given_state", "ground truth".into());
        }
        put("example_pool", pool_digest(&self.pool));
        if method == "step" {
            put("max_rollouts", c.max_rollouts.to_string());
            put("state_examples", c.state_examples.to_string());
            put("propagation_examples", c.propagation_examples.to_string());
            put("early_stop", c.early_stop.to_string());
            // Named only when not the paper's, like the ablations above.
            if c.propagation != Propagation::TwoStep {
                put("propagation", c.propagation.to_string());
            }
            if c.state_text != StateText::Json {
                put("state_text", c.state_text.to_string());
            }
        }
        o
    }

    fn empty_result(&self, method: &str) -> PlanResult {
        PlanResult {
            method: method.to_string(),
            task: None,
            state: None,
            steps: Vec::new(),
            states: Vec::new(),
            params: Vec::new(),
            flags: Vec::new(),
            d_t: Vec::new(),
            rollouts: Vec::new(),
            failures: Vec::new(),
            options: self.options(method),
            label: self.label(),
        }
    }

    /// STEP on one hand-over. Stage failures are in [`PlanResult::failures`]; an `Err`
    /// only for a broken template.
    pub async fn run_step(&self, h: &HandOver) -> Result<PlanResult, PlannerError> {
        check_png(&h.image_png)?;
        let mut out = self.empty_result("step");
        let (task, state, first) = match self.config.schedule {
            Schedule::Sequential => {
                let task = self.estimate_task(h).await;
                let state = self.estimate_state(h).await;
                (task, state, None)
            }
            schedule if !schedule.early_prediction() => {
                let (task, state) = tokio::join!(self.estimate_task(h), self.estimate_state(h));
                (task, state, None)
            }
            _ => {
                // The first action prediction depends on the task and the hand-over
                // only, so it runs while the state is still being estimated.
                let task_then_actions = async {
                    let task = self.estimate_task(h).await;
                    let first = match &task {
                        Ok((Some(t), _)) if self.config.max_rollouts > 0 => {
                            Some(self.predict_actions(h, t, &h.actions, None).await)
                        }
                        _ => None,
                    };
                    (task, first)
                };
                let ((task, first), state) =
                    tokio::join!(task_then_actions, self.estimate_state(h));
                (task, state, first)
            }
        };
        let (task, mut f1) = task?;
        let (state, mut f2) = state?;
        out.failures.append(&mut f1);
        out.failures.append(&mut f2);
        out.task = task.as_ref().map(|t| t.name.clone());
        out.state = state;
        let (Some(task), Some(state)) = (task, state) else {
            return Ok(out);
        };
        // A template error in the early prediction surfaces where the sequential
        // schedule would meet it: at the first rollout.
        let first = first.transpose()?;
        self.rollouts(h, task, state, first, &mut out).await?;
        Ok(out)
    }

    /// The AntGPT-style baseline: task estimation, then one action prediction; no
    /// state, no assistance parameters.
    pub async fn run_baseline(&self, h: &HandOver) -> Result<PlanResult, PlannerError> {
        check_png(&h.image_png)?;
        let mut out = self.empty_result("baseline");
        let (task, mut f) = self.estimate_task(h).await?;
        out.failures.append(&mut f);
        let Some(task) = task else { return Ok(out) };
        out.task = Some(task.name.clone());
        match self.predict_actions(h, task, &h.actions, None).await? {
            Ok(steps) => {
                out.params = vec![None; steps.len()];
                out.steps = steps;
            }
            Err(fail) => out.failures.push(fail),
        }
        Ok(out)
    }

    async fn rollouts(
        &self,
        h: &HandOver,
        task: &Task,
        estimated: State,
        mut first: Option<Result<Vec<StepAction>, StageFailure>>,
        out: &mut PlanResult,
    ) -> Result<(), PlannerError> {
        let mut history = h.actions.clone();
        let mut current = estimated;
        out.states.push(current);
        out.d_t.push(task.distance(&current));
        // Speculative schedules: queries in flight or done, by request, across rollouts.
        let mut prefetch = Prefetch::default();
        for rollout in 0..self.config.max_rollouts {
            if task.distance(&current) == 0 {
                break;
            }
            // `first` is the prediction for the hand-over history, made early by the
            // pipelined schedule; it is exactly the request this iteration would send.
            // The previous rollout's propagations are of no use any more.
            prefetch.cancel_running();
            let early = match first.take() {
                Some(p) => Some(p),
                None => prefetch.take_prediction(&history).await.transpose()?,
            };
            let prediction = match early {
                Some(p) => p,
                None if self.config.schedule == Schedule::Streaming
                    && self.config.propagation != Propagation::Batched =>
                {
                    self.predict_streamed(h, task, &history, current, &mut prefetch)
                        .await?
                }
                None => self.predict_actions(h, task, &history, None).await?,
            };
            let predicted = match prediction {
                Ok(p) => p,
                Err(fail) => {
                    out.failures.push(fail);
                    break;
                }
            };
            let mut trace = RolloutTrace {
                history_len: history.len(),
                predicted: predicted.clone(),
                states: vec![current],
                descriptions: Vec::new(),
                d_t: vec![task.distance(&current)],
                kept: 0,
                stopped_early: false,
                rejected: Vec::new(),
            };
            let mut prop_history = history.clone();
            let mut failed = false;
            if self.config.schedule.speculative() && rollout + 1 < self.config.max_rollouts {
                self.speculate_next_rollout(h, task, &history, current, &predicted, &mut prefetch);
            }
            if self.config.propagation == Propagation::Batched {
                let batch = self.propagate_batched(h, task, &history, &current, &predicted);
                match prefetch.alongside(batch).await? {
                    Ok(list) => {
                        for p in list {
                            trace.descriptions.push(p.description);
                            trace.d_t.push(task.distance(&p.state));
                            trace.states.push(p.state);
                        }
                    }
                    Err(fail) => {
                        out.failures.push(fail);
                        failed = true;
                    }
                }
            }
            // Batched: nothing left to propagate one by one.
            let one_by_one: &[StepAction] = if self.config.propagation == Propagation::Batched {
                &[]
            } else {
                &predicted
            };
            for (j, action) in one_by_one.iter().enumerate() {
                if self.config.early_stop && trace.d_t.last() == Some(&0) {
                    trace.stopped_early = j < predicted.len();
                    break;
                }
                let before = trace.states.last().copied().unwrap_or(current);
                let answer = if self.config.schedule.speculative() {
                    let key = PropKey {
                        history: prop_history.clone(),
                        state: before,
                        action: *action,
                    };
                    if !prefetch.has(&key) {
                        // A wrong guess or the end of the guessed path: drop what is in
                        // flight and guess again from the model's state.
                        prefetch.cancel_running();
                        self.speculate(
                            h,
                            task,
                            &prop_history,
                            before,
                            &predicted[j..],
                            &mut prefetch,
                        );
                    }
                    match prefetch.take(&key).await {
                        Some(answer) => answer,
                        None => {
                            let ask = self.propagate(h, task, &prop_history, &before, action);
                            prefetch.alongside(ask).await
                        }
                    }
                } else {
                    self.propagate(h, task, &prop_history, &before, action)
                        .await
                };
                match answer? {
                    Ok(p) => {
                        if p.rejected {
                            trace.rejected.push(j);
                        }
                        trace.descriptions.push(p.description);
                        trace.d_t.push(task.distance(&p.state));
                        trace.states.push(p.state);
                        prop_history.push(*action);
                    }
                    Err(fail) => {
                        out.failures.push(fail);
                        failed = true;
                        break;
                    }
                }
            }
            // A failed propagation: the states so far are truncated as usual, and no
            // further rollout is attempted.
            let kept = keep_until_first_min(&trace.d_t);
            trace.kept = kept;
            for i in 0..kept {
                let (Some(step), Some(before), Some(after)) = (
                    predicted.get(i),
                    trace.states.get(i),
                    trace.states.get(i + 1),
                ) else {
                    break;
                };
                let params = params_between(before, step, after);
                if params.is_none() {
                    out.flags.push(out.steps.len());
                }
                out.steps.push(*step);
                out.params.push(params);
                out.states.push(*after);
                out.d_t.push(task.distance(after));
            }
            history.extend(predicted.iter().take(kept).copied());
            current = trace.states.get(kept).copied().unwrap_or(current);
            out.rollouts.push(trace);
            // A rollout that keeps nothing would repeat with identical inputs.
            if kept == 0 || failed {
                break;
            }
        }
        Ok(())
    }

    /// Propagation of `actions` from `state`, all put in flight at once in `prefetch`,
    /// along the guessed states ([`guess_state`]). With early stop the guessed path ends
    /// at the first guessed state at the goal (the sequential loop does not propagate
    /// from there; `state` itself is not one, the loop checked it).
    fn speculate<'a>(
        &'a self,
        h: &'a HandOver,
        task: &'a Task,
        history: &[StepAction],
        state: State,
        actions: &[StepAction],
        prefetch: &mut Prefetch<'a>,
    ) {
        let mut guess = Guess::new(history, state);
        for action in actions.iter().copied() {
            if !self.guess_next(h, task, &mut guess, action, prefetch) {
                break;
            }
        }
    }

    /// Speculative schedules: the next rollout's action prediction, put in flight now
    /// for the history the rules guess this rollout will keep — the prefix up to the
    /// first minimum of `d_T` along the guessed states — unless that rollout would not
    /// happen (nothing kept, or the goal reached). Used only if the history kept is
    /// exactly the guess.
    fn speculate_next_rollout<'a>(
        &'a self,
        h: &'a HandOver,
        task: &'a Task,
        history: &[StepAction],
        state: State,
        predicted: &[StepAction],
        prefetch: &mut Prefetch<'a>,
    ) {
        let mut d_t = vec![task.distance(&state)];
        let mut at = state;
        let mut hist = history.to_vec();
        for action in predicted {
            if self.config.early_stop && d_t.last() == Some(&0) {
                break;
            }
            at = guess_state(task, self.config.propagation, &hist, &at, action);
            hist.push(*action);
            d_t.push(task.distance(&at));
        }
        let kept = keep_until_first_min(&d_t);
        if kept == 0 || d_t.get(kept) == Some(&0) {
            return;
        }
        let mut next: Vec<StepAction> = history.to_vec();
        next.extend(predicted.iter().take(kept).copied());
        let asked = next.clone();
        prefetch.start_prediction(
            next,
            Box::pin(async move { self.predict_actions(h, task, &asked, None).await }),
        );
    }

    /// Puts the propagation of `action` from the guessed state in flight and advances
    /// the guess by the rules; false once the guessed path has ended.
    fn guess_next<'a>(
        &'a self,
        h: &'a HandOver,
        task: &'a Task,
        guess: &mut Guess,
        action: StepAction,
        prefetch: &mut Prefetch<'a>,
    ) -> bool {
        let Some(s) = guess.at else { return false };
        if self.config.early_stop && task.distance(&s) == 0 && guess.history.len() > guess.start {
            guess.at = None;
            return false;
        }
        let asked = guess.history.clone();
        let key = PropKey {
            history: asked.clone(),
            state: s,
            action,
        };
        prefetch.start(
            key,
            Box::pin(async move { self.propagate(h, task, &asked, &s, &action).await }),
        );
        guess.at = Some(guess_state(
            task,
            self.config.propagation,
            &guess.history,
            &s,
            &action,
        ));
        guess.history.push(action);
        true
    }

    /// An action prediction whose steps start propagating (into `prefetch`, along the
    /// guessed states from `state`) while it is still being generated.
    async fn predict_streamed<'a>(
        &'a self,
        h: &'a HandOver,
        task: &'a Task,
        history: &[StepAction],
        state: State,
        prefetch: &mut Prefetch<'a>,
    ) -> Result<Result<Vec<StepAction>, StageFailure>, PlannerError> {
        use std::future::Future;
        use std::task::Poll;
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let agreed = AgreedSteps::new(usize::try_from(self.config.n).unwrap_or(1), tx);
        let sink = move |d: Delta<'_>| agreed.push(d);
        let prediction = self.predict_actions(h, task, history, Some(&sink));
        let mut prediction = std::pin::pin!(prediction);
        let mut guess = Guess::new(history, state);
        enum Event<T> {
            Done(T),
            Announced(Streamed),
        }
        loop {
            let event = std::future::poll_fn(|cx| {
                if let Poll::Ready(p) = prediction.as_mut().poll(cx) {
                    return Poll::Ready(Event::Done(p));
                }
                prefetch.poll_running(cx);
                match rx.poll_recv(cx) {
                    Poll::Ready(Some(m)) => Poll::Ready(Event::Announced(m)),
                    _ => Poll::Pending,
                }
            })
            .await;
            match event {
                Event::Done(p) => {
                    // The steps not announced while streaming are sent now, as the
                    // speculative schedule sends a whole prediction's (the announced
                    // ones are in flight already: same keys).
                    if let Ok(Ok(steps)) = &p {
                        self.speculate(h, task, history, state, steps, prefetch);
                    }
                    return p;
                }
                Event::Announced(Streamed::Restart) => guess = Guess::new(history, state),
                Event::Announced(Streamed::Step(step)) => {
                    self.guess_next(h, task, &mut guess, step, prefetch);
                }
            }
        }
    }

    // ---- stages ------------------------------------------------------------------

    /// Task estimation: the task (validated against the task list) or failures.
    async fn estimate_task(
        &self,
        h: &HandOver,
    ) -> Result<(Option<&Task>, Vec<StageFailure>), PlannerError> {
        if self.config.given_task {
            return Ok(match &h.ground_truth {
                Some(gt) => (self.tasks.get(&gt.task).ok(), Vec::new()),
                None => (None, vec![no_ground_truth(stage::TASK_ESTIMATION)]),
            });
        }
        let names = self.tasks.names();
        let examples = self
            .pool
            .for_task_estimation(&names, self.config.task_examples);
        let mut images = BTreeMap::from([("current".to_string(), h.image_png.clone())]);
        for (i, e) in examples.iter().enumerate() {
            images.insert(format!("example_{i}"), e.image_png.clone());
        }
        let ctx = json!({
            "tasks": self.tasks.tasks.iter()
                .map(|t| json!({"name": t.name, "description": t.description}))
                .collect::<Vec<_>>(),
            "examples": examples.iter()
                .map(|e| json!({"actions": texts(&e.actions), "task": e.task}))
                .collect::<Vec<_>>(),
            "actions": texts(&h.actions),
        });
        let message = self.prompts.render("task_estimation.j2", &ctx, &images)?;
        let tasks = Arc::clone(&self.tasks);
        let parse = move |raw: &str| parse_task(&tasks, raw);
        let answer = self
            .ask(Ask {
                stage: stage::TASK_ESTIMATION,
                message,
                payload: SimPayload::TaskEstimation {
                    actions: h.actions.clone(),
                    truth: h.ground_truth.clone(),
                },
                schema: false,
                parse: &parse,
                sink: None,
            })
            .await;
        Ok(match answer {
            Ok(name) => (self.tasks.get(&name).ok(), Vec::new()),
            Err(f) => (None, vec![f]),
        })
    }

    /// State generation: regions, five concurrent block questions, JSON formatting.
    async fn estimate_state(
        &self,
        h: &HandOver,
    ) -> Result<(Option<State>, Vec<StageFailure>), PlannerError> {
        if self.config.given_state {
            return Ok(match &h.ground_truth {
                Some(gt) => (Some(gt.state), Vec::new()),
                None => (None, vec![no_ground_truth(stage::STATE_FORMAT)]),
            });
        }
        let examples = self.pool.for_state(self.config.state_examples);
        let mut images = BTreeMap::from([("current".to_string(), h.image_png.clone())]);
        for (i, e) in examples.iter().enumerate() {
            images.insert(format!("example_{i}"), e.image_png.clone());
        }
        let text = self.config.state_text;
        let ctx = json!({
            "compact": text == StateText::Compact,
            "examples": examples.iter()
                .map(|e| json!({"state_text": e.current_state().map(|s| text.render(s))}))
                .collect::<Vec<_>>(),
        });
        let message = self.prompts.render("block_regions.j2", &ctx, &images)?;
        let regions = match self
            .ask(Ask {
                stage: stage::BLOCK_REGIONS,
                message,
                payload: SimPayload::BlockRegions {
                    truth: h.ground_truth.clone(),
                },
                schema: false,
                parse: &parse_text,
                sink: None,
            })
            .await
        {
            Ok(r) => r,
            Err(f) => return Ok((None, vec![f])),
        };

        let current = BTreeMap::from([("current".to_string(), h.image_png.clone())]);
        let mut questions = Vec::new();
        for b in BlockId::ALL {
            let ctx = json!({"regions": regions, "block": b.number()});
            let message = self.prompts.render("block_question.j2", &ctx, &current)?;
            questions.push(self.ask(Ask {
                stage: stage::BLOCK_QUESTION,
                message,
                payload: SimPayload::BlockQuestion {
                    block: b,
                    regions: regions.clone(),
                    truth: h.ground_truth.clone(),
                },
                schema: false,
                parse: &parse_text,
                sink: None,
            }));
        }
        let answers = match self.config.schedule {
            Schedule::Concurrent
            | Schedule::Pipelined
            | Schedule::Speculative
            | Schedule::Streaming => join_all(questions).await,
            Schedule::Sequential => {
                let mut answers = Vec::with_capacity(questions.len());
                for q in questions {
                    answers.push(q.await);
                }
                answers
            }
        };
        let mut failures = Vec::new();
        let mut descriptions = Vec::new();
        for a in answers {
            match a {
                Ok(d) => descriptions.push(d),
                Err(f) => failures.push(f),
            }
        }
        if !failures.is_empty() {
            return Ok((None, failures));
        }
        let ctx = json!({
            "compact": text == StateText::Compact,
            "regions": regions,
            "blocks": descriptions.iter().enumerate()
                .map(|(i, d)| json!({"block": i + 1, "description": d}))
                .collect::<Vec<_>>(),
        });
        let message = self
            .prompts
            .render("state_format.j2", &ctx, &BTreeMap::new())?;
        let history = h.actions.clone();
        let parse = move |raw: &str| parse_state_as(raw, &history, text);
        let state = self
            .ask(Ask {
                stage: stage::STATE_FORMAT,
                message,
                payload: SimPayload::StateFormat {
                    descriptions,
                    truth: h.ground_truth.clone(),
                    text,
                },
                schema: text == StateText::Json,
                parse: &parse,
                sink: None,
            })
            .await;
        Ok(match state {
            Ok(s) => (Some(s), Vec::new()),
            Err(f) => (None, vec![f]),
        })
    }

    /// Action prediction for `task` after `history` (text only).
    async fn predict_actions(
        &self,
        h: &HandOver,
        task: &Task,
        history: &[StepAction],
        sink: Option<DeltaSink<'_>>,
    ) -> Result<Result<Vec<StepAction>, StageFailure>, PlannerError> {
        let examples = self.pool.for_task(&task.name, self.config.action_examples);
        let ctx = json!({
            "task": task.name,
            "examples": examples.iter()
                .map(|e| json!({"actions": texts(&e.actions), "remaining": texts(&e.remaining)}))
                .collect::<Vec<_>>(),
            "history": texts(history),
        });
        let message = self
            .prompts
            .render("action_prediction.j2", &ctx, &BTreeMap::new())?;
        let parse = |raw: &str| {
            let steps = parse_actions(raw)?;
            if steps.is_empty() {
                return Err(ParseError::Empty {
                    raw: raw.to_string(),
                });
            }
            Ok(steps)
        };
        Ok(self
            .ask(Ask {
                stage: stage::ACTION_PREDICTION,
                message,
                payload: SimPayload::ActionPrediction {
                    task: task.name.clone(),
                    history: history.to_vec(),
                    given: h.actions.len(),
                    truth: h.ground_truth.clone(),
                },
                schema: false,
                parse: &parse,
                sink,
            })
            .await)
    }

    /// One propagation step in the configured [`Propagation`] mode (not
    /// [`Propagation::Batched`], which [`Self::propagate_batched`] serves).
    async fn propagate(
        &self,
        h: &HandOver,
        task: &Task,
        history: &[StepAction],
        state: &State,
        action: &StepAction,
    ) -> Result<Result<Propagated, StageFailure>, PlannerError> {
        match self.config.propagation {
            Propagation::TwoStep | Propagation::Batched => {
                self.propagate_two_step(h, task, history, state, action)
                    .await
            }
            Propagation::Fused => self.propagate_fused(h, task, history, state, action).await,
            Propagation::RuleGuided => {
                self.propagate_by_rules(h, task, history, state, action)
                    .await
            }
        }
    }

    /// The context shared by the propagation prompts (with the next action, for the
    /// per-action queries).
    fn propagation_ctx(
        &self,
        task: &Task,
        history: &[StepAction],
        state: &State,
        action: Option<&StepAction>,
    ) -> serde_json::Value {
        let text = self.config.state_text;
        let examples: Vec<serde_json::Value> = self
            .pool
            .for_task(&task.name, self.config.propagation_examples)
            .iter()
            .filter_map(|e| transition_example(e, text))
            .collect();
        json!({
            "task": task.name,
            "compact": text == StateText::Compact,
            "examples": examples,
            "history": texts(history),
            "state_text": text.render(state),
            "action": action.map(ToString::to_string),
        })
    }

    /// The paper's propagation: the change in words, then the next state.
    async fn propagate_two_step(
        &self,
        h: &HandOver,
        task: &Task,
        history: &[StepAction],
        state: &State,
        action: &StepAction,
    ) -> Result<Result<Propagated, StageFailure>, PlannerError> {
        let text = self.config.state_text;
        let mut ctx = self.propagation_ctx(task, history, state, Some(action));
        let message = self
            .prompts
            .render("propagation_describe.j2", &ctx, &BTreeMap::new())?;
        let description = match self
            .ask(Ask {
                stage: stage::PROPAGATION_DESCRIBE,
                message,
                payload: SimPayload::Propagation {
                    history: history.to_vec(),
                    state: *state,
                    action: *action,
                    description: None,
                    truth: h.ground_truth.clone(),
                    text,
                },
                schema: false,
                parse: &parse_text,
                sink: None,
            })
            .await
        {
            Ok(d) => d,
            Err(f) => return Ok(Err(f)),
        };
        ctx["description"] = json!(description);
        let message = self
            .prompts
            .render("propagation_state.j2", &ctx, &BTreeMap::new())?;
        let mut after: Vec<StepAction> = history.to_vec();
        after.push(*action);
        let parse = move |raw: &str| parse_state_as(raw, &after, text);
        let next = self
            .ask(Ask {
                stage: stage::PROPAGATION_STATE,
                message,
                payload: SimPayload::Propagation {
                    history: history.to_vec(),
                    state: *state,
                    action: *action,
                    description: Some(description.clone()),
                    truth: h.ground_truth.clone(),
                    text,
                },
                schema: text == StateText::Json,
                parse: &parse,
                sink: None,
            })
            .await;
        Ok(next.map(|state| Propagated {
            description,
            state,
            rejected: false,
        }))
    }

    /// Fused propagation: the change and the next state in one answer.
    async fn propagate_fused(
        &self,
        h: &HandOver,
        task: &Task,
        history: &[StepAction],
        state: &State,
        action: &StepAction,
    ) -> Result<Result<Propagated, StageFailure>, PlannerError> {
        let text = self.config.state_text;
        let ctx = self.propagation_ctx(task, history, state, Some(action));
        let message = self
            .prompts
            .render("propagation_fused.j2", &ctx, &BTreeMap::new())?;
        let mut after: Vec<StepAction> = history.to_vec();
        after.push(*action);
        let parse = move |raw: &str| parse_fused(raw, &after, text);
        let answer = self
            .ask(Ask {
                stage: stage::PROPAGATION_FUSED,
                message,
                payload: SimPayload::PropagationFused {
                    history: history.to_vec(),
                    state: *state,
                    action: *action,
                    truth: h.ground_truth.clone(),
                    text,
                },
                // The answer is text around a state: no JSON schema.
                schema: false,
                parse: &parse,
                sink: None,
            })
            .await;
        Ok(answer.map(|(description, state)| Propagated {
            description,
            state,
            rejected: false,
        }))
    }

    /// Rule-guided propagation: the rules' outcomes of `action`; none → rejected without
    /// a call, one → taken without a call, several → the model picks one by number.
    async fn propagate_by_rules(
        &self,
        h: &HandOver,
        task: &Task,
        history: &[StepAction],
        state: &State,
        action: &StepAction,
    ) -> Result<Result<Propagated, StageFailure>, PlannerError> {
        let mut options: Vec<State> = Vec::new();
        for (_, next) in outcomes(state, action) {
            if !options.iter().any(|o| o.blocks == next.blocks) {
                options.push(next);
            }
        }
        let chosen = match options.as_slice() {
            [] => {
                let why = explain(state, action)
                    .map_or_else(|| "no outcome".to_string(), |v| v.to_string());
                return Ok(Ok(Propagated {
                    description: format!("rejected by the world rules: {why}"),
                    state: *state,
                    rejected: true,
                }));
            }
            [only] => *only,
            _ => {
                let mut ctx = self.propagation_ctx(task, history, state, Some(action));
                ctx["options"] = json!(
                    options
                        .iter()
                        .map(|o| json!({
                            "description": describe_change(state, o),
                            "changed": changed_lines(state, o),
                        }))
                        .collect::<Vec<_>>()
                );
                let message =
                    self.prompts
                        .render("propagation_choice.j2", &ctx, &BTreeMap::new())?;
                let count = options.len();
                let parse = move |raw: &str| parse_choice(raw, count);
                let answer = self
                    .ask(Ask {
                        stage: stage::PROPAGATION_CHOICE,
                        message,
                        payload: SimPayload::PropagationChoice {
                            history: history.to_vec(),
                            state: *state,
                            action: *action,
                            options: options.clone(),
                            truth: h.ground_truth.clone(),
                        },
                        schema: false,
                        parse: &parse,
                        sink: None,
                    })
                    .await;
                match answer {
                    Ok(i) => options.get(i).copied().unwrap_or(*state),
                    Err(f) => return Ok(Err(f)),
                }
            }
        };
        Ok(Ok(Propagated {
            description: describe_change(state, &chosen),
            state: chosen,
            rejected: false,
        }))
    }

    /// Batched propagation: every action of `actions` from `state` in one answer.
    async fn propagate_batched(
        &self,
        h: &HandOver,
        task: &Task,
        history: &[StepAction],
        state: &State,
        actions: &[StepAction],
    ) -> Result<Result<Vec<Propagated>, StageFailure>, PlannerError> {
        let text = self.config.state_text;
        let mut ctx = self.propagation_ctx(task, history, state, None);
        ctx["actions"] = json!(texts(actions));
        ctx["examples"] = json!(
            self.pool
                .for_task(&task.name, self.config.propagation_examples)
                .iter()
                .filter_map(|e| batch_example(e, text, BATCH_EXAMPLE_STEPS))
                .collect::<Vec<_>>()
        );
        let message = self
            .prompts
            .render("propagation_batched.j2", &ctx, &BTreeMap::new())?;
        let hist = history.to_vec();
        let acts = actions.to_vec();
        let parse = move |raw: &str| parse_batched(raw, &hist, &acts, text);
        let answer = self
            .ask(Ask {
                stage: stage::PROPAGATION_BATCHED,
                message,
                payload: SimPayload::PropagationBatched {
                    history: history.to_vec(),
                    state: *state,
                    actions: actions.to_vec(),
                    truth: h.ground_truth.clone(),
                    text,
                },
                schema: false,
                parse: &parse,
                sink: None,
            })
            .await;
        Ok(answer.map(|list| {
            list.into_iter()
                .map(|(description, state)| Propagated {
                    description,
                    state,
                    rejected: false,
                })
                .collect()
        }))
    }

    /// One query with re-asks. The rejected answer and the validation error are appended
    /// to the conversation for each re-ask.
    async fn ask<T: Serialize>(&self, q: Ask<'_, T>) -> Result<T, StageFailure> {
        let payload: Payload = Arc::new(q.payload);
        let mut messages = vec![q.message];
        let mut attempts = 0;
        loop {
            attempts += 1;
            let mut req = ChatRequest::new(q.stage, messages.clone())
                .with_n(self.config.n)
                .with_logprobs(true)
                .with_max_tokens(
                    self.config
                        .max_tokens
                        .unwrap_or_else(|| default_max_tokens(q.stage)),
                )
                .with_payload(Arc::clone(&payload));
            if let Some(t) = self.config.temperature {
                req = req.with_temperature(t);
            }
            if q.schema {
                req = req.with_json_schema("state", schema::state_schema());
            }
            let parse = q.parse;
            let normalise = |t: &str| parse(t).ok().and_then(|v| serde_json::to_string(&v).ok());
            let sent = match q.sink {
                Some(sink) => {
                    if attempts > 1 {
                        sink(Delta::Restart);
                    }
                    self.runner.run_streaming(&req, &normalise, sink).await
                }
                None => self.runner.run_with(&req, &normalise).await,
            };
            let completion = match sent {
                Ok(c) => c,
                Err(e) => {
                    return Err(StageFailure {
                        stage: q.stage.to_string(),
                        error: e.to_string(),
                        raw_output: None,
                        attempts,
                    });
                }
            };
            match parse(&completion.text) {
                Ok(v) => return Ok(v),
                Err(e) if attempts <= self.config.reask => {
                    messages.push(Message::assistant(completion.text.clone()));
                    messages.push(Message::user(format!(
                        "Your answer was rejected: {e}. Answer again, in exactly the requested format."
                    )));
                }
                Err(e) => {
                    return Err(StageFailure {
                        stage: q.stage.to_string(),
                        error: e.to_string(),
                        raw_output: Some(e.raw().to_string()),
                        attempts,
                    });
                }
            }
        }
    }
}

/// The PNG signature check: an image that is not a PNG is refused before any call.
fn check_png(png: &[u8]) -> Result<(), PlannerError> {
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    if png.starts_with(&SIGNATURE) {
        Ok(())
    } else {
        Err(PlannerError::BadImage {
            len: png.len(),
            head: hex::encode(png.get(..8).unwrap_or(png)),
        })
    }
}

/// One propagated action: the change in words and the next state.
#[derive(Debug, Clone)]
struct Propagated {
    description: String,
    state: State,
    /// Rule-guided propagation: the rules reject the action (no call was made; the
    /// state is unchanged).
    rejected: bool,
}

/// Transitions per batched-propagation example.
const BATCH_EXAMPLE_STEPS: usize = 3;

/// A propagation request: exactly what [`Pipeline::propagate`] is asked.
#[derive(Debug, Clone, PartialEq, Eq)]
struct PropKey {
    history: Vec<StepAction>,
    state: State,
    action: StepAction,
}

/// Where a guessed propagation path is: the history so far and the guessed state (None
/// once the path has ended).
struct Guess {
    start: usize,
    history: Vec<StepAction>,
    at: Option<State>,
}

impl Guess {
    fn new(history: &[StepAction], state: State) -> Self {
        Self {
            start: history.len(),
            history: history.to_vec(),
            at: Some(state),
        }
    }
}

enum Slot<T> {
    Running,
    Done(T),
}

/// Answers by request: those in flight and those done, not yet taken.
struct Pending<'a, K, V> {
    slots: Vec<(K, Slot<V>)>,
    running: FuturesUnordered<BoxFuture<'a, (K, V)>>,
}

impl<K, V> Default for Pending<'_, K, V> {
    fn default() -> Self {
        Self {
            slots: Vec::new(),
            running: FuturesUnordered::new(),
        }
    }
}

impl<'a, K: PartialEq + Clone + Send + 'a, V: 'a> Pending<'a, K, V> {
    fn has(&self, key: &K) -> bool {
        self.slots.iter().any(|(k, _)| k == key)
    }

    /// Puts `answer` in flight for `key`, unless it already is.
    fn start(&mut self, key: K, answer: BoxFuture<'a, V>) {
        if self.has(&key) {
            return;
        }
        self.slots.push((key.clone(), Slot::Running));
        self.running
            .push(Box::pin(async move { (key, answer.await) }));
    }

    /// Cancels what is still running (finished answers stay).
    fn cancel_running(&mut self) {
        self.running = FuturesUnordered::new();
        self.slots.retain(|(_, s)| matches!(s, Slot::Done(_)));
    }

    /// Drives the running calls; stores those that finish.
    fn poll_running(&mut self, cx: &mut std::task::Context<'_>) {
        while let std::task::Poll::Ready(Some((key, answer))) = self.running.poll_next_unpin(cx) {
            if let Some((_, slot)) = self.slots.iter_mut().find(|(k, _)| *k == key) {
                *slot = Slot::Done(answer);
            }
        }
    }

    fn is_done(&self, key: &K) -> bool {
        self.slots
            .iter()
            .any(|(k, s)| k == key && matches!(s, Slot::Done(_)))
    }

    /// Removes and returns the finished answer for `key`.
    fn take_done(&mut self, key: &K) -> Option<V> {
        let i = self
            .slots
            .iter()
            .position(|(k, s)| k == key && matches!(s, Slot::Done(_)))?;
        match self.slots.remove(i).1 {
            Slot::Done(v) => Some(v),
            Slot::Running => None,
        }
    }
}

/// Queries put in flight before the loop asks for them (speculative and streaming
/// schedules), by request: propagations, and the next rollout's action prediction (by
/// history). The loop takes an answer only for the request it would send itself, so a
/// prefetched answer is never used for anything else. Dropping it, or
/// [`Self::cancel_running`], cancels the calls still running: they leave no call record
/// (a real endpoint may still bill them).
#[derive(Default)]
struct Prefetch<'a> {
    propagations: Pending<'a, PropKey, Answer>,
    predictions: Pending<'a, Vec<StepAction>, Prediction>,
}

impl<'a> Prefetch<'a> {
    fn has(&self, key: &PropKey) -> bool {
        self.propagations.has(key)
    }

    /// Puts the propagation `answer` in flight for `key`, unless it already is.
    fn start(&mut self, key: PropKey, answer: BoxFuture<'a, Answer>) {
        self.propagations.start(key, answer);
    }

    /// Puts the action prediction after `history` in flight, unless it already is.
    fn start_prediction(&mut self, history: Vec<StepAction>, answer: BoxFuture<'a, Prediction>) {
        self.predictions.start(history, answer);
    }

    /// Cancels the propagations still running (finished answers and predictions stay).
    fn cancel_running(&mut self) {
        self.propagations.cancel_running();
    }

    /// Drives every running call; stores those that finish.
    fn poll_running(&mut self, cx: &mut std::task::Context<'_>) {
        self.propagations.poll_running(cx);
        self.predictions.poll_running(cx);
    }

    /// Drives every running call until `done` holds (or nothing runs any more).
    async fn drive_until(&mut self, done: impl Fn(&Self) -> bool) {
        std::future::poll_fn(|cx| {
            self.poll_running(cx);
            let idle = self.propagations.running.is_empty() && self.predictions.running.is_empty();
            if done(self) || idle {
                std::task::Poll::Ready(())
            } else {
                std::task::Poll::Pending
            }
        })
        .await;
    }

    /// Awaits `f` while driving the calls in flight.
    async fn alongside<F: std::future::Future>(&mut self, f: F) -> F::Output {
        let mut f = std::pin::pin!(f);
        std::future::poll_fn(|cx| {
            if let std::task::Poll::Ready(v) = f.as_mut().poll(cx) {
                return std::task::Poll::Ready(v);
            }
            self.poll_running(cx);
            std::task::Poll::Pending
        })
        .await
    }

    /// The propagation answer for `key`, waiting for it if it is running; None if it
    /// was never started (or was cancelled).
    async fn take(&mut self, key: &PropKey) -> Option<Answer> {
        if !self.propagations.has(key) {
            return None;
        }
        self.drive_until(|p| p.propagations.is_done(key)).await;
        self.propagations.take_done(key)
    }

    /// The prefetched action prediction after `history`, waiting for it if it is
    /// running; None if none was started.
    async fn take_prediction(&mut self, history: &[StepAction]) -> Option<Prediction> {
        let key = history.to_vec();
        if !self.predictions.has(&key) {
            return None;
        }
        self.drive_until(|p| p.predictions.is_done(&key)).await;
        self.predictions.take_done(&key)
    }
}

/// The outcome of one action-prediction query.
type Prediction = Result<Result<Vec<StepAction>, StageFailure>, PlannerError>;

/// The outcome of one propagation query.
type Answer = Result<Result<Propagated, StageFailure>, PlannerError>;

fn texts(steps: &[StepAction]) -> Vec<String> {
    steps.iter().map(ToString::to_string).collect()
}

fn transition_example(e: &Example, text: StateText) -> Option<serde_json::Value> {
    let (history, before, action, after) = e.first_transition()?;
    Some(json!({
        "history": texts(&history),
        "state_text": text.render(&before),
        "action": action.to_string(),
        "description": describe_change(&before, &after),
        "next_text": text.render(&after),
    }))
}

/// A batched-propagation example: the first `steps` future transitions of `e`.
fn batch_example(e: &Example, text: StateText, steps: usize) -> Option<serde_json::Value> {
    let k = e.actions.len();
    let before = e.states.get(k)?;
    let mut list = Vec::new();
    for (i, action) in e.remaining.iter().take(steps).enumerate() {
        let (Some(from), Some(to)) = (e.states.get(k + i), e.states.get(k + i + 1)) else {
            break;
        };
        list.push(json!({
            "action": action.to_string(),
            "description": describe_change(from, to),
            "next_text": text.render(to),
        }));
    }
    if list.is_empty() {
        return None;
    }
    Some(json!({
        "history": texts(&e.actions),
        "state_text": text.render(before),
        "steps": list,
    }))
}

/// The guess of the state the model gives after `action` (taken after `history`): the
/// outcome an optimal builder of the task would pick (the rule the simulated model
/// follows too), or, when the rules reject the action, the blocks unchanged (what a
/// model answers for an action that cannot be executed: "nothing changes"), with the
/// arms the parser gives a free-form answer ([`Arms::after`] the history) or, in
/// rule-guided propagation, the state exactly as it was. A guess only decides what is
/// sent early; an answer is used only for the request the loop itself would send.
fn guess_state(
    task: &Task,
    propagation: Propagation,
    history: &[StepAction],
    state: &State,
    action: &StepAction,
) -> State {
    match crate::sim::best_outcome(task, state, action) {
        Some(next) => next,
        None if propagation == Propagation::RuleGuided => *state,
        None => {
            let mut after = history.to_vec();
            after.push(*action);
            state.with_arms(Arms::after(&after))
        }
    }
}

/// The compact lines of the blocks `to` changes from `from`.
fn changed_lines(from: &State, to: &State) -> String {
    let all = to.to_compact();
    let before = from.to_compact();
    all.lines()
        .zip(before.lines())
        .filter(|(a, b)| a != b)
        .map(|(a, _)| a)
        .collect::<Vec<_>>()
        .join("; ")
}

fn pool_digest(pool: &ExamplePool) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for e in &pool.examples {
        h.update(e.id.as_bytes());
        h.update(b"\0");
        h.update(e.task.as_bytes());
        h.update(b"\0");
        h.update(e.actions.len().to_le_bytes());
        h.update(e.remaining.len().to_le_bytes());
    }
    format!(
        "{} examples, {}",
        pool.examples.len(),
        &hex::encode(h.finalize())[..12]
    )
}
