//! `sim` **\[ext\]**: a simulated model behind the [`ChatModel`] trait (SPEC §5).
//!
//! It never reads the prompt text. Each request carries, in memory, the stage's typed
//! inputs ([`SimPayload`], attached by the `llm` stages together with the instance's
//! [`GroundTruth`]); the model answers from the world rules and the ground truth, in the
//! text form an LLM would use (a task name, `key: value` lines, a fenced JSON state,
//! numbered step lines, sentences), with the seeded error profile [`SimProfile`]. Offline
//! runs therefore exercise the real prompts, parsers, re-asks, sampling, cache and
//! scheduling; only the answers are simulated. Results made with it are labelled
//! `simulated model` and must never be reported as an LLM result.
//!
//! Determinism: every sample's RNG is seeded from (seed, stage, sha256 of the request
//! body, sample index), so the same request gets the same answer under the same seed, and
//! a re-ask (whose body includes the rejected answer) gets a fresh draw. The model id is
//! `sim-seed<seed>` (plus `-p<hash>` for a non-default profile), so cached answers are
//! never reused across seeds or profiles.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sha2::{Digest, Sha256};
use step_llm::{
    Capabilities, ChatModel, ChatRequest, ChatResponse, Choice, LlmError, ModelId, Usage,
    async_trait, canonical_json,
};
use step_world::solver::{ArmUse, SolveOptions, lower_bound, solve};
use step_world::{
    ArmAction, BlockId, BlockState, Location, Orientation, SpecificLocation, State, StepAction,
    Task, TaskSet, TopFace, outcomes,
};

use crate::describe::{block_lines, describe_change};
use crate::input::GroundTruth;
use crate::pipeline::{StateText, stage};

/// The pseudo-endpoint of the simulated model.
pub const SIM_ENDPOINT: &str = "local:sim";

/// The typed inputs of one request, for the simulated model.
#[derive(Debug, Clone)]
pub enum SimPayload {
    /// Task estimation.
    TaskEstimation {
        /// `A_1 .. A_k`.
        actions: Vec<StepAction>,
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
    },
    /// State generation (a): block regions.
    BlockRegions {
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
    },
    /// State generation (b): one block.
    BlockQuestion {
        /// The block asked about.
        block: BlockId,
        /// The regions answer.
        regions: String,
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
    },
    /// State generation (c): the JSON state from the five block answers.
    StateFormat {
        /// The five block answers, block 1 first.
        descriptions: Vec<String>,
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
        /// The form the state is asked in.
        text: StateText,
    },
    /// Action prediction.
    ActionPrediction {
        /// The estimated task.
        task: String,
        /// `A_1 .. A_l` (the hand-over actions first).
        history: Vec<StepAction>,
        /// `k`: how many of `history` were handed over (the rest were predicted).
        given: usize,
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
    },
    /// State propagation: `description: None` asks for the change in words, `Some`
    /// for the next JSON state.
    Propagation {
        /// `A_1 .. A_{j-1}`.
        history: Vec<StepAction>,
        /// `S_{j-1}` (predicted).
        state: State,
        /// `A_j`.
        action: StepAction,
        /// The change description (second query only).
        description: Option<String>,
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
        /// The form the state is asked in.
        text: StateText,
    },
    /// Fused propagation **\[ext\]**: the change and the next state in one answer.
    PropagationFused {
        /// `A_1 .. A_{j-1}`.
        history: Vec<StepAction>,
        /// `S_{j-1}` (predicted).
        state: State,
        /// `A_j`.
        action: StepAction,
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
        /// The form the state is asked in.
        text: StateText,
    },
    /// Batched propagation **\[ext\]**: every predicted action's change and state in one
    /// answer.
    PropagationBatched {
        /// `A_1 .. A_l` before the first of `actions`.
        history: Vec<StepAction>,
        /// The state before the first of `actions`.
        state: State,
        /// The actions to propagate, in order.
        actions: Vec<StepAction>,
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
        /// The form the states are asked in.
        text: StateText,
    },
    /// Rule-guided propagation **\[ext\]**: which of the rules' outcomes the action has.
    PropagationChoice {
        /// `A_1 .. A_{j-1}`.
        history: Vec<StepAction>,
        /// `S_{j-1}` (predicted).
        state: State,
        /// `A_j`.
        action: StepAction,
        /// The outcomes offered, in option order.
        options: Vec<State>,
        /// The instance's ground truth.
        truth: Option<Arc<GroundTruth>>,
    },
}

