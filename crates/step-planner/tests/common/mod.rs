//! Shared fixtures: hand-overs cut from optimal plans, an example pool, scripted models.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use step_llm::{
    Capabilities, ChatModel, ChatRequest, ChatResponse, LlmError, ModelId, ModelRunner, Recorder,
    ScriptedModel, Selection, async_trait,
};
use step_planner::describe::describe_change;
use step_planner::{
    Example, ExamplePool, GroundTruth, HandOver, Pipeline, PipelineConfig, Prompts, SimPayload,
};
use step_world::solver::{SolveOptions, solve};
use step_world::task::flat_start;
use step_world::{State, StepAction, TaskSet, outcomes};

pub fn tasks() -> Arc<TaskSet> {
    Arc::new(TaskSet::builtin().unwrap())
}

pub fn png() -> Vec<u8> {
    step_llm::tiny_png().unwrap()
}

/// The optimal sequence for `task` from the flat start: (steps, states S_0..S_n).
pub fn sequence(tasks: &TaskSet, task: &str) -> (Vec<StepAction>, Vec<State>) {
    let t = tasks.get(task).unwrap();
    let plan = solve(&flat_start(), &t.relabeled, &SolveOptions::default()).unwrap();
    (plan.steps, plan.states)
}

/// A hand-over of `task` cut at `k` (clamped to 1..n-1).
pub fn handover(tasks: &TaskSet, task: &str, k: usize) -> HandOver {
    let (steps, states) = sequence(tasks, task);
    let n = steps.len();
    let k = k.clamp(1, n - 1);
    HandOver {
        actions: steps[..k].to_vec(),
        image_png: png(),
        ground_truth: Some(Arc::new(GroundTruth {
            task: tasks.get(task).unwrap().name.clone(),
            state: states[k],
            remaining: steps[k..].to_vec(),
            completion: k as f64 / n as f64,
        })),
    }
}

/// One example per task, cut at half.
pub fn pool(tasks: &TaskSet) -> ExamplePool {
    let mut examples = Vec::new();
    for t in &tasks.tasks {
        let (steps, states) = sequence(tasks, &t.name);
        let k = steps.len() / 2;
        examples.push(Example {
            id: format!("pool-{}", t.name.to_lowercase().replace(' ', "-")),
            task: t.name.clone(),
            actions: steps[..k].to_vec(),
            image_png: png(),
            states,
            remaining: steps[k..].to_vec(),
        });
    }
    ExamplePool::new(examples)
}

pub fn pipeline(model: Arc<dyn ChatModel>, config: PipelineConfig) -> (Pipeline, Recorder) {
    let tasks = tasks();
    let recorder = Recorder::new();
    let runner = ModelRunner::new(model, recorder.clone(), Selection::MaxLogprob);
    let p = Pipeline::new(
        runner,
        Arc::new(Prompts::builtin().unwrap()),
        Arc::clone(&tasks),
        Arc::new(pool(&tasks)),
        config,
    );
    (p, recorder)
}

fn payload(req: &ChatRequest) -> &SimPayload {
    req.payload_as::<SimPayload>().unwrap()
}

/// The next state by the rules, choosing the outcome on the recorded path when there
/// is one (matching `target`), else the first.
pub fn rule_next(state: &State, step: &StepAction) -> Option<State> {
    outcomes(state, step).first().map(|(_, s)| *s)
}

