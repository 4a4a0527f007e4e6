//! `step report RUN`: the paper's tables from a run's results database.
//!
//! Tables (paper §V): the main table (method × completion %, every metric), the rollouts
//! ablation, the model comparison, the splits by task correctness and by current-state
//! error, and the runtime. The ablations are at 50 % completion (or the nearest completion
//! of the run, named in the caption). Every table names its model and the label its
//! results carry (`simulated model` for `sim`), so simulated figures are never mistaken
//! for an LLM's.
//!
//! Missing values are never zeros: a unit whose planner run failed outright is counted in
//! *errors* and has no metrics; a unit with a failed stage is counted in *stage fail.*;
//! task correctness and current-state error are averaged over the units that have them
//! (the baseline has no state). Empty plans score 0 % executability and are counted.
//!
//! Pending units (a model call failed, or the run was interrupted while they were in
//! flight) are not results and are left out of every figure. When a run has pending
//! units or units not yet run, every table starts with "incomplete: N of M units",
//! broken down per model and method, so an unequal n is never silent, and a note at the
//! top says how to finish the run.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rusqlite::Connection;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::error::EvalError;
use crate::metrics::UnitMetrics;
use crate::plot::{Plot, Series, render};
use crate::run::RESULTS_DB;

/// Name of the Markdown report in a run directory.
pub const REPORT_MD: &str = "report.md";
/// Name of the JSON report in a run directory.
pub const REPORT_JSON: &str = "report.json";
/// Name of the HTML report in a run directory.
pub const REPORT_HTML: &str = "report.html";
/// The plots' directory in a run directory.
pub const PLOTS_DIR: &str = "plots";

/// One table: a title, a caption naming the model, columns and rows (numbers, strings or
/// null for a missing value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// Short name (`main`, `rollouts`, …).
    pub name: String,
    /// The title.
    pub title: String,
    /// The caption (names the model).
    pub caption: String,
    /// Column headers.
    pub columns: Vec<String>,
    /// Rows.
    pub rows: Vec<Vec<Value>>,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The run directory's name.
    pub run: String,
    /// The scenario the run's dataset is of (`blocks` for runs made before scenarios).
    #[serde(default = "blocks_scenario")]
    pub scenario: String,
    /// Units in the database.
    pub units: usize,
    /// The tables, in report order.
    pub tables: Vec<Table>,
    /// Plot files under `plots/`.
    pub plots: Vec<String>,
    /// What the reader must know about the run's configuration (the ablations given
    /// ground truth).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

fn blocks_scenario() -> String {
    step_sim::dataset::BLOCKS_SCENARIO.into()
}

/// The scenario of the run in `conn` (`blocks` when it records none: a run made before
/// scenarios existed).
pub(crate) fn run_scenario(conn: &Connection) -> String {
    conn.query_row(
        "SELECT value FROM run_config WHERE key = ?1",
        [crate::run::SCENARIO_KEY],
        |r| r.get(0),
    )
    .unwrap_or_else(|_| blocks_scenario())
}

/// Where the report went.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    /// `report.md`.
    pub markdown: PathBuf,
    /// `report.json`.
    pub json: PathBuf,
    /// `report.html` (with the plots under `plots/`).
    pub html: PathBuf,
    /// The report itself.
    pub report: Report,
    /// The Markdown text.
    pub text: String,
    /// What the user should know about the report (storyboards left out because the
    /// run's dataset was not found), for stderr.
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone)]
struct Row {
    model: String,
    label: String,
    method: String,
    completion: u32,
    rollouts: u32,
    ok: bool,
    metrics: Option<UnitMetrics>,
    stage_failures: usize,
    /// (stage, attempts) of each failed stage.
    failed_stages: Vec<(String, u32)>,
    /// `step-verified`: (rejected steps, corrective re-asks) over the unit's rollouts.
    verification: (u32, u32),
    seconds: f64,
    calls: u64,
    tokens_in: u64,
    tokens_out: u64,
    cost: f64,
}

fn load_rows(conn: &Connection, db: &Path) -> Result<Vec<Row>, EvalError> {
    let err = |e: &dyn std::fmt::Display| EvalError::db(db, e);
    let mut stmt = conn
        .prepare(
            "SELECT model, label, method, completion, rollouts, status, metrics, stage_failures,
             seconds, calls, tokens_in, tokens_out, cost_usd, plan FROM units
             WHERE status != 'pending' ORDER BY idx",
        )
        .map_err(|e| err(&e))?;
    let rows = stmt
        .query_map([], |r| {
            let metrics: Option<String> = r.get(6)?;
            let plan = r
                .get::<_, Option<String>>(13)?
                .and_then(|p| serde_json::from_str::<PlanFailures>(&p).ok());
            let u = |i: usize| r.get::<_, i64>(i).map(|v| u64::try_from(v).unwrap_or(0));
            Ok(Row {
                model: r.get(0)?,
                label: r.get(1)?,
                method: r.get(2)?,
                completion: u32::try_from(u(3)?).unwrap_or(0),
                rollouts: u32::try_from(u(4)?).unwrap_or(0),
                ok: r.get::<_, String>(5)? == "ok",
                metrics: metrics.and_then(|m| serde_json::from_str(&m).ok()),
                stage_failures: usize::try_from(u(7)?).unwrap_or(0),
                failed_stages: plan
                    .as_ref()
                    .map(|p| {
                        p.failures
                            .iter()
                            .map(|f| (f.stage.clone(), f.asks))
                            .collect()
                    })
                    .unwrap_or_default(),
                verification: plan.as_ref().map_or((0, 0), |p| {
                    let all = p.rollouts.iter().flat_map(|t| &t.verification);
                    let (mut rejected, mut reasks) = (0, 0);
                    for v in all {
                        rejected += 1;
                        reasks += u32::from(v.reasked);
                    }
                    (rejected, reasks)
                }),
                seconds: r.get(8)?,
                calls: u(9)?,
                tokens_in: u(10)?,
                tokens_out: u(11)?,
                cost: r.get(12)?,
            })
        })
        .map_err(|e| err(&e))?;
    rows.collect::<rusqlite::Result<Vec<_>>>()
        .map_err(|e| err(&e))
}

