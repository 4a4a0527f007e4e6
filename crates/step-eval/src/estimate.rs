//! `step eval --dry-run`: what a run would cost, before it costs anything.
//!
//! The number and the content of a unit's calls depend on the answers (a re-ask follows
//! a rejected answer, the action prediction names the estimated task, a plan's length
//! sets the propagation calls), so no count of prompts can be exact before the model
//! has answered. The estimate plays every unit the next `step eval` would run through
//! the real pipeline, with the truth-blind simulated model (seed `--seed`) standing in
//! for the answers, and for each request the pipeline makes it works out what the real
//! profile would be sent and charged:
//!
//! * the profile's own request body ([`ChatModel::request_body`] of its
//!   [`OpenAiClient`]) and its [`request_hash`]: a request found in `RUN/cache.sqlite`
//!   is a cache hit, costs nothing, and its stored answer is replayed (as the run would
//!   replay it) instead of the stand-in's;
//! * input tokens: text bytes / 4 (the estimate the whole model layer uses; no
//!   tokenizer is linked), plus 3 per message and 3 to prime the answer, the JSON
//!   schema when the profile sends one, and each image by OpenAI's image-token rule for
//!   the model ([`ImageTokenRule::for_model`]). A profile without `n` support is sent
//!   `n` requests, each billed the prompt;
//! * output tokens, **an estimate**: the stand-in's answers, bytes / 4, every sample
//!   (all `n` are billed). A reasoning model's hidden reasoning (an effort other than
//!   `none`) is not in it;
//! * USD at the `[prices]` of `step.toml` (a model without a price is shown without).
//!
//! Nothing is sent and nothing is written: no key is needed, no lock is taken, and the
//! run directory is only read.

use std::fmt::Write as _;
use std::sync::{Arc, Mutex};

use rusqlite::{Connection, OpenFlags, OptionalExtension};
use serde::{Deserialize, Serialize};
use step_llm::{
    Capabilities, ChatModel, ChatRequest, ChatResponse, DeltaSink, ImageTokenRule, LlmError,
    ModelId, OpenAiClient, Recorder, ResponseCache, Selection, StepConfig, async_trait,
    process_env, request_hash,
};
use step_planner::{Method, Planner, SceneIndex, SimModel, SimProfile};
use step_scenario::Scenario;
use tokio::task::JoinSet;

use crate::error::EvalError;
use crate::handover::{cut, example_pool, give_truth, hand_over, scene_index};
use crate::recorded::Recordings;
use crate::run::{
    CACHE_DB, EvalConfig, ORACLE_MODEL, RESULTS_DB, SIM_MODEL, Unit, config_difference,
    fingerprint, load_units, open_dataset, unit_pipeline_config, units_to_run,
};

/// The estimate for one `--model` profile.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ModelEstimate {
    /// The `--model` name (a profile of step.toml).
    pub model: String,
    /// The model the profile asks for.
    pub model_id: String,
    /// Units to run.
    pub units: usize,
    /// Model calls (one per query, re-asks included), cache hits included.
    pub calls: usize,
    /// Calls served from the run's cache (free).
    pub cache_hits: usize,
    /// HTTP requests of the calls that are not hits (`n` per call without `n` support).
    pub requests: usize,
    /// Input tokens billed (images included).
    pub input_tokens: u64,
    /// Of which image tokens.
    pub image_tokens: u64,
    /// Output tokens billed: an estimate (the stand-in's answer lengths).
    pub output_tokens_est: u64,
    /// USD at the step.toml price; None when the model has none.
    pub usd_est: Option<f64>,
    /// Requests the profile cannot send (an image to a profile without images); the run
    /// would fail them as call failures.
    pub unsendable: usize,
    /// The profile's reasoning effort when the model reasons (not `none`): its hidden
    /// reasoning tokens are not in the estimate.
    pub reasoning_effort: Option<String>,
}

/// What `step eval --dry-run` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DryRun {
    /// The run directory.
    pub run_dir: std::path::PathBuf,
    /// Units of the configuration.
    pub units_total: usize,
    /// Units already done (skipped by the next run).
    pub units_done: usize,
    /// Units of `sim` and `oracle` to run (local, no cost).
    pub local_units: usize,
    /// One estimate per real model, in `--model` order.
    pub models: Vec<ModelEstimate>,
    /// The simulated model's seed (the stand-in for the answers).
    pub seed: u64,
}

