//! `step eval`: the experiment runner.
//!
//! A run is a set of *units* — (instance, model, method, completion %, rollouts) — each
//! one planner run on one hand-over, scored by [`crate::metrics`]. Units run with bounded
//! concurrency on the caller's tokio runtime; each finished unit is committed to
//! `RUN/results.sqlite` in its own transaction (its row, its metrics, its `PlanResult`
//! JSON and its call records), so an interrupted run loses at most the units in flight.
//! The same command on the same `RUN` skips the finished units; a different configuration
//! is refused with the difference named. At the end `RUN/results.jsonl` is rewritten
//! from the database in unit order, without timings, so it is the same bytes whether the
//! run was interrupted or not.
//!
//! Units: for each model, instance, completion and method — `baseline` once (it is a
//! single rollout by definition), `step` and `step-verified` once per rollouts value,
//! `hybrid` once (rollouts 0: it has none); the `oracle` model ignores method and
//! rollouts and gives one `oracle` unit.
//!
//! # Failures, retries and money
//!
//! * A unit whose model *call* failed (a stage with [`step_planner::FailureKind::Call`]:
//!   transport, HTTP status, timeout, quota, refusal, an answer cut by the token limit)
//!   says nothing about the method: it is stored with status `pending` and its error,
//!   and is not scored. The next `step eval` on the run retries it (the calls that did
//!   succeed are in the response cache, so they cost nothing again). An answer that
//!   was still invalid after the re-asks is a *model* failure: scored, as the paper
//!   scores it, and done. `--retry-failed` ([`EvalConfig::retry_failed`]) runs those
//!   units again too (and the units whose planner run failed outright), asking the
//!   model afresh for the requests of the failed stages instead of replaying their
//!   cached answers. The database keeps each unit's latest attempt.
//! * The `calls` table keeps the records of every attempt, under the unit's id, so the
//!   run's recorded spend ([`recorded_spend`]) is what was paid, retries included. (A
//!   unit killed in flight leaves no records: its completed calls are in the cache and
//!   its rerun records them as cache hits.)
//! * `--max-cost` ([`EvalConfig::max_cost`]) starts no new unit once the run's recorded
//!   spend reaches the cap; the units in flight finish and are saved, so the spend can
//!   pass the cap by what they cost. A later `step eval` with a higher cap (or none)
//!   continues.
//! * One writer per run: [`crate::lock::RunLock`] is held for the whole run, and a
//!   second `step eval` on the same directory fails at once with
//!   [`EvalError::RunInUse`].
//! * [`run_eval_until`] stops when its `stop` future completes (the CLI's Ctrl-C): it
//!   starts nothing more, abandons the units in flight and stores them as `pending`
//!   (with the records of the calls they had made), rewrites `results.jsonl`, and
//!   returns with [`RunSummary::stop`] set.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use step_llm::{
    CacheMode, CachedModel, ChatModel, OpenAiClient, PriceTable, Recorder, ResponseCache,
    Selection, StepConfig, insert_calls, process_env, summarise,
};
use step_planner::{
    ExamplePoolOf, FailureKind, Method, ORACLE_LABEL, PipelineConfig, PlanResultOf, Planner,
    PlannerError, Propagation, SIM_LABEL, SceneIndex, Schedule, SimProfile, StateEstimation,
    StateText,
};
use step_scenario::Scenario;
use tokio::task::JoinSet;

use crate::error::EvalError;
use crate::handover::{cut, example_pool, give_truth, hand_over, scene_index};
use crate::metrics::{UnitMetrics, score_plan};
use crate::recorded::{AnyRecordings, Recorded, Recordings};

/// Name of the results database in a run directory.
pub const RESULTS_DB: &str = "results.sqlite";
/// Name of the JSON-lines results in a run directory.
pub const RESULTS_JSONL: &str = "results.jsonl";
/// Name of the response cache in a run directory.
pub const CACHE_DB: &str = "cache.sqlite";
/// The model name of the simulated model.
pub const SIM_MODEL: &str = "sim";
/// The model name of the oracle.
pub const ORACLE_MODEL: &str = "oracle";

/// What to evaluate.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// The dataset directory.
    pub dataset: PathBuf,
    /// The scenario (`--scenario NAME|DIR`); `None`: the one the dataset's
    /// `dataset.json` names. Given, it must be that one.
    pub scenario: Option<String>,
    /// The run directory.
    pub out: PathBuf,
    /// `baseline`, `step`.
    pub methods: Vec<String>,
    /// Task completions in %.
    pub completions: Vec<u32>,
    /// `sim`, `oracle`, or profile names of `step.toml`.
    pub models: Vec<String>,
    /// `max_rollouts` values for STEP.
    pub rollouts: Vec<u32>,
    /// Evaluate a seeded sample of this many instances covering all tasks.
    pub sample: Option<usize>,
    /// Seed of the sample, the simulated model and the executor's draws.
    pub seed: u64,
    /// Units in flight at once.
    pub concurrency: usize,
    /// Executor draws per unit.
    pub draws: u32,
    /// Explicit `step.toml` for real profiles (else discovered).
    pub model_config: Option<PathBuf>,
    /// Show a progress bar.
    pub progress: bool,
    /// Test hook: stop after this many units finish (simulates an interruption).
    pub stop_after: Option<usize>,
    /// Ablation: give the planners the ground-truth task (`--gt-task`).
    pub gt_task: bool,
    /// Ablation: give STEP the ground-truth current state (`--gt-state`).
    pub gt_state: bool,
    /// The order of STEP's queries (time only; results are identical).
    pub schedule: Schedule,
    /// STEP's propagation mode (`--propagation`; output-changing unless two-step).
    pub propagation: Propagation,
    /// How states are written in STEP's prompts and answers (`--state-text`).
    pub state_text: StateText,
    /// How STEP, step-verified and hybrid estimate the current state
    /// (`--state-estimation`; output-changing unless the paper's chain).
    pub state_estimation: StateEstimation,
    /// Also run again the units with a model failure (a stage whose answer stayed
    /// invalid) or a failed planner run, asking afresh for the failed stages
    /// (`--retry-failed`). Pending units are always retried.
    pub retry_failed: bool,
    /// Start no new unit once the run's recorded spend reaches this many USD
    /// (`--max-cost`).
    pub max_cost: Option<f64>,
}