/// The part of a stored `PlanResult` the report needs.
#[derive(Deserialize)]
struct PlanFailures {
    #[serde(default)]
    failures: Vec<step_planner::StageFailure>,
    #[serde(default)]
    rollouts: Vec<TraceVerification>,
}

/// The part of a stored rollout trace the report needs.
#[derive(Deserialize)]
struct TraceVerification {
    #[serde(default)]
    verification: Vec<StepRejected>,
}

/// The part of a stored verification the report needs: whether the rollout re-asked
/// (its step is the scenario's, so it is not read).
#[derive(Deserialize)]
struct StepRejected {
    #[serde(default)]
    reasked: bool,
}

/// Aggregates of a group of units.
#[derive(Debug, Default)]
struct Agg {
    n: usize,
    errors: usize,
    stage_failures: usize,
    empty: usize,
    exec: Vec<f64>,
    fe: Vec<f64>,
    fe_exact: Vec<f64>,
    lcs: Vec<f64>,
    len: Vec<f64>,
    task: Vec<f64>,
    cse: Vec<f64>,
    seconds: Vec<f64>,
    calls: Vec<f64>,
    tin: Vec<f64>,
    tout: Vec<f64>,
    cost: f64,
}

fn agg<'a>(rows: impl Iterator<Item = &'a Row>) -> Agg {
    let mut a = Agg::default();
    for r in rows {
        a.n += 1;
        if !r.ok {
            a.errors += 1;
        }
        if r.stage_failures > 0 {
            a.stage_failures += 1;
        }
        a.seconds.push(r.seconds);
        a.calls.push(r.calls as f64);
        a.tin.push(r.tokens_in as f64);
        a.tout.push(r.tokens_out as f64);
        a.cost += r.cost;
        if let Some(m) = &r.metrics {
            if m.empty_plan {
                a.empty += 1;
            }
            a.exec.push(m.executability);
            a.fe.push(m.final_error);
            a.fe_exact.push(m.final_error_exact);
            a.lcs.push(m.lcs);
            a.len.push(m.predicted as f64);
            if let Some(t) = m.task_correct {
                a.task.push(if t { 100.0 } else { 0.0 });
            }
            if let Some(c) = m.current_state_error {
                a.cse.push(f64::from(c));
            }
        }
    }
    a
}

fn mean(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        None
    } else {
        Some(v.iter().sum::<f64>() / v.len() as f64)
    }
}

