//! Shared fixtures: hand-overs cut from optimal plans, an example pool, scripted models.
//!
//! Every state of every fixture sequence has its own image ([`scene_png`]), and the
//! simulated model sees them through [`scenes`]; the scripted models read the block
//! asked about and the state to propagate from the prompt, as a model would. The
//! ground truth ([`Truth`]) stays with the test, for its assertions.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use step_llm::{
    Capabilities, ChatModel, ChatRequest, ChatResponse, LlmError, ModelId, ModelRunner, Recorder,
    ScriptedModel, Selection, async_trait,
};
use step_planner::describe::describe_change;
use step_planner::sim::read::{Asked, PropagationAsk, read};
use step_planner::{
    Example, ExamplePool, HandOver, Pipeline, PipelineConfig, Prompts, SceneIndex, SimModel,
    SimProfile,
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

/// A small PNG of its own for `state`: its pixels are the SHA-256 of the state's record,
/// so two states never share an image (what a rendering of the workstation gives).
pub fn scene_png(state: &State) -> Vec<u8> {
    use sha2::Digest;
    let record = serde_json::to_string(&step_world::StateRecord::from(*state)).unwrap();
    let digest = sha2::Sha256::digest(record.as_bytes());
    let mut pixels = Vec::with_capacity(4 * 4 * 3);
    for i in 0..48 {
        pixels.push(digest[i % 32] ^ (i as u8));
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 4, 4);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().unwrap();
        w.write_image_data(&pixels).unwrap();
        w.finish().unwrap();
    }
    out
}

/// Every state of every task's fixture sequence, by its [`scene_png`].
pub fn scenes() -> SceneIndex {
    let ts = tasks();
    let mut index = SceneIndex::new();
    for t in &ts.tasks {
        let (_, states) = sequence(&ts, &t.name);
        for s in states {
            index.insert(&scene_png(&s), s);
        }
    }
    index
}

/// The simulated model over the fixtures' scenes.
pub fn sim(seed: u64, profile: SimProfile) -> Arc<dyn ChatModel> {
    Arc::new(SimModel::new(seed, profile, tasks(), Arc::new(scenes())))
}

/// What a test knows of a fixture hand-over beyond what the planner is given.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    /// The task.
    pub task: String,
    /// `S_k`, with the arms.
    pub state: State,
    /// `A_{k+1} .. A_n`.
    pub remaining: Vec<StepAction>,
}

/// The optimal sequence for `task` from the flat start: (steps, states S_0..S_n).
pub fn sequence(tasks: &TaskSet, task: &str) -> (Vec<StepAction>, Vec<State>) {
    let t = tasks.get(task).unwrap();
    let plan = solve(&flat_start(), &t.relabeled, &SolveOptions::default()).unwrap();
    (plan.steps, plan.states)
}

/// A hand-over of `task` cut at `k` (clamped to 1..n-1), and its truth.
pub fn case(tasks: &TaskSet, task: &str, k: usize) -> (HandOver, Truth) {
    let (steps, states) = sequence(tasks, task);
    let n = steps.len();
    let k = k.clamp(1, n - 1);
    let h = HandOver::new(steps[..k].to_vec(), scene_png(&states[k]));
    let truth = Truth {
        task: tasks.get(task).unwrap().name.clone(),
        state: states[k],
        remaining: steps[k..].to_vec(),
    };
    (h, truth)
}