impl EvalConfig {
    /// The defaults of `step eval` for a dataset and a run directory.
    pub fn new(dataset: PathBuf, out: PathBuf) -> Self {
        EvalConfig {
            dataset,
            scenario: None,
            out,
            methods: vec!["baseline".into(), "step".into()],
            completions: vec![30, 50, 70, 90],
            models: vec![SIM_MODEL.into()],
            rollouts: vec![3],
            sample: None,
            seed: 0,
            concurrency: 4,
            draws: 5,
            model_config: None,
            progress: false,
            stop_after: None,
            gt_task: false,
            gt_state: false,
            schedule: Schedule::default(),
            propagation: Propagation::default(),
            state_text: StateText::default(),
            state_estimation: StateEstimation::default(),
            retry_failed: false,
            max_cost: None,
        }
    }

    fn validate(&self) -> Result<(), EvalError> {
        let bad = |field: &str, message: String| {
            Err(EvalError::Config {
                field: field.into(),
                message,
            })
        };
        if self.methods.is_empty() {
            return bad("methods", "at least one method".into());
        }
        for m in &self.methods {
            if let Err(e) = m.parse::<Method>() {
                return bad("methods", e);
            }
        }
        crate::options::check_completions(&self.completions)?;
        if self.models.is_empty() {
            return bad("model", "at least one model".into());
        }
        crate::options::check_rollouts_list(&self.rollouts)?;
        fn dup<T: Ord + std::fmt::Debug>(v: &[T]) -> Option<&T> {
            let mut seen = BTreeSet::new();
            v.iter().find(|x| !seen.insert(*x))
        }
        let methods: Vec<String> = self
            .methods
            .iter()
            .map(|m| m.trim().to_ascii_lowercase())
            .collect();
        if let Some(d) = dup(&methods) {
            return bad("methods", format!("{d} is listed twice"));
        }
        if let Some(d) = dup(&self.models) {
            return bad("model", format!("{d} is listed twice"));
        }
        if let Some(d) = dup(&self.completions) {
            return bad("completion", format!("{d} is listed twice"));
        }
        if let Some(d) = dup(&self.rollouts) {
            return bad("rollouts", format!("{d} is listed twice"));
        }
        if let Some(n) = self.sample {
            // The task count is known only with the dataset: `load_units` checks the rest.
            crate::options::check_sample(n, 1)?;
        }
        crate::options::check_in_flight("concurrency", self.concurrency)?;
        crate::options::check_draws(self.draws)?;
        if let Some(c) = self.max_cost
            && !(c.is_finite() && c >= 0.0)
        {
            return bad("max-cost", format!("{c} is not an amount of USD ≥ 0"));
        }
        Ok(())
    }
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Units of the configuration.
    pub units_total: usize,
    /// Units run now.
    pub units_run: usize,
    /// Units found finished and skipped.
    pub units_skipped: usize,
    /// Units (of the whole run) whose planner run failed outright.
    pub units_failed: usize,
    /// Units (of the whole run) with at least one failed stage.
    pub units_with_stage_failures: usize,
    /// Units (of the whole run) stored as pending: a model call failed, or the run was
    /// interrupted while they were in flight. Not scored; the next run retries them.
    #[serde(default)]
    pub units_pending: usize,
    /// The first pending unit's error, for the message.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_pending_error: Option<String>,
    /// The run's recorded spend in USD: every call record of every invocation and
    /// attempt, at the step.toml prices (cache hits are free).
    #[serde(default)]
    pub spent_usd: f64,
    /// Why this invocation stopped before running every unit it could, if it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop: Option<Stop>,
    /// Whether the run stopped before every unit was done.
    pub incomplete: bool,
    /// Wall-clock seconds of this invocation.
    pub seconds: f64,
}

/// Why a run stopped early.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum Stop {
    /// The `stop` future of [`run_eval_until`] completed (Ctrl-C): the units in flight
    /// were abandoned and stored as pending.
    Interrupted {
        /// Units that were in flight and are now pending.
        abandoned: usize,
    },
    /// The recorded spend reached `--max-cost`: no new unit was started.
    MaxCost {
        /// The cap, USD.
        cap_usd: f64,
        /// The recorded spend when the run stopped, USD.
        spent_usd: f64,
    },
}

/// One unit of a run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Unit {
    /// Position in the run (the order of `results.jsonl`).
    pub idx: usize,
    /// `model/instance/completion/method/rollouts`.
    pub id: String,
    /// The model name.
    pub model: String,
    /// The instance id.
    pub instance: String,
    /// `baseline`, `step`, `step-verified`, `hybrid` or `oracle`.
    pub method: String,
    /// Task completion %.
    pub completion: u32,
    /// `max_rollouts` (1 for the baseline, 0 for hybrid and the oracle).
    pub rollouts: u32,
}

