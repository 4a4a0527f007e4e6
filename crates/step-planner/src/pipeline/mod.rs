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
use step_scenario::{Blocks, Scenario};
use step_world::TaskSet;

use crate::config::{PipelineConfig, Propagation, Schedule, StateEstimation, StateText};
use crate::error::PlannerError;
use crate::events::PlanEvent;
use crate::events::PlanEventOf;
use crate::input::{ExamplePoolOf, HandOverOf};
use crate::prompts::Prompts;
use crate::result::{
    FailureKind, PlanResult, PlanResultOf, RolloutTrace, RolloutTraceOf, StageFailure, Verification,
};
use crate::rollout::{keep_until_first_min, params_between};
use prefetch::{Prefetch, PropKey};

/// The `llm` estimator: prompts, a model runner, the scenario (its tasks, rules and
/// text forms) and the example pool.
pub struct Pipeline<S: Scenario = Blocks> {
    runner: ModelRunner,
    prompts: Arc<Prompts>,
    scenario: Arc<S>,
    pool: Arc<ExamplePoolOf<S>>,
    config: PipelineConfig,
    label: String,
    events: Option<crate::events::PlanEventsOf<S>>,
}

impl<S: Scenario> Clone for Pipeline<S> {
    fn clone(&self) -> Self {
        Self {
            runner: self.runner.clone(),
            prompts: Arc::clone(&self.prompts),
            scenario: Arc::clone(&self.scenario),
            pool: Arc::clone(&self.pool),
            config: self.config.clone(),
            label: self.label.clone(),
            events: self.events.clone(),
        }
    }
}

impl Pipeline<Blocks> {
    /// A pipeline in the block world with `tasks`.
    pub fn new(
        runner: ModelRunner,
        prompts: Arc<Prompts>,
        tasks: Arc<TaskSet>,
        pool: Arc<ExamplePoolOf<Blocks>>,
        config: PipelineConfig,
    ) -> Self {
        Self::in_scenario(runner, prompts, Arc::new(Blocks::new(tasks)), pool, config)
    }
}

impl<S: Scenario> Pipeline<S> {
    /// A pipeline in `scenario`.
    pub fn in_scenario(
        runner: ModelRunner,
        prompts: Arc<Prompts>,
        scenario: Arc<S>,
        pool: Arc<ExamplePoolOf<S>>,
        config: PipelineConfig,
    ) -> Self {
        let label = runner.model().id().to_string();
        Self {
            runner,
            prompts,
            scenario,
            pool,
            config,
            label,
            events: None,
        }
    }

    /// The scenario.
    pub fn scenario(&self) -> &Arc<S> {
        &self.scenario
    }

    /// The same pipeline, reporting its progress to `events` (it changes no query and
    /// no result; see [`crate::events`]).
    pub fn with_events(mut self, events: crate::events::PlanEventsOf<S>) -> Self {
        self.events = Some(events);
        self
    }

    /// `d_T` of `state` under `task`.
    fn d(&self, task: &S::Task, state: &S::State) -> u32 {
        self.scenario.goal_distance(task, state)
    }

    /// The texts of `steps`.
    pub(super) fn texts(&self, steps: &[S::Step]) -> Vec<String> {
        steps.iter().map(|s| self.scenario.step_text(s)).collect()
    }

    fn emit(&self, event: impl FnOnce() -> PlanEventOf<S>) {
        if let Some(sink) = &self.events {
            sink.emit(event());
        }
    }

    /// Task estimation, reported when it is done.
    async fn estimate_task_reported(
        &self,
        h: &HandOverOf<S>,
    ) -> Result<(Option<&S::Task>, Vec<StageFailure>), PlannerError> {
        let out = self.estimate_task(h).await;
        if let Ok((task, failures)) = &out {
            self.emit(|| PlanEvent::TaskEstimated {
                task: task.map(|t| self.scenario.task_name(t).to_string()),
                failures: failures.clone(),
            });
        }
        out
    }