fn sd(v: &[f64]) -> Option<f64> {
    let m = mean(v)?;
    if v.len() < 2 {
        return Some(0.0);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
    Some(var.sqrt())
}

fn num(x: Option<f64>) -> Value {
    x.map_or(Value::Null, |x| {
        serde_json::Number::from_f64((x * 100.0).round() / 100.0).map_or(Value::Null, Value::Number)
    })
}

fn int(x: usize) -> Value {
    Value::from(x)
}

/// The STEP rollouts used in the main table: the largest of the run.
fn main_rollouts(rows: &[&Row]) -> u32 {
    rows.iter()
        .filter(|r| has_rollouts(&r.method))
        .map(|r| r.rollouts)
        .max()
        .unwrap_or(0)
}

/// `step` and `step-verified`: the methods with a rollouts setting.
fn has_rollouts(method: &str) -> bool {
    method
        .parse::<step_planner::Method>()
        .is_ok_and(|m| m.has_rollouts())
}

fn in_main(r: &Row, step_r: u32) -> bool {
    !has_rollouts(&r.method) || r.rollouts == step_r
}

fn method_order(m: &str) -> u8 {
    match m {
        "baseline" => 0,
        "step" => 1,
        "step-verified" => 2,
        "hybrid" => 3,
        "oracle" => 4,
        _ => 5,
    }
}

fn model_caption(model: &str, label: &str) -> String {
    if is_simulated(label) {
        format!("model `{model}` — {label} (what it sees and knows: {SIM_DOC}): not an LLM result")
    } else {
        format!("model `{model}` ({label})")
    }
}

/// Whether results with this label come from the simulated model (in-process or served).
fn is_simulated(label: &str) -> bool {
    label.starts_with(step_planner::SIM_LABEL)
}

/// The page on the simulated model, written beside the report when a table shows its
/// figures (`docs/SIM.md` of STEP-rs).
pub const SIM_DOC: &str = "SIM.md";

const SIM_DOC_TEXT: &str = include_str!("../../../docs/SIM.md");

/// The completion the ablations use: 50 % or the nearest one of the run.
fn ablation_completion(rows: &[Row]) -> Option<u32> {
    let all: BTreeSet<u32> = rows.iter().map(|r| r.completion).collect();
    all.iter().copied().min_by_key(|c| c.abs_diff(50))
}

fn build(rows: &[Row], run: &str) -> Report {
    let mut tables = Vec::new();
    let models: Vec<(String, String)> = {
        let mut seen = Vec::<(String, String)>::new();
        for r in rows {
            if !seen.iter().any(|(m, _)| *m == r.model) {
                seen.push((r.model.clone(), r.label.clone()));
            }
        }
        seen
    };
    let at = ablation_completion(rows).unwrap_or(50);
    let mut methods: Vec<String> = rows.iter().map(|r| r.method.clone()).collect();
    methods.sort_by_key(|m| (method_order(m), m.clone()));
    methods.dedup();
    let completions: BTreeSet<u32> = rows.iter().map(|r| r.completion).collect();

    for (model, label) in &models {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.model == *model).collect();
        let step_r = main_rollouts(&mine);
        let caption = model_caption(model, label);
        // "Comparison with the baseline" only where there is a baseline to compare with:
        // the oracle's table is the upper bound, not a comparison.
        let has = |f: &dyn Fn(&str) -> bool| mine.iter().any(|r| f(&r.method));
        let title = if !has(&|m| m != "oracle") {
            "Upper bound: the oracle (true task and state, optimal symbolic plan)"
        } else if has(&|m| m == "baseline") && has(&|m| m != "baseline") {
            "Comparison with the baseline"
        } else {
            "Main results"
        };
        let mut main = Table {
            name: format!("main/{model}"),
            title: title.into(),
            caption: format!(
                "{caption}{}; final error relabeling-invariant (exact labels in parentheses)",
                if step_r > 0 {
                    format!("; STEP with {step_r} rollout(s)")
                } else {
                    String::new()
                }
            ),
            columns: [
                "Method",
                "Compl. %",
                "n",
                "Exec. % ↑",
                "Final err. ↓",
                "Final err. exact ↓",
                "LCS % ↑",
                "Task corr. % ↑",
                "Curr. st. err. ↓",
                "Plan len.",
                "Empty plans",
                "Stage fail.",
                "Errors",
            ]
            .map(String::from)
            .to_vec(),
            rows: Vec::new(),
        };
        for m in &methods {
            for &c in &completions {
                let a = agg(mine
                    .iter()
                    .copied()
                    .filter(|r| r.method == *m && r.completion == c && in_main(r, step_r)));
                if a.n == 0 {
                    continue;
                }
                main.rows.push(vec![
                    Value::from(m.as_str()),
                    Value::from(c),
                    int(a.n),
                    num(mean(&a.exec)),
                    num(mean(&a.fe)),
                    num(mean(&a.fe_exact)),
                    num(mean(&a.lcs)),
                    num(mean(&a.task)),
                    num(mean(&a.cse)),
                    num(mean(&a.len)),
                    int(a.empty),
                    int(a.stage_failures),
                    int(a.errors),
                ]);
            }
        }
        tables.push(main);

        let step_at: Vec<&Row> = mine
            .iter()
            .copied()
            .filter(|r| r.method == "step" && r.completion == at)
            .collect();
        let rs: BTreeSet<u32> = step_at.iter().map(|r| r.rollouts).collect();
        if !rs.is_empty() {
            let mut t = Table {
                name: format!("rollouts/{model}"),
                title: format!("Ablation of rollouts for {at} % task completion"),
                caption: caption.clone(),
                columns: [
                    "Rollouts",
                    "n",
                    "Exec. % ↑",
                    "Final err. ↓",
                    "LCS % ↑",
                    "Plan len.",
                    "Stage fail.",
                    "Errors",
                ]
                .map(String::from)
                .to_vec(),
                rows: Vec::new(),
            };
            for r in rs {
                let a = agg(step_at.iter().copied().filter(|x| x.rollouts == r));
                t.rows.push(vec![
                    Value::from(r),
                    int(a.n),
                    num(mean(&a.exec)),
                    num(mean(&a.fe)),
                    num(mean(&a.lcs)),
                    num(mean(&a.len)),
                    int(a.stage_failures),
                    int(a.errors),
                ]);
            }
            tables.push(t);
        }

        let splits: &[(&str, &str, u8)] = if model == crate::run::ORACLE_MODEL {
            // The oracle's task and state are the ground truth: nothing to split.
            &[]
        } else {
            &[
                ("task_split", "Ablation of task correctness", 0u8),
                ("state_split", "Ablation of current state error", 1u8),
            ]
        };
        for &(name, title, key) in splits {
            let mut t = Table {
                name: format!("{name}/{model}"),
                title: format!("{title} for {at} % task completion"),
                caption: format!(
                    "{caption}; units without the estimate (failed stage, or no state for the baseline) are left out"
                ),
                columns: [
                    "Method",
                    if key == 0 {
                        "Task corr."
                    } else {
                        "Curr. st. err."
                    },
                    "n",
                    "Exec. % ↑",
                    "Final err. ↓",
                    "LCS % ↑",
                ]
                .map(String::from)
                .to_vec(),
                rows: Vec::new(),
            };
            for m in &methods {
                for side in [true, false] {
                    let group = mine.iter().copied().filter(|r| {
                        r.method == *m
                            && r.completion == at
                            && in_main(r, step_r)
                            && r.metrics.as_ref().is_some_and(|x| {
                                if key == 0 {
                                    x.task_correct == Some(side)
                                } else {
                                    x.current_state_error.map(|e| e == 0) == Some(side)
                                }
                            })
                    });
                    let a = agg(group);
                    if a.n == 0 {
                        continue;
                    }
                    let split = match (key, side) {
                        (0, true) => "1",
                        (0, false) => "0",
                        (_, true) => "0",
                        (_, false) => ">0",
                    };
                    t.rows.push(vec![
                        Value::from(m.as_str()),
                        Value::from(split),
                        int(a.n),
                        num(mean(&a.exec)),
                        num(mean(&a.fe)),
                        num(mean(&a.lcs)),
                    ]);
                }
            }
            if !t.rows.is_empty() {
                tables.push(t);
            }
        }
    }

    // Model comparison at the ablation completion.
    let mut cmp = Table {
        name: "models".into(),
        title: format!("Ablating the model: baseline vs STEP for {at} % task completion"),
        caption: format!(
            "models: {}",
            models
                .iter()
                .map(|(m, l)| model_caption(m, l))
                .collect::<Vec<_>>()
                .join("; ")
        ),
        columns: [
            "Model",
            "Label",
            "Exec. % Base",
            "Exec. % STEP",
            "Final err. Base",
            "Final err. STEP",
            "Task corr. % STEP",
        ]
        .map(String::from)
        .to_vec(),
        rows: Vec::new(),
    };
    // The extensions' columns, only in runs that have them.
    let extra: Vec<&str> = ["step-verified", "hybrid"]
        .into_iter()
        .filter(|m| rows.iter().any(|r| r.method == *m))
        .collect();
    for m in &extra {
        cmp.columns.push(format!("Exec. % {m}"));
        cmp.columns.push(format!("Final err. {m}"));
    }
    for (model, label) in &models {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.model == *model).collect();
        let step_r = main_rollouts(&mine);
        let of = |m: &str| {
            agg(mine
                .iter()
                .copied()
                .filter(|r| r.completion == at && in_main(r, step_r) && (r.method == m)))
        };
        let base = of("baseline");
        let step = if model == crate::run::ORACLE_MODEL {
            of("oracle")
        } else {
            of("step")
        };
        let mut row = vec![
            Value::from(model.as_str()),
            Value::from(label.as_str()),
            num(mean(&base.exec)),
            num(mean(&step.exec)),
            num(mean(&base.fe)),
            num(mean(&step.fe)),
            num(mean(&step.task)),
        ];
        for m in &extra {
            let a = of(m);
            row.push(num(mean(&a.exec)));
            row.push(num(mean(&a.fe)));
        }
        cmp.rows.push(row);
    }
    tables.push(cmp);

    // `step-verified`: how often the rules rejected a step, and the re-asks it cost.
    let verified: Vec<&Row> = rows
        .iter()
        .filter(|r| r.method == "step-verified")
        .collect();
    if !verified.is_empty() {
        let mut t = Table {
            name: "verification".into(),
            title: "step-verified: steps the rules rejected, and corrective re-asks".into(),
            caption: "per model and completion, over every rollout: each predicted step is checked against the world rules from the propagated state; the first rejected step of a rollout is re-asked once (stage `action_correction`, counted in the calls of the runtime table); a step rejected after that ends the rollout's plan".into(),
            columns: [
                "Model",
                "Compl. %",
                "n",
                "Units with a rejection",
                "Rejected steps",
                "Corrective re-asks",
                "Plans cut",
            ]
            .map(String::from)
            .to_vec(),
            rows: Vec::new(),
        };
        for (model, _) in &models {
            for &c in &completions {
                let mine: Vec<&&Row> = verified
                    .iter()
                    .filter(|r| r.model == *model && r.completion == c)
                    .collect();
                if mine.is_empty() {
                    continue;
                }
                let rejected: u32 = mine.iter().map(|r| r.verification.0).sum();
                let reasks: u32 = mine.iter().map(|r| r.verification.1).sum();
                t.rows.push(vec![
                    Value::from(model.as_str()),
                    Value::from(c),
                    int(mine.len()),
                    int(mine.iter().filter(|r| r.verification.0 > 0).count()),
                    Value::from(rejected),
                    Value::from(reasks),
                    Value::from(rejected - reasks),
                ]);
            }
        }
        tables.push(t);
    }

    // Failures, by stage: never folded into a metric, so shown on their own.
    let mut fails = Table {
        name: "failures".into(),
        title: "Failed stages and failed units".into(),
        caption: "a failed stage is an answer still invalid after the re-asks, or a failed model call; nothing is substituted for it. Errors are planner runs that failed outright (no metrics)".into(),
        columns: ["Model", "Method", "Stage", "Units", "Attempts"]
            .map(String::from)
            .to_vec(),
        rows: Vec::new(),
    };
    for (model, _) in &models {
        for m in &methods {
            let mine: Vec<&Row> = rows
                .iter()
                .filter(|r| r.model == *model && r.method == *m)
                .collect();
            let mut by_stage: std::collections::BTreeMap<&str, (usize, u64)> =
                std::collections::BTreeMap::new();
            for r in &mine {
                for (stage, attempts) in &r.failed_stages {
                    let e = by_stage.entry(stage.as_str()).or_default();
                    e.0 += 1;
                    e.1 += u64::from(*attempts);
                }
            }
            let errors = mine.iter().filter(|r| !r.ok).count();
            for (stage, (n, attempts)) in by_stage {
                fails.rows.push(vec![
                    Value::from(model.as_str()),
                    Value::from(m.as_str()),
                    Value::from(stage),
                    int(n),
                    Value::from(attempts),
                ]);
            }
            if errors > 0 {
                fails.rows.push(vec![
                    Value::from(model.as_str()),
                    Value::from(m.as_str()),
                    Value::from("(planner error)"),
                    int(errors),
                    Value::Null,
                ]);
            }
        }
    }
    if fails.rows.is_empty() {
        fails.rows.push(vec![
            Value::from("—"),
            Value::from("—"),
            Value::from("none"),
            int(0),
            Value::Null,
        ]);
    }
    tables.push(fails);

    // Runtime.
    let mut rt = Table {
        name: "runtime".into(),
        title: "Runtime per instance".into(),
        caption: "wall-clock seconds per unit (one instance at one completion); calls and tokens per unit (cache hits count no tokens); cost in USD from the price table, summed".into(),
        columns: ["Model", "Method", "n", "Mean s", "SD s", "Calls", "Tokens in", "Tokens out", "Cost USD"]
            .map(String::from)
            .to_vec(),
        rows: Vec::new(),
    };
    for (model, _) in &models {
        for m in &methods {
            let a = agg(rows.iter().filter(|r| r.model == *model && r.method == *m));
            if a.n == 0 {
                continue;
            }
            rt.rows.push(vec![
                Value::from(model.as_str()),
                Value::from(m.as_str()),
                int(a.n),
                num(mean(&a.seconds)),
                num(sd(&a.seconds)),
                num(mean(&a.calls)),
                num(mean(&a.tin)),
                num(mean(&a.tout)),
                num(Some(a.cost)),
            ]);
        }
    }
    tables.push(rt);
    Report {
        run: run.into(),
        scenario: blocks_scenario(),
        units: rows.len(),
        tables,
        plots: plots(rows).into_iter().map(|(f, _)| f).collect(),
        notes: Vec::new(),
    }
}