/// Input tokens of `req` as `body` sends it to a model billing images by `rule`:
/// (all input tokens, of which image tokens). See the module docs.
pub fn request_input_tokens(
    req: &ChatRequest,
    body: &serde_json::Value,
    rule: ImageTokenRule,
) -> (u64, u64) {
    let as_u64 = |n: usize| u64::try_from(n).unwrap_or(u64::MAX);
    let text = as_u64(req.text_bytes() / 4);
    let framing = 3 * as_u64(req.messages.len()) + 3;
    let schema = body
        .get("response_format")
        .map_or(0, |f| as_u64(f.to_string().len() / 4));
    let images: u64 = req.images().map(|png| rule.tokens(png)).sum();
    (text + framing + schema + images, images)
}

/// Output tokens of an answer: bytes / 4 of every sample, rounded up.
fn output_tokens(resp: &ChatResponse) -> u64 {
    resp.choices
        .iter()
        .map(|c| u64::try_from(c.text.len().div_ceil(4)).unwrap_or(u64::MAX))
        .sum()
}

#[derive(Debug, Default)]
struct Tally {
    calls: usize,
    cache_hits: usize,
    requests: usize,
    input_tokens: u64,
    image_tokens: u64,
    output_tokens: u64,
    unsendable: usize,
}

/// The stand-in answers, the real profile's bodies, the run's cache, and a tally.
struct Estimator {
    real: Arc<dyn ChatModel>,
    stand_in: Arc<dyn ChatModel>,
    cache: Option<ResponseCache>,
    rule: ImageTokenRule,
    supports_n: bool,
    tally: Mutex<Tally>,
}

impl Estimator {
    fn count(&self, f: impl FnOnce(&mut Tally)) {
        if let Ok(mut t) = self.tally.lock() {
            f(&mut t);
        }
    }

    async fn answer(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        let body = match self.real.request_body(req) {
            Ok(b) => b,
            Err(e) => {
                self.count(|t| {
                    t.calls += 1;
                    t.unsendable += 1;
                });
                return Err(e);
            }
        };
        if let Some(cache) = &self.cache {
            let key = request_hash(self.real.as_ref(), req)?;
            if let Some(mut hit) = cache.get(key).await?
                && !hit.all_truncated()
            {
                self.count(|t| {
                    t.calls += 1;
                    t.cache_hits += 1;
                });
                hit.cache_hit = true;
                hit.attempts = 0;
                return Ok(hit);
            }
        }
        let resp = self.stand_in.chat(req).await?;
        let (input, images) = request_input_tokens(req, &body, self.rule);
        let requests = if self.supports_n {
            1
        } else {
            usize::try_from(req.n.max(1)).unwrap_or(1)
        };
        let per = u64::try_from(requests).unwrap_or(1);
        let output = output_tokens(&resp);
        self.count(|t| {
            t.calls += 1;
            t.requests += requests;
            t.input_tokens += input * per;
            t.image_tokens += images * per;
            t.output_tokens += output;
        });
        Ok(resp)
    }
}

#[async_trait]
impl ChatModel for Estimator {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        self.answer(req).await
    }

    async fn chat_stream(
        &self,
        req: &ChatRequest,
        sink: DeltaSink<'_>,
    ) -> Result<ChatResponse, LlmError> {
        let resp = self.answer(req).await?;
        for (sample, c) in resp.choices.iter().enumerate() {
            sink(step_llm::Delta::Text {
                sample,
                text: &c.text,
            });
        }
        Ok(resp)
    }

    fn capabilities(&self) -> Capabilities {
        self.real.capabilities()
    }

    fn id(&self) -> ModelId {
        self.real.id()
    }

    fn request_body(&self, req: &ChatRequest) -> Result<serde_json::Value, LlmError> {
        self.real.request_body(req)
    }
}

