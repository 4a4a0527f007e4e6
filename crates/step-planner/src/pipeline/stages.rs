//! The STEP stages (paper §III) as queries: each renders its template, asks the model
//! (with re-asks on a rejected answer) and parses the answer. Task estimation and state
//! representation generation read the hand-over; action prediction and the propagation
//! modes read only what the rollout loop gives them.

use std::collections::BTreeMap;
use std::sync::Arc;

use futures_util::future::join_all;
use serde::Serialize;
use serde_json::json;
use step_llm::{ChatRequest, Delta, DeltaSink, Message};
use step_scenario::Scenario;

use super::{Pipeline, Propagated, no_ground_truth};
use crate::config::{Propagation, Schedule, StateEstimation, StateText, default_max_tokens, stage};
use crate::error::{ParseError, PlannerError};
use crate::input::{ExampleOf, HandOverOf};
use crate::parse::{
    parse_actions, parse_batched, parse_choice, parse_fused, parse_state_as, parse_task, parse_text,
};
use crate::result::{FailureKind, StageFailure};

/// One query: its stage label, the rendered prompt, whether the answer is a state (sent
/// with the state's JSON schema), the parser, and where to stream the answer.
pub(super) struct Ask<'a, T> {
    stage: &'static str,
    message: Message,
    schema: bool,
    parse: &'a (dyn Fn(&str) -> Result<T, ParseError> + Sync),
    /// Streams the answer here as it is generated (each attempt starts with a
    /// [`Delta::Restart`] after the first).
    sink: Option<DeltaSink<'a>>,
}

impl<S: Scenario> Pipeline<S> {
    /// Task estimation: the task (validated against the task list) or failures.
    pub(super) async fn estimate_task(
        &self,
        h: &HandOverOf<S>,
    ) -> Result<(Option<&S::Task>, Vec<StageFailure>), PlannerError> {
        let scn = self.scenario.as_ref();
        if self.config.given_task {
            return Ok(match &h.given_task {
                Some(name) => (scn.find_task(name).ok(), Vec::new()),
                None => (None, vec![no_ground_truth(stage::TASK_ESTIMATION)]),
            });
        }
        let names = scn.task_names();
        let examples = self
            .pool
            .for_task_estimation(&names, self.config.task_examples);
        let mut images = BTreeMap::from([("current".to_string(), h.image_png.clone())]);
        for (i, e) in examples.iter().enumerate() {
            images.insert(format!("example_{i}"), e.image_png.clone());
        }
        let ctx = json!({
            "tasks": scn.tasks().iter()
                .map(|t| json!({"name": scn.task_name(t), "description": scn.task_description(t)}))
                .collect::<Vec<_>>(),
            "examples": examples.iter()
                .map(|e| json!({"actions": self.texts(&e.actions), "task": e.task}))
                .collect::<Vec<_>>(),
            "actions": self.texts(&h.actions),
        });
        let message = self.prompts.render("task_estimation.j2", &ctx, &images)?;
        let tasks = Arc::clone(&self.scenario);
        let parse = move |raw: &str| parse_task(tasks.as_ref(), raw);
        let answer = self
            .ask(Ask {
                stage: stage::TASK_ESTIMATION,
                message,
                schema: false,
                parse: &parse,
                sink: None,
            })
            .await;
        Ok(match answer {
            Ok(name) => (scn.find_task(&name).ok(), Vec::new()),
            Err(f) => (None, vec![f]),
        })
    }