/// Notes from the run's stored configuration: the ground-truth ablations and the
/// output-changing propagation modes.
fn config_notes(conn: &Connection) -> Vec<String> {
    let stored: Option<String> = conn
        .query_row(
            "SELECT value FROM run_config WHERE key = 'config'",
            [],
            |r| r.get(0),
        )
        .ok();
    let Some(cfg) = stored.and_then(|s| serde_json::from_str::<Value>(&s).ok()) else {
        return Vec::new();
    };
    let mut notes = Vec::new();
    if cfg.get("gt_task") == Some(&Value::Bool(true)) {
        notes.push("Ablation: the planners were given the ground-truth task (--gt-task); task correctness is 100 % by construction.".to_string());
    }
    if cfg.get("gt_state") == Some(&Value::Bool(true)) {
        notes.push("Ablation: STEP was given the ground-truth current state (--gt-state); current-state error is 0 by construction.".to_string());
    }
    if let Some(Value::String(mode)) = cfg.get("propagation") {
        notes.push(format!("Extension: STEP's state propagation was `{mode}` (--propagation), not the paper's two-step propagation."));
    }
    if let Some(Value::String(how)) = cfg.get("state_estimation") {
        notes.push(format!("Extension: the current state was estimated by `{how}` (--state-estimation), not the paper's chain of questions."));
    }
    if let Some(Value::String(text)) = cfg.get("state_text") {
        notes.push(format!("Extension: STEP's states were written in the `{text}` form (--state-text), not the paper's JSON."));
    }
    notes
}

