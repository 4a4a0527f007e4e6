//! The result JSON of one planned hand-over: what `step plan --json` prints and what
//! `step serve`'s `POST /v1/plan` answers, built here once so the two cannot drift.
//!
//! ```text
//! { "result": PlanResult, "calls": { calls, cache_hits, errors, tokens_in, tokens_out,
//!   cost_usd, critical_path_ms, total_latency_ms }, "wall_ms": u64 }
//! ```
//!
//! `wall_ms`, `calls.critical_path_ms` and `calls.total_latency_ms` are wall-clock
//! figures ([`WALL_CLOCK_FIELDS`]); everything else is a function of the hand-over, the
//! options and the model's answers.
//!
//! In any scenario, [`plan_json_in`] writes the result in the scenario's own words
//! ([`result_view`]): steps as its step texts, states as its JSON view (what the model
//! reads and writes), parameters as they serialize. For the block world that is exactly
//! [`plan_json`].

use std::time::Duration;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use step_llm::CallSummary;
use step_planner::{
    PipelineConfig, PlanResult, PlanResultOf, Propagation, RolloutTrace, RolloutTraceOf, Schedule,
    StateEstimation, StateText, Verification,
};
use step_scenario::Scenario;

/// The fields of [`plan_json`] that measure time rather than the plan, as JSON pointers.
pub const WALL_CLOCK_FIELDS: [&str; 3] = [
    "/wall_ms",
    "/calls/critical_path_ms",
    "/calls/total_latency_ms",
];

/// The call summary's JSON object (`calls` of [`plan_json`]).
pub fn calls_json(s: &CallSummary) -> Value {
    json!({
        "calls": s.calls, "cache_hits": s.cache_hits, "errors": s.errors,
        "tokens_in": s.tokens_in, "tokens_out": s.tokens_out, "cost_usd": s.cost_usd,
        "critical_path_ms": s.critical_path_ms, "total_latency_ms": s.total_latency_ms,
    })
}

/// The result JSON of a planned hand-over (see the module docs).
pub fn plan_json(result: &PlanResult, summary: &CallSummary, wall: Duration) -> Value {
    json!({
        "result": result,
        "calls": calls_json(summary),
        "wall_ms": u64::try_from(wall.as_millis()).unwrap_or(u64::MAX),
    })
}

/// The result JSON of a planned hand-over of any scenario, the result in the scenario's
/// own words ([`result_view`]); for the block world, exactly [`plan_json`].
pub fn plan_json_in<S: Scenario>(
    scenario: &S,
    result: &PlanResultOf<S>,
    summary: &CallSummary,
    wall: Duration,
) -> Value {
    json!({
        "result": result_view(scenario, result),
        "calls": calls_json(summary),
        "wall_ms": u64::try_from(wall.as_millis()).unwrap_or(u64::MAX),
    })
}

/// A state in the scenario's JSON view (`{"block 1": {...}}`, `{"block a": {...}}`).
pub fn state_view<S: Scenario>(scenario: &S, state: &S::State) -> Value {
    let text = scenario.state_json(state);
    serde_json::from_str(&text).unwrap_or(Value::String(text))
}

/// A rollout trace in the scenario's own words: steps as texts, states as JSON views.
pub fn trace_view<S: Scenario>(scenario: &S, t: &RolloutTraceOf<S>) -> RolloutTrace<Value, String> {
    let text = |s: &S::Step| scenario.step_text(s);
    RolloutTrace {
        history_len: t.history_len,
        predicted: t.predicted.iter().map(text).collect(),
        states: t.states.iter().map(|s| state_view(scenario, s)).collect(),
        descriptions: t.descriptions.clone(),
        d_t: t.d_t.clone(),
        kept: t.kept,
        stopped_early: t.stopped_early,
        rejected: t.rejected.clone(),
        verification: t
            .verification
            .iter()
            .map(|v| Verification {
                step: v.step,
                action: text(&v.action),
                violation: v.violation.clone(),
                dropped: v.dropped.iter().map(text).collect(),
                reasked: v.reasked,
            })
            .collect(),
    }
}

/// A plan result in the scenario's own words: steps as its step texts, states as its
/// JSON view, the parameters as they are. The block world's result serializes to the
/// same JSON either way.
pub fn result_view<S: Scenario>(
    scenario: &S,
    r: &PlanResultOf<S>,
) -> PlanResult<Value, String, S::Params> {
    PlanResult {
        method: r.method.clone(),
        task: r.task.clone(),
        state: r.state.as_ref().map(|s| state_view(scenario, s)),
        steps: r.steps.iter().map(|s| scenario.step_text(s)).collect(),
        states: r.states.iter().map(|s| state_view(scenario, s)).collect(),
        params: r.params.clone(),
        flags: r.flags.clone(),
        d_t: r.d_t.clone(),
        rollouts: r.rollouts.iter().map(|t| trace_view(scenario, t)).collect(),
        failures: r.failures.clone(),
        options: r.options.clone(),
        label: r.label.clone(),
    }
}

