//! Entry points for the CLI and the evaluation: one [`Planner`] per estimator, one
//! [`Method`] per plan kind.

use std::sync::Arc;

use step_llm::{ChatModel, ModelRunner, Recorder, Selection};
use step_scenario::{Blocks, Scenario};
use step_world::TaskSet;

use crate::config::PipelineConfig;
use crate::error::PlannerError;
use crate::events::{PlanEvent, PlanEventsOf};
use crate::input::{ExamplePool, ExamplePoolOf, HandOverOf};
use crate::oracle::run_oracle;
use crate::pipeline::Pipeline;
use crate::prompts::Prompts;
use crate::result::PlanResultOf;
use crate::sim::{SceneIndex, SimModel, SimProfile};

/// The label of results made with the simulated model.
pub const SIM_LABEL: &str = "simulated model";

/// What to plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// STEP: task and state estimation, rollouts of action prediction and propagation.
    Step,
    /// The AntGPT-style baseline: task estimation, one action prediction.
    Baseline,
    /// **\[ext\]** STEP whose predicted steps are checked against the world rules from
    /// the propagated state; the first rejected step triggers one corrective re-ask
    /// (the violation shown, the remaining steps asked for from there).
    StepVerified,
    /// **\[ext\]** Perception plus symbolic planning: STEP's task and state estimation
    /// (the same prompts), then the optimal symbolic planner from the estimated state
    /// to the estimated task's goal. No rollouts.
    Hybrid,
}

crate::text_enum!(Method, "method", {
    Step => "step",
    Baseline => "baseline",
    StepVerified => "step-verified",
    Hybrid => "hybrid",
});

impl Method {
    /// Whether the method runs rollouts (and so has a rollouts setting per unit).
    pub const fn has_rollouts(self) -> bool {
        matches!(self, Method::Step | Method::StepVerified)
    }

    /// Whether the method estimates the current state.
    pub const fn estimates_state(self) -> bool {
        !matches!(self, Method::Baseline)
    }
}

/// An estimator: the `llm` family (any model, including `sim`) or the oracle, in a
/// scenario (the block world unless said otherwise).
pub enum Planner<S: Scenario = Blocks> {
    /// Prompts → model → parse/validate.
    Llm(Pipeline<S>),
    /// Ground truth + symbolic planner (the method is ignored: it is always `oracle`).
    Oracle {
        /// The scenario.
        scenario: Arc<S>,
        /// Planner bounds.
        solve: S::SolveOptions,
    },
}

impl<S: Scenario> Clone for Planner<S> {
    fn clone(&self) -> Self {
        match self {
            Planner::Llm(p) => Planner::Llm(p.clone()),
            Planner::Oracle { scenario, solve } => Planner::Oracle {
                scenario: Arc::clone(scenario),
                solve: solve.clone(),
            },
        }
    }
}

impl Planner<Blocks> {
    /// The `llm` pipeline over `model` with the built-in prompts.
    pub fn llm(
        model: Arc<dyn ChatModel>,
        recorder: Recorder,
        selection: Selection,
        tasks: Arc<TaskSet>,
        pool: Arc<ExamplePool>,
        config: PipelineConfig,
    ) -> Result<Self, PlannerError> {
        let runner = ModelRunner::new(model, recorder, selection);
        Ok(Planner::Llm(Pipeline::new(
            runner,
            Arc::new(Prompts::builtin()?),
            tasks,
            pool,
            config,
        )))
    }

    /// The `llm` pipeline over the simulated model with `seed` and `profile`, seeing
    /// the images of `scenes`; its results are labelled `simulated model`.
    pub fn sim(
        seed: u64,
        profile: SimProfile,
        scenes: Arc<SceneIndex>,
        recorder: Recorder,
        tasks: Arc<TaskSet>,
        pool: Arc<ExamplePool>,
        config: PipelineConfig,
    ) -> Result<Self, PlannerError> {
        let model: Arc<dyn ChatModel> =
            Arc::new(SimModel::new(seed, profile, Arc::clone(&tasks), scenes));
        let planner = Self::llm(model, recorder, Selection::MaxLogprob, tasks, pool, config)?;
        Ok(planner.labelled(SIM_LABEL))
    }

    /// The oracle with the default planner bounds.
    pub fn oracle(tasks: Arc<TaskSet>) -> Self {
        Self::oracle_in(Arc::new(Blocks::new(tasks)))
    }
}