fn se(v: &[f64]) -> f64 {
    match sd(v) {
        Some(d) if !v.is_empty() => d / (v.len() as f64).sqrt(),
        _ => 0.0,
    }
}

/// The metric plots: for every model, each metric against completion, one line per
/// method (STEP at the main table's rollouts), ±1 standard error. File names are
/// `<model>_<metric>.png`.
fn plots(rows: &[Row]) -> Vec<(String, Plot)> {
    let mut out = Vec::new();
    let mut models: Vec<(String, String)> = Vec::new();
    for r in rows {
        if !models.iter().any(|(m, _)| *m == r.model) {
            models.push((r.model.clone(), r.label.clone()));
        }
    }
    type Pick = fn(&Agg) -> &Vec<f64>;
    type MetricDef = (&'static str, &'static str, Option<(f64, f64)>, Pick);
    let metrics: [MetricDef; 5] = [
        ("executability", "Exec. %", Some((0.0, 100.0)), |a| &a.exec),
        ("final_error", "Final err. (invariant)", None, |a| &a.fe),
        ("lcs", "LCS %", Some((0.0, 100.0)), |a| &a.lcs),
        (
            "task_correctness",
            "Task corr. %",
            Some((0.0, 100.0)),
            |a| &a.task,
        ),
        ("current_state_error", "Curr. st. err.", None, |a| &a.cse),
    ];
    for (model, label) in &models {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.model == *model).collect();
        let step_r = main_rollouts(&mine);
        let mut methods: Vec<&str> = mine.iter().map(|r| r.method.as_str()).collect();
        methods.sort_by_key(|m| (method_order(m), m.to_string()));
        methods.dedup();
        let completions: BTreeSet<u32> = mine.iter().map(|r| r.completion).collect();
        for (key, y_label, y_range, pick) in metrics {
            let mut series = Vec::new();
            for m in &methods {
                let mut points = Vec::new();
                for &c in &completions {
                    let a = agg(mine
                        .iter()
                        .copied()
                        .filter(|r| r.method == *m && r.completion == c && in_main(r, step_r)));
                    let v = pick(&a);
                    if let Some(mu) = mean(v) {
                        points.push((f64::from(c), mu, se(v)));
                    }
                }
                if !points.is_empty() {
                    series.push(Series {
                        name: (*m).to_string(),
                        points,
                    });
                }
            }
            if series.is_empty() {
                continue;
            }
            let file: String = format!("{model}_{key}.png")
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '.' || c == '_' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            out.push((
                file,
                Plot {
                    title: format!("{y_label} — {}", model_caption(model, label)),
                    y_label: y_label.to_string(),
                    y_range,
                    series,
                },
            ));
        }
    }
    out
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The HTML form of a report, with its plots (paths relative to the run directory).
pub fn to_html(r: &Report) -> String {
    to_html_with(r, &crate::storyboard::ReportStoryboards::default())
}