    /// State estimation, reported when it is done.
    async fn estimate_state_reported(
        &self,
        h: &HandOverOf<S>,
    ) -> Result<(Option<S::State>, Vec<StageFailure>), PlannerError> {
        let out = self.estimate_state(h).await;
        if let Ok((state, failures)) = &out {
            self.emit(|| PlanEvent::StateEstimated {
                state: state.clone(),
                failures: failures.clone(),
            });
        }
        out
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

    /// Reports the steps of the rollout in `trace` that are final, beyond the first
    /// `reported`, as [`PlanEvent::Step`]s numbered from `base` (the plan's steps before
    /// this rollout). A propagated step is final as soon as it lies before the first
    /// minimum of `d_T` seen so far: a later state can only move the first minimum
    /// further on, never back, so truncation keeps it whatever comes next. The steps up
    /// to the first state that gets closer to the goal than every state before it are
    /// thus reported while the rest of the rollout is still being propagated.
    fn report_final(
        &self,
        task: &S::Task,
        trace: &RolloutTraceOf<S>,
        reported: &mut usize,
        base: usize,
    ) {
        if self.events.is_none() {
            return;
        }
        let now = keep_until_first_min(&trace.d_t);
        for i in *reported..now {
            let (Some(step), Some(before), Some(after)) = (
                trace.predicted.get(i),
                trace.states.get(i),
                trace.states.get(i + 1),
            ) else {
                break;
            };
            let params = params_between(self.scenario.as_ref(), before, step, after);
            let flagged = params.is_none();
            self.emit(|| PlanEvent::Step {
                index: base + i,
                step: step.clone(),
                params,
                flagged,
                state: Some(after.clone()),
                d_t: Some(self.d(task, after)),
            });
            *reported = i + 1;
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
        put("tasks", self.scenario.name().to_string());
        // Named only when set, so results of the unablated method keep their options.
        if c.given_task {
            put("given_task", "ground truth".into());
        }
        let rollouts = method == "step" || method == "step-verified";
        let estimates_state = rollouts || method == "hybrid";
        if c.given_state && estimates_state {
            put("given_state", "ground truth".into());
        }
        put("example_pool", pool_digest(&self.pool));
        // Named only when not the paper's chain of questions.
        if estimates_state && !c.given_state && c.state_estimation != StateEstimation::Chain {
            put("state_estimation", c.state_estimation.to_string());
        }
        if method == "hybrid" {
            put("state_examples", c.state_examples.to_string());
            if c.state_text != StateText::Json {
                put("state_text", c.state_text.to_string());
            }
            let bounds = self
                .scenario
                .solve_option_texts(&S::SolveOptions::default())
                .into_iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect::<Vec<_>>()
                .join(", ");
            put("planner", format!("optimal A* ({bounds})"));
        }
        if method == "step-verified" {
            put(
                "verification",
                "world rules on the propagated states; one corrective re-ask".into(),
            );
        }
        if rollouts {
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

    fn empty_result(&self, method: &str) -> PlanResultOf<S> {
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
    pub async fn run_step(&self, h: &HandOverOf<S>) -> Result<PlanResultOf<S>, PlannerError> {
        self.run_rollouts(h, false).await
    }

    /// `step-verified` **\[ext\]**: STEP, and each predicted step is checked against
    /// the world rules from the state propagation has reached before it is propagated.
    /// The first rejected step of a rollout triggers one corrective re-ask (the
    /// violation shown, the remaining steps asked for from the state before it); a step
    /// of the answer the rules reject again ends the rollout's plan before it. Each
    /// rejection is in [`crate::RolloutTrace::verification`]; the re-ask is a call of
    /// stage [`stage::ACTION_CORRECTION`](crate::stage::ACTION_CORRECTION).
    pub async fn run_step_verified(
        &self,
        h: &HandOverOf<S>,
    ) -> Result<PlanResultOf<S>, PlannerError> {
        self.run_rollouts(h, true).await
    }

    /// `hybrid` **\[ext\]**: the paper's task estimation ∥ state estimation (the same
    /// queries as STEP's), then the optimal symbolic planner
    /// ([`step_world::solver::solve`], symmetry-aware like the oracle) from the
    /// estimated state to the estimated task's goal, with the assistance parameters of
    /// every step. An estimated state the planner cannot solve (illegal, or the goal
    /// unreachable from it) is a [`FailureKind::Unsolvable`] failure of stage
    /// [`stage::SYMBOLIC_PLANNING`](crate::stage::SYMBOLIC_PLANNING) that keeps the
    /// state and the reason; the plan is then empty, and says why.
    pub async fn run_hybrid(&self, h: &HandOverOf<S>) -> Result<PlanResultOf<S>, PlannerError> {
        check_png(&h.image_png)?;
        let mut out = self.empty_result("hybrid");
        let (task, state) = if self.config.schedule == Schedule::Sequential {
            let task = self.estimate_task_reported(h).await;
            (task, self.estimate_state_reported(h).await)
        } else {
            tokio::join!(
                self.estimate_task_reported(h),
                self.estimate_state_reported(h)
            )
        };
        let (task, mut f1) = task?;
        let (state, mut f2) = state?;
        out.failures.append(&mut f1);
        out.failures.append(&mut f2);
        out.task = task
            .as_ref()
            .map(|t| self.scenario.task_name(t).to_string());
        out.state = state.clone();
        let (Some(task), Some(state)) = (task, state) else {
            return Ok(out);
        };
        match self
            .scenario
            .solve(&state, task, &S::SolveOptions::default())
        {
            Ok(plan) => {
                out.d_t = plan.states.iter().map(|s| self.d(task, s)).collect();
                out.params = plan.params.into_iter().map(Some).collect();
                out.steps = plan.steps;
                out.states = plan.states;
                // The symbolic plan is final at once: every step is reported together.
                for (index, step) in out.steps.iter().enumerate() {
                    let after = out.states.get(index + 1).cloned();
                    self.emit(|| PlanEvent::Step {
                        index,
                        step: step.clone(),
                        params: out.params.get(index).cloned().flatten(),
                        flagged: false,
                        d_t: after.as_ref().map(|a| self.d(task, a)),
                        state: after,
                    });
                }
            }
            Err(e) => out.failures.push(StageFailure {
                stage: crate::config::stage::SYMBOLIC_PLANNING.to_string(),
                error: format!(
                    "no plan to {} from the estimated state: {e}",
                    self.scenario.task_name(task)
                ),
                raw_output: Some(self.scenario.state_json(&state)),
                asks: 0,
                kind: FailureKind::Unsolvable,
            }),
        }
        Ok(out)
    }

    async fn run_rollouts(
        &self,
        h: &HandOverOf<S>,
        verify: bool,
    ) -> Result<PlanResultOf<S>, PlannerError> {
        check_png(&h.image_png)?;
        let mut out = self.empty_result(if verify { "step-verified" } else { "step" });
        let (task, state, first) = match self.config.schedule {
            Schedule::Sequential => {
                let task = self.estimate_task_reported(h).await;
                let state = self.estimate_state_reported(h).await;
                (task, state, None)
            }
            schedule if !schedule.early_prediction() => {
                let (task, state) = tokio::join!(
                    self.estimate_task_reported(h),
                    self.estimate_state_reported(h)
                );
                (task, state, None)
            }
            _ => {
                // The first action prediction depends on the task and the hand-over
                // only, so it runs while the state is still being estimated.
                let task_then_actions = async {
                    let task = self.estimate_task_reported(h).await;
                    let first = match &task {
                        Ok((Some(t), _)) if self.config.max_rollouts > 0 => {
                            Some(self.predict_actions(t, &h.actions, None).await)
                        }
                        _ => None,
                    };
                    (task, first)
                };
                let ((task, first), state) =
                    tokio::join!(task_then_actions, self.estimate_state_reported(h));
                (task, state, first)
            }
        };
        let (task, mut f1) = task?;
        let (state, mut f2) = state?;
        out.failures.append(&mut f1);
        out.failures.append(&mut f2);
        out.task = task
            .as_ref()
            .map(|t| self.scenario.task_name(t).to_string());
        out.state = state.clone();
        let (Some(task), Some(state)) = (task, state) else {
            return Ok(out);
        };
        // A template error in the early prediction surfaces where the sequential
        // schedule would meet it: at the first rollout.
        let first = first.transpose()?;
        self.rollouts(h, task, state, first, verify, &mut out)
            .await?;
        Ok(out)
    }

    /// The AntGPT-style baseline: task estimation, then one action prediction; no
    /// state, no assistance parameters.
    pub async fn run_baseline(&self, h: &HandOverOf<S>) -> Result<PlanResultOf<S>, PlannerError> {
        check_png(&h.image_png)?;
        let mut out = self.empty_result("baseline");
        let (task, mut f) = self.estimate_task_reported(h).await?;
        out.failures.append(&mut f);
        let Some(task) = task else { return Ok(out) };
        out.task = Some(self.scenario.task_name(task).to_string());
        match self.predict_actions(task, &h.actions, None).await? {
            Ok(steps) => {
                for (index, step) in steps.iter().enumerate() {
                    self.emit(|| PlanEvent::Step {
                        index,
                        step: step.clone(),
                        params: None,
                        flagged: false,
                        state: None,
                        d_t: None,
                    });
                }
                out.params = vec![None; steps.len()];
                out.steps = steps;
            }
            Err(fail) => out.failures.push(fail),
        }
        Ok(out)
    }

    async fn rollouts(
        &self,
        h: &HandOverOf<S>,
        task: &S::Task,
        estimated: S::State,
        mut first: Option<Result<Vec<S::Step>, StageFailure>>,
        verify: bool,
        out: &mut PlanResultOf<S>,
    ) -> Result<(), PlannerError> {
        let mut history = h.actions.clone();
        let mut current = estimated;
        out.states.push(current.clone());
        out.d_t.push(self.d(task, &current));
        // Speculative schedules: queries in flight or done, by request, across rollouts.
        let mut prefetch = Prefetch::default();
        for rollout in 0..self.config.max_rollouts {
            if self.d(task, &current) == 0 {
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
                    self.predict_streamed(task, &history, current.clone(), &mut prefetch)
                        .await?
                }
                None => self.predict_actions(task, &history, None).await?,
            };
            let mut predicted = match prediction {
                Ok(p) => p,
                Err(fail) => {
                    out.failures.push(fail);
                    break;
                }
            };
            let mut trace = RolloutTrace {
                history_len: history.len(),
                predicted: predicted.clone(),
                states: vec![current.clone()],
                descriptions: Vec::new(),
                d_t: vec![self.d(task, &current)],
                kept: 0,
                stopped_early: false,
                rejected: Vec::new(),
                verification: Vec::new(),
            };
            let mut prop_history = history.clone();
            let mut failed = false;
            // `step-verified`: whether this rollout's one corrective re-ask is spent.
            let mut corrected = false;
            // Steps of this rollout already reported final (see `report_final`).
            let mut reported = 0;
            if self.config.schedule.speculative() && rollout + 1 < self.config.max_rollouts {
                self.speculate_next_rollout(
                    task,
                    &history,
                    current.clone(),
                    &predicted,
                    &mut prefetch,
                );
            }
            if self.config.propagation == Propagation::Batched {
                // Batched: the whole rollout in one answer; under verification, the
                // steps are checked along the batch's states, and a corrected
                // remainder is propagated in a second batch.
                let mut from = 0;
                loop {
                    let mut hist = history.clone();
                    hist.extend(predicted.iter().take(from).cloned());
                    let start = trace.states.last().cloned().unwrap_or(current.clone());
                    let rest = predicted.get(from..).unwrap_or_default();
                    let batch = self.propagate_batched(task, &hist, &start, rest);
                    match prefetch.alongside(batch).await? {
                        Ok(list) => {
                            for p in list {
                                trace.descriptions.push(p.description);
                                trace.d_t.push(self.d(task, &p.state));
                                trace.states.push(p.state);
                            }
                        }
                        Err(fail) => {
                            out.failures.push(fail);
                            failed = true;
                            break;
                        }
                    }
                    if !verify {
                        break;
                    }
                    let bad = (from..predicted.len()).find_map(|j| {
                        let (state, action) = (trace.states.get(j)?, predicted.get(j)?);
                        self.violation(state, action).map(|v| (j, state.clone(), v))
                    });
                    let Some((j, before, violation)) = bad else {
                        break;
                    };
                    trace.states.truncate(j + 1);
                    trace.d_t.truncate(j + 1);
                    trace.descriptions.truncate(j);
                    let mut hist = history.clone();
                    hist.extend(predicted.iter().take(j).cloned());
                    let verdict = self
                        .verify_reject(
                            task,
                            &hist,
                            &before,
                            j,
                            violation,
                            &mut predicted,
                            &mut corrected,
                            &mut trace,
                        )
                        .await?;
                    match verdict {
                        Verdict::Corrected => from = j,
                        Verdict::Cut => break,
                        Verdict::Failed(fail) => {
                            out.failures.push(fail);
                            failed = true;
                            break;
                        }
                    }
                }
                // Reported only once verification has settled the batch: a corrected
                // remainder replaces steps that a first batch had propagated.
                self.report_final(task, &trace, &mut reported, out.steps.len());
            }
            // Batched: nothing left to propagate one by one.
            let batched = self.config.propagation == Propagation::Batched;
            let mut j = 0;
            while let Some(action) = predicted.get(j).cloned().filter(|_| !batched) {
                if self.config.early_stop && trace.d_t.last() == Some(&0) {
                    trace.stopped_early = j < predicted.len();
                    break;
                }
                let before = trace.states.last().cloned().unwrap_or(current.clone());
                if verify && let Some(v) = self.violation(&before, &action) {
                    let verdict = self
                        .verify_reject(
                            task,
                            &prop_history,
                            &before,
                            j,
                            v,
                            &mut predicted,
                            &mut corrected,
                            &mut trace,
                        )
                        .await?;
                    match verdict {
                        // Check the corrected step `j` in turn.
                        Verdict::Corrected => continue,
                        Verdict::Cut => break,
                        Verdict::Failed(fail) => {
                            out.failures.push(fail);
                            failed = true;
                            break;
                        }
                    }
                }
                let answer = if self.config.schedule.speculative() {
                    let key = PropKey {
                        history: prop_history.clone(),
                        state: before.clone(),
                        action: action.clone(),
                    };
                    if !prefetch.has(&key) {
                        // A wrong guess or the end of the guessed path: drop what is in
                        // flight and guess again from the model's state.
                        prefetch.cancel_running();
                        let rest = predicted.get(j..).unwrap_or_default();
                        self.speculate(task, &prop_history, before.clone(), rest, &mut prefetch);
                    }
                    match prefetch.take(&key).await {
                        Some(answer) => answer,
                        None => {
                            let ask = self.propagate(task, &prop_history, &before, &action);
                            prefetch.alongside(ask).await
                        }
                    }
                } else {
                    self.propagate(task, &prop_history, &before, &action).await
                };
                match answer? {
                    Ok(p) => {
                        if p.rejected {
                            trace.rejected.push(j);
                        }
                        trace.descriptions.push(p.description);
                        trace.d_t.push(self.d(task, &p.state));
                        trace.states.push(p.state);
                        prop_history.push(action);
                        self.report_final(task, &trace, &mut reported, out.steps.len());
                    }
                    Err(fail) => {
                        out.failures.push(fail);
                        failed = true;
                        break;
                    }
                }
                j += 1;
            }
            // A failed propagation: the states so far are truncated as usual, and no
            // further rollout is attempted.
            let kept = keep_until_first_min(&trace.d_t);
            trace.kept = kept;
            self.report_final(task, &trace, &mut reported, out.steps.len());
            for i in 0..kept {
                let (Some(step), Some(before), Some(after)) = (
                    predicted.get(i),
                    trace.states.get(i),
                    trace.states.get(i + 1),
                ) else {
                    break;
                };
                let params = params_between(self.scenario.as_ref(), before, step, after);
                if params.is_none() {
                    out.flags.push(out.steps.len());
                }
                out.steps.push(step.clone());
                out.params.push(params);
                out.states.push(after.clone());
                out.d_t.push(self.d(task, after));
            }
            history.extend(predicted.iter().take(kept).cloned());
            current = trace.states.get(kept).cloned().unwrap_or(current);
            self.emit(|| PlanEvent::Rollout {
                index: out.rollouts.len(),
                trace: trace.clone(),
            });
            out.rollouts.push(trace);
            // A rollout that keeps nothing would repeat with identical inputs.
            if kept == 0 || failed {
                break;
            }
        }
        Ok(())
    }
}

/// What `step-verified` did about a rejected step.
enum Verdict {
    /// The corrective re-ask answered: the steps from the rejected one on are replaced.
    Corrected,
    /// The re-ask was spent already: the rollout's steps end before the rejected one.
    Cut,
    /// The corrective re-ask failed (its answer stayed invalid, or the call failed);
    /// the rollout's steps end before the rejected one.
    Failed(StageFailure),
}

impl<S: Scenario> Pipeline<S> {
    /// `step-verified`: the rules reject `predicted[j]` from `before` (reached after
    /// `history`) because of `violation`. The first time in a rollout, the model is
    /// asked once for the remaining steps from there; after that, the plan is cut.
    #[allow(clippy::too_many_arguments)]
    async fn verify_reject(
        &self,
        task: &S::Task,
        history: &[S::Step],
        before: &S::State,
        j: usize,
        violation: String,
        predicted: &mut Vec<S::Step>,
        corrected: &mut bool,
        trace: &mut RolloutTraceOf<S>,
    ) -> Result<Verdict, PlannerError> {
        let dropped: Vec<S::Step> = predicted.get(j..).unwrap_or_default().to_vec();
        let Some(action) = dropped.first().cloned() else {
            return Ok(Verdict::Cut);
        };
        let reasked = !*corrected;
        trace.verification.push(Verification {
            step: j,
            action: action.clone(),
            violation: violation.clone(),
            dropped,
            reasked,
        });
        predicted.truncate(j);
        if !reasked {
            trace.predicted = predicted.clone();
            return Ok(Verdict::Cut);
        }
        *corrected = true;
        let verdict = match self
            .correct_actions(task, history, before, &action, &violation)
            .await?
        {
            Ok(steps) => {
                predicted.extend(steps);
                Verdict::Corrected
            }
            Err(fail) => Verdict::Failed(fail),
        };
        trace.predicted = predicted.clone();
        Ok(verdict)
    }

    /// Why the world rules reject `action` from `state` (None: it has an outcome).
    fn violation(&self, state: &S::State, action: &S::Step) -> Option<String> {
        if !self.scenario.outcomes(state, action).is_empty() {
            return None;
        }
        Some(
            self.scenario
                .explain(state, action)
                .unwrap_or_else(|| "no outcome under the world rules".to_string()),
        )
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
pub(super) struct Propagated<St> {
    pub(super) description: String,
    pub(super) state: St,
    /// Rule-guided propagation: the rules reject the action (no call was made; the
    /// state is unchanged).
    pub(super) rejected: bool,
}

fn pool_digest<St, Sp>(pool: &crate::input::ExamplePool<St, Sp>) -> String {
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
