//! Entry points for the CLI and the evaluation: one [`Planner`] per estimator, one
//! [`Method`] per plan kind.

use std::str::FromStr;
use std::sync::Arc;

use step_llm::{ChatModel, ModelRunner, Recorder, Selection};
use step_world::TaskSet;
use step_world::solver::SolveOptions;

use crate::error::PlannerError;
use crate::input::{ExamplePool, HandOver};
use crate::oracle::run_oracle;
use crate::pipeline::{Pipeline, PipelineConfig};
use crate::prompts::Prompts;
use crate::result::PlanResult;
use crate::sim::{SimModel, SimProfile};

/// What to plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// STEP: task and state estimation, rollouts of action prediction and propagation.
    Step,
    /// The AntGPT-style baseline: task estimation, one action prediction.
    Baseline,
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "step" => Ok(Method::Step),
            "baseline" => Ok(Method::Baseline),
            other => Err(format!(
                "unknown method `{other}` (expected step or baseline)"
            )),
        }
    }
}

/// An estimator: the `llm` family (any model, including `sim`) or the oracle.
#[derive(Clone)]
pub enum Planner {
    /// Prompts → model → parse/validate.
    Llm(Pipeline),
    /// Ground truth + symbolic planner (the method is ignored: it is always `oracle`).
    Oracle {
        /// The tasks.
        tasks: Arc<TaskSet>,
        /// Planner bounds.
        solve: SolveOptions,
    },
}

impl Planner {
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

    /// The `llm` pipeline over the simulated model with `seed` and `profile`.
    pub fn sim(
        seed: u64,
        profile: SimProfile,
        recorder: Recorder,
        tasks: Arc<TaskSet>,
        pool: Arc<ExamplePool>,
        config: PipelineConfig,
    ) -> Result<Self, PlannerError> {
        let model: Arc<dyn ChatModel> = Arc::new(SimModel::new(seed, profile, Arc::clone(&tasks)));
        Self::llm(model, recorder, Selection::MaxLogprob, tasks, pool, config)
    }

    /// The oracle with the default planner bounds.
    pub fn oracle(tasks: Arc<TaskSet>) -> Self {
        Planner::Oracle {
            tasks,
            solve: SolveOptions::default(),
        }
    }

    /// Plans one hand-over.
    pub async fn run(&self, method: Method, h: &HandOver) -> Result<PlanResult, PlannerError> {
        match (self, method) {
            (Planner::Llm(p), Method::Step) => p.run_step(h).await,
            (Planner::Llm(p), Method::Baseline) => p.run_baseline(h).await,
            (Planner::Oracle { tasks, solve }, _) => run_oracle(tasks, h, solve),
        }
    }
}