/// A scripted model that answers every stage correctly from the payload: the ground-truth
/// task and state, `plan` as the predicted actions, propagation by the rules along
/// `path` (the states the plan goes through, when the action matches).
pub fn oracle_script(h: &HandOver, plan: Vec<StepAction>, path: Vec<State>) -> ScriptedModel {
    let truth = h.ground_truth.clone().unwrap();
    let t1 = Arc::clone(&truth);
    let t2 = Arc::clone(&truth);
    let plan_text = plan
        .iter()
        .map(|s| format!("- {s}"))
        .collect::<Vec<_>>()
        .join("\n");
    let path2 = path.clone();
    ScriptedModel::new()
        .on_stage("task_estimation", &truth.task.to_lowercase())
        .on_stage(
            "block_regions",
            "block 1: center\nblock 2: left\nblock 3: right\nblock 4: top\nblock 5: bottom",
        )
        .when(
            |r| r.stage == "block_question",
            move |r| {
                let SimPayload::BlockQuestion { block, .. } = payload(r) else {
                    unreachable!()
                };
                Ok(ChatResponse::text(step_planner::describe::block_lines(
                    t1.state.block(*block),
                )))
            },
        )
        .when(
            |r| r.stage == "state_format",
            move |_| {
                Ok(ChatResponse::text(format!(
                    "```json\n{}\n```",
                    t2.state.to_json_pretty()
                )))
            },
        )
        .on_stage("action_prediction", &plan_text)
        .when(
            |r| r.stage == "propagation_describe" || r.stage == "propagation_state",
            move |r| {
                let SimPayload::Propagation {
                    state,
                    action,
                    description,
                    ..
                } = payload(r)
                else {
                    unreachable!()
                };
                let on_path = path2
                    .iter()
                    .find(|s| {
                        outcomes(state, action)
                            .iter()
                            .any(|(_, o)| o.blocks == s.blocks)
                    })
                    .copied();
                let next = on_path
                    .or_else(|| rule_next(state, action))
                    .unwrap_or(*state);
                Ok(ChatResponse::text(match description {
                    None => describe_change(state, &next),
                    Some(_) => next.to_json_pretty(),
                }))
            },
        )
}

/// Keeps every request it forwards to `inner`.
pub struct Recording {
    pub inner: Arc<dyn ChatModel>,
    pub requests: Mutex<Vec<ChatRequest>>,
}

impl Recording {
    pub fn new(inner: Arc<dyn ChatModel>) -> Self {
        Self {
            inner,
            requests: Mutex::new(Vec::new()),
        }
    }

    pub fn take(&self) -> Vec<ChatRequest> {
        std::mem::take(&mut *self.requests.lock().unwrap())
    }
}

#[async_trait]
impl ChatModel for Recording {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        self.requests.lock().unwrap().push(req.clone());
        self.inner.chat(req).await
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn id(&self) -> ModelId {
        self.inner.id()
    }
}

/// A model that sleeps before answering (to observe concurrency in call records).
pub struct Slow<M> {
    pub inner: M,
    pub delay: Duration,
}

#[async_trait]
impl<M: ChatModel> ChatModel for Slow<M> {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        tokio::time::sleep(self.delay).await;
        self.inner.chat(req).await
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn id(&self) -> ModelId {
        self.inner.id()
    }
}

/// Calls per stage.
pub fn counts(recorder: &Recorder) -> BTreeMap<String, usize> {
    let mut m = BTreeMap::new();
    for r in recorder.snapshot() {
        *m.entry(r.stage).or_insert(0) += 1;
    }
    m
}

/// A counter shared with a scripted responder.
pub fn counter() -> Arc<Mutex<u32>> {
    Arc::new(Mutex::new(0))
}

/// d_T along the recorded path from S_k through `steps` (first outcome on the path).
pub fn path_d_t(
    tasks: &TaskSet,
    task: &str,
    truth: &GroundTruth,
    steps: &[StepAction],
) -> Vec<u32> {
    let t = tasks.get(task).unwrap();
    let (_, states) = sequence(tasks, task);
    let mut s = truth.state;
    let mut d = vec![t.distance(&s)];
    for step in steps {
        let outs = outcomes(&s, step);
        s = outs
            .iter()
            .find(|(_, o)| states.iter().any(|p| p.blocks == o.blocks))
            .or(outs.first())
            .unwrap()
            .1;
        d.push(t.distance(&s));
    }
    d
}

/// The recorded remaining actions up to the first state with d_T = 0.
pub fn to_goal(tasks: &TaskSet, task: &str, truth: &GroundTruth) -> Vec<StepAction> {
    let d = path_d_t(tasks, task, truth, &truth.remaining);
    let end = d.iter().position(|&x| x == 0).unwrap();
    truth.remaining[..end].to_vec()
}
