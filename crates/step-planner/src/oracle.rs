//! `oracle` **\[ext\]**: ground-truth task and state, and the optimal symbolic planner
//! ([`step_world::solver::solve`]) for the steps — the upper bound a table can be
//! compared against. It makes no model call.

use std::collections::BTreeMap;

use step_world::TaskSet;
use step_world::solver::{SolveOptions, solve};

use crate::error::PlannerError;
use crate::input::HandOver;
use crate::result::PlanResult;

/// The label of oracle results.
pub const ORACLE_LABEL: &str = "oracle (ground truth + symbolic planner)";

/// Plans the hand-over from its ground truth.
pub fn run_oracle(
    tasks: &TaskSet,
    h: &HandOver,
    opts: &SolveOptions,
) -> Result<PlanResult, PlannerError> {
    let truth = h
        .ground_truth
        .as_deref()
        .ok_or_else(|| PlannerError::NoGroundTruth {
            method: "oracle".into(),
        })?;
    let task = tasks
        .get(&truth.task)
        .map_err(|e| PlannerError::BadGroundTruth {
            message: e.to_string(),
        })?;
    let plan =
        solve(&truth.state, &task.relabeled, opts).map_err(|e| PlannerError::BadGroundTruth {
            message: e.to_string(),
        })?;
    let options = BTreeMap::from([
        ("method".to_string(), "oracle".to_string()),
        ("arms".to_string(), format!("{:?}", opts.arms)),
        (
            "max_expansions".to_string(),
            opts.max_expansions.to_string(),
        ),
        ("tasks".to_string(), tasks.scenario.clone()),
    ]);
    Ok(PlanResult {
        method: "oracle".into(),
        task: Some(task.name.clone()),
        state: Some(truth.state),
        d_t: plan.states.iter().map(|s| task.distance(s)).collect(),
        params: plan.params.iter().copied().map(Some).collect(),
        steps: plan.steps,
        states: plan.states,
        flags: Vec::new(),
        rollouts: Vec::new(),
        failures: Vec::new(),
        options,
        label: ORACLE_LABEL.into(),
    })
}