/// The options of `step plan` that shape the pipeline, with its defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanOptions {
    /// Maximum rollouts (`--rollouts`).
    pub rollouts: u32,
    /// The order of the queries (`--schedule`; time only).
    #[serde(with = "text")]
    pub schedule: Schedule,
    /// State propagation (`--propagation`).
    #[serde(with = "text")]
    pub propagation: Propagation,
    /// How states are written (`--state-text`).
    #[serde(with = "text")]
    pub state_text: StateText,
    /// How the state is estimated (`--state-estimation`: the paper's chain, or one call).
    #[serde(with = "text")]
    pub state_estimation: StateEstimation,
    /// Seed of the simulated model (`--seed`).
    pub seed: u64,
}

impl Default for PlanOptions {
    fn default() -> Self {
        let c = PipelineConfig::default();
        Self {
            rollouts: c.max_rollouts,
            schedule: c.schedule,
            propagation: c.propagation,
            state_text: c.state_text,
            state_estimation: c.state_estimation,
            seed: 0,
        }
    }
}

impl PlanOptions {
    /// The pipeline configuration these options give.
    pub fn pipeline_config(&self) -> PipelineConfig {
        PipelineConfig {
            max_rollouts: self.rollouts,
            schedule: self.schedule,
            propagation: self.propagation,
            state_text: self.state_text,
            state_estimation: self.state_estimation,
            ..PipelineConfig::default()
        }
    }
}

/// Serde through the `text_enum!` forms (`"two-step"`, `"rule-guided"`, …), the forms
/// the flags take.
mod text {
    use std::fmt::Display;
    use std::str::FromStr;

    use serde::{Deserialize, Deserializer, Serializer};

    pub(super) fn serialize<T: Display, S: Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(v)
    }

    pub(super) fn deserialize<'de, T, D>(d: D) -> Result<T, D::Error>
    where
        T: FromStr<Err = String>,
        D: Deserializer<'de>,
    {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_read_the_flag_forms_and_default_like_the_flags() {
        let o: PlanOptions =
            serde_json::from_str(r#"{"propagation": "rule-guided", "schedule": "streaming"}"#)
                .unwrap();
        assert_eq!(o.propagation, Propagation::RuleGuided);
        assert_eq!(o.schedule, Schedule::Streaming);
        assert_eq!(o.rollouts, 3);
        let e = serde_json::from_str::<PlanOptions>(r#"{"propagation": "sideways"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown propagation `sideways`"), "{e}");
        assert!(serde_json::from_str::<PlanOptions>(r#"{"rollout": 2}"#).is_err());
    }

    #[test]
    fn the_block_worlds_result_in_its_own_words_is_its_serialization() {
        let tasks = std::sync::Arc::new(step_world::TaskSet::builtin().unwrap());
        let blocks = step_scenario::Blocks::new(tasks.clone());
        let goal = tasks.tasks[0].goal;
        let step: step_world::StepAction = "Left: Pick block 1 | Right: Idle".parse().unwrap();
        let r = PlanResult {
            method: "step".into(),
            task: Some(tasks.tasks[0].name.clone()),
            state: Some(goal),
            steps: vec![step],
            states: vec![goal, goal],
            params: vec![Some(step_world::AssistanceParams::NONE), None],
            flags: vec![0],
            d_t: vec![0, 0],
            rollouts: vec![RolloutTrace {
                history_len: 2,
                predicted: vec![step, step],
                states: vec![goal],
                descriptions: vec!["nothing moves".into()],
                d_t: vec![0],
                kept: 1,
                stopped_early: true,
                rejected: vec![1],
                verification: vec![Verification {
                    step: 1,
                    action: step,
                    violation: "no".into(),
                    dropped: vec![step],
                    reasked: false,
                }],
            }],
            failures: Vec::new(),
            options: [("rollouts".to_string(), "3".to_string())].into(),
            label: "simulated model".into(),
        };
        let summary = CallSummary::default();
        let wall = Duration::from_millis(7);
        assert_eq!(
            plan_json_in(&blocks, &r, &summary, wall),
            plan_json(&r, &summary, wall)
        );
    }
}
