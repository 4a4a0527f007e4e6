//! What a planner returns.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use step_scenario::Scenario;
use step_world::{AssistanceParams, State, StepAction};

/// One rollout: what was predicted and what was kept (SPEC §4.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound(deserialize = "St: Deserialize<'de>, Sp: Deserialize<'de>"))]
pub struct RolloutTrace<St = State, Sp = StepAction> {
    /// The history the action prediction was given (`A_1 .. A_l`), as a length.
    pub history_len: usize,
    /// The predicted actions, all of them.
    pub predicted: Vec<Sp>,
    /// The current state then the propagated states (fewer than `predicted + 1` when
    /// propagation stopped early at `d_T = 0` or failed).
    pub states: Vec<St>,
    /// The natural-language change descriptions of the propagation chain.
    pub descriptions: Vec<String>,
    /// `d_T` of `states`.
    pub d_t: Vec<u32>,
    /// How many predicted actions were kept (up to the first minimum of `d_T`).
    pub kept: usize,
    /// Whether propagation stopped at a state with `d_T = 0` before the last action.
    pub stopped_early: bool,
    /// Rule-guided propagation **\[ext\]**: indices into `predicted` of the actions the
    /// world rules reject (flagged without a model call; the state stays unchanged).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rejected: Vec<usize>,
    /// `step-verified` **\[ext\]**: the predicted steps the world rules rejected from
    /// the propagated state, in order (at most two: the one that triggered the corrective
    /// re-ask, and one in the corrected steps, where the rollout's plan was cut).
    /// `predicted` then holds the steps actually propagated: the accepted prefix and
    /// the corrected remainder.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub verification: Vec<Verification<Sp>>,
}

/// A predicted step the world rules rejected from the propagated state
/// (`step-verified`), and what was done about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verification<Sp = StepAction> {
    /// Its index in the rollout's steps (after earlier corrections).
    pub step: usize,
    /// The rejected step.
    pub action: Sp,
    /// The rules' reason ([`step_world::rules::explain`]), as shown to the model.
    pub violation: String,
    /// The steps the model had predicted from there on, the rejected one first, now
    /// replaced.
    pub dropped: Vec<Sp>,
    /// Whether a corrective re-ask was sent (false: the one re-ask was spent, and the
    /// rollout's plan ends before this step).
    pub reasked: bool,
}

/// Why a stage failed. Only a [`FailureKind::Model`] failure is an answer the model
/// gave: a [`FailureKind::Call`] failure (transport, HTTP, timeout, quota, a token
/// budget the answer ran into) says nothing about the method and must not be scored as
/// if it did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// The model answered, and the answer was still invalid after the re-asks.
    Model,
    /// The model call itself failed; no answer was given.
    Call,
    /// The hand-over lacks an input the configuration asked for (an ablation's given
    /// task or state).
    Input,
    /// `hybrid` **\[ext\]**: the symbolic planner found no plan from the estimated
    /// state (an illegal state, or the goal unreachable from it); the error keeps the
    /// reason and `raw_output` the estimated state.
    Unsolvable,
}

impl FailureKind {
    fn stored_before_kinds() -> Self {
        FailureKind::Model
    }
}

/// A stage whose answer was rejected (after the re-asks) or whose call failed. Recorded
/// as such: nothing is substituted for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageFailure {
    /// The stage (`task_estimation`, `state_format`, …).
    pub stage: String,
    /// The validation or model error.
    pub error: String,
    /// The last raw model output, if there was one.
    pub raw_output: Option<String>,
    /// How often the stage asked the model: 1 + the re-asks of rejected answers. (A
    /// model call's own HTTP tries are counted in its call record, not here.)
    #[serde(alias = "attempts")]
    pub asks: u32,
    /// Whether the model answered wrongly or the call failed (results stored before the
    /// distinction read as model failures).
    #[serde(default = "FailureKind::stored_before_kinds")]
    pub kind: FailureKind,
}

/// The output of one planner run on one hand-over.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound(deserialize = "St: Deserialize<'de>, Sp: Deserialize<'de>, P: Deserialize<'de>"))]
pub struct PlanResult<St = State, Sp = StepAction, P = AssistanceParams> {
    /// `step`, `step-verified`, `hybrid`, `baseline` or `oracle`.
    pub method: String,
    /// The estimated task (None if task estimation failed).
    pub task: Option<String>,
    /// The estimated current state `S_k` (None for the baseline or on failure).
    pub state: Option<St>,
    /// The returned actions `A_{k+1} .. A_l`.
    pub steps: Vec<Sp>,
    /// The states `S_k .. S_l` (empty for the baseline).
    pub states: Vec<St>,
    /// Assistance parameters per step: from `outcomes(S_{j-1}, A_j)` matching `S_j`
    /// exactly on the five blocks; None when none matches (flagged) or no state exists.
    pub params: Vec<Option<P>>,
    /// Indices into `steps` of actions whose predicted next state no outcome reaches.
    pub flags: Vec<usize>,
    /// `d_T` of `states` under the estimated task.
    pub d_t: Vec<u32>,
    /// One trace per rollout.
    pub rollouts: Vec<RolloutTrace<St, Sp>>,
    /// Stages that failed.
    pub failures: Vec<StageFailure>,
    /// Every option that changes outputs, by name.
    pub options: BTreeMap<String, String>,
    /// Who made the figures: the model id, `simulated model`, or `oracle`.
    pub label: String,
}

/// The result of scenario `S`.
pub type PlanResultOf<S> =
    PlanResult<<S as Scenario>::State, <S as Scenario>::Step, <S as Scenario>::Params>;
/// A rollout trace of scenario `S`.
pub type RolloutTraceOf<S> = RolloutTrace<<S as Scenario>::State, <S as Scenario>::Step>;