impl SimPayload {
    fn truth(&self) -> Option<&GroundTruth> {
        match self {
            Self::TaskEstimation { truth, .. }
            | Self::BlockRegions { truth }
            | Self::BlockQuestion { truth, .. }
            | Self::StateFormat { truth, .. }
            | Self::ActionPrediction { truth, .. }
            | Self::Propagation { truth, .. }
            | Self::PropagationFused { truth, .. }
            | Self::PropagationBatched { truth, .. }
            | Self::PropagationChoice { truth, .. } => truth.as_deref(),
        }
    }
}

/// The simulated model's error profile. Probabilities are per event; the defaults aim
/// at the paper's qualitative picture (GPT-4o, §V), not at its exact numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimProfile {
    /// Probability of a wrong task at 0 % completion (default 0.40: few blocks are
    /// placed and most structures share their first placements, so the task is often
    /// ambiguous).
    pub task_error_start: f64,
    /// … at 100 % completion, linear in between (default 0.10: the structure is
    /// discernible, but occlusion and operator noise remain).
    pub task_error_end: f64,
    /// Per attribute of each block in the block question (default 0.04: about 0.8 of 20
    /// attributes wrong per state, the order of the paper's current-state error).
    pub attribute_error: f64,
    /// Per predicted step: an extra, hallucinated step is inserted before it (0.05).
    pub hallucinate: f64,
    /// Per predicted step: the step is left out (0.05).
    pub skip: f64,
    /// Per predicted step: swapped with the next (0.05: short-range order errors).
    pub reorder: f64,
    /// Per plan: 1–3 extra steps appended (0.30: LLM plans run long; the paper's baseline
    /// plans were ~3 actions longer than STEP's truncated ones).
    pub overrun: f64,
    /// Per propagated state: one attribute of a moved block drifts from the rules (0.05).
    pub drift: f64,
    /// Per request: every sample is malformed (0.03: exercises the re-ask path).
    pub malformed: f64,
    /// Every probability above is the rate of a *systematic* error, drawn once per
    /// request and shared by its `n` samples (a misperception the model holds, which
    /// sampling cannot fix); each sample also deviates on its own at `variation` times
    /// that rate (0.5).
    pub variation: f64,
    /// Log-probability penalty per per-sample deviation (0.8), so max-logprob selection
    /// tends to drop deviating samples; plus uniform noise in `0..logprob_noise` (2.0) so
    /// it does not always — a model's confidence is only loosely calibrated.
    pub error_logprob: f64,
    /// See `error_logprob`.
    pub logprob_noise: f64,
}

impl Default for SimProfile {
    fn default() -> Self {
        Self {
            task_error_start: 0.40,
            task_error_end: 0.10,
            attribute_error: 0.04,
            hallucinate: 0.05,
            skip: 0.05,
            reorder: 0.05,
            overrun: 0.30,
            drift: 0.05,
            malformed: 0.03,
            variation: 0.5,
            error_logprob: 0.8,
            logprob_noise: 2.0,
        }
    }
}

impl SimProfile {
    /// A profile that makes no errors (for tests of the pipeline's plumbing).
    pub fn perfect() -> Self {
        Self {
            task_error_start: 0.0,
            task_error_end: 0.0,
            attribute_error: 0.0,
            hallucinate: 0.0,
            skip: 0.0,
            reorder: 0.0,
            overrun: 0.0,
            drift: 0.0,
            malformed: 0.0,
            variation: 0.5,
            error_logprob: 0.8,
            logprob_noise: 2.0,
        }
    }

    fn digest(&self) -> String {
        let text = serde_json::to_string(self).unwrap_or_default();
        hex::encode(Sha256::digest(text.as_bytes()))
            .get(..8)
            .unwrap_or("")
            .to_string()
    }
}

/// The two random sources of one sample. An error event is *systematic* when the
/// request's source fires (the same draw in every sample of the request: a consistent
/// misperception that sampling cannot wash out) or a *variation* when the sample's own
/// source fires (at `variation` times the rate; penalised in the log-probability, so
/// max-logprob selection tends to drop it).
struct Draw<'a> {
    sys: ChaCha8Rng,
    var: &'a mut ChaCha8Rng,
    variation: f64,
    penalised: u32,
}