/// The instances of a run: all evaluated ones, or a seeded sample of `n` covering every
/// task (round-robin over tasks in task-file order, each task's instances shuffled),
/// returned in file order.
pub fn select_instances<S: Scenario>(
    ds: &Recordings<S>,
    sample: Option<usize>,
    seed: u64,
) -> Vec<&Recorded<S>> {
    let all: Vec<&Recorded<S>> = ds.evaluated().collect();
    let Some(n) = sample else { return all };
    if n >= all.len() {
        return all;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut per_task: Vec<Vec<usize>> = ds
        .scenario
        .task_names()
        .iter()
        .map(|t| {
            let mut v: Vec<usize> = (0..all.len())
                .filter(|&i| all.get(i).is_some_and(|x| x.task == *t))
                .collect();
            v.shuffle(&mut rng);
            v
        })
        .collect();
    let mut chosen = BTreeSet::new();
    while chosen.len() < n && per_task.iter().any(|v| !v.is_empty()) {
        for v in &mut per_task {
            if chosen.len() >= n {
                break;
            }
            if !v.is_empty() {
                chosen.insert(v.remove(0));
            }
        }
    }
    chosen
        .into_iter()
        .filter_map(|i| all.get(i).copied())
        .collect()
}

/// The units of a configuration, in run order.
pub fn plan_units<S: Scenario>(config: &EvalConfig, instances: &[&Recorded<S>]) -> Vec<Unit> {
    let mut out = Vec::new();
    let mut push = |model: &str, inst: &str, completion: u32, method: &str, rollouts: u32| {
        let idx = out.len();
        out.push(Unit {
            idx,
            id: format!("{model}/{inst}/{completion}/{method}/r{rollouts}"),
            model: model.into(),
            instance: inst.into(),
            method: method.into(),
            completion,
            rollouts,
        });
    };
    for model in &config.models {
        for inst in instances {
            for &c in &config.completions {
                if model == ORACLE_MODEL {
                    push(model, &inst.id, c, "oracle", 0);
                    continue;
                }
                for m in &config.methods {
                    let m = m.trim().to_ascii_lowercase();
                    if m == "baseline" {
                        push(model, &inst.id, c, "baseline", 1);
                    } else if m == Method::Hybrid.as_str() {
                        // No rollouts: one unit, like the oracle's.
                        push(model, &inst.id, c, &m, 0);
                    } else {
                        for &r in &config.rollouts {
                            push(model, &inst.id, c, &m, r);
                        }
                    }
                }
            }
        }
    }
    out
}

pub(crate) fn file_hash(path: &Path, kind: step_io::Kind) -> Result<String, EvalError> {
    let bytes = step_io::read_bytes(path, kind)?;
    Ok(hex::encode(Sha256::digest(&bytes)))
}

/// The part of the configuration that changes results: what a resumed run must match.
pub(crate) fn fingerprint(
    config: &EvalConfig,
) -> Result<BTreeMap<String, serde_json::Value>, EvalError> {
    use serde_json::json;
    let ds = &config.dataset;
    let mut f = BTreeMap::from([
        (
            "dataset".into(),
            json!(file_hash(
                &ds.join(step_sim::dataset::INSTANCES_FILE),
                step_io::Kind::DatasetLines
            )?),
        ),
        (
            "dataset_meta".into(),
            json!(file_hash(
                &ds.join(step_sim::dataset::META_FILE),
                step_io::Kind::DatasetMeta
            )?),
        ),
        ("methods".into(), json!(config.methods)),
        ("gt_task".into(), json!(config.gt_task)),
        ("gt_state".into(), json!(config.gt_state)),
        ("completions".into(), json!(config.completions)),
        ("models".into(), json!(config.models)),
        ("rollouts".into(), json!(config.rollouts)),
        ("sample".into(), json!(config.sample)),
        ("seed".into(), json!(config.seed)),
        ("draws".into(), json!(config.draws)),
    ]);
    // The output-changing modes are named only when on, so runs of the paper's method
    // made before they existed still resume.
    if config.propagation != Propagation::TwoStep {
        f.insert("propagation".into(), json!(config.propagation.to_string()));
    }
    if config.state_text != StateText::Json {
        f.insert("state_text".into(), json!(config.state_text.to_string()));
    }
    if config.state_estimation != StateEstimation::Chain {
        f.insert(
            "state_estimation".into(),
            json!(config.state_estimation.to_string()),
        );
    }
    Ok(f)
}

fn create_tables(conn: &Connection) -> rusqlite::Result<()> {
    conn.execute_batch(
        "CREATE TABLE IF NOT EXISTS run_config (key TEXT PRIMARY KEY, value TEXT NOT NULL);
         CREATE TABLE IF NOT EXISTS units (
            idx            INTEGER PRIMARY KEY,
            unit_id        TEXT NOT NULL UNIQUE,
            model          TEXT NOT NULL,
            label          TEXT NOT NULL,
            instance       TEXT NOT NULL,
            task           TEXT NOT NULL,
            method         TEXT NOT NULL,
            completion     INTEGER NOT NULL,
            rollouts       INTEGER NOT NULL,
            k              INTEGER NOT NULL,
            n              INTEGER NOT NULL,
            status         TEXT NOT NULL,
            error          TEXT,
            metrics        TEXT,
            plan           TEXT,
            stage_failures INTEGER NOT NULL,
            seconds        REAL NOT NULL,
            calls          INTEGER NOT NULL,
            cache_hits     INTEGER NOT NULL,
            tokens_in      INTEGER NOT NULL,
            tokens_out     INTEGER NOT NULL,
            cost_usd       REAL NOT NULL
         );",
    )?;
    step_llm::create_calls_table(conn).map_err(|e| {
        rusqlite::Error::ToSqlConversionFailure(Box::new(std::io::Error::other(e.to_string())))
    })
}

/// Opens (creating) the results database of `run_dir`.
pub fn open_db(run_dir: &Path) -> Result<Connection, EvalError> {
    std::fs::create_dir_all(run_dir).map_err(|e| EvalError::io(run_dir, e))?;
    let path = run_dir.join(RESULTS_DB);
    let conn = Connection::open(&path).map_err(|e| EvalError::db(&path, e))?;
    create_tables(&conn).map_err(|e| EvalError::db(&path, e))?;
    Ok(conn)
}

/// Stores the fingerprint, or checks it against the stored one.
fn check_config(
    conn: &Connection,
    run_dir: &Path,
    fp: &BTreeMap<String, serde_json::Value>,
) -> Result<(), EvalError> {
    let path = run_dir.join(RESULTS_DB);
    let stored: Option<String> = conn
        .query_row(
            "SELECT value FROM run_config WHERE key = 'config'",
            [],
            |r| r.get(0),
        )
        .optional()
        .map_err(|e| EvalError::db(&path, e))?;
    let text = serde_json::to_string(fp).map_err(|e| EvalError::db(&path, e))?;
    let Some(stored) = stored else {
        conn.execute(
            "INSERT INTO run_config (key, value) VALUES ('config', ?1)",
            params![text],
        )
        .map_err(|e| EvalError::db(&path, e))?;
        return Ok(());
    };
    match config_difference(&stored, fp).map_err(|e| EvalError::db(&path, e))? {
        None => Ok(()),
        Some(difference) => Err(EvalError::ConfigMismatch {
            run: run_dir.display().to_string(),
            difference,
        }),
    }
}

/// How a stored fingerprint (JSON text) differs from `fp`, named key by key; None if it
/// does not.
pub(crate) fn config_difference(
    stored: &str,
    fp: &BTreeMap<String, serde_json::Value>,
) -> Result<Option<String>, serde_json::Error> {
    let old: BTreeMap<String, serde_json::Value> = serde_json::from_str(stored)?;
    let mut diffs = Vec::new();
    let keys: BTreeSet<&String> = old.keys().chain(fp.keys()).collect();
    for k in keys {
        let (a, b) = (old.get(k), fp.get(k));
        if a != b {
            let show =
                |v: Option<&serde_json::Value>| v.map_or("absent".to_string(), ToString::to_string);
            diffs.push(format!("{k}: was {}, now {}", show(a), show(b)));
        }
    }
    Ok((!diffs.is_empty()).then(|| diffs.join("; ")))
}

/// Real models by `--model` name: the cached client and the label of its results (the
/// model's own name, or, for an endpoint serving the simulated model, the simulated
/// model's label).
type Models = BTreeMap<String, (Arc<dyn ChatModel>, String)>;

/// The label of results from a profile that serves the simulated model over HTTP.
pub const SIM_HTTP_LABEL: &str = "simulated model (over HTTP)";

/// Everything the units share.
struct Ctx<S: Scenario> {
    ds: Recordings<S>,
    pool: Arc<ExamplePoolOf<S>>,
    /// What the simulated model sees: the dataset's images (empty unless `sim` runs).
    scenes: Arc<SceneIndex<S>>,
    models: Models,
    prices: PriceTable,
    seed: u64,
    draws: u32,
    gt_task: bool,
    gt_state: bool,
    schedule: Schedule,
    propagation: Propagation,
    state_text: StateText,
    state_estimation: StateEstimation,
    /// The real models with the cache in refresh mode (`--retry-failed`).
    fresh: BTreeMap<String, Arc<dyn ChatModel>>,
    /// Per unit to retry with `--retry-failed`: the request hashes of its failed
    /// stages, asked afresh instead of replayed from the cache.
    refresh: BTreeMap<String, BTreeSet<String>>,
}

/// What one unit produced.
struct Outcome<S: Scenario> {
    unit: Unit,
    label: String,
    task: String,
    k: usize,
    n: usize,
    plan: Result<PlanResultOf<S>, String>,
    metrics: Option<UnitMetrics>,
    seconds: f64,
    records: Vec<step_llm::CallRecord>,
    /// A model call failed (or the unit was abandoned): stored as pending, not scored.
    call_error: Option<String>,
}

impl<S: Scenario> Outcome<S> {
    /// A unit that has not produced anything (yet).
    fn empty(ctx: &Ctx<S>, unit: Unit) -> Self {
        let inst = ctx.ds.get(&unit.instance);
        Outcome {
            task: inst.map(|i| i.task.clone()).unwrap_or_default(),
            k: inst.map_or(0, |i| cut(i.len(), unit.completion)),
            n: inst.map_or(0, Recorded::len),
            label: model_label(ctx, &unit.model),
            unit,
            plan: Err(String::new()),
            metrics: None,
            seconds: 0.0,
            records: Vec::new(),
            call_error: None,
        }
    }
}

/// The first failed model call of a plan, as `stage: error`.
fn call_failure<S: Scenario>(plan: &PlanResultOf<S>) -> Option<String> {
    plan.failures
        .iter()
        .find(|f| f.kind == FailureKind::Call)
        .map(|f| format!("stage {}: {}", f.stage, f.error))
}

/// A model behind the cache that asks afresh (refreshing the cache entry) for the
/// requests in `keys` and replays the cache for every other one: `--retry-failed` pays
/// again only for the stages that failed.
struct Refreshing {
    normal: Arc<dyn ChatModel>,
    fresh: Arc<dyn ChatModel>,
    keys: BTreeSet<String>,
}

impl Refreshing {
    fn pick(&self, req: &step_llm::ChatRequest) -> Result<&Arc<dyn ChatModel>, step_llm::LlmError> {
        let key = step_llm::request_hash(self.normal.as_ref(), req)?;
        Ok(if self.keys.contains(&key) {
            &self.fresh
        } else {
            &self.normal
        })
    }
}

#[step_llm::async_trait]
impl ChatModel for Refreshing {
    async fn chat(
        &self,
        req: &step_llm::ChatRequest,
    ) -> Result<step_llm::ChatResponse, step_llm::LlmError> {
        self.pick(req)?.chat(req).await
    }

    async fn chat_stream(
        &self,
        req: &step_llm::ChatRequest,
        sink: step_llm::DeltaSink<'_>,
    ) -> Result<step_llm::ChatResponse, step_llm::LlmError> {
        self.pick(req)?.chat_stream(req, sink).await
    }

    fn capabilities(&self) -> step_llm::Capabilities {
        self.normal.capabilities()
    }

    fn id(&self) -> step_llm::ModelId {
        self.normal.id()
    }

    fn request_body(
        &self,
        req: &step_llm::ChatRequest,
    ) -> Result<serde_json::Value, step_llm::LlmError> {
        self.normal.request_body(req)
    }
}

fn model_label<S: Scenario>(ctx: &Ctx<S>, model: &str) -> String {
    match model {
        SIM_MODEL => SIM_LABEL.into(),
        ORACLE_MODEL => ORACLE_LABEL.into(),
        other => ctx
            .models
            .get(other)
            .map_or_else(|| other.to_string(), |(_, name)| name.clone()),
    }
}

/// The pipeline options of `unit`: its rollouts, the ablations and the modes of the run.
pub(crate) fn unit_pipeline_config(
    unit: &Unit,
    gt_task: bool,
    gt_state: bool,
    schedule: Schedule,
    propagation: Propagation,
    state_text: StateText,
    state_estimation: StateEstimation,
) -> PipelineConfig {
    PipelineConfig {
        max_rollouts: unit.rollouts.max(1),
        given_task: gt_task,
        given_state: gt_state,
        schedule,
        propagation,
        state_text,
        state_estimation,
        ..PipelineConfig::default()
    }
}

async fn run_unit<S: Scenario>(ctx: Arc<Ctx<S>>, unit: Unit, recorder: Recorder) -> Outcome<S> {
    let inst = ctx.ds.get(&unit.instance);
    let mut out = Outcome::empty(&ctx, unit);
    let Some(inst) = inst else {
        out.plan = Err(format!(
            "instance {} is not in the dataset",
            out.unit.instance
        ));
        return out;
    };
    let mut h = match hand_over(&ctx.ds, inst, out.unit.completion) {
        Ok(h) => h,
        Err(e) => {
            out.plan = Err(e.to_string());
            return out;
        }
    };
    // The truth reaches a planner only where the configuration hands it over: the
    // oracle, and the ablations.
    let oracle = out.unit.model == ORACLE_MODEL;
    give_truth(
        &mut h,
        inst,
        out.k,
        oracle || ctx.gt_task,
        oracle || ctx.gt_state,
    );
    let config = unit_pipeline_config(
        &out.unit,
        ctx.gt_task,
        ctx.gt_state,
        ctx.schedule,
        ctx.propagation,
        ctx.state_text,
        ctx.state_estimation,
    );
    let planner = match out.unit.model.as_str() {
        ORACLE_MODEL => Ok(Planner::oracle_in(Arc::clone(&ctx.ds.scenario))),
        SIM_MODEL => Planner::sim_in(
            ctx.seed,
            SimProfile::default(),
            Arc::clone(&ctx.scenes),
            recorder.clone(),
            Arc::clone(&ctx.ds.scenario),
            Arc::clone(&ctx.pool),
            config,
        ),
        other => match ctx.models.get(other) {
            Some((model, label)) => Planner::llm_in(
                match (ctx.refresh.get(&out.unit.id), ctx.fresh.get(other)) {
                    (Some(keys), Some(fresh)) => Arc::new(Refreshing {
                        normal: Arc::clone(model),
                        fresh: Arc::clone(fresh),
                        keys: keys.clone(),
                    }),
                    _ => Arc::clone(model),
                },
                recorder.clone(),
                Selection::MaxLogprob,
                Arc::clone(&ctx.ds.scenario),
                Arc::clone(&ctx.pool),
                config,
            )
            .map(|p| {
                if label == SIM_HTTP_LABEL {
                    p.labelled(label)
                } else {
                    p
                }
            }),
            None => {
                out.plan = Err(format!("model {other} was not set up"));
                return out;
            }
        },
    };
    let planner = match planner {
        Ok(p) => p,
        Err(e) => {
            out.plan = Err(e.to_string());
            return out;
        }
    };
    let method = match out.unit.method.parse::<Method>() {
        Ok(m) => m,
        // `oracle` units: the oracle planner ignores the method.
        Err(_) if out.unit.method == "oracle" => Method::Step,
        Err(e) => {
            out.plan = Err(e);
            return out;
        }
    };
    let started = Instant::now();
    let result = planner.run(method, &h).await;
    out.seconds = started.elapsed().as_secs_f64();
    out.records = recorder.take();
    match result {
        Ok(plan) => {
            // A failed call is not an answer: the unit is pending, not scored.
            out.call_error = call_failure::<S>(&plan);
            if out.call_error.is_none() {
                out.metrics = score_plan(
                    ctx.ds.scenario.as_ref(),
                    inst,
                    out.k,
                    &plan,
                    ctx.seed,
                    &out.unit.id,
                    ctx.draws,
                );
            }
            out.label = plan.label.clone();
            out.plan = Ok(plan);
        }
        Err(e) => {
            if matches!(e, PlannerError::Model { .. }) {
                out.call_error = Some(e.to_string());
            }
            out.plan = Err(e.to_string());
        }
    }
    out
}

fn to_i64(x: u64) -> i64 {
    i64::try_from(x).unwrap_or(i64::MAX)
}

/// Stores one unit's outcome (replacing an earlier attempt's row) and appends its call
/// records; returns the cost of those calls.
fn store<S: Scenario>(
    conn: &mut Connection,
    db: &Path,
    scn: &S,
    o: &Outcome<S>,
    prices: &PriceTable,
) -> Result<f64, EvalError> {
    let err = |e: &dyn std::fmt::Display| EvalError::db(db, e);
    insert_calls(conn, &o.unit.id, &o.records)?;
    let sum = summarise(&o.records, prices);
    let (mut status, mut error, plan_json, failures) = match &o.plan {
        Ok(p) => (
            "ok",
            None,
            Some(stored_plan(scn, p).map_err(|e| err(&e))?),
            p.failures.len(),
        ),
        Err(e) => ("error", Some(e.clone()), None, 0),
    };
    if let Some(e) = &o.call_error {
        status = PENDING;
        error = Some(e.clone());
    }
    let metrics_json = match &o.metrics {
        Some(m) => Some(serde_json::to_string(m).map_err(|e| err(&e))?),
        None => None,
    };
    let tx = conn.transaction().map_err(|e| err(&e))?;
    tx.execute(
        "INSERT OR REPLACE INTO units (idx, unit_id, model, label, instance, task, method,
         completion, rollouts, k, n, status, error, metrics, plan, stage_failures, seconds,
         calls, cache_hits, tokens_in, tokens_out, cost_usd)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17,
         ?18, ?19, ?20, ?21, ?22)",
        params![
            to_i64(o.unit.idx as u64),
            o.unit.id,
            o.unit.model,
            o.label,
            o.unit.instance,
            o.task,
            o.unit.method,
            o.unit.completion,
            o.unit.rollouts,
            to_i64(o.k as u64),
            to_i64(o.n as u64),
            status,
            error,
            metrics_json,
            plan_json,
            to_i64(failures as u64),
            o.seconds,
            to_i64(sum.calls as u64),
            to_i64(sum.cache_hits as u64),
            to_i64(sum.tokens_in),
            to_i64(sum.tokens_out),
            sum.cost_usd,
        ],
    )
    .map_err(|e| err(&e))?;
    tx.commit().map_err(|e| err(&e))?;
    Ok(sum.cost_usd)
}

