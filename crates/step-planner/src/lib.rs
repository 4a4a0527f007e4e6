//! # step-planner: the STEP pipeline and its estimators
//!
//! STEP (paper §III) turns a hand-over — the operator's actions `A_1..A_k` and one image
//! `I_k` — into the estimated task, the estimated current state, the remaining actions
//! and the predicted state after each, from which every action's assistance parameters
//! follow. The estimators:
//!
//! * **`llm`** ([`Pipeline`]): prompt templates ([`Prompts`]) → a [`step_llm::ModelRunner`]
//!   → parse and validate ([`parse`]), for any [`step_llm::ChatModel`]: task estimation
//!   ∥ state generation (regions → five concurrent block questions → JSON), then rollouts
//!   of action prediction and two-step state propagation, truncated at the first minimum
//!   of `d_T` ([`rollout`]). [`Pipeline::run_baseline`] is the AntGPT-style baseline.
//!   [`Schedule`] picks the paper's one-call-at-a-time order, the concurrent one
//!   (default) or faster ones (pipelined, speculative, streaming); the results are
//!   identical, only the time differs. [`Propagation`] and [`StateText`] **\[ext\]**
//!   change the queries (fused, batched or rule-guided propagation; compact states)
//!   and are off by default.
//! * **`sim`** ([`SimModel`]) **\[ext\]**: a simulated model behind the same trait. It
//!   is truth-blind: it reads the question from the prompt, sees images through a
//!   [`SceneIndex`] and answers from the world rules, the tasks and the planner with a
//!   seeded error profile, so offline runs go through the real prompts, parsers,
//!   sampling and scheduling. The pipeline cannot tell it from any other model.
//! * **`oracle`** ([`run_oracle`]) **\[ext\]**: the given true task and state plus the
//!   optimal symbolic planner; the upper bound.
//!
//! [`Planner`] wraps them for callers: `Planner::sim(..)` / `Planner::llm(..)` /
//! `Planner::oracle(..)`, then `planner.run(method, &hand_over)` for a [`Method`]: `Step`,
//! `Baseline`, or the extensions **\[ext\]** `StepVerified` (each propagated step
//! checked by the rules, one corrective re-ask) and `Hybrid` (STEP's task and state
//! estimation, then the symbolic planner from the estimated state).
//! The modules: [`config`](PipelineConfig) (the options), `pipeline` (the rollout loop,
//! its stages and its prefetching schedules), [`prompts`], [`parse`], [`describe`],
//! [`rollout`], [`stream`], [`sim`], and the oracle.
//!
//! Every run returns a [`PlanResult`]; a stage whose answer stays invalid after the
//! re-asks is a [`StageFailure`] in it, never a default.
//!
//! **Any scenario.** The pipeline, the schedules, the parsers and the oracle know the
//! world only through [`step_scenario::Scenario`]: `Pipeline<S>`, `Planner<S>`,
//! `PlanResult<S::State, S::Step, S::Params>` (the `…Of<S>` aliases), with the block
//! world (`step_scenario::Blocks`) as the default type, so block-world callers write
//! `Planner`, `PlanResult` as before. A scenario written as data plans with
//! `Planner::llm_in(model, recorder, selection, Arc::new(scenario), pool, config)` and
//! `Planner::oracle_in(..)`, with its own prompt templates (`tests/blocksworld.rs`).
//! The simulated model [`SimModel`] is generic too (`Planner::sim_in`).

mod config;
mod error;
pub mod events;
mod input;
pub mod names;
mod oracle;
pub mod parse;
mod pipeline;
mod planner;
pub mod prompts;
mod result;
pub mod rollout;
pub mod sim;
pub mod stream;

/// The block world's texts of states and changes (moved to `step-scenario`).
pub use step_scenario::describe;

pub use config::{
    DEFAULT_MAX_TOKENS, PipelineConfig, Propagation, Schedule, StateEstimation, StateText, stage,
};
pub use error::{ParseError, PlannerError};
pub use events::{PlanEvent, PlanEventOf, PlanEvents, PlanEventsOf};
pub use input::{Example, ExampleOf, ExamplePool, ExamplePoolOf, HandOver, HandOverOf};
pub use oracle::{ORACLE_LABEL, run_oracle};
pub use pipeline::Pipeline;
pub use planner::{Method, Planner, SIM_LABEL};
pub use prompts::Prompts;
pub use result::{
    FailureKind, PlanResult, PlanResultOf, RolloutTrace, RolloutTraceOf, StageFailure, Verification,
};
pub use sim::{SIM_ENDPOINT, SceneIndex, SimModel, SimProfile};