/// The HTML form with storyboards. Each storyboard is shown at its natural size in a
/// horizontally scrolling box (never squeezed to the page width), links its full-size
/// image, and lists its panels with the action and `d_T` of each.
pub fn to_html_with(r: &Report, storyboards: &crate::storyboard::ReportStoryboards) -> String {
    let mut s = String::from(
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>STEP evaluation report</title>\n<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse;margin-bottom:1.5em}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}caption{text-align:left;font-style:italic;padding:4px 0}figure.storyboard{margin:0 0 2em}.scroll{overflow-x:auto;border:1px solid #ccc;padding:4px;background:#fff}.scroll img{display:block;max-width:none}figcaption ol{margin:4px 0;padding-left:1.5em}</style></head><body>\n",
    );
    let _ = writeln!(
        s,
        "<h1>STEP evaluation report</h1>\n<p>Run <code>{}</code> on scenario <code>{}</code>, {} units. Missing values (—) are units without the estimate, never zeros.</p>",
        html_escape(&r.run),
        html_escape(&r.scenario),
        r.units
    );
    for n in &r.notes {
        let _ = writeln!(s, "<p><strong>{}</strong></p>", html_escape(n));
    }
    for t in &r.tables {
        let caption = html_escape(&t.caption)
            .replace(SIM_DOC, &format!("<a href=\"{SIM_DOC}\">{SIM_DOC}</a>"));
        let _ = writeln!(
            s,
            "<h2>{}</h2>\n<table><caption>{caption}</caption>",
            html_escape(&t.title),
        );
        let (columns, rows) = display(t);
        let _ = writeln!(
            s,
            "<tr>{}</tr>",
            columns
                .iter()
                .map(|c| format!("<th>{}</th>", html_escape(c)))
                .collect::<String>()
        );
        for cells in rows {
            let _ = writeln!(
                s,
                "<tr>{}</tr>",
                cells
                    .iter()
                    .map(|c| format!("<td>{}</td>", html_escape(c)))
                    .collect::<String>()
            );
        }
        s.push_str("</table>\n");
    }
    if !r.plots.is_empty() {
        s.push_str("<h2>Plots</h2>\n<p>Mean ± 1 standard error over units.</p>\n");
        for p in &r.plots {
            let _ = writeln!(
                s,
                "<img src=\"{PLOTS_DIR}/{0}\" alt=\"{0}\" width=\"640\">",
                html_escape(p)
            );
        }
    }
    if !storyboards.boards.is_empty() || storyboards.warning.is_some() {
        s.push_str("<h2>Storyboards</h2>\n<p>The ground-truth hand-over state, then STEP's estimated current state and every predicted state, left to right; click an image for its full size.</p>\n");
    }
    if let Some(w) = &storyboards.warning {
        let _ = writeln!(
            s,
            "<p class=\"warning\"><strong>{}</strong></p>",
            html_escape(w)
        );
    }
    for b in &storyboards.boards {
        let img = html_escape(&b.image);
        let panels: String = b
            .panels
            .iter()
            .map(|p| format!("<li>{}</li>", html_escape(p)))
            .collect();
        let _ = writeln!(
            s,
            "<figure class=\"storyboard\"><div class=\"scroll\"><a href=\"{img}\"><img class=\"storyboard\" src=\"{img}\" alt=\"storyboard: {}\"></a></div><figcaption>{}<ol>{panels}</ol></figcaption></figure>",
            html_escape(&b.title),
            html_escape(&b.title)
        );
    }
    // A check for headless browsers (scripts/check-report-html.sh): every image loaded.
    // And every storyboard is drawn at its natural width (not squeezed) inside a link to
    // the image itself.
    s.push_str("<script>window.addEventListener('load',function(){var bad=[].filter.call(document.images,function(i){return !(i.complete&&i.naturalWidth>0)});document.body.setAttribute('data-images',bad.length?'broken '+bad.length:'ok '+document.images.length);var sb=document.querySelectorAll('img.storyboard'),worse=[].filter.call(sb,function(i){var a=i.closest('a');return i.getBoundingClientRect().width<i.naturalWidth-0.5||!a||a.href!==i.src});document.body.setAttribute('data-storyboards',worse.length?'squeezed or unlinked '+worse.length:'ok '+sb.length)});</script>\n");
    s.push_str("</body></html>\n");
    s
}