/// The status of a unit that is stored but not done (its model call failed, or it was
/// abandoned in flight): not scored, retried by the next run.
pub const PENDING: &str = "pending";

/// A plan as the database keeps it: in the scenario's own words
/// ([`crate::plan::result_view`]: steps as step texts, states as the view's JSON), so
/// `results.jsonl` reads the same in every scenario (a PDDL scenario's types serialize
/// as indices); the block world's is its plain serialization.
fn stored_plan<S: Scenario>(scn: &S, p: &PlanResultOf<S>) -> serde_json::Result<String> {
    serde_json::to_string(&crate::plan::result_view(scn, p))
}

/// The recorded spend of a run's database in USD: every call record (all attempts of
/// all units), at `prices`; cache hits and unpriced models count nothing.
pub fn recorded_spend(conn: &Connection, db: &Path, prices: &PriceTable) -> Result<f64, EvalError> {
    let err = |e: &dyn std::fmt::Display| EvalError::db(db, e);
    let mut stmt = conn
        .prepare(
            "SELECT model, SUM(tokens_in), SUM(tokens_out) FROM calls WHERE cache_hit = 0
             GROUP BY model ORDER BY model",
        )
        .map_err(|e| err(&e))?;
    let rows = stmt
        .query_map([], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
            ))
        })
        .map_err(|e| err(&e))?;
    let mut usd = 0.0;
    for row in rows {
        let (model, tin, tout) = row.map_err(|e| err(&e))?;
        if let Some(p) = prices.price(&model) {
            usd += tin as f64 * p.input_per_mtok / 1e6 + tout as f64 * p.output_per_mtok / 1e6;
        }
    }
    Ok(usd)
}

