//! `sim` **\[ext\]**: a simulated multi-modal model behind the [`ChatModel`] trait
//! (SPEC §5), so that everything can be run and measured offline through the real
//! prompts, parsers, re-asks, sampling, cache and schedules.
//!
//! It is *truth-blind*: like any model, it answers only from what a request carries —
//! the messages' text, their images, `n` and `logprobs`. It works out which question is
//! asked from the prompt itself ([`mod@read`]), sees an image through a [`SceneIndex`] (the
//! image's hash → the state it was rendered from), and uses only the knowledge any model
//! of the workstation could have: the world rules, the task list and the tasks' goals,
//! the symbolic planner. It never sees an instance's true task, its completion, the
//! operator's later steps or any later state: the pipeline sends none of them, and
//! `sim` could not use them if it did. `docs/SIM.md` tabulates, per stage, what it knows
//! and what it does not, and the error profile's parameters ([`SimProfile`]).
//!
//! How it answers each question:
//! * **Task estimation**: it perceives the current image (with its per-attribute
//!   errors), corrects what the action log settles (a block the log shows held is in
//!   that gripper; a block's last placement verb fixes its orientation and whether it
//!   is on the table), and weighs each listed task by closeness,
//!   `exp(−task_closeness · d_T)`, times `task_inconsistent` if the perceived state rules
//!   the task out (it is not in `Tp`); it names a task drawn by those weights, or, as a
//!   blunder (`task_blunder`), any listed task.
//! * **State generation**: regions from the perceived scene; each block question from
//!   the scene with the per-attribute errors; the JSON (or compact) state formatted from
//!   the five descriptions the prompt gives — nothing else.
//! * **Action prediction** (no image and no state in the prompt): it replays the action
//!   log by the rules from the start layout the workstation description implies (every
//!   block lying on its face on the table), resolving each placement's open parameters
//!   towards the goal of the task the prompt names, and plans from that believed state
//!   with the symbolic planner; then the plan errors of the profile (hallucinated,
//!   skipped, swapped steps, an overrun). Where its belief is wrong — a block never
//!   touched lies on its side, an operator's placement differed — so is its plan: the
//!   paper's point that a plan made without the state drifts from it.
//! * **Propagation** (any mode): from the state and the action the prompt shows, towards
//!   the goal of the task the prompt names: of the outcomes the rules allow, the one an
//!   optimal builder would pick, or, as a rule-knowledge error (`rule_error`), another;
//!   an action the rules reject changes nothing. The second query of the paper's two-step
//!   propagation reads the change the prompt describes; the next state then drifts by
//!   one attribute with probability `drift`.
//!
//! **Any scenario.** The model is generic over the [`Scenario`] (the block world by
//! default; [`SimModel::in_scenario`] for another): it reads the scenario's prompts with
//! the scenario's texts, and everything above that names blocks is the block world's
//! answer to a trait method of the block *what the simulated model knows*
//! (`step-scenario`): the attributes and the values they can show (misperception,
//! drift), what the log settles, the start the log is replayed from, the steps it can
//! hallucinate, reading a change back. `docs/SIM.md` (*Other scenarios*) says what is
//! generic and what the block world does on its own.
//!
//! An image the index does not hold is one it cannot see: it says so, and the stage
//! fails (recorded, as any rejected answer). A prompt it does not recognise gets "I do
//! not understand the question."
//!
//! Determinism: every sample's random source is seeded from (seed, the question, the
//! SHA-256 of the visible request — each message's role, texts and image hashes — and
//! the sample's index), so the same request gets the same answer under the same seed,
//! in-process or over HTTP, and a re-ask (whose conversation holds the rejected answer)
//! gets a fresh draw. The model id names the seed and a non-default profile, so cached
//! answers are never reused across them. It does not name the scene index: the index
//! holds the dataset's later images too, and nothing a model reports may depend on
//! those (a run's cache lives in its run directory, whose fingerprint fixes the dataset). Results made with it are
//! labelled `simulated model` and never reported as an LLM's.