    /// State generation: regions, five concurrent block questions, JSON formatting.
    pub(super) async fn estimate_state(
        &self,
        h: &HandOverOf<S>,
    ) -> Result<(Option<S::State>, Vec<StageFailure>), PlannerError> {
        if self.config.given_state {
            return Ok(match &h.given_state {
                Some(state) => (Some(state.clone()), Vec::new()),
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
                .map(|e| json!({"state_text": e.current_state().map(|s| text.render(self.scenario.as_ref(), s))}))
                .collect::<Vec<_>>(),
        });
        if self.config.state_estimation == StateEstimation::OneCall {
            let message = self.prompts.render("state_direct.j2", &ctx, &images)?;
            let history = h.actions.clone();
            let scn = Arc::clone(&self.scenario);
            let parse = move |raw: &str| parse_state_as(scn.as_ref(), raw, &history, text);
            let state = self
                .ask(Ask {
                    stage: stage::STATE_DIRECT,
                    message,
                    schema: text == StateText::Json,
                    parse: &parse,
                    sink: None,
                })
                .await;
            return Ok(match state {
                Ok(s) => (Some(s), Vec::new()),
                Err(f) => (None, vec![f]),
            });
        }
        let message = self.prompts.render("block_regions.j2", &ctx, &images)?;
        let regions = match self
            .ask(Ask {
                stage: stage::BLOCK_REGIONS,
                message,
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
        for object in self.scenario.objects() {
            let ctx = json!({"regions": regions, "object": object});
            let message = self.prompts.render("block_question.j2", &ctx, &current)?;
            questions.push(self.ask(Ask {
                stage: stage::BLOCK_QUESTION,
                message,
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
            "objects": self.scenario.objects().iter().zip(&descriptions)
                .map(|(o, d)| json!({"object": o, "description": d}))
                .collect::<Vec<_>>(),
        });
        let message = self
            .prompts
            .render("state_format.j2", &ctx, &BTreeMap::new())?;
        let history = h.actions.clone();
        let scn = Arc::clone(&self.scenario);
        let parse = move |raw: &str| parse_state_as(scn.as_ref(), raw, &history, text);
        let state = self
            .ask(Ask {
                stage: stage::STATE_FORMAT,
                message,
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
    pub(super) async fn predict_actions(
        &self,
        task: &S::Task,
        history: &[S::Step],
        sink: Option<DeltaSink<'_>>,
    ) -> Result<Result<Vec<S::Step>, StageFailure>, PlannerError> {
        let name = self.scenario.task_name(task);
        let examples = self.pool.for_task(name, self.config.action_examples);
        let ctx = json!({
            "task": name,
            "examples": examples.iter()
                .map(|e| json!({"actions": self.texts(&e.actions), "remaining": self.texts(&e.remaining)}))
                .collect::<Vec<_>>(),
            "history": self.texts(history),
        });
        let message = self
            .prompts
            .render("action_prediction.j2", &ctx, &BTreeMap::new())?;
        let scn = self.scenario.as_ref();
        let parse = |raw: &str| parse_plan(scn, raw);
        Ok(self
            .ask(Ask {
                stage: stage::ACTION_PREDICTION,
                message,
                schema: false,
                parse: &parse,
                sink,
            })
            .await)
    }

    /// `step-verified`'s corrective re-ask: `action`, the next step after `history`
    /// from `state`, breaks the rules (`violation`); the remaining steps from `state`.
    pub(super) async fn correct_actions(
        &self,
        task: &S::Task,
        history: &[S::Step],
        state: &S::State,
        action: &S::Step,
        violation: &str,
    ) -> Result<Result<Vec<S::Step>, StageFailure>, PlannerError> {
        let text = self.config.state_text;
        let scn = self.scenario.as_ref();
        let ctx = json!({
            "task": scn.task_name(task),
            "compact": text == StateText::Compact,
            "history": self.texts(history),
            "state_text": text.render(scn, state),
            "action": scn.step_text(action),
            "violation": violation,
        });
        let message = self
            .prompts
            .render("action_correction.j2", &ctx, &BTreeMap::new())?;
        let parse = |raw: &str| parse_plan(scn, raw);
        Ok(self
            .ask(Ask {
                stage: stage::ACTION_CORRECTION,
                message,
                schema: false,
                parse: &parse,
                sink: None,
            })
            .await)
    }

    /// One propagation step in the configured [`Propagation`] mode (not
    /// [`Propagation::Batched`], which [`Self::propagate_batched`] serves).
    pub(super) async fn propagate(
        &self,
        task: &S::Task,
        history: &[S::Step],
        state: &S::State,
        action: &S::Step,
    ) -> Result<Result<Propagated<S::State>, StageFailure>, PlannerError> {
        match self.config.propagation {
            Propagation::TwoStep | Propagation::Batched => {
                self.propagate_two_step(task, history, state, action).await
            }
            Propagation::Fused => self.propagate_fused(task, history, state, action).await,
            Propagation::RuleGuided => self.propagate_by_rules(task, history, state, action).await,
        }
    }

    /// The context shared by the propagation prompts (with the next action, for the
    /// per-action queries).
    fn propagation_ctx(
        &self,
        task: &S::Task,
        history: &[S::Step],
        state: &S::State,
        action: Option<&S::Step>,
    ) -> serde_json::Value {
        let text = self.config.state_text;
        let scn = self.scenario.as_ref();
        let name = scn.task_name(task);
        let examples: Vec<serde_json::Value> = self
            .pool
            .for_task(name, self.config.propagation_examples)
            .iter()
            .filter_map(|e| self.transition_example(e, text))
            .collect();
        json!({
            "task": name,
            "compact": text == StateText::Compact,
            "examples": examples,
            "history": self.texts(history),
            "state_text": text.render(scn, state),
            "action": action.map(|a| scn.step_text(a)),
        })
    }

    /// The paper's propagation: the change in words, then the next state.
    async fn propagate_two_step(
        &self,
        task: &S::Task,
        history: &[S::Step],
        state: &S::State,
        action: &S::Step,
    ) -> Result<Result<Propagated<S::State>, StageFailure>, PlannerError> {
        let text = self.config.state_text;
        let mut ctx = self.propagation_ctx(task, history, state, Some(action));
        let message = self
            .prompts
            .render("propagation_describe.j2", &ctx, &BTreeMap::new())?;
        let description = match self
            .ask(Ask {
                stage: stage::PROPAGATION_DESCRIBE,
                message,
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
        let mut after: Vec<S::Step> = history.to_vec();
        after.push(action.clone());
        let scn = self.scenario.as_ref();
        let parse = move |raw: &str| parse_state_as(scn, raw, &after, text);
        let next = self
            .ask(Ask {
                stage: stage::PROPAGATION_STATE,
                message,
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
        task: &S::Task,
        history: &[S::Step],
        state: &S::State,
        action: &S::Step,
    ) -> Result<Result<Propagated<S::State>, StageFailure>, PlannerError> {
        let text = self.config.state_text;
        let ctx = self.propagation_ctx(task, history, state, Some(action));
        let message = self
            .prompts
            .render("propagation_fused.j2", &ctx, &BTreeMap::new())?;
        let mut after: Vec<S::Step> = history.to_vec();
        after.push(action.clone());
        let scn = self.scenario.as_ref();
        let parse = move |raw: &str| parse_fused(scn, raw, &after, text);
        let answer = self
            .ask(Ask {
                stage: stage::PROPAGATION_FUSED,
                message,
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
        task: &S::Task,
        history: &[S::Step],
        state: &S::State,
        action: &S::Step,
    ) -> Result<Result<Propagated<S::State>, StageFailure>, PlannerError> {
        let scn = self.scenario.as_ref();
        let mut options: Vec<S::State> = Vec::new();
        for (_, next) in scn.outcomes(state, action) {
            if !options.iter().any(|o| scn.same_objects(o, &next)) {
                options.push(next);
            }
        }
        let chosen = match options.as_slice() {
            [] => {
                let why = scn
                    .explain(state, action)
                    .unwrap_or_else(|| "no outcome".to_string());
                return Ok(Ok(Propagated {
                    description: format!("rejected by the world rules: {why}"),
                    state: state.clone(),
                    rejected: true,
                }));
            }
            [only] => only.clone(),
            _ => {
                let mut ctx = self.propagation_ctx(task, history, state, Some(action));
                ctx["options"] = json!(
                    options
                        .iter()
                        .map(|o| json!({
                            "description": scn.describe_change(state, o),
                            "changed": scn.changed_lines(state, o),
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
                        schema: false,
                        parse: &parse,
                        sink: None,
                    })
                    .await;
                match answer {
                    Ok(i) => options.get(i).cloned().unwrap_or_else(|| state.clone()),
                    Err(f) => return Ok(Err(f)),
                }
            }
        };
        Ok(Ok(Propagated {
            description: scn.describe_change(state, &chosen),
            state: chosen,
            rejected: false,
        }))
    }

    /// Batched propagation: every action of `actions` from `state` in one answer.
    pub(super) async fn propagate_batched(
        &self,
        task: &S::Task,
        history: &[S::Step],
        state: &S::State,
        actions: &[S::Step],
    ) -> Result<Result<Vec<Propagated<S::State>>, StageFailure>, PlannerError> {
        let text = self.config.state_text;
        let mut ctx = self.propagation_ctx(task, history, state, None);
        ctx["actions"] = json!(self.texts(actions));
        ctx["examples"] = json!(
            self.pool
                .for_task(
                    self.scenario.task_name(task),
                    self.config.propagation_examples
                )
                .iter()
                .filter_map(|e| self.batch_example(e, text, BATCH_EXAMPLE_STEPS))
                .collect::<Vec<_>>()
        );
        let message = self
            .prompts
            .render("propagation_batched.j2", &ctx, &BTreeMap::new())?;
        let hist = history.to_vec();
        let acts = actions.to_vec();
        let scn = self.scenario.as_ref();
        let parse = move |raw: &str| parse_batched(scn, raw, &hist, &acts, text);
        let answer = self
            .ask(Ask {
                stage: stage::PROPAGATION_BATCHED,
                message,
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
    pub(super) async fn ask<T: Serialize>(&self, q: Ask<'_, T>) -> Result<T, StageFailure> {
        let mut messages = vec![q.message];
        let mut asks: u32 = 0;
        loop {
            asks += 1;
            let mut req = ChatRequest::new(q.stage, messages.clone())
                .with_n(self.config.n)
                .with_logprobs(true)
                .with_max_tokens(
                    self.config
                        .max_tokens
                        .unwrap_or_else(|| default_max_tokens(q.stage)),
                );
            if let Some(t) = self.config.temperature {
                req = req.with_temperature(t);
            }
            if q.schema {
                req = req.with_json_schema("state", self.scenario.state_schema());
            }
            let parse = q.parse;
            let normalise = |t: &str| parse(t).ok().and_then(|v| serde_json::to_string(&v).ok());
            let sent = match q.sink {
                Some(sink) => {
                    if asks > 1 {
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
                        asks,
                        kind: FailureKind::Call,
                    });
                }
            };
            match parse(&completion.text) {
                Ok(v) => return Ok(v),
                Err(e) if asks <= self.config.reask => {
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
                        asks,
                        kind: FailureKind::Model,
                    });
                }
            }
        }
    }
}

/// Transitions per batched-propagation example.
const BATCH_EXAMPLE_STEPS: usize = 3;

impl<S: Scenario> Pipeline<S> {
    fn transition_example(&self, e: &ExampleOf<S>, text: StateText) -> Option<serde_json::Value> {
        let scn = self.scenario.as_ref();
        let (history, before, action, after) = e.first_transition()?;
        Some(json!({
            "history": self.texts(&history),
            "state_text": text.render(scn, &before),
            "action": scn.step_text(&action),
            "description": scn.describe_change(&before, &after),
            "next_text": text.render(scn, &after),
        }))
    }

    /// A batched-propagation example: the first `steps` future transitions of `e`.
    fn batch_example(
        &self,
        e: &ExampleOf<S>,
        text: StateText,
        steps: usize,
    ) -> Option<serde_json::Value> {
        let scn = self.scenario.as_ref();
        let k = e.actions.len();
        let before = e.states.get(k)?;
        let mut list = Vec::new();
        for (i, action) in e.remaining.iter().take(steps).enumerate() {
            let (Some(from), Some(to)) = (e.states.get(k + i), e.states.get(k + i + 1)) else {
                break;
            };
            list.push(json!({
                "action": scn.step_text(action),
                "description": scn.describe_change(from, to),
                "next_text": text.render(scn, to),
            }));
        }
        if list.is_empty() {
            return None;
        }
        Some(json!({
            "history": self.texts(&e.actions),
            "state_text": text.render(scn, before),
            "steps": list,
        }))
    }
}

/// A predicted plan: at least one step (an empty list is not an answer).
fn parse_plan<S: Scenario>(scn: &S, raw: &str) -> Result<Vec<S::Step>, ParseError> {
    let steps = parse_actions(scn, raw)?;
    if steps.is_empty() {
        return Err(ParseError::Empty {
            raw: raw.to_string(),
        });
    }
    Ok(steps)
}