/// Rewrites `results.jsonl` from the database, in unit order, without timings.
pub fn write_jsonl(conn: &Connection, run_dir: &Path) -> Result<(), EvalError> {
    let db = run_dir.join(RESULTS_DB);
    let err = |e: &dyn std::fmt::Display| EvalError::db(&db, e);
    let mut stmt = conn
        .prepare(
            "SELECT idx, unit_id, model, label, instance, task, method, completion, rollouts,
             k, n, status, error, metrics, plan, stage_failures FROM units ORDER BY idx",
        )
        .map_err(|e| err(&e))?;
    let rows = stmt
        .query_map([], |r| {
            let parse = |s: Option<String>| {
                s.and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
                    .unwrap_or(serde_json::Value::Null)
            };
            Ok(serde_json::json!({
                "unit": r.get::<_, i64>(0)?,
                "id": r.get::<_, String>(1)?,
                "model": r.get::<_, String>(2)?,
                "label": r.get::<_, String>(3)?,
                "instance": r.get::<_, String>(4)?,
                "task": r.get::<_, String>(5)?,
                "method": r.get::<_, String>(6)?,
                "completion": r.get::<_, i64>(7)?,
                "rollouts": r.get::<_, i64>(8)?,
                "k": r.get::<_, i64>(9)?,
                "n": r.get::<_, i64>(10)?,
                "status": r.get::<_, String>(11)?,
                "error": r.get::<_, Option<String>>(12)?,
                "metrics": parse(r.get(13)?),
                "stage_failures": r.get::<_, i64>(15)?,
                "plan": parse(r.get(14)?),
            }))
        })
        .map_err(|e| err(&e))?;
    let mut text = String::new();
    for row in rows {
        let v = row.map_err(|e| err(&e))?;
        text.push_str(&v.to_string());
        text.push('\n');
    }
    let path = run_dir.join(RESULTS_JSONL);
    std::fs::write(&path, text).map_err(|e| EvalError::io(&path, e))
}

