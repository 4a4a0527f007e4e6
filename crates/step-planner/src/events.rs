//! Progress events: what a plan has settled so far, reported as it forms.
//!
//! A caller that wants to show a plan while it is being made (the `step serve` stream,
//! an operator's page) gives the planner a [`PlanEvents`] sink. The pipeline calls it
//! when the task is estimated, when the state is estimated, after each rollout, and for
//! each step as soon as it is *final*. Truncation (SPEC §4.5) keeps a rollout's steps up
//! to the first minimum of `d_T`; a later state can only move that minimum further on,
//! never back, so a propagated step that lies before the first minimum seen so far is
//! kept whatever comes next, and is reported then — while the rest of the rollout is
//! still being propagated — not when the rollout or the plan is done. (A later rollout
//! only appends.) The
//! sink observes; it never changes a query, an answer or the [`crate::PlanResult`]
//! (a test compares the plans made with and without one).
//!
//! The sink is called from inside the pipeline's futures and must not block: push into
//! an unbounded channel, or record and return.

use std::fmt;
use std::sync::Arc;

use serde::Serialize;
use step_scenario::Scenario;
use step_world::{AssistanceParams, State, StepAction};

use crate::result::{RolloutTrace, StageFailure};

/// One event of a forming plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum PlanEvent<St = State, Sp = StepAction, P = AssistanceParams> {
    /// Task estimation finished (`task` is None if it failed; the failures say why).
    TaskEstimated {
        /// The estimated (or given) task.
        task: Option<String>,
        /// The stage's failures, if any.
        failures: Vec<StageFailure>,
    },
    /// State estimation finished (STEP only).
    StateEstimated {
        /// The estimated (or given) current state `S_k`.
        state: Option<St>,
        /// The stage's failures, if any.
        failures: Vec<StageFailure>,
    },
    /// One rollout finished: what was predicted, propagated and kept.
    Rollout {
        /// The rollout's index, from 0.
        index: usize,
        /// Its trace, as it appears in [`crate::PlanResult::rollouts`].
        trace: RolloutTrace<St, Sp>,
    },
    /// A step of the plan is final.
    Step {
        /// Its index in [`crate::PlanResult::steps`].
        index: usize,
        /// The step.
        step: Sp,
        /// Its assistance parameters (None for the baseline, or when no outcome of the
        /// step reaches its predicted state).
        params: Option<P>,
        /// Whether it is flagged (a predicted state no outcome reaches).
        flagged: bool,
        /// The predicted state after it (None for the baseline).
        state: Option<St>,
        /// `d_T` of that state.
        d_t: Option<u32>,
    },
}

impl<St, Sp, P> PlanEvent<St, Sp, P> {
    /// The event's name (its `event` tag).
    pub fn name(&self) -> &'static str {
        match self {
            PlanEvent::TaskEstimated { .. } => "task_estimated",
            PlanEvent::StateEstimated { .. } => "state_estimated",
            PlanEvent::Rollout { .. } => "rollout",
            PlanEvent::Step { .. } => "step",
        }
    }
}

/// Where a planner reports its [`PlanEvent`]s. Cheap to clone.
#[allow(clippy::type_complexity)]
pub struct PlanEvents<St = State, Sp = StepAction, P = AssistanceParams>(
    Arc<dyn Fn(PlanEvent<St, Sp, P>) + Send + Sync>,
);

/// The event of scenario `S`.
pub type PlanEventOf<S> =
    PlanEvent<<S as Scenario>::State, <S as Scenario>::Step, <S as Scenario>::Params>;
/// The event sink of scenario `S`.
pub type PlanEventsOf<S> =
    PlanEvents<<S as Scenario>::State, <S as Scenario>::Step, <S as Scenario>::Params>;

impl<St, Sp, P> Clone for PlanEvents<St, Sp, P> {
    fn clone(&self) -> Self {
        Self(Arc::clone(&self.0))
    }
}

impl<St, Sp, P> PlanEvents<St, Sp, P> {
    /// A sink that calls `f` with every event (it must not block).
    pub fn new(f: impl Fn(PlanEvent<St, Sp, P>) + Send + Sync + 'static) -> Self {
        Self(Arc::new(f))
    }

    pub(crate) fn emit(&self, event: PlanEvent<St, Sp, P>) {
        (self.0)(event);
    }
}

impl<St, Sp, P> fmt::Debug for PlanEvents<St, Sp, P> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("PlanEvents(..)")
    }
}