impl Draw<'_> {
    /// Whether an error with probability `p` happens, and the source to draw its value from.
    fn error(&mut self, p: f64) -> Option<&mut ChaCha8Rng> {
        let p = p.clamp(0.0, 1.0);
        let systematic = self.sys.random_bool(p);
        let varied = self.var.random_bool((p * self.variation).clamp(0.0, 1.0));
        if systematic {
            Some(&mut self.sys)
        } else if varied {
            self.penalised += 1;
            Some(&mut *self.var)
        } else {
            None
        }
    }
}

/// The simulated model.
pub struct SimModel {
    seed: u64,
    profile: SimProfile,
    tasks: Arc<TaskSet>,
}

/// The refusal message for a request without ground truth.
pub const NEEDS_INSTANCE: &str = "the simulated model needs a dataset instance (--dataset DIR --instance ID); for your own image use a real model (--model PROFILE)";

impl SimModel {
    /// A simulated model with `seed` and `profile` over `tasks`.
    pub fn new(seed: u64, profile: SimProfile, tasks: Arc<TaskSet>) -> Self {
        Self {
            seed,
            profile,
            tasks,
        }
    }

    fn refuse(&self, what: String) -> LlmError {
        LlmError::Unsupported {
            model: self.id().model,
            what,
        }
    }

    fn rng(&self, stage: &str, body: &str, index: u64) -> ChaCha8Rng {
        let mut h = Sha256::new();
        h.update(self.seed.to_le_bytes());
        h.update(stage.as_bytes());
        h.update(b"\0");
        h.update(body.as_bytes());
        h.update(index.to_le_bytes());
        let d = h.finalize();
        let mut seed = [0u8; 32];
        seed.copy_from_slice(&d);
        ChaCha8Rng::from_seed(seed)
    }