/// A hand-over of `task` cut at `k` (clamped to 1..n-1).
pub fn handover(tasks: &TaskSet, task: &str, k: usize) -> HandOver {
    case(tasks, task, k).0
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
            image_png: scene_png(&states[k]),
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

/// The next state by the rules, choosing the outcome on the recorded path when there
/// is one (matching `target`), else the first.
pub fn rule_next(state: &State, step: &StepAction) -> Option<State> {
    outcomes(state, step).first().map(|(_, s)| *s)
}

/// The JSON state a state-format prompt's five block descriptions give.
pub fn formatted(descriptions: &[String]) -> String {
    let mut obj = serde_json::Map::new();
    for (i, d) in descriptions.iter().enumerate() {
        let field = |k: &str| {
            d.lines()
                .find_map(|l| l.strip_prefix(&format!("{k}: ")))
                .unwrap_or("NA")
                .to_string()
        };
        obj.insert(
            format!("block {}", i + 1),
            serde_json::json!({
                "location": field("location"),
                "orientation": field("orientation"),
                "top_face": field("top_face"),
                "specific_location": field("specific_location"),
            }),
        );
    }
    serde_json::Value::Object(obj).to_string()
}

/// A scripted model that answers every stage correctly from what the prompt shows: the
/// task `truth.task` (its script), the blocks of the image through [`scenes`], `plan` as
/// the predicted actions, and propagation of the prompt's state by the rules along
/// `path` (the states the plan goes through, when the action matches).
pub fn oracle_script(truth: &Truth, plan: Vec<StepAction>, path: Vec<State>) -> ScriptedModel {
    let index = Arc::new(scenes());
    let plan_text = plan
        .iter()
        .map(|s| format!("- {s}"))
        .collect::<Vec<_>>()
        .join("\n");
    ScriptedModel::new()
        .on_stage("task_estimation", &truth.task.to_lowercase())
        .on_stage(
            "block_regions",
            "block 1: center\nblock 2: left\nblock 3: right\nblock 4: top\nblock 5: bottom",
        )
        .when(
            |r| r.stage == "block_question",
            move |r| {
                let Asked::Block { block, image } = read(r) else {
                    unreachable!()
                };
                let scene = index.get(image.unwrap()).expect("an image of the fixtures");
                Ok(ChatResponse::text(step_planner::describe::block_lines(
                    scene.block(block),
                )))
            },
        )
        .when(
            |r| r.stage == "state_format",
            move |r| {
                let Asked::Format { descriptions, .. } = read(r) else {
                    unreachable!()
                };
                Ok(ChatResponse::text(formatted(&descriptions)))
            },
        )
        .on_stage("action_prediction", &plan_text)
        .when(
            |r| r.stage == "propagation_describe" || r.stage == "propagation_state",
            move |r| {
                let Asked::Propagate {
                    kind,
                    state,
                    actions,
                    ..
                } = read(r)
                else {
                    unreachable!()
                };
                let action = actions[0];
                let on_path = path
                    .iter()
                    .find(|s| {
                        outcomes(&state, &action)
                            .iter()
                            .any(|(_, o)| o.blocks == s.blocks)
                    })
                    .copied();
                let next = on_path
                    .or_else(|| rule_next(&state, &action))
                    .unwrap_or(state);
                Ok(ChatResponse::text(match kind {
                    PropagationAsk::Describe => describe_change(&state, &next),
                    _ => next.to_json_pretty(),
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
pub fn path_d_t(tasks: &TaskSet, task: &str, truth: &Truth, steps: &[StepAction]) -> Vec<u32> {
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
pub fn to_goal(tasks: &TaskSet, task: &str, truth: &Truth) -> Vec<StepAction> {
    let d = path_d_t(tasks, task, truth, &truth.remaining);
    let end = d.iter().position(|&x| x == 0).unwrap();
    truth.remaining[..end].to_vec()
}

/// A model that names `task` whenever a prompt asks for the task (read from the prompt)
/// and forwards every other question to `inner`: for tests about what later stages are
/// sent, independent of what the task estimate would be.
pub struct NamesTask {
    pub task: String,
    pub inner: Arc<dyn ChatModel>,
}

#[async_trait]
impl ChatModel for NamesTask {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        match read(req) {
            Asked::Task { .. } => Ok(ChatResponse::text(self.task.clone())),
            _ => self.inner.chat(req).await,
        }
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn id(&self) -> ModelId {
        self.inner.id()
    }
}

pub type Answer = Box<dyn Fn(&ChatRequest) -> String + Send + Sync>;

/// Answers the listed stages itself and forwards every other request to `inner`.
pub struct Override {
    pub answers: Vec<(&'static str, Answer)>,
    pub inner: Arc<dyn ChatModel>,
}

impl Override {
    pub fn new(inner: impl ChatModel + 'static) -> Self {
        Self {
            answers: Vec::new(),
            inner: Arc::new(inner),
        }
    }

    pub fn with_inner(inner: Arc<dyn ChatModel>) -> Self {
        Self {
            answers: Vec::new(),
            inner,
        }
    }

    pub fn on(mut self, stage: &'static str, text: &str) -> Self {
        let text = text.to_string();
        self.answers.push((stage, Box::new(move |_| text.clone())));
        self
    }

    pub fn when(
        mut self,
        stage: &'static str,
        f: impl Fn(&ChatRequest) -> String + Send + Sync + 'static,
    ) -> Self {
        self.answers.push((stage, Box::new(f)));
        self
    }
}

#[async_trait]
impl ChatModel for Override {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        match self.answers.iter().find(|(s, _)| *s == req.stage) {
            Some((_, f)) => Ok(ChatResponse::text(f(req))),
            None => self.inner.chat(req).await,
        }
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn id(&self) -> ModelId {
        self.inner.id()
    }
}