/// The stored run, read-only: the units already done (an absent database: none). A
/// run made with another configuration is refused, as `step eval` would refuse it.
fn todo_units(config: &EvalConfig, units: &[Unit]) -> Result<Vec<Unit>, EvalError> {
    let db = config.out.join(RESULTS_DB);
    if !db.is_file() {
        return Ok(units.to_vec());
    }
    let conn = Connection::open_with_flags(&db, OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|e| EvalError::db(&db, e))?;
    let stored: Option<String> = conn
        .query_row(
            "SELECT value FROM run_config WHERE key = 'config'",
            [],
            |r| r.get(0),
        )
        .optional()
        .map_err(|e| EvalError::db(&db, e))?;
    if let Some(stored) = stored
        && let Some(difference) =
            config_difference(&stored, &fingerprint(config)?).map_err(|e| EvalError::db(&db, e))?
    {
        return Err(EvalError::ConfigMismatch {
            run: config.out.display().to_string(),
            difference,
        });
    }
    units_to_run(&conn, &db, units, config.retry_failed)
}

/// Estimates the calls, tokens and cost of the next `step eval` of `config` without
/// calling any model (see the module docs).
pub async fn dry_run(config: &EvalConfig) -> Result<DryRun, EvalError> {
    crate::with_recordings!(open_dataset(config)?, ds => dry_run_in(config, ds).await)
}

/// [`dry_run`] on the loaded dataset `ds` of scenario `S`.
async fn dry_run_in<S: Scenario>(
    config: &EvalConfig,
    ds: Recordings<S>,
) -> Result<DryRun, EvalError> {
    let units = load_units(config, &ds)?;
    let todo = todo_units(config, &units)?;
    let is_local = |m: &str| m == SIM_MODEL || m == ORACLE_MODEL;
    let real: Vec<&String> = config.models.iter().filter(|m| !is_local(m)).collect();
    let mut out = DryRun {
        run_dir: config.out.clone(),
        units_total: units.len(),
        units_done: units.len() - todo.len(),
        local_units: todo.iter().filter(|u| is_local(&u.model)).count(),
        models: Vec::new(),
        seed: config.seed,
    };
    if real.is_empty() {
        return Ok(out);
    }
    let mut cfg = StepConfig::discover(config.model_config.as_deref())?;
    // Nothing is sent: a key is not needed to build the bodies (and never hashed).
    for p in cfg.profiles.values_mut() {
        p.requires_key = false;
    }
    let cache_path = config.out.join(CACHE_DB);
    let cache = if cache_path.is_file() {
        Some(ResponseCache::open(&cache_path)?)
    } else {
        None
    };
    let ds = Arc::new(ds);
    let scenario = Arc::clone(&ds.scenario);
    let pool = Arc::new(example_pool(ds.as_ref())?);
    let scenes: Arc<SceneIndex<S>> = Arc::new(scene_index(ds.as_ref())?);
    for name in real {
        let profile = cfg.resolve(Some(name), &process_env)?;
        let client: Arc<dyn ChatModel> =
            Arc::new(OpenAiClient::from_config(&cfg, Some(name), &process_env)?);
        let estimator = Arc::new(Estimator {
            real: client,
            stand_in: Arc::new(SimModel::in_scenario(
                config.seed,
                SimProfile::default(),
                Arc::clone(&scenario),
                Arc::clone(&scenes),
            )),
            cache: cache.clone(),
            rule: ImageTokenRule::for_model(&profile.model),
            supports_n: profile.quirks.supports_n,
            tally: Mutex::new(Tally::default()),
        });
        let mine: Vec<Unit> = todo.iter().filter(|u| u.model == *name).cloned().collect();
        let mut set: JoinSet<Result<(), EvalError>> = JoinSet::new();
        let mut queue = mine.iter().cloned();
        loop {
            while set.len() < config.concurrency.max(1) {
                let Some(unit) = queue.next() else { break };
                let (ds, scenario, pool) =
                    (Arc::clone(&ds), Arc::clone(&scenario), Arc::clone(&pool));
                let model: Arc<dyn ChatModel> = estimator.clone();
                let (gt_task, gt_state) = (config.gt_task, config.gt_state);
                let pipeline = unit_pipeline_config(
                    &unit,
                    gt_task,
                    gt_state,
                    config.schedule,
                    config.propagation,
                    config.state_text,
                    config.state_estimation,
                );
                set.spawn(async move {
                    let Some(inst) = ds.get(&unit.instance) else {
                        return Ok(());
                    };
                    let mut h = hand_over(ds.as_ref(), inst, unit.completion)?;
                    let k = cut(inst.len(), unit.completion);
                    give_truth(&mut h, inst, k, gt_task, gt_state);
                    let planner = Planner::llm_in(
                        model,
                        Recorder::new(),
                        Selection::MaxLogprob,
                        scenario,
                        pool,
                        pipeline,
                    )?;
                    let method =
                        unit.method
                            .parse::<Method>()
                            .map_err(|message| EvalError::Config {
                                field: "methods".into(),
                                message,
                            })?;
                    // A failed stage ends the unit as it would end the run's; what it
                    // sent until then is counted.
                    let _ = planner.run(method, &h).await;
                    Ok(())
                });
            }
            let Some(joined) = set.join_next().await else {
                break;
            };
            joined.map_err(|e| EvalError::Runtime {
                unit: String::new(),
                message: format!("an estimate's task died: {e}"),
            })??;
        }
        let t = estimator
            .tally
            .lock()
            .map(|mut t| std::mem::take(&mut *t))
            .unwrap_or_default();
        let usd_est = cfg.prices.price(&profile.model).map(|p| {
            t.input_tokens as f64 * p.input_per_mtok / 1e6
                + t.output_tokens as f64 * p.output_per_mtok / 1e6
        });
        out.models.push(ModelEstimate {
            model: name.clone(),
            model_id: profile.model.clone(),
            units: mine.len(),
            calls: t.calls,
            cache_hits: t.cache_hits,
            requests: t.requests,
            input_tokens: t.input_tokens,
            image_tokens: t.image_tokens,
            output_tokens_est: t.output_tokens,
            usd_est,
            unsendable: t.unsendable,
            reasoning_effort: profile
                .reasoning_effort
                .clone()
                .filter(|e| !e.eq_ignore_ascii_case("none")),
        });
    }
    Ok(out)
}