    /// One sample: (text, number of injected errors).
    /// One sample's text; error events go through `d`.
    fn sample(&self, p: &SimPayload, truth: &GroundTruth, d: &mut Draw<'_>) -> String {
        let pr = &self.profile;
        match p {
            SimPayload::TaskEstimation { .. } => {
                let c = truth.completion.clamp(0.0, 1.0);
                let p_err = pr.task_error_start + (pr.task_error_end - pr.task_error_start) * c;
                let others: Vec<&str> = self
                    .tasks
                    .names()
                    .into_iter()
                    .filter(|n| !n.eq_ignore_ascii_case(&truth.task))
                    .collect();
                match d.error(p_err) {
                    Some(rng) if !others.is_empty() => {
                        let i = rng.random_range(0..others.len());
                        others.get(i).copied().unwrap_or_default().to_string()
                    }
                    _ => truth.task.clone(),
                }
            }
            SimPayload::BlockRegions { .. } => regions_text(&truth.state),
            SimPayload::BlockQuestion { block, .. } => {
                let mut bs = *truth.state.block(*block);
                perturb(&mut bs, pr.attribute_error, d);
                block_lines(&bs)
            }
            SimPayload::StateFormat {
                descriptions, text, ..
            } => {
                let blocks = descriptions.iter().map(|d| described_fields(d));
                match text {
                    StateText::Compact => {
                        let lines: Vec<String> = blocks
                            .enumerate()
                            .map(|(i, [loc, ori, top, spot])| {
                                format!("{}: {loc}; {ori}; {top}; {spot}", i + 1)
                            })
                            .collect();
                        format!("```\n{}\n```", lines.join("\n"))
                    }
                    StateText::Json => {
                        let mut obj = serde_json::Map::new();
                        for (i, [loc, ori, top, spot]) in blocks.enumerate() {
                            obj.insert(
                                format!("block {}", i + 1),
                                serde_json::json!({
                                    "location": loc,
                                    "orientation": ori,
                                    "top_face": top,
                                    "specific_location": spot,
                                }),
                            );
                        }
                        let json = serde_json::to_string_pretty(&obj).unwrap_or_default();
                        format!("```json\n{json}\n```")
                    }
                }
            }
            SimPayload::ActionPrediction {
                task,
                history,
                given,
                ..
            } => {
                let plan = self.plan(truth, task, history, *given);
                let mut steps = Vec::new();
                let mut i = 0;
                while let Some(&s) = plan.get(i) {
                    if let Some(rng) = d.error(pr.hallucinate) {
                        steps.push(random_step(rng));
                    }
                    let skip = d.error(pr.skip).is_some();
                    let swap = d.error(pr.reorder).is_some();
                    match plan.get(i + 1) {
                        _ if skip => {}
                        Some(&next) if swap => {
                            steps.push(next);
                            steps.push(s);
                            i += 1;
                        }
                        _ => steps.push(s),
                    }
                    i += 1;
                }
                if let Some(rng) = d.error(pr.overrun) {
                    let extra = rng.random_range(1..=3);
                    let mut fresh = ChaCha8Rng::seed_from_u64(rng.random());
                    for _ in 0..extra {
                        steps.push(random_step(&mut fresh));
                    }
                }
                if steps.is_empty() {
                    steps.push(StepAction::IDLE);
                }
                steps
                    .iter()
                    .enumerate()
                    .map(|(i, s)| format!("{}. {s}", i + 1))
                    .collect::<Vec<_>>()
                    .join("\n")
            }
            SimPayload::Propagation {
                state,
                action,
                description: None,
                ..
            } => self.change(truth, state, action).0,
            SimPayload::Propagation {
                state,
                action,
                description: Some(_),
                text,
                ..
            } => {
                let next = self.drifted(truth, state, action, d);
                state_answer(&next, *text)
            }
            SimPayload::PropagationFused {
                state,
                action,
                text,
                ..
            } => {
                let (change, _) = self.change(truth, state, action);
                let next = self.drifted(truth, state, action, d);
                format!(
                    "Change: {change}\nNext state:\n{}",
                    state_answer(&next, *text)
                )
            }
            SimPayload::PropagationBatched {
                state,
                actions,
                text,
                ..
            } => {
                // Each step starts from the model's own previous answer, as in the chain
                // of single propagations.
                let mut at = *state;
                let mut sections = Vec::new();
                for (j, action) in actions.iter().enumerate() {
                    let (change, _) = self.change(truth, &at, action);
                    let next = self.drifted(truth, &at, action, d);
                    sections.push(format!(
                        "Step {}: {change}\n{}",
                        j + 1,
                        state_answer(&next, *text)
                    ));
                    at = next;
                }
                sections.join("\n")
            }
            SimPayload::PropagationChoice {
                state,
                action,
                options,
                ..
            } => {
                let right = self
                    .rule_outcome(truth, state, action)
                    .and_then(|n| options.iter().position(|o| o.blocks == n.blocks))
                    .unwrap_or(0);
                let mut pick = right;
                if options.len() > 1
                    && let Some(rng) = d.error(pr.drift)
                {
                    // A wrong pick is another legal outcome.
                    let k = rng.random_range(0..options.len() - 1);
                    pick = if k >= right { k + 1 } else { k };
                }
                (pick + 1).to_string()
            }
        }
    }

    /// The change `action` makes by the rules, in words, and the state it leads to (None
    /// if the action is not executable).
    fn change(
        &self,
        truth: &GroundTruth,
        state: &State,
        action: &StepAction,
    ) -> (String, Option<State>) {
        match self.rule_outcome(truth, state, action) {
            Some(n) => (describe_change(state, &n), Some(n)),
            None => (
                format!("`{action}` cannot be executed in this state; nothing changes."),
                None,
            ),
        }
    }

    /// The next state the model gives: the rules' outcome (the state unchanged if there is
    /// none), where, as an error event of probability `drift`, one attribute of a moved
    /// block (of any block, if none moved) drifts.
    fn drifted(
        &self,
        truth: &GroundTruth,
        state: &State,
        action: &StepAction,
        d: &mut Draw<'_>,
    ) -> State {
        let mut n = self.rule_outcome(truth, state, action).unwrap_or(*state);
        if let Some(rng) = d.error(self.profile.drift) {
            let moved: Vec<BlockId> = BlockId::ALL
                .into_iter()
                .filter(|b| n.block(*b) != state.block(*b))
                .collect();
            let pool = if moved.is_empty() {
                BlockId::ALL.to_vec()
            } else {
                moved
            };
            if let Some(&b) = pool.get(rng.random_range(0..pool.len())) {
                drift_block(n.block_mut(b), rng);
            }
        }
        n
    }