pub mod read;
mod scenes;

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sha2::{Digest, Sha256};
use step_llm::{
    Capabilities, ChatModel, ChatRequest, ChatResponse, Choice, LlmError, ModelId, Part, Role,
    Usage, async_trait,
};
use step_scenario::{Blocks, Scenario};
use step_world::TaskSet;

use crate::config::{StateText, stage};
use read::{Asked, PropagationAsk, read_in};
pub use scenes::{SceneIndex, scene_key};

/// The pseudo-endpoint of the in-process simulated model.
pub const SIM_ENDPOINT: &str = "local:sim";

/// What the simulated model answers about an image its scene index does not hold.
pub const CANNOT_SEE: &str =
    "I cannot see this image: it shows no workstation I recognise, so I cannot describe it.";

/// What it answers to a prompt of no shape it knows.
pub const NOT_UNDERSTOOD: &str = "I do not understand the question.";

/// What it answers when asked for the remaining steps and it finds none to give (its
/// planner finds no plan, and the scenario has no step that does nothing).
pub const NOTHING_TO_DO: &str = "I cannot find any step that brings the structure closer.";

/// The simulated model's error profile. Probabilities are per event; the defaults are
/// reasoned guesses at a capable multi-modal model (see `docs/SIM.md`), not fitted to
/// the paper's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimProfile {
    /// Perception: a block's `location` is misread (0.03).
    pub location_error: f64,
    /// Perception: its `orientation` (0.04).
    pub orientation_error: f64,
    /// Perception: its `top_face`, the subtlest cue, a long side's direction relative to
    /// the image plane (0.06).
    pub top_face_error: f64,
    /// Perception: its `specific_location` on its base (0.04).
    pub specific_location_error: f64,
    /// Task estimation: weight `exp(−task_closeness · d_T)` of a task whose goal is
    /// `d_T` from the perceived state (0.25 per attribute).
    pub task_closeness: f64,
    /// Task estimation: the weight factor of a task the perceived state rules out (0.05).
    pub task_inconsistent: f64,
    /// Task estimation: a listed task named at random instead (0.05).
    pub task_blunder: f64,
    /// Per predicted step: an extra, hallucinated step is inserted before it (0.05).
    pub hallucinate: f64,
    /// Per predicted step: the step is left out (0.05).
    pub skip: f64,
    /// Per predicted step: swapped with the next (0.05: short-range order errors).
    pub reorder: f64,
    /// Per plan: 1–3 extra steps appended (0.30: LLM plans run long).
    pub overrun: f64,
    /// Per propagated action with several legal outcomes: another outcome than the one
    /// towards the named task's goal (0.05: imperfect rule knowledge).
    pub rule_error: f64,
    /// Per propagated state: one attribute of a moved block drifts (0.05).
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
            location_error: 0.03,
            orientation_error: 0.04,
            top_face_error: 0.06,
            specific_location_error: 0.04,
            task_closeness: 0.25,
            task_inconsistent: 0.05,
            task_blunder: 0.05,
            hallucinate: 0.05,
            skip: 0.05,
            reorder: 0.05,
            overrun: 0.30,
            rule_error: 0.05,
            drift: 0.05,
            malformed: 0.03,
            variation: 0.5,
            error_logprob: 0.8,
            logprob_noise: 2.0,
        }
    }
}