/// Real models by `--model` name, and the same models with the cache in refresh mode.
type RealModels = (Models, BTreeMap<String, Arc<dyn ChatModel>>, PriceTable);

fn setup_models(config: &EvalConfig) -> Result<RealModels, EvalError> {
    let real: Vec<&String> = config
        .models
        .iter()
        .filter(|m| *m != SIM_MODEL && *m != ORACLE_MODEL)
        .collect();
    let mut models = BTreeMap::new();
    let mut fresh = BTreeMap::new();
    if real.is_empty() {
        return Ok((models, fresh, PriceTable::default()));
    }
    let cfg = StepConfig::discover(config.model_config.as_deref())?;
    let cache = ResponseCache::open(&config.out.join(CACHE_DB))?;
    for name in real {
        let client = OpenAiClient::from_config(&cfg, Some(name), &process_env)?;
        let profile = cfg.resolve(Some(name), &process_env)?;
        let label = if profile.simulated {
            SIM_HTTP_LABEL.to_string()
        } else {
            profile.model
        };
        let client: Arc<dyn ChatModel> = Arc::new(client);
        let model: Arc<dyn ChatModel> = Arc::new(CachedModel::new(
            Arc::clone(&client),
            cache.clone(),
            CacheMode::Normal,
        ));
        let refreshing: Arc<dyn ChatModel> =
            Arc::new(CachedModel::new(client, cache.clone(), CacheMode::Refresh));
        models.insert(name.clone(), (model, label));
        fresh.insert(name.clone(), refreshing);
    }
    Ok((models, fresh, cfg.prices.clone()))
}

/// The dataset and the units of `config`, validated.
/// Opens the dataset of `config` with its scenario (see [`crate::recorded::open`]).
pub(crate) fn open_dataset(config: &EvalConfig) -> Result<AnyRecordings, EvalError> {
    config.validate()?;
    crate::recorded::open(&config.dataset, config.scenario.as_deref())
}

/// The units of `config` on its dataset `ds`, their hand-over images checked.
pub(crate) fn load_units<S: Scenario>(
    config: &EvalConfig,
    ds: &Recordings<S>,
) -> Result<Vec<Unit>, EvalError> {
    if let Some(n) = config.sample {
        let tasks: BTreeSet<&str> = ds.evaluated().map(|i| i.task.as_str()).collect();
        crate::options::check_sample(n, tasks.len())?;
    }
    let instances = select_instances(ds, config.sample, config.seed);
    if instances.is_empty() {
        return Err(EvalError::Config {
            field: "dataset".into(),
            message: "the dataset has no evaluated instances".into(),
        });
    }
    let units = plan_units(config, &instances);
    check_hand_over_images(ds, &units)?;
    Ok(units)
}

/// Every hand-over image the units will send, read and decoded whole once, before a run
/// writes anything or calls any model: a truncated, corrupt or oversized image is a
/// bad input naming its file, not a unit failure found after money was spent.
fn check_hand_over_images<S: Scenario>(
    ds: &Recordings<S>,
    units: &[Unit],
) -> Result<(), EvalError> {
    let mut seen = std::collections::BTreeSet::new();
    for u in units {
        let Some(inst) = ds.get(&u.instance) else {
            continue;
        };
        if inst.len() < 2 {
            continue;
        }
        let k = crate::handover::cut(inst.len(), u.completion);
        if let Some(path) = ds.image_path(inst, k)
            && seen.insert(path.clone())
        {
            step_io::read_png(&path, Some(&ds.dir))?;
        }
    }
    Ok(())
}