    /// The next state by the rules: of the outcomes of `action`, the one an optimal
    /// builder of the true task would pick — smallest admissible lower bound on the steps
    /// left ([`step_world::solver::lower_bound`]), then smallest `d_T`, then the first.
    /// None if the action is not executable.
    fn rule_outcome(
        &self,
        truth: &GroundTruth,
        state: &State,
        action: &StepAction,
    ) -> Option<State> {
        let task = self.tasks.get(&truth.task).ok()?;
        best_outcome(task, state, action)
    }

    /// The error-free plan for `task` after `history`: the recorded remaining actions
    /// when nothing has been predicted yet and the task is the true one; else the
    /// symbolic planner's plan from the believed state (the true `S_k` advanced through
    /// the predicted history by the rules); empty if there is none.
    fn plan(
        &self,
        truth: &GroundTruth,
        task: &str,
        history: &[StepAction],
        given: usize,
    ) -> Vec<StepAction> {
        let extra = history.get(given..).unwrap_or(&[]);
        if extra.is_empty() && task.eq_ignore_ascii_case(&truth.task) {
            return truth.remaining.clone();
        }
        let Ok(t) = self.tasks.get(task) else {
            return Vec::new();
        };
        let mut state = truth.state;
        for step in extra {
            match best_outcome(t, &state, step) {
                Some(n) => state = n,
                None => break,
            }
        }
        let opts = SolveOptions {
            max_expansions: 60_000,
            ..SolveOptions::default()
        };
        match solve(&state, &t.relabeled, &opts) {
            Ok(plan) => plan.steps,
            Err(_) => Vec::new(),
        }
    }
}

/// The outcome of `action` closest to `task`'s goal: (lower bound, `d_T`), first on ties.
pub(crate) fn best_outcome(task: &Task, state: &State, action: &StepAction) -> Option<State> {
    outcomes(state, action)
        .into_iter()
        .map(|(_, s)| s)
        .min_by_key(|s| {
            (
                lower_bound(s, &task.relabeled, ArmUse::Two).unwrap_or(u32::MAX),
                task.distance(s),
            )
        })
}

/// The four attributes a block answer gives (`key: value` lines, in the order
/// location, orientation, top_face, specific_location), `NA` where one is missing.
fn described_fields(description: &str) -> [String; 4] {
    ["location", "orientation", "top_face", "specific_location"].map(|k| {
        description
            .lines()
            .filter_map(|l| l.split_once(':'))
            .find(|(key, _)| key.trim().eq_ignore_ascii_case(k))
            .map(|(_, v)| v.trim().to_string())
            .unwrap_or_else(|| "NA".to_string())
    })
}

/// A state as an answer in the form `text`, in a code fence.
fn state_answer(s: &State, text: StateText) -> String {
    match text {
        StateText::Json => format!("```json\n{}\n```", s.to_json_pretty()),
        StateText::Compact => format!("```\n{}\n```", s.to_compact()),
    }
}

