//! The result JSON of one planned hand-over: what `step plan --json` prints and what
//! `step serve`'s `POST /v1/plan` answers, built here once so the two cannot drift.
//!
//! ```text
//! { "result": PlanResult + "step_texts", "calls": { calls, cache_hits, errors, tokens_in,
//!   tokens_out, cost_usd, critical_path_ms, total_latency_ms }, "wall_ms": u64 }
//! ```
//!
//! [`plan_json_of`] writes it; `step_texts` are the plan's steps in the scenario's step
//! texts ([`plan_value`]).
//!
//! `wall_ms`, `calls.critical_path_ms` and `calls.total_latency_ms` are wall-clock
//! figures ([`WALL_CLOCK_FIELDS`]); everything else is a function of the hand-over, the
//! options and the model's answers.

use std::time::Duration;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use step_llm::CallSummary;
use step_planner::{PipelineConfig, PlanResult, Propagation, Schedule, StateEstimation, StateText};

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
pub fn plan_json<St, Sp, P>(
    result: &PlanResult<St, Sp, P>,
    summary: &CallSummary,
    wall: Duration,
) -> Value
where
    PlanResult<St, Sp, P>: Serialize,
{
    json!({
        "result": result,
        "calls": calls_json(summary),
        "wall_ms": u64::try_from(wall.as_millis()).unwrap_or(u64::MAX),
    })
}

/// A plan of scenario `S` as JSON, with its steps also in the scenario's step texts
/// (`step_texts`): a PDDL scenario's steps serialize as action and object indices, so
/// the texts make results and `step plan --json` read the same in every scenario.
pub fn plan_value<S: step_scenario::Scenario>(
    scn: &S,
    plan: &step_planner::PlanResultOf<S>,
) -> serde_json::Result<Value> {
    let mut v = serde_json::to_value(plan)?;
    if let Some(obj) = v.as_object_mut() {
        let texts = plan
            .steps
            .iter()
            .map(|s| Value::String(scn.step_text(s)))
            .collect();
        obj.insert("step_texts".into(), Value::Array(texts));
    }
    Ok(v)
}

/// [`plan_json`] of a plan of scenario `S`, its result with `step_texts`
/// ([`plan_value`]).
pub fn plan_json_of<S: step_scenario::Scenario>(
    scn: &S,
    result: &step_planner::PlanResultOf<S>,
    summary: &CallSummary,
    wall: Duration,
) -> serde_json::Result<Value> {
    let mut v = plan_json(result, summary, wall);
    v["result"] = plan_value(scn, result)?;
    Ok(v)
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
}