/// `1234567` as `1,234,567`.
fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// `text` wrapped at `width` characters (words are never cut), with a final newline.
fn wrap(text: &str, width: usize) -> String {
    let mut out = String::new();
    let mut line = 0usize;
    for word in text.split_whitespace() {
        let len = word.chars().count();
        if line > 0 && line + 1 + len > width {
            out.push('\n');
            line = 0;
        }
        if line > 0 {
            out.push(' ');
            line += 1;
        }
        out.push_str(word);
        line += len;
    }
    out.push('\n');
    out
}

impl DryRun {
    /// Total estimated USD of the priced models.
    pub fn total_usd(&self) -> f64 {
        self.models.iter().filter_map(|m| m.usd_est).sum()
    }

    /// The text `step eval --dry-run` prints: the table, then how it was estimated.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "step eval --dry-run: an estimate; no model was called and nothing was written.\n\
             {}: {} units, {} already done, {} to run ({} on sim/oracle: local, free).\n",
            self.run_dir.display(),
            self.units_total,
            self.units_done,
            self.units_total - self.units_done,
            self.local_units
        );
        let header = [
            "model",
            "units",
            "calls",
            "cache hits",
            "requests",
            "input tokens",
            "of which images",
            "output tokens (est.)",
            "USD (est.)",
        ];
        let mut rows: Vec<Vec<String>> = self
            .models
            .iter()
            .map(|m| {
                vec![
                    format!("{} ({})", m.model, m.model_id),
                    m.units.to_string(),
                    m.calls.to_string(),
                    m.cache_hits.to_string(),
                    m.requests.to_string(),
                    thousands(m.input_tokens),
                    thousands(m.image_tokens),
                    format!("~{}", thousands(m.output_tokens_est)),
                    m.usd_est
                        .map_or_else(|| "no price".into(), |u| format!("~{u:.2}")),
                ]
            })
            .collect();
        if self.models.len() > 1 {
            let sum = |f: fn(&ModelEstimate) -> u64| self.models.iter().map(f).sum::<u64>();
            rows.push(vec![
                "total".into(),
                sum(|m| m.units as u64).to_string(),
                sum(|m| m.calls as u64).to_string(),
                sum(|m| m.cache_hits as u64).to_string(),
                sum(|m| m.requests as u64).to_string(),
                thousands(sum(|m| m.input_tokens)),
                thousands(sum(|m| m.image_tokens)),
                format!("~{}", thousands(sum(|m| m.output_tokens_est))),
                format!("~{:.2}", self.total_usd()),
            ]);
        }
        if !rows.is_empty() {
            let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
            for r in &rows {
                for (w, c) in widths.iter_mut().zip(r) {
                    *w = (*w).max(c.chars().count());
                }
            }
            let line = |cells: Vec<String>| {
                let mut l = String::new();
                for (i, (c, w)) in cells.iter().zip(&widths).enumerate() {
                    if i == 0 {
                        let _ = write!(l, "{c:<w$}");
                    } else {
                        let _ = write!(l, "  {c:>w$}");
                    }
                }
                l
            };
            let _ = writeln!(
                s,
                "{}",
                line(header.iter().map(|h| h.to_string()).collect())
            );
            for r in rows {
                let _ = writeln!(s, "{}", line(r));
            }
            s.push('\n');
        }
        let mut notes = Vec::new();
        for m in &self.models {
            if let Some(effort) = &m.reasoning_effort {
                notes.push(format!(
                    "{}: reasoning_effort = {effort:?}, so it reasons; its hidden reasoning \
                     tokens (billed as output) are not in the estimate.",
                    m.model
                ));
            }
            if m.unsendable > 0 {
                notes.push(format!(
                    "{}: {} requests carry images the profile cannot send (supports_images = \
                     false); the run would fail them.",
                    m.model, m.unsendable
                ));
            }
        }
        notes.push(format!(
            "How: every unit to run is planned with the truth-blind simulated model (seed {}) \
             standing in for the model's answers, so every call that depends on an earlier \
             answer (a re-ask, the action prediction, each propagation) follows the simulated \
             answers; a real model's answers bring other re-asks and plan lengths, and so other \
             calls. Each request is built as the profile would send it and looked up in the \
             run's cache (a hit is free, and its stored answer is replayed). Input tokens: text \
             bytes / 4, 3 per message, the JSON schema, and images by OpenAI's image-token rule \
             for the model. Output tokens (est.): the simulated answers' bytes / 4, every \
             sample. USD at step.toml's prices: check them.",
            self.seed
        ));
        for n in notes {
            s.push_str(&wrap(&n, 92));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
    use super::*;
    use step_llm::Message;

    /// A PNG header of `w` × `h` (the image-token rule reads only the IHDR chunk).
    fn png_header(w: u32, h: u32) -> Vec<u8> {
        let mut v = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a, 0, 0, 0, 13];
        v.extend_from_slice(b"IHDR");
        v.extend_from_slice(&w.to_be_bytes());
        v.extend_from_slice(&h.to_be_bytes());
        v.extend_from_slice(&[8, 2, 0, 0, 0, 0, 0, 0, 0]);
        v
    }

    #[test]
    fn input_tokens_count_text_framing_schema_and_images_by_the_models_rule() {
        let req = ChatRequest::new(
            "task_estimation",
            vec![
                Message::user("x".repeat(400)),
                Message::user("y".repeat(40)).with_image(png_header(640, 480)),
            ],
        );
        let body = serde_json::json!({"messages": []});
        // 440 bytes / 4 = 110, 2 messages × 3 + 3 = 9, one image of 2 tiles.
        let gpt_4o = ImageTokenRule::for_model("gpt-4o-2024-08-06");
        assert_eq!(
            request_input_tokens(&req, &body, gpt_4o),
            (110 + 9 + 425, 425)
        );
        let mini = ImageTokenRule::for_model("gpt-4o-mini");
        assert_eq!(request_input_tokens(&req, &body, mini).1, 2833 + 2 * 5667);
        // A schema sent with the request is read by the model too.
        let with_schema =
            serde_json::json!({"response_format": {"type": "json_schema", "x": "y".repeat(100)}});
        let (t, _) = request_input_tokens(&req, &with_schema, gpt_4o);
        assert!(t > 110 + 9 + 425 + 25, "{t}");
    }

    #[test]
    fn thousands_separators() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(1234567), "1,234,567");
    }
}