/// The units of `units` the next run will run: those not stored, the pending ones, and
/// with `retry_failed` those with a failed stage or a failed planner run.
pub(crate) fn units_to_run(
    conn: &Connection,
    db: &Path,
    units: &[Unit],
    retry_failed: bool,
) -> Result<Vec<Unit>, EvalError> {
    let sql = if retry_failed {
        "SELECT unit_id FROM units WHERE status = 'ok' AND stage_failures = 0"
    } else {
        "SELECT unit_id FROM units WHERE status != 'pending'"
    };
    let done: BTreeSet<String> = {
        let mut stmt = conn.prepare(sql).map_err(|e| EvalError::db(db, e))?;
        let ids = stmt
            .query_map([], |r| r.get::<_, String>(0))
            .map_err(|e| EvalError::db(db, e))?;
        ids.collect::<rusqlite::Result<_>>()
            .map_err(|e| EvalError::db(db, e))?
    };
    Ok(units
        .iter()
        .filter(|u| !done.contains(&u.id))
        .cloned()
        .collect())
}

/// For each unit of `todo` stored with model failures: the request hashes its failed
/// stages sent (every attempt's), so `--retry-failed` asks them afresh.
fn refresh_keys(
    conn: &Connection,
    db: &Path,
    todo: &[Unit],
) -> Result<BTreeMap<String, BTreeSet<String>>, EvalError> {
    let err = |e: &dyn std::fmt::Display| EvalError::db(db, e);
    let mut out = BTreeMap::new();
    let mut plan_of = conn
        .prepare("SELECT plan FROM units WHERE unit_id = ?1 AND status = 'ok'")
        .map_err(|e| err(&e))?;
    let mut hashes_of = conn
        .prepare("SELECT DISTINCT request_hash FROM calls WHERE run = ?1 AND stage = ?2")
        .map_err(|e| err(&e))?;
    for u in todo {
        let plan: Option<Option<String>> = plan_of
            .query_row(params![u.id], |r| r.get(0))
            .optional()
            .map_err(|e| err(&e))?;
        let Some(plan) = plan
            .flatten()
            .and_then(|p| serde_json::from_str::<StageFailures>(&p).ok())
        else {
            continue;
        };
        let stages: BTreeSet<&str> = plan
            .failures
            .iter()
            .filter(|f| f.kind == FailureKind::Model)
            .map(|f| f.stage.as_str())
            .collect();
        let mut keys = BTreeSet::new();
        for stage in stages {
            let rows = hashes_of
                .query_map(params![u.id, stage], |r| r.get::<_, String>(0))
                .map_err(|e| err(&e))?;
            for h in rows {
                keys.insert(h.map_err(|e| err(&e))?);
            }
        }
        if !keys.is_empty() {
            out.insert(u.id.clone(), keys);
        }
    }
    Ok(out)
}

/// The `run_config` key of the planned units per model and method (for the report's
/// "incomplete" lines).
pub const UNITS_PLANNED_KEY: &str = "units_planned";

/// The `run_config` key of the scenario the run's dataset is of (its `dataset.json`
/// name; the block world's is `blocks`).
pub const SCENARIO_KEY: &str = "scenario";

/// The part of a stored plan `--retry-failed` reads: which stages failed, in any
/// scenario's plan.
#[derive(Deserialize)]
struct StageFailures {
    failures: Vec<step_planner::StageFailure>,
}

/// Units per model and method, as stored under [`UNITS_PLANNED_KEY`].
pub type PlannedUnits = BTreeMap<String, BTreeMap<String, usize>>;

fn planned(units: &[Unit]) -> PlannedUnits {
    let mut out = PlannedUnits::new();
    for u in units {
        *out.entry(u.model.clone())
            .or_default()
            .entry(u.method.clone())
            .or_default() += 1;
    }
    out
}

/// Runs (or resumes) the evaluation described by `config`.
pub async fn run_eval(config: &EvalConfig) -> Result<RunSummary, EvalError> {
    run_eval_until(config, std::future::pending()).await
}

/// [`run_eval`], stopping early when `stop` completes (the CLI passes Ctrl-C): no new
/// unit starts, the units in flight are abandoned and stored as pending with the
/// records of the calls they made, `results.jsonl` is rewritten, and the summary's
/// [`RunSummary::stop`] says so.
pub async fn run_eval_until(
    config: &EvalConfig,
    stop: impl Future<Output = ()>,
) -> Result<RunSummary, EvalError> {
    let started = Instant::now();
    crate::with_recordings!(open_dataset(config)?, ds => run_in(config, ds, stop, started).await)
}

