//! `oracle` **\[ext\]**: ground-truth task and state, and the scenario's optimal symbolic
//! planner ([`Scenario::solve`]) for the steps — the upper bound a table can be
//! compared against. It makes no model call. The caller gives it the truth as the
//! hand-over's [`HandOver::given_task`] and [`HandOver::given_state`].

use std::collections::BTreeMap;

use step_scenario::Scenario;

use crate::error::PlannerError;
use crate::input::HandOverOf;
use crate::result::{PlanResult, PlanResultOf};

/// The label of oracle results.
pub const ORACLE_LABEL: &str = "oracle (ground truth + symbolic planner)";

/// Plans the hand-over from its given (true) task and state.
pub fn run_oracle<S: Scenario>(
    scn: &S,
    h: &HandOverOf<S>,
    opts: &S::SolveOptions,
) -> Result<PlanResultOf<S>, PlannerError> {
    let (Some(task), Some(state)) = (h.given_task.as_deref(), h.given_state.clone()) else {
        return Err(PlannerError::NoGroundTruth {
            method: "oracle".into(),
        });
    };
    let task = scn
        .find_task(task)
        .map_err(|e| PlannerError::BadGroundTruth {
            message: e.to_string(),
        })?;
    let plan = scn
        .solve(&state, task, opts)
        .map_err(|e| PlannerError::BadGroundTruth {
            message: e.to_string(),
        })?;
    let mut options = BTreeMap::from([("method".to_string(), "oracle".to_string())]);
    options.extend(scn.solve_option_texts(opts));
    options.insert("tasks".to_string(), scn.name().to_string());
    Ok(PlanResult {
        method: "oracle".into(),
        task: Some(scn.task_name(task).to_string()),
        state: Some(state),
        d_t: plan
            .states
            .iter()
            .map(|s| scn.goal_distance(task, s))
            .collect(),
        params: plan.params.into_iter().map(Some).collect(),
        steps: plan.steps,
        states: plan.states,
        flags: Vec::new(),
        rollouts: Vec::new(),
        failures: Vec::new(),
        options,
        label: ORACLE_LABEL.into(),
    })
}