impl<S: Scenario> Planner<S> {
    /// The `llm` pipeline over `model` in `scenario`, with the scenario's prompts.
    pub fn llm_in(
        model: Arc<dyn ChatModel>,
        recorder: Recorder,
        selection: Selection,
        scenario: Arc<S>,
        pool: Arc<ExamplePoolOf<S>>,
        config: PipelineConfig,
    ) -> Result<Self, PlannerError> {
        let runner = ModelRunner::new(model, recorder, selection);
        let prompts = Arc::new(Prompts::of_scenario(scenario.as_ref())?);
        Ok(Planner::Llm(Pipeline::in_scenario(
            runner, prompts, scenario, pool, config,
        )))
    }

    /// The `llm` pipeline over the simulated model of `scenario` with `seed` and
    /// `profile`, seeing the images of `scenes`, with the scenario's prompts; its
    /// results are labelled `simulated model`.
    #[allow(clippy::too_many_arguments)]
    pub fn sim_in(
        seed: u64,
        profile: SimProfile,
        scenes: Arc<SceneIndex<S>>,
        recorder: Recorder,
        scenario: Arc<S>,
        pool: Arc<ExamplePoolOf<S>>,
        config: PipelineConfig,
    ) -> Result<Self, PlannerError> {
        let model: Arc<dyn ChatModel> = Arc::new(SimModel::in_scenario(
            seed,
            profile,
            Arc::clone(&scenario),
            scenes,
        ));
        let planner = Self::llm_in(
            model,
            recorder,
            Selection::MaxLogprob,
            scenario,
            pool,
            config,
        )?;
        Ok(planner.labelled(SIM_LABEL))
    }

    /// The oracle in `scenario` with the default planner bounds.
    pub fn oracle_in(scenario: Arc<S>) -> Self {
        Planner::Oracle {
            scenario,
            solve: S::SolveOptions::default(),
        }
    }

    /// The same planner, its results labelled `label` (an `llm` pipeline only; the
    /// oracle keeps its own).
    pub fn labelled(self, label: &str) -> Self {
        match self {
            Planner::Llm(p) => Planner::Llm(p.with_label(label)),
            oracle @ Planner::Oracle { .. } => oracle,
        }
    }

    /// Plans one hand-over.
    pub async fn run(
        &self,
        method: Method,
        h: &HandOverOf<S>,
    ) -> Result<PlanResultOf<S>, PlannerError> {
        match (self, method) {
            (Planner::Llm(p), Method::Step) => p.run_step(h).await,
            (Planner::Llm(p), Method::StepVerified) => p.run_step_verified(h).await,
            (Planner::Llm(p), Method::Hybrid) => p.run_hybrid(h).await,
            (Planner::Llm(p), Method::Baseline) => p.run_baseline(h).await,
            (Planner::Oracle { scenario, solve }, _) => run_oracle(scenario.as_ref(), h, solve),
        }
    }

    /// Plans one hand-over like [`Self::run`], reporting its progress to `events` as
    /// the plan forms ([`crate::events`]). The plan is the one [`Self::run`] returns.
    /// The oracle makes no model call and has no stages to wait for: it reports its
    /// whole plan when it is done.
    pub async fn run_with_events(
        &self,
        method: Method,
        h: &HandOverOf<S>,
        events: &PlanEventsOf<S>,
    ) -> Result<PlanResultOf<S>, PlannerError> {
        match self {
            Planner::Llm(p) => {
                Planner::Llm(p.clone().with_events(events.clone()))
                    .run(method, h)
                    .await
            }
            Planner::Oracle { .. } => {
                let r = self.run(method, h).await?;
                report_whole::<S>(&r, events);
                Ok(r)
            }
        }
    }
}

/// The events of a plan made at once.
fn report_whole<S: Scenario>(r: &PlanResultOf<S>, events: &PlanEventsOf<S>) {
    events.emit(PlanEvent::TaskEstimated {
        task: r.task.clone(),
        failures: Vec::new(),
    });
    events.emit(PlanEvent::StateEstimated {
        state: r.state.clone(),
        failures: Vec::new(),
    });
    for (index, step) in r.steps.iter().enumerate() {
        events.emit(PlanEvent::Step {
            index,
            step: step.clone(),
            params: r.params.get(index).cloned().flatten(),
            flagged: r.flags.contains(&index),
            state: r.states.get(index + 1).cloned(),
            d_t: r.d_t.get(index + 1).copied(),
        });
    }
}
