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

mod prefetch;
mod stages;

use std::collections::BTreeMap;
use std::sync::Arc;

use step_llm::ModelRunner;
use step_world::{State, StepAction, Task, TaskSet};

use crate::config::{PipelineConfig, Propagation, Schedule, StateText};
use crate::error::PlannerError;
use crate::input::{ExamplePool, HandOver};
use crate::prompts::Prompts;
use crate::result::{FailureKind, PlanResult, RolloutTrace, StageFailure};
use crate::rollout::{keep_until_first_min, params_between};
use prefetch::{Prefetch, PropKey};

/// The `llm` estimator: prompts, a model runner, the tasks and the example pool.
#[derive(Clone)]
pub struct Pipeline {
    runner: ModelRunner,
    prompts: Arc<Prompts>,
    tasks: Arc<TaskSet>,
    pool: Arc<ExamplePool>,
    config: PipelineConfig,
    label: String,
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
        let label = runner.model().id().to_string();
        Self {
            runner,
            prompts,
            tasks,
            pool,
            config,
            label,
        }
    }

    /// Who made the figures, as results and reports name it (default: the model id).
    /// The caller says what the model is — a simulated model, say — the pipeline never
    /// asks.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }

    /// The configuration.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// The model runner (its recorder holds the call records).
    pub fn runner(&self) -> &ModelRunner {
        &self.runner
    }

    /// Who made the figures (see [`Self::with_label`]).
    pub fn label(&self) -> String {
        self.label.clone()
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
                            Some(self.predict_actions(t, &h.actions, None).await)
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
        match self.predict_actions(task, &h.actions, None).await? {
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
                    self.predict_streamed(task, &history, current, &mut prefetch)
                        .await?
                }
                None => self.predict_actions(task, &history, None).await?,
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
                self.speculate_next_rollout(task, &history, current, &predicted, &mut prefetch);
            }
            if self.config.propagation == Propagation::Batched {
                let batch = self.propagate_batched(task, &history, &current, &predicted);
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
                        self.speculate(task, &prop_history, before, &predicted[j..], &mut prefetch);
                    }
                    match prefetch.take(&key).await {
                        Some(answer) => answer,
                        None => {
                            let ask = self.propagate(task, &prop_history, &before, action);
                            prefetch.alongside(ask).await
                        }
                    }
                } else {
                    self.propagate(task, &prop_history, &before, action).await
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
}

/// The failure of a stage asked to take a given value (an ablation) from a hand-over
/// that has none.
pub(super) fn no_ground_truth(stage_name: &str) -> StageFailure {
    StageFailure {
        stage: stage_name.to_string(),
        error:
            "the ground truth was to be given (--gt-task / --gt-state), but this hand-over carries none"
                .into(),
        raw_output: None,
        asks: 0,
        kind: FailureKind::Input,
    }
}

/// The image gate: the hand-over image is decoded completely (header caps first) before
/// any call, so a truncated, corrupt or oversized image is never sent.
fn check_png(png: &[u8]) -> Result<(), PlannerError> {
    match step_io::decode_png(png) {
        Ok(_) => Ok(()),
        Err(reason) => Err(PlannerError::BadImage {
            reason: reason.to_string(),
            len: png.len(),
            head: hex::encode(png.get(..8).unwrap_or(png)),
        }),
    }
}

/// One propagated action: the change in words and the next state.
#[derive(Debug, Clone)]
pub(super) struct Propagated {
    pub(super) description: String,
    pub(super) state: State,
    /// Rule-guided propagation: the rules reject the action (no call was made; the
    /// state is unchanged).
    pub(super) rejected: bool,
}

pub(super) fn texts(steps: &[StepAction]) -> Vec<String> {
    steps.iter().map(ToString::to_string).collect()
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