/// [`run_eval_until`] on the loaded dataset `ds` of scenario `S`.
async fn run_in<S: Scenario>(
    config: &EvalConfig,
    ds: Recordings<S>,
    stop: impl Future<Output = ()>,
    started: Instant,
) -> Result<RunSummary, EvalError> {
    let units = load_units(config, &ds)?;
    // One writer per run, held to the end of this function.
    let _lock = crate::lock::RunLock::acquire(&config.out)?;
    let mut conn = open_db(&config.out)?;
    let db = config.out.join(RESULTS_DB);
    check_config(&conn, &config.out, &fingerprint(config)?)?;
    let planned_json =
        serde_json::to_string(&planned(&units)).map_err(|e| EvalError::db(&db, e))?;
    // The dataset's place, absolute and relative to the run, so that `step report` finds
    // it from any folder and after the two are moved together.
    let dataset_abs = std::fs::canonicalize(&config.dataset).unwrap_or(config.dataset.clone());
    let dataset_rel = std::fs::canonicalize(&config.out)
        .ok()
        .and_then(|run| crate::storyboard::relative_path(&run, &dataset_abs));
    let mut keys = vec![
        (
            crate::storyboard::DATASET_DIR_KEY,
            dataset_abs.display().to_string(),
        ),
        (UNITS_PLANNED_KEY, planned_json),
        (SCENARIO_KEY, ds.scenario_name().to_string()),
    ];
    if let Some(rel) = dataset_rel {
        keys.push((
            crate::storyboard::DATASET_REL_KEY,
            rel.display().to_string(),
        ));
    }
    for (key, value) in keys {
        conn.execute(
            "INSERT OR REPLACE INTO run_config (key, value) VALUES (?1, ?2)",
            params![key, value],
        )
        .map_err(|e| EvalError::db(&db, e))?;
    }
    // Calls of a unit whose row never committed (an interrupted run) are dropped: the
    // unit runs again and records them again.
    conn.execute(
        "DELETE FROM calls WHERE run NOT IN (SELECT unit_id FROM units)",
        [],
    )
    .map_err(|e| EvalError::db(&db, e))?;
    let todo = units_to_run(&conn, &db, &units, config.retry_failed)?;
    let skipped = units.len() - todo.len();
    let refresh = if config.retry_failed {
        refresh_keys(&conn, &db, &todo)?
    } else {
        BTreeMap::new()
    };
    let (models, fresh, prices) = setup_models(config)?;
    let pool = example_pool(&ds)?;
    let scenes = if config.models.iter().any(|m| m == SIM_MODEL) {
        scene_index(&ds)?
    } else {
        SceneIndex::<S>::default()
    };
    let ctx = Arc::new(Ctx {
        ds,
        pool: Arc::new(pool),
        scenes: Arc::new(scenes),
        models,
        prices,
        seed: config.seed,
        draws: config.draws,
        gt_task: config.gt_task,
        gt_state: config.gt_state,
        schedule: config.schedule,
        propagation: config.propagation,
        state_text: config.state_text,
        state_estimation: config.state_estimation,
        fresh,
        refresh,
    });

    let bar = if config.progress {
        indicatif::ProgressBar::new(todo.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} {bar:40} {pos}/{len} units  {elapsed_precise} ETA {eta_precise}  {msg}",
    ) {
        bar.set_style(style);
    }
    let mut spent = recorded_spend(&conn, &db, &ctx.prices)?;
    let cap_reached = |spent: f64| config.max_cost.is_some_and(|cap| spent >= cap);
    let mut queue = todo.into_iter();
    let mut set: JoinSet<Outcome<S>> = JoinSet::new();
    let mut in_flight: HashMap<tokio::task::Id, (Unit, Recorder)> = HashMap::new();
    let mut abandoned: Vec<(Unit, Recorder)> = Vec::new();
    let mut stop = std::pin::pin!(stop);
    let mut interrupted = false;
    let mut ran = 0usize;
    loop {
        while !interrupted && !cap_reached(spent) && set.len() < config.concurrency {
            let Some(u) = queue.next() else { break };
            let recorder = Recorder::new();
            let handle = set.spawn(run_unit(Arc::clone(&ctx), u.clone(), recorder.clone()));
            in_flight.insert(handle.id(), (u, recorder));
        }
        let joined = tokio::select! {
            joined = set.join_next_with_id() => joined,
            () = &mut stop, if !interrupted => {
                interrupted = true;
                set.abort_all();
                continue;
            }
        };
        let Some(joined) = joined else { break };
        let outcome = match joined {
            Ok((id, outcome)) => {
                in_flight.remove(&id);
                outcome
            }
            Err(e) if e.is_cancelled() => {
                if let Some(unit) = in_flight.remove(&e.id()) {
                    abandoned.push(unit);
                }
                continue;
            }
            Err(e) => {
                return Err(EvalError::Runtime {
                    unit: in_flight
                        .get(&e.id())
                        .map(|(u, _)| u.id.clone())
                        .unwrap_or_default(),
                    message: format!("a unit's task died: {e}"),
                });
            }
        };
        spent += store(
            &mut conn,
            &db,
            ctx.ds.scenario.as_ref(),
            &outcome,
            &ctx.prices,
        )?;
        ran += 1;
        bar.inc(1);
        bar.set_message(outcome.unit.id.clone());
        if config.stop_after.is_some_and(|n| ran >= n) {
            set.shutdown().await;
            break;
        }
    }
    bar.finish_and_clear();
    // Abandoned units keep what they paid for: their call records, under a pending row.
    abandoned.sort_by_key(|(u, _)| u.idx);
    let abandoned_count = abandoned.len();
    for (unit, recorder) in abandoned {
        let mut o = Outcome::empty(&ctx, unit);
        o.records = recorder.take();
        o.call_error = Some("interrupted before the unit finished".into());
        o.plan = Err("interrupted before the unit finished".into());
        spent += store(&mut conn, &db, ctx.ds.scenario.as_ref(), &o, &ctx.prices)?;
    }
    write_jsonl(&conn, &config.out)?;
    let count = |sql: &str| -> Result<usize, EvalError> {
        conn.query_row(sql, [], |r| r.get::<_, i64>(0))
            .map(|n| usize::try_from(n).unwrap_or(0))
            .map_err(|e| EvalError::db(&db, e))
    };
    let finished = count("SELECT COUNT(*) FROM units WHERE status != 'pending'")?;
    let first_pending_error: Option<String> = conn
        .query_row(
            "SELECT error FROM units WHERE status = 'pending' ORDER BY idx LIMIT 1",
            [],
            |r| r.get(0),
        )
        .optional()
        .map_err(|e| EvalError::db(&db, e))?
        .flatten();
    let stop = if interrupted {
        Some(Stop::Interrupted {
            abandoned: abandoned_count,
        })
    } else {
        // Stopped by the cap only if units were left unstarted.
        config
            .max_cost
            .filter(|_| queue.len() > 0 && cap_reached(spent))
            .map(|cap| Stop::MaxCost {
                cap_usd: cap,
                spent_usd: spent,
            })
    };
    Ok(RunSummary {
        run_dir: config.out.clone(),
        units_total: units.len(),
        units_run: ran,
        units_skipped: skipped,
        units_failed: count("SELECT COUNT(*) FROM units WHERE status = 'error'")?,
        units_with_stage_failures: count(
            "SELECT COUNT(*) FROM units WHERE stage_failures > 0 AND status != 'pending'",
        )?,
        units_pending: count("SELECT COUNT(*) FROM units WHERE status = 'pending'")?,
        first_pending_error,
        spent_usd: spent,
        stop,
        incomplete: finished < units.len(),
        seconds: started.elapsed().as_secs_f64(),
    })
}