impl SimProfile {
    /// A profile without random errors: exact perception, no plan, rule or format
    /// errors, and task estimation that names the closest task the perceived state
    /// allows (for tests of the pipeline's plumbing). What it cannot know it still does
    /// not know: an ambiguous state can still get a wrong task, and a plan made from the
    /// action log alone still misses what the log does not say.
    pub fn perfect() -> Self {
        Self {
            location_error: 0.0,
            orientation_error: 0.0,
            top_face_error: 0.0,
            specific_location_error: 0.0,
            task_closeness: 50.0,
            task_inconsistent: 0.0,
            task_blunder: 0.0,
            hallucinate: 0.0,
            skip: 0.0,
            reorder: 0.0,
            overrun: 0.0,
            rule_error: 0.0,
            drift: 0.0,
            malformed: 0.0,
            variation: 0.0,
            ..Self::default()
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

    /// An index drawn by `weights`: the request's belief, shared by its samples, unless
    /// this sample strays (at `variation` times the belief's chance of being another
    /// index) and draws its own.
    fn choose(&mut self, weights: &[f64]) -> usize {
        let total: f64 = weights.iter().sum();
        let belief = weighted(&mut self.sys, weights);
        let share = weights
            .get(belief)
            .map_or(1.0, |w| w / total.max(f64::MIN_POSITIVE));
        let stray = (self.variation * (1.0 - share)).clamp(0.0, 1.0);
        if self.var.random_bool(stray) {
            let own = weighted(self.var, weights);
            if own != belief {
                self.penalised += 1;
            }
            own
        } else {
            belief
        }
    }
}

/// An index drawn with probability proportional to `weights` (0 if all are zero).
fn weighted(rng: &mut ChaCha8Rng, weights: &[f64]) -> usize {
    let total: f64 = weights.iter().filter(|w| **w > 0.0).sum();
    if total <= 0.0 {
        return 0;
    }
    let mut x = rng.random_range(0.0..total);
    for (i, w) in weights.iter().enumerate() {
        if *w <= 0.0 {
            continue;
        }
        if x < *w {
            return i;
        }
        x -= w;
    }
    weights.iter().rposition(|w| *w > 0.0).unwrap_or(0)
}

/// The simulated model, in a scenario (the block world unless said otherwise).
pub struct SimModel<S: Scenario = Blocks> {
    seed: u64,
    profile: SimProfile,
    scenario: Arc<S>,
    scenes: Arc<SceneIndex<S>>,
}

impl SimModel {
    /// A simulated model of the block world with `seed` and `profile`, knowing the
    /// tasks of `tasks` and seeing the images of `scenes`.
    pub fn new(
        seed: u64,
        profile: SimProfile,
        tasks: Arc<TaskSet>,
        scenes: Arc<SceneIndex>,
    ) -> Self {
        Self::in_scenario(seed, profile, Arc::new(Blocks::new(tasks)), scenes)
    }
}

impl<S: Scenario> SimModel<S> {
    /// A simulated model of `scenario` with `seed` and `profile`, knowing the
    /// scenario's rules, tasks and planner, and seeing the images of `scenes`.
    pub fn in_scenario(
        seed: u64,
        profile: SimProfile,
        scenario: Arc<S>,
        scenes: Arc<SceneIndex<S>>,
    ) -> Self {
        Self {
            seed,
            profile,
            scenario,
            scenes,
        }
    }

    fn rng(&self, stage_name: &str, body: &str, index: u64) -> ChaCha8Rng {
        let mut h = Sha256::new();
        h.update(self.seed.to_le_bytes());
        h.update(stage_name.as_bytes());
        h.update(b"\0");
        h.update(body.as_bytes());
        h.update(index.to_le_bytes());
        ChaCha8Rng::from_seed(h.finalize().into())
    }

    /// One sample's answer; error events go through `d`.
    fn answer(&self, asked: &Asked<'_, S, usize>, d: &mut Draw<'_>) -> String {
        let scn = self.scenario.as_ref();
        match asked {
            Asked::Task {
                tasks,
                history,
                image,
            } => self.estimate_task(tasks, history, *image, d),
            Asked::Regions { image } => match self.see(*image) {
                Some(scene) => scn.scene_regions(scene),
                None => CANNOT_SEE.to_string(),
            },
            Asked::Block { block, image } => match self.see(*image) {
                Some(scene) => {
                    let seen = self.perceive(scene.clone(), *block, d);
                    object_lines(scn, &seen, *block)
                }
                None => CANNOT_SEE.to_string(),
            },
            Asked::Format { descriptions, text } => format_state(scn, descriptions, *text),
            // The same per-attribute errors as the block questions, in one answer.
            Asked::Direct { image, text } => match self.see(*image) {
                Some(scene) => {
                    let descriptions: Vec<String> = (0..scn.objects().len())
                        .map(|i| {
                            let seen = self.perceive(scene.clone(), i, d);
                            object_lines(scn, &seen, i)
                        })
                        .collect();
                    format_state(scn, &descriptions, *text)
                }
                None => CANNOT_SEE.to_string(),
            },
            Asked::Actions { task, history } => self.predict(task, history, d),
            Asked::Correct { task, state, .. } => self.correct(task, state, d),
            Asked::Propagate {
                kind,
                task,
                history,
                state,
                actions,
                text,
            } => self.propagate(kind, task, history, state, actions, *text, d),
            Asked::Unreadable { why, .. } => format!("I cannot read {why} in your prompt."),
            Asked::Unknown => NOT_UNDERSTOOD.to_string(),
        }
    }

    fn see(&self, image: Option<&[u8]>) -> Option<&S::State> {
        image.and_then(|png| self.scenes.get(png))
    }

    /// The rate at which `attribute` is misread: the profile's rate of that name, the
    /// mean of the four for an attribute the profile does not name.
    fn misread_rate(&self, attribute: &str) -> f64 {
        let pr = &self.profile;
        match attribute {
            "location" => pr.location_error,
            "orientation" => pr.orientation_error,
            "top_face" => pr.top_face_error,
            "specific_location" => pr.specific_location_error,
            _ => {
                (pr.location_error
                    + pr.orientation_error
                    + pr.top_face_error
                    + pr.specific_location_error)
                    / 4.0
            }
        }
    }

    /// Misreads each attribute of object `object` with its probability: its value
    /// replaced by another the attribute can show.
    fn perceive(&self, mut state: S::State, object: usize, d: &mut Draw<'_>) -> S::State {
        let scn = self.scenario.as_ref();
        for (k, attribute) in scn.object_attributes(object).iter().enumerate() {
            if let Some(rng) = d.error(self.misread_rate(attribute)) {
                state = replace_value(scn, state, object, k, attribute, rng);
            }
        }
        state
    }

    fn estimate_task(
        &self,
        listed: &[String],
        history: &[S::Step],
        image: Option<&[u8]>,
        d: &mut Draw<'_>,
    ) -> String {
        let scn = self.scenario.as_ref();
        let Some(scene) = self.see(image) else {
            return CANNOT_SEE.to_string();
        };
        let mut seen = scene.clone();
        for i in 0..scn.objects().len() {
            seen = self.perceive(seen, i, d);
        }
        let seen = scn.settle_by_history(&seen, history);
        let known: Vec<&S::Task> = listed
            .iter()
            .filter_map(|name| scn.find_task(name).ok())
            .collect();
        if known.is_empty() {
            return "I do not know any of the structures listed.".to_string();
        }
        let pr = &self.profile;
        let weights: Vec<f64> = known
            .iter()
            .map(|t| {
                let w = (-pr.task_closeness * f64::from(scn.goal_distance(t, &seen))).exp();
                if scn.task_consistent(t, &seen) {
                    w
                } else {
                    w * pr.task_inconsistent
                }
            })
            .collect();
        let mut pick = d.choose(&weights);
        if let Some(rng) = d.error(pr.task_blunder) {
            pick = rng.random_range(0..known.len());
        }
        known
            .get(pick)
            .map_or_else(String::new, |t| scn.task_name(t).to_string())
    }

    fn predict(&self, task: &str, history: &[S::Step], d: &mut Draw<'_>) -> String {
        let Ok(t) = self.scenario.find_task(task) else {
            return format!("I do not know how to build `{task}`.");
        };
        let believed = self.believed_state(t, history);
        self.plan_with_errors(&believed, t, d)
    }

    /// The corrective re-ask: a plan from the state the prompt shows (the pipeline's
    /// own propagated state, not the truth), with the same error profile as
    /// [`Self::predict`].
    fn correct(&self, task: &str, state: &S::State, d: &mut Draw<'_>) -> String {
        let Ok(t) = self.scenario.find_task(task) else {
            return format!("I do not know how to build `{task}`.");
        };
        self.plan_with_errors(state, t, d)
    }

    /// The workstation the action log implies, replayed by the rules from the start
    /// the workstation description implies ([`Scenario::described_start`]), each
    /// step's open parameters resolved towards the task's goal. A step the belief
    /// cannot execute is applied one arm at a time where it can be
    /// ([`Scenario::single_arm_steps`]), and otherwise left out.
    fn believed_state(&self, task: &S::Task, history: &[S::Step]) -> S::State {
        let scn = self.scenario.as_ref();
        let mut s = scn.described_start();
        for step in history {
            if let Some(next) = scn.best_outcome(task, &s, step) {
                s = next;
                continue;
            }
            for single in scn.single_arm_steps(step) {
                if let Some(next) = scn.best_outcome(task, &s, &single) {
                    s = next;
                }
            }
        }
        s
    }

    /// The planner's steps from `believed` to the task's goal (none if it finds no
    /// plan), with hallucinated, skipped, swapped and overrun steps drawn from the
    /// error profile, written one numbered step per line.
    fn plan_with_errors(&self, believed: &S::State, task: &S::Task, d: &mut Draw<'_>) -> String {
        let scn = self.scenario.as_ref();
        let plan = scn
            .solve(believed, task, &scn.sim_solve_options())
            .map(|p| p.steps)
            .unwrap_or_default();
        let pr = &self.profile;
        let mut steps = Vec::new();
        let mut i = 0;
        while let Some(s) = plan.get(i) {
            if let Some(rng) = d.error(pr.hallucinate) {
                steps.push(scn.random_step(rng));
            }
            let skip = d.error(pr.skip).is_some();
            let swap = d.error(pr.reorder).is_some();
            match plan.get(i + 1) {
                _ if skip => {}
                Some(next) if swap => {
                    steps.push(next.clone());
                    steps.push(s.clone());
                    i += 1;
                }
                _ => steps.push(s.clone()),
            }
            i += 1;
        }
        if let Some(rng) = d.error(pr.overrun) {
            let extra = rng.random_range(1..=3);
            let mut fresh = ChaCha8Rng::seed_from_u64(rng.random());
            for _ in 0..extra {
                steps.push(scn.random_step(&mut fresh));
            }
        }
        if steps.is_empty() {
            match scn.idle_step() {
                Some(idle) => steps.push(idle),
                None => return NOTHING_TO_DO.to_string(),
            }
        }
        steps
            .iter()
            .enumerate()
            .map(|(i, s)| format!("{}. {}", i + 1, scn.step_text(s)))
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// The next state after `action` as the model works it out: the outcome towards
    /// the task's goal (the first outcome when the task is unknown), or another with
    /// probability `rule_error`; None if the rules reject the action.
    fn next_state(
        &self,
        task: Option<&S::Task>,
        state: &S::State,
        action: &S::Step,
        d: &mut Draw<'_>,
    ) -> Option<S::State> {
        let scn = self.scenario.as_ref();
        let mut options: Vec<S::State> = Vec::new();
        for (_, s) in scn.outcomes(state, action) {
            if !options.iter().any(|o| scn.same_objects(o, &s)) {
                options.push(s);
            }
        }
        let best = task
            .and_then(|t| scn.best_outcome(t, state, action))
            .and_then(|b| options.iter().position(|o| scn.same_objects(o, &b)))
            .unwrap_or(0);
        let mut pick = best;
        if options.len() > 1
            && let Some(rng) = d.error(self.profile.rule_error)
        {
            let k = rng.random_range(0..options.len() - 1);
            pick = if k >= best { k + 1 } else { k };
        }
        options.get(pick).cloned()
    }

    /// One drifting attribute ([`Scenario::drifting_attributes`]) of a moved object (of
    /// any object, if none moved) changes, with probability `drift`.
    fn drift(&self, before: &S::State, mut next: S::State, d: &mut Draw<'_>) -> S::State {
        let scn = self.scenario.as_ref();
        if let Some(rng) = d.error(self.profile.drift) {
            let all = 0..scn.objects().len();
            let moved: Vec<usize> = all
                .clone()
                .filter(|i| scn.object_values(&next, *i) != scn.object_values(before, *i))
                .collect();
            let pool = if moved.is_empty() {
                all.collect()
            } else {
                moved
            };
            if let Some(&i) = pool.get(rng.random_range(0..pool.len())) {
                let drifting = scn.drifting_attributes(i);
                if !drifting.is_empty()
                    && let Some(attribute) = drifting.get(rng.random_range(0..drifting.len()))
                    && let Some(k) = scn.object_attributes(i).iter().position(|a| a == attribute)
                {
                    next = replace_value(scn, next, i, k, attribute, rng);
                }
            }
        }
        next
    }

    #[allow(clippy::too_many_arguments)]
    fn propagate(
        &self,
        kind: &PropagationAsk,
        task: &str,
        history: &[S::Step],
        state: &S::State,
        actions: &[S::Step],
        text: StateText,
        d: &mut Draw<'_>,
    ) -> String {
        let scn = self.scenario.as_ref();
        let goal = scn.find_task(task).ok();
        let Some(action) = actions.first() else {
            return NOT_UNDERSTOOD.to_string();
        };
        let rejected = |a: &S::Step| {
            format!(
                "`{}` cannot be executed in this state; nothing changes.",
                scn.step_text(a)
            )
        };
        let change = |next: Option<&S::State>| match next {
            Some(n) => scn.describe_change(state, n),
            None => rejected(action),
        };
        match kind {
            PropagationAsk::Describe => change(self.next_state(goal, state, action, d).as_ref()),
            PropagationAsk::NextState { change: described } => {
                let mut after = history.to_vec();
                after.push(action.clone());
                let next = scn
                    .read_change(state, described)
                    .map(|s| scn.with_hidden_after(&s, &after))
                    .or_else(|| self.next_state(goal, state, action, d))
                    .unwrap_or_else(|| state.clone());
                state_answer(scn, &self.drift(state, next, d), text)
            }
            PropagationAsk::Fused => {
                let next = self.next_state(goal, state, action, d);
                let words = change(next.as_ref());
                let next = self.drift(state, next.unwrap_or_else(|| state.clone()), d);
                format!(
                    "Change: {words}\nNext state:\n{}",
                    state_answer(scn, &next, text)
                )
            }
            PropagationAsk::Batched => {
                // Each step starts from the model's own previous answer, as in the chain
                // of single propagations.
                let mut at = state.clone();
                let mut sections = Vec::new();
                for (j, a) in actions.iter().enumerate() {
                    let next = self.next_state(goal, &at, a, d);
                    let words = match &next {
                        Some(n) => scn.describe_change(&at, n),
                        None => rejected(a),
                    };
                    let next = self.drift(&at, next.unwrap_or_else(|| at.clone()), d);
                    sections.push(format!(
                        "Step {}: {words}\n{}",
                        j + 1,
                        state_answer(scn, &next, text)
                    ));
                    at = next;
                }
                sections.join("\n")
            }
            PropagationAsk::Choice { options } => {
                let read: Vec<Option<S::State>> =
                    options.iter().map(|o| scn.read_change(state, o)).collect();
                let best = goal.and_then(|g| scn.best_outcome(g, state, action));
                let right = best
                    .and_then(|b| {
                        read.iter()
                            .position(|o| o.as_ref().is_some_and(|o| scn.same_objects(o, &b)))
                    })
                    .unwrap_or(0);
                let mut pick = right;
                if options.len() > 1
                    && let Some(rng) = d.error(self.profile.rule_error)
                {
                    let k = rng.random_range(0..options.len() - 1);
                    pick = if k >= right { k + 1 } else { k };
                }
                (pick + 1).to_string()
            }
        }
    }
}

/// `state` with attribute `attribute` (the `k`-th) of object `object` replaced by
/// another value it can show, drawn from `rng`.
fn replace_value<S: Scenario>(
    scn: &S,
    state: S::State,
    object: usize,
    k: usize,
    attribute: &str,
    rng: &mut ChaCha8Rng,
) -> S::State {
    let current = scn
        .object_values(&state, object)
        .get(k)
        .cloned()
        .unwrap_or_default();
    let values = scn.attribute_values(object, attribute);
    let other = pick_other(&values, &current, rng);
    scn.with_value(&state, object, attribute, &other)
        .unwrap_or(state)
}

/// One object's attributes in the `attribute: value` lines the per-object question
/// asks for.
fn object_lines<S: Scenario>(scn: &S, state: &S::State, object: usize) -> String {
    scn.object_attributes(object)
        .iter()
        .zip(scn.object_values(state, object))
        .map(|(a, v)| format!("{a}: {v}"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The state from the objects' descriptions (`key: value` lines), in the form `text`;
/// a refusal naming what is missing if a description lacks an attribute.
fn format_state<S: Scenario>(scn: &S, descriptions: &[String], text: StateText) -> String {
    let labels = scn.objects();
    if descriptions.len() < labels.len() {
        return format!(
            "I cannot format the state: the prompt describes {} of the {} blocks.",
            descriptions.len(),
            count_word(labels.len())
        );
    }
    let mut objects = Vec::new();
    for (i, (d, label)) in descriptions.iter().zip(&labels).enumerate() {
        let attributes = scn.object_attributes(i);
        match described_fields(d, &attributes) {
            Ok(values) => objects.push((i, attributes, values)),
            Err(field) => {
                return format!(
                    "I cannot format the state: the description of block {label} does not give its {field}."
                );
            }
        }
    }
    match text {
        StateText::Compact => {
            let lines: Vec<String> = objects
                .iter()
                .map(|(i, _, values)| format!("{}: {}", scn.compact_key(*i), values.join("; ")))
                .collect();
            format!("```\n{}\n```", lines.join("\n"))
        }
        StateText::Json => {
            let mut obj = serde_json::Map::new();
            for (i, attributes, values) in &objects {
                let fields: serde_json::Map<String, serde_json::Value> = attributes
                    .iter()
                    .zip(values)
                    .map(|(a, v)| (a.clone(), serde_json::Value::String(v.clone())))
                    .collect();
                obj.insert(scn.object_key(*i), serde_json::Value::Object(fields));
            }
            let json = serde_json::to_string_pretty(&obj).unwrap_or_default();
            format!("```json\n{json}\n```")
        }
    }
}

/// A small count in words, as the refusal says it ("five blocks").
fn count_word(n: usize) -> String {
    const WORDS: [&str; 11] = [
        "zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
    ];
    WORDS
        .get(n)
        .map_or_else(|| n.to_string(), |w| (*w).to_string())
}

/// The values an object's answer gives (`key: value` lines) for `attributes`, in their
/// order; the first missing key otherwise.
fn described_fields<'a>(
    description: &str,
    attributes: &'a [String],
) -> Result<Vec<String>, &'a str> {
    attributes
        .iter()
        .map(|key| {
            description
                .lines()
                .filter_map(|l| l.split_once(':'))
                .find(|(k, _)| k.trim().eq_ignore_ascii_case(key))
                .map(|(_, v)| v.trim().to_string())
                .ok_or(key.as_str())
        })
        .collect()
}

/// A state as an answer in the form `text`, in a code fence.
fn state_answer<S: Scenario>(scn: &S, s: &S::State, text: StateText) -> String {
    match text {
        StateText::Json => format!("```json\n{}\n```", scn.state_json(s)),
        StateText::Compact => format!("```\n{}\n```", scn.state_compact(s)),
    }
}

fn pick_other(all: &[String], current: &str, rng: &mut ChaCha8Rng) -> String {
    let others: Vec<&String> = all.iter().filter(|v| *v != current).collect();
    others
        .get(rng.random_range(0..others.len().max(1)))
        .map_or_else(|| current.to_string(), |v| (*v).clone())
}

fn malformed(stage_name: &str, rng: &mut ChaCha8Rng) -> String {
    match stage_name {
        stage::TASK_ESTIMATION => "The operator seems to be building a tower of some kind.".into(),
        stage::STATE_FORMAT | stage::PROPAGATION_STATE | stage::STATE_DIRECT => {
            let n = rng.random_range(1..=5);
            format!("{{\"block {n}\": {{\"location\": \"table\", \"orientation\": \"upright\"")
        }
        stage::ACTION_PREDICTION | stage::ACTION_CORRECTION => {
            "1. Left: Grab block 2 | Right: Idle\n2. Then stack it.".into()
        }
        stage::PROPAGATION_FUSED => "Change: block 2 now rests on block 1.".into(),
        stage::PROPAGATION_BATCHED => "Step 1: block 2 now rests on block 1.\nStep 2:".into(),
        stage::PROPAGATION_CHOICE => "The block ends up on the structure.".into(),
        _ => String::new(),
    }
}

/// SHA-256 of what a request shows a model: each message's role, its texts and the
/// hashes of its images, in order. The `stage` label and the sampling options are not
/// part of it.
fn visible_hash(req: &ChatRequest) -> String {
    let mut h = Sha256::new();
    for m in &req.messages {
        h.update(match m.role {
            Role::System => b"S",
            Role::User => b"U",
            Role::Assistant => b"A",
        });
        for p in &m.parts {
            match p {
                Part::Text { text } => {
                    h.update(b"T");
                    h.update((text.len() as u64).to_le_bytes());
                    h.update(text.as_bytes());
                }
                Part::Image { png } => {
                    h.update(b"I");
                    h.update(scene_key(png));
                }
            }
        }
        h.update(b"\n");
    }
    hex::encode(h.finalize())
}

#[async_trait]
impl<S: Scenario> ChatModel for SimModel<S> {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        let asked = read_in(self.scenario.as_ref(), req);
        let stage_name = asked.stage();
        let body = visible_hash(req);
        let mut request_rng = self.rng(stage_name, &body, u64::MAX);
        let all_malformed = request_rng.random_bool(self.profile.malformed.clamp(0.0, 1.0));
        let systematic = self.rng(stage_name, &body, u64::MAX - 1);
        let mut choices = Vec::new();
        let mut completion_chars = 0;
        for i in 0..req.n.max(1) {
            let mut rng = self.rng(stage_name, &body, u64::from(i));
            let (text, errors) = if all_malformed {
                (malformed(stage_name, &mut rng), 0)
            } else {
                let mut d = Draw {
                    sys: systematic.clone(),
                    var: &mut rng,
                    variation: self.profile.variation,
                    penalised: 0,
                };
                let text = self.answer(&asked, &mut d);
                (text, d.penalised)
            };
            let tokens = (text.len() / 4).max(1);
            let total = -(0.02 * tokens as f64)
                - self.profile.error_logprob * f64::from(errors)
                - rng.random_range(0.0..self.profile.logprob_noise.max(1e-9));
            completion_chars += text.len();
            choices.push(if req.logprobs {
                // Spread the total evenly over the tokens.
                Choice::with_logprobs(text, vec![total / tokens as f64; tokens])
            } else {
                Choice::text(text)
            });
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
        let mut model = format!("sim-seed{}", self.seed);
        if self.profile != SimProfile::default() {
            model.push_str(&format!("-p{}", self.profile.digest()));
        }
        ModelId::new(model, SIM_ENDPOINT)
    }
}