fn regions_text(s: &State) -> String {
    const REGIONS: [&str; 9] = [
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
    let mut lines = Vec::new();
    for (b, bs) in s.iter() {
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

/// Replaces each attribute, as an error event of probability `p`, by a different valid
/// value.
fn perturb(bs: &mut BlockState, p: f64, d: &mut Draw<'_>) {
    if let Some(rng) = d.error(p) {
        let all: Vec<Location> = Location::all()
            .into_iter()
            .filter(|l| *l != bs.location)
            .collect();
        if let Some(&l) = all.get(rng.random_range(0..all.len().max(1))) {
            bs.location = l;
        }
    }
    if let Some(rng) = d.error(p) {
        bs.orientation = pick_other(Orientation::ALL, bs.orientation, rng);
    }
    if let Some(rng) = d.error(p) {
        bs.top_face = pick_other(TopFace::ALL, bs.top_face, rng);
    }
    if let Some(rng) = d.error(p) {
        bs.specific_location = pick_other(SpecificLocation::ALL, bs.specific_location, rng);
    }
}

/// Changes one attribute of a block (the drift of a propagated state).
fn drift_block(bs: &mut BlockState, rng: &mut ChaCha8Rng) {
    match rng.random_range(0..3) {
        0 => bs.orientation = pick_other(Orientation::ALL, bs.orientation, rng),
        1 => bs.top_face = pick_other(TopFace::ALL, bs.top_face, rng),
        _ => bs.specific_location = pick_other(SpecificLocation::ALL, bs.specific_location, rng),
    }
}

fn pick_other<T: Copy + PartialEq>(all: &[T], current: T, rng: &mut ChaCha8Rng) -> T {
    let others: Vec<T> = all.iter().copied().filter(|v| *v != current).collect();
    others
        .get(rng.random_range(0..others.len().max(1)))
        .copied()
        .unwrap_or(current)
}

fn random_step(rng: &mut ChaCha8Rng) -> StepAction {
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

fn malformed(stage_name: &str, rng: &mut ChaCha8Rng) -> String {
    match stage_name {
        stage::TASK_ESTIMATION => "The operator seems to be building a tower of some kind.".into(),
        stage::STATE_FORMAT | stage::PROPAGATION_STATE => {
            let n = rng.random_range(1..=5);
            format!("{{\"block {n}\": {{\"location\": \"table\", \"orientation\": \"upright\"")
        }
        stage::ACTION_PREDICTION => "1. Left: Grab block 2 | Right: Idle\n2. Then stack it.".into(),
        stage::PROPAGATION_FUSED => "Change: block 2 now rests on block 1.".into(),
        stage::PROPAGATION_BATCHED => "Step 1: block 2 now rests on block 1.\nStep 2:".into(),
        stage::PROPAGATION_CHOICE => "The block ends up on the structure.".into(),
        _ => String::new(),
    }
}

#[async_trait]
impl ChatModel for SimModel {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        let payload = req.payload_as::<SimPayload>().ok_or_else(|| {
            self.refuse(format!(
                "requests without the STEP stage inputs (stage `{}`): {NEEDS_INSTANCE}",
                req.stage
            ))
        })?;
        let truth = payload.truth().ok_or_else(|| {
            self.refuse(format!("requests without ground truth: {NEEDS_INSTANCE}"))
        })?;
        let body = canonical_json(&self.request_body(req)?);
        let body_hash = hex::encode(Sha256::digest(body.as_bytes()));
        let mut request_rng = self.rng(&req.stage, &body_hash, u64::MAX);
        let all_malformed = request_rng.random_bool(self.profile.malformed);
        let systematic = self.rng(&req.stage, &body_hash, u64::MAX - 1);
        let mut choices = Vec::new();
        let mut completion_chars = 0;
        for i in 0..req.n.max(1) {
            let mut rng = self.rng(&req.stage, &body_hash, u64::from(i));
            let (text, errors) = if all_malformed {
                (malformed(&req.stage, &mut rng), 0)
            } else {
                let mut d = Draw {
                    sys: systematic.clone(),
                    var: &mut rng,
                    variation: self.profile.variation,
                    penalised: 0,
                };
                let text = self.sample(payload, truth, &mut d);
                (text, d.penalised)
            };
            let tokens = (text.len() / 4).max(1);
            let total = -(0.02 * tokens as f64)
                - self.profile.error_logprob * f64::from(errors)
                - rng.random_range(0.0..self.profile.logprob_noise.max(1e-9));
            // Spread the total evenly over the tokens.
            let logprobs = vec![total / tokens as f64; tokens];
            completion_chars += text.len();
            choices.push(Choice::with_logprobs(text, logprobs));
        }
        let prompt_chars: usize = req.messages.iter().map(|m| m.joined_text().len()).sum();
        let mut resp = ChatResponse::from_choices(choices);
        resp.usage = Usage {
            prompt_tokens: (prompt_chars / 4) as u64,
            completion_tokens: (completion_chars / 4) as u64,
        };
        Ok(resp)
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities::ALL
    }

    fn id(&self) -> ModelId {
        let model = if self.profile == SimProfile::default() {
            format!("sim-seed{}", self.seed)
        } else {
            format!("sim-seed{}-p{}", self.seed, self.profile.digest())
        };
        ModelId::new(model, SIM_ENDPOINT)
    }
}