fn cell(v: &Value) -> String {
    match v {
        Value::Null => "—".into(),
        Value::String(s) => s.clone(),
        Value::Number(n) => match n.as_f64() {
            Some(x) if n.is_f64() => format!("{x:.2}"),
            _ => n.to_string(),
        },
        other => other.to_string(),
    }
}

const FINAL: &str = "Final err. ↓";
const FINAL_EXACT: &str = "Final err. exact ↓";

/// A table as shown to people: the exact-label final error goes in parentheses after the
/// relabeling-invariant one, as the paper's layout has one final-error column. The JSON
/// keeps both as numbers.
fn display(t: &Table) -> (Vec<String>, Vec<Vec<String>>) {
    let merge = t
        .columns
        .iter()
        .position(|c| c == FINAL_EXACT)
        .filter(|&i| i > 0 && t.columns.get(i - 1).is_some_and(|c| c == FINAL));
    let Some(x) = merge else {
        let rows = t
            .rows
            .iter()
            .map(|r| r.iter().map(cell).collect())
            .collect();
        return (t.columns.clone(), rows);
    };
    let mut cols = t.columns.clone();
    cols.remove(x);
    if let Some(c) = cols.get_mut(x - 1) {
        *c = format!("{FINAL} (exact)");
    }
    let rows = t
        .rows
        .iter()
        .map(|r| {
            let mut cells: Vec<String> = r.iter().map(cell).collect();
            if x < cells.len() {
                let exact = cells.remove(x);
                if let Some(c) = cells.get_mut(x - 1) {
                    *c = format!("{c} ({exact})");
                }
            }
            cells
        })
        .collect();
    (cols, rows)
}

/// The Markdown form of a report.
pub fn to_markdown(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# STEP evaluation report\n");
    let _ = writeln!(
        s,
        "Run `{}` on scenario `{}`, {} units. Missing values (—) are units without the estimate, \
         never zeros; *Stage fail.* counts units with a failed stage, *Errors* units whose \
         planner run failed.\n",
        r.run, r.scenario, r.units
    );
    for n in &r.notes {
        let _ = writeln!(s, "**{n}**\n");
    }
    for t in &r.tables {
        let _ = writeln!(s, "## {}\n", t.title);
        let caption = t
            .caption
            .replace(SIM_DOC, &format!("[{SIM_DOC}]({SIM_DOC})"));
        let _ = writeln!(s, "*{caption}*\n");
        let (columns, rows) = display(t);
        let _ = writeln!(s, "| {} |", columns.join(" | "));
        let _ = writeln!(
            s,
            "|{}|",
            columns.iter().map(|_| "---").collect::<Vec<_>>().join("|")
        );
        for cells in rows {
            let _ = writeln!(s, "| {} |", cells.join(" | "));
        }
        s.push('\n');
    }
    if !r.plots.is_empty() {
        let _ = writeln!(s, "## Plots\n\nMean ± 1 standard error over units.\n");
        for p in &r.plots {
            let _ = writeln!(s, "![{p}]({PLOTS_DIR}/{p})");
        }
    }
    s
}

/// Builds the report of `run_dir` from its results database.
pub fn build_report(run_dir: &Path) -> Result<Report, EvalError> {
    let db = run_dir.join(RESULTS_DB);
    if !db.is_file() {
        return Err(EvalError::io(
            &db,
            "no results database (run `step eval` first)",
        ));
    }
    let conn = Connection::open(&db).map_err(|e| EvalError::db(&db, e))?;
    let rows = load_rows(&conn, &db)?;
    let name = run_dir.file_name().map_or_else(
        || run_dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let mut report = build(&rows, &name);
    report.scenario = run_scenario(&conn);
    report.notes = config_notes(&conn);
    let sampled = rows
        .iter()
        .filter(|r| r.metrics.as_ref().is_some_and(|m| !m.exact))
        .count();
    if sampled > 0 {
        report.notes.push(format!(
            "{sampled} unit(s) had too many possible executions to enumerate (over {} states \
             after a step): their executability and final errors are the mean of seeded \
             draws, not the exact expectation.",
            crate::metrics::MAX_ENUMERATED_STATES
        ));
    }
    mark_incomplete(&conn, &db, &mut report)?;
    Ok(report)
}

/// Scored and planned units of one model and method.
#[derive(Debug, Default, Clone, Copy)]
struct Done {
    scored: usize,
    pending: usize,
    planned: usize,
}

/// Scored, pending and planned units per model and method. The plan is the one stored
/// by `step eval` (runs made before it was stored: the units in the database).
fn completeness(
    conn: &Connection,
    db: &Path,
) -> Result<std::collections::BTreeMap<(String, String), Done>, EvalError> {
    let err = |e: &dyn std::fmt::Display| EvalError::db(db, e);
    let mut out: std::collections::BTreeMap<(String, String), Done> =
        std::collections::BTreeMap::new();
    let mut stmt = conn
        .prepare("SELECT model, method, status FROM units ORDER BY idx")
        .map_err(|e| err(&e))?;
    let rows = stmt
        .query_map([], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, String>(2)?,
            ))
        })
        .map_err(|e| err(&e))?;
    for row in rows {
        let (model, method, status) = row.map_err(|e| err(&e))?;
        let d = out.entry((model, method)).or_default();
        if status == crate::run::PENDING {
            d.pending += 1;
        } else {
            d.scored += 1;
        }
    }
    let stored: Option<String> = conn
        .query_row(
            "SELECT value FROM run_config WHERE key = ?1",
            [crate::run::UNITS_PLANNED_KEY],
            |r| r.get(0),
        )
        .ok();
    let plan = stored.and_then(|s| serde_json::from_str::<crate::run::PlannedUnits>(&s).ok());
    match plan {
        Some(plan) => {
            for (model, methods) in plan {
                for (method, n) in methods {
                    out.entry((model.clone(), method)).or_default().planned = n;
                }
            }
        }
        None => {
            for d in out.values_mut() {
                d.planned = d.scored + d.pending;
            }
        }
    }
    Ok(out)
}

/// Puts "incomplete: N of M units" (per model and method) at the top of every table of
/// a run that has pending or not-yet-run units, and a note saying how to finish it.
fn mark_incomplete(conn: &Connection, db: &Path, report: &mut Report) -> Result<(), EvalError> {
    let done = completeness(conn, db)?;
    let (scored, pending, planned) = done.values().fold((0, 0, 0), |(s, p, n), d| {
        (s + d.scored, p + d.pending, n + d.planned.max(d.scored))
    });
    if scored >= planned {
        return Ok(());
    }
    let not_run = planned.saturating_sub(scored + pending);
    report.notes.insert(
        0,
        format!(
            "Incomplete run: {scored} of {planned} units are scored; {pending} pending (a model call failed, or the run was interrupted), {not_run} not run yet. Pending units are not results and are left out of every figure, so n differs between rows. Run the same `step eval` again to finish them."
        ),
    );
    let line = |model: Option<&str>| {
        let mine: Vec<(&(String, String), &Done)> = done
            .iter()
            .filter(|((m, _), _)| model.is_none_or(|x| x == m))
            .collect();
        let s: usize = mine.iter().map(|(_, d)| d.scored).sum();
        let n: usize = mine.iter().map(|(_, d)| d.planned.max(d.scored)).sum();
        if s >= n {
            return None;
        }
        let parts: Vec<String> = mine
            .iter()
            .map(|((m, method), d)| {
                let name = if model.is_some() {
                    method.clone()
                } else {
                    format!("{m} {method}")
                };
                format!("{name} {} of {}", d.scored, d.planned.max(d.scored))
            })
            .collect();
        Some(format!(
            "incomplete: {s} of {n} units ({}); pending units are not scored",
            parts.join(", ")
        ))
    };
    for t in &mut report.tables {
        // Per-model tables are named `kind/MODEL`; the others span every model.
        let model = t.name.split_once('/').map(|(_, m)| m);
        if let Some(l) = line(model) {
            t.caption = format!("{l}. {}", t.caption);
        }
    }
    Ok(())
}

/// Writes `report.md`, `report.json`, `report.html`, the plots and the storyboards into
/// `run_dir`. Each file is replaced whole and each folder is built aside and renamed into
/// place ([`step_sim::outdir`]), so an interrupted report leaves the previous one or the
/// new one, and the next `step report` is never in its way.
pub fn write_report(run_dir: &Path) -> Result<ReportFiles, EvalError> {
    use step_sim::outdir::{Staged, write_file};
    let db = run_dir.join(RESULTS_DB);
    if !db.is_file() {
        return Err(EvalError::io(
            &db,
            "no results database (run `step eval` first)",
        ));
    }
    let conn = Connection::open(&db).map_err(|e| EvalError::db(&db, e))?;
    let rows = load_rows(&conn, &db)?;
    let staged = Staged::begin(&run_dir.join(PLOTS_DIR), |_| Ok(()))?;
    for (file, plot) in plots(&rows) {
        let path = staged.path().join(&file);
        std::fs::write(&path, render(&plot)?).map_err(|e| EvalError::io(&path, e))?;
    }
    staged.commit()?;
    let report = build_report(run_dir)?;
    let html = run_dir.join(REPORT_HTML);
    let boards = crate::storyboard::report_storyboards(run_dir)?;
    write_file(&html, to_html_with(&report, &boards))?;
    let text = to_markdown(&report);
    let markdown = run_dir.join(REPORT_MD);
    write_file(&markdown, &text)?;
    let json = run_dir.join(REPORT_JSON);
    let body = serde_json::to_string_pretty(&report).map_err(|e| EvalError::io(&json, e))?;
    write_file(&json, body + "\n")?;
    if rows.iter().any(|r| is_simulated(&r.label)) {
        write_file(&run_dir.join(SIM_DOC), SIM_DOC_TEXT)?;
    }
    let warnings = boards.warning.into_iter().collect();
    Ok(ReportFiles {
        markdown,
        json,
        html,
        report,
        text,
        warnings,
    })
}
