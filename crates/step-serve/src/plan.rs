//! `POST /v1/plan`: one hand-over, planned; the whole result, or its events as they come.
//! The body is JSON ([`PlanRequest`]) or `multipart/form-data` with the same fields and the
//! image as a file part named `image` (`crate::multipart`).

use std::convert::Infallible;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::{Body, Bytes};
use axum::extract::rejection::BytesRejection;
use axum::extract::{Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use base64::Engine as _;
use serde::{Deserialize, Serialize};
use serde_json::json;
use step_eval::plan::{PlanOptions, plan_json_in, state_view, trace_view};
use step_llm::{ChatModel, LatencyModel, LatencyProfile, OpenAiClient, Recorder, Selection};
use step_planner::{
    HandOver, HandOverOf, Method, PlanEvent, PlanEventOf, PlanEvents, PlanResultOf, Planner,
    PlannerError, Propagation, SIM_LABEL, Schedule, SimModel, SimProfile, StateEstimation,
    StateText,
};
use step_scenario::Scenario;
use tokio::sync::{OwnedSemaphorePermit, mpsc};

use crate::error::ApiError;
use crate::{AppState, ServedScenario};

/// The steps so far: a list of step texts, or one text with a step per line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Steps {
    /// One step text per item.
    List(Vec<String>),
    /// One step per line.
    Lines(String),
}

/// The body of `POST /v1/plan`: a hand-over (`steps` + `image_png_base64`, or a dataset
/// `instance` at a `completion`), the method, the model and `step plan`'s options.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    /// The operator's steps so far.
    pub steps: Option<Steps>,
    /// The workstation image after them, base64 PNG (a `data:image/png;base64,` prefix
    /// is accepted).
    pub image_png_base64: Option<String>,
    /// A dataset instance to take the hand-over from instead (with `completion`).
    pub instance: Option<String>,
    /// Task completion % of the instance's hand-over (default 50).
    pub completion: Option<u32>,
    /// `step`, `baseline`, … (default `step`).
    pub method: Option<String>,
    /// `sim`, `oracle` or a model profile (default: the server's `--model`).
    pub model: Option<String>,
    /// Maximum rollouts (default 3).
    pub rollouts: Option<u32>,
    /// The order of STEP's queries (time only).
    pub schedule: Option<String>,
    /// State propagation.
    pub propagation: Option<String>,
    /// How states are written.
    pub state_text: Option<String>,
    /// How the state is estimated: `chain` (the paper's questions) or `one-call`.
    pub state_estimation: Option<String>,
    /// Seed of the simulated model (default 0).
    pub seed: Option<u64>,
}

/// `?stream=true`.
#[derive(Debug, Deserialize)]
pub(crate) struct PlanQuery {
    #[serde(default)]
    stream: bool,
}

/// A request checked and resolved: what to plan, with what.
struct Job<S: Scenario> {
    method: Method,
    model_name: String,
    hand_over: HandOverOf<S>,
    options: PlanOptions,
}

fn parse_text<T: std::str::FromStr<Err = String>>(
    v: Option<&str>,
    default: T,
    field: &str,
) -> Result<T, ApiError> {
    match v {
        None => Ok(default),
        Some(s) => s
            .parse()
            .map_err(|e: String| ApiError::bad_request(format!("{field}: {e}"))),
    }
}

fn decode_image(text: &str, max: usize) -> Result<Vec<u8>, ApiError> {
    let b64 = text
        .strip_prefix("data:image/png;base64,")
        .unwrap_or(text)
        .trim();
    // Four base64 characters carry three bytes: refuse a too-large image before decoding.
    if b64.len() / 4 * 3 > max + 3 {
        return Err(ApiError::too_large(format!(
            "image_png_base64: the image is over the {max}-byte cap"
        )));
    }
    let png = base64::engine::general_purpose::STANDARD
        .decode(b64)
        .map_err(|e| ApiError::bad_request(format!("image_png_base64: not base64 ({e})")))?;
    if png.len() > max {
        return Err(ApiError::too_large(format!(
            "image_png_base64: the image is {} bytes, over the {max}-byte cap",
            png.len()
        )));
    }
    if !png.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Err(ApiError::bad_request("image_png_base64: not a PNG image"));
    }
    Ok(png)
}

/// A refused option, named as the request's field (the same check and words as the CLI's
/// flags, [`step_eval::options`]).
pub(crate) fn option_error(e: step_eval::EvalError) -> ApiError {
    match e {
        step_eval::EvalError::Flag {
            flag,
            value,
            message,
        } => ApiError::bad_request(format!("{flag}: {value}: {message}")),
        other => ApiError::bad_request(other.to_string()),
    }
}

/// The steps, each read with the scenario's step texts.
fn parse_steps<S: Scenario>(
    scenario: &S,
    steps: &Steps,
    max: usize,
) -> Result<Vec<S::Step>, ApiError> {
    let lines: Vec<&str> = match steps {
        Steps::List(v) => v.iter().map(String::as_str).collect(),
        Steps::Lines(s) => s.lines().filter(|l| !l.trim().is_empty()).collect(),
    };
    if lines.len() > max {
        return Err(ApiError::too_large(format!(
            "steps: {} steps, over the cap of {max}",
            lines.len()
        )));
    }
    lines
        .iter()
        .enumerate()
        .map(|(i, l)| {
            scenario
                .parse_step(l)
                .map_err(|e| ApiError::bad_request(format!("steps[{i}]: {e}")))
        })
        .collect()
}

impl<S: ServedScenario> AppState<S> {
    /// Checks a request and resolves its hand-over, method, model and options.
    fn job(&self, req: &PlanRequest) -> Result<Job<S>, ApiError> {
        let limits = &self.config.limits;
        let method = parse_text(req.method.as_deref(), Method::Step, "method")?;
        let defaults = PlanOptions::default();
        let options = PlanOptions {
            rollouts: req.rollouts.unwrap_or(defaults.rollouts),
            schedule: parse_text::<Schedule>(
                req.schedule.as_deref(),
                defaults.schedule,
                "schedule",
            )?,
            propagation: parse_text::<Propagation>(
                req.propagation.as_deref(),
                defaults.propagation,
                "propagation",
            )?,
            state_text: parse_text::<StateText>(
                req.state_text.as_deref(),
                defaults.state_text,
                "state_text",
            )?,
            state_estimation: parse_text::<StateEstimation>(
                req.state_estimation.as_deref(),
                defaults.state_estimation,
                "state_estimation",
            )?,
            seed: req.seed.unwrap_or(defaults.seed),
        };
        step_eval::options::check_rollouts(options.rollouts).map_err(option_error)?;
        let model_name = req
            .model
            .clone()
            .unwrap_or_else(|| self.config.default_model.clone());
        if model_name != "sim"
            && model_name != "oracle"
            && !self.config.step_config.profiles.contains_key(&model_name)
        {
            return Err(ApiError::bad_request(format!(
                "model: unknown model `{model_name}` (expected sim, oracle or a profile: {})",
                self.model_names().join(", ")
            )));
        }
        let hand_over = match (&req.instance, &req.steps, &req.image_png_base64) {
            (Some(id), None, None) => {
                let completion = req.completion.unwrap_or(50);
                step_eval::options::check_completion(completion).map_err(option_error)?;
                self.instance_hand_over(id, completion, model_name == "oracle")?
            }
            (Some(_), _, _) => {
                return Err(ApiError::bad_request(
                    "give either `instance` or `steps` and `image_png_base64`, not both",
                ));
            }
            (None, Some(steps), Some(image)) => {
                if model_name == "oracle" {
                    return Err(ApiError::bad_request(
                        "model: the oracle plans from the ground truth of a dataset instance: give `instance`",
                    ));
                }
                let steps = parse_steps(self.config.scenario.as_ref(), steps, limits.max_steps)?;
                let png = decode_image(image, limits.max_image_bytes)?;
                HandOver::new(steps, png)
            }
            (None, _, _) => {
                return Err(ApiError::bad_request(
                    "give a hand-over: `steps` and `image_png_base64`, or `instance` (and `completion`)",
                ));
            }
        };
        Ok(Job {
            method,
            model_name,
            hand_over,
            options,
        })
    }

    /// The hand-over of a served dataset instance; the oracle is handed its truth.
    fn instance_hand_over(
        &self,
        id: &str,
        completion: u32,
        truth: bool,
    ) -> Result<HandOverOf<S>, ApiError> {
        let ds = self.config.dataset.as_ref().ok_or_else(|| {
            ApiError::bad_request(
                "instance: this server serves no dataset (start it with --scenes DIR)",
            )
        })?;
        let inst = ds.get(id).ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                "not_found",
                format!("instance: no instance `{id}`"),
            )
        })?;
        let mut h = step_eval::handover::hand_over(ds.as_ref(), inst, completion)
            .map_err(|e| ApiError::bad_request(format!("instance: {e}")))?;
        if truth {
            let k = step_eval::cut(inst.len(), completion);
            step_eval::handover::give_truth(&mut h, inst, k, true, true);
        }
        Ok(h)
    }

    /// `sim`, `oracle` and the config's profiles.
    pub(crate) fn model_names(&self) -> Vec<String> {
        let mut v = vec!["sim".to_string(), "oracle".to_string()];
        v.extend(self.config.step_config.profiles.keys().cloned());
        v
    }

    /// The client of a profile, built on first use.
    fn client(&self, name: &str) -> Result<Arc<dyn ChatModel>, ApiError> {
        let mut clients = match self.clients.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        if let Some(c) = clients.get(name) {
            return Ok(c.clone());
        }
        step_llm::install_crypto_provider();
        let env = self.config.env.clone();
        let client = OpenAiClient::from_config(&self.config.step_config, Some(name), &*env)
            .map_err(|e| {
                ApiError::new(
                    StatusCode::BAD_REQUEST,
                    "model_not_configured",
                    format!("model `{name}`: {e}"),
                )
            })?;
        let model: Arc<dyn ChatModel> = Arc::new(client);
        clients.insert(name.to_string(), model.clone());
        Ok(model)
    }

    fn planner(&self, job: &Job<S>, recorder: &Recorder) -> Result<Planner<S>, ApiError> {
        let c = &self.config;
        let config = job.options.pipeline_config();
        let planner = match job.model_name.as_str() {
            "oracle" => Ok(Planner::oracle_in(c.scenario.clone())),
            "sim" => match c.sim_latency {
                None => Planner::sim_in(
                    job.options.seed,
                    SimProfile::default(),
                    c.scenes.clone(),
                    recorder.clone(),
                    c.scenario.clone(),
                    c.pool.clone(),
                    config,
                ),
                Some(scale) => {
                    let sim: Arc<dyn ChatModel> = Arc::new(SimModel::in_scenario(
                        job.options.seed,
                        SimProfile::default(),
                        c.scenario.clone(),
                        c.scenes.clone(),
                    ));
                    let model = Arc::new(LatencyModel::new(
                        sim,
                        LatencyProfile::default().with_scale(scale),
                    ));
                    Planner::llm_in(
                        model,
                        recorder.clone(),
                        Selection::MaxLogprob,
                        c.scenario.clone(),
                        c.pool.clone(),
                        config,
                    )
                    .map(|p| p.labelled(SIM_LABEL))
                }
            },
            profile => {
                // No response cache: a live cell asks afresh for every hand-over.
                let model = self.client(profile)?;
                let simulated = c
                    .step_config
                    .resolve(Some(profile), &*c.env)
                    .map(|r| r.simulated)
                    .unwrap_or(false);
                Planner::llm_in(
                    model,
                    recorder.clone(),
                    Selection::MaxLogprob,
                    c.scenario.clone(),
                    c.pool.clone(),
                    config,
                )
                .map(|p| {
                    if simulated {
                        p.labelled(step_eval::run::SIM_HTTP_LABEL)
                    } else {
                        p
                    }
                })
            }
        };
        planner.map_err(planner_error)
    }

    fn finish(
        &self,
        job: &Job<S>,
        outcome: Result<&PlanResultOf<S>, &'static str>,
        recorder: &Recorder,
        took: Duration,
    ) -> step_llm::CallSummary {
        let summary = recorder.summary(&self.config.step_config.prices);
        let (label, kinds) = match outcome {
            Ok(r) if r.failures.is_empty() => ("ok", Vec::new()),
            Ok(r) => (
                "stage_failure",
                r.failures
                    .iter()
                    .map(|f| format!("{:?}", f.kind).to_ascii_lowercase())
                    .collect(),
            ),
            Err(e) => (e, Vec::new()),
        };
        self.metrics.record_plan(
            job.method.as_str(),
            &job.model_name,
            label,
            took,
            &summary,
            &kinds,
        );
        summary
    }

    fn slot(self: &Arc<Self>) -> Result<OwnedSemaphorePermit, ApiError> {
        if self.draining() {
            self.metrics.record_refused("draining");
            return Err(ApiError::unavailable(
                "shutting_down",
                "the server is shutting down: no new plans",
                self.config.limits.retry_after_secs,
            ));
        }
        self.slots.clone().try_acquire_owned().map_err(|_| {
            self.metrics.record_refused("busy");
            ApiError::unavailable(
                "busy",
                format!(
                    "{} plans are running, the most this server runs at once: retry later",
                    self.config.limits.max_concurrent_plans
                ),
                self.config.limits.retry_after_secs,
            )
        })
    }
}

fn internal(e: impl std::fmt::Display) -> ApiError {
    ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string())
}

fn planner_error(e: PlannerError) -> ApiError {
    match e {
        PlannerError::BadImage { .. } => ApiError::bad_request(format!("image_png_base64: {e}")),
        PlannerError::NoGroundTruth { .. } | PlannerError::BadGroundTruth { .. } => {
            ApiError::bad_request(e.to_string())
        }
        other => internal(other),
    }
}

fn timeout_error(t: Duration) -> ApiError {
    ApiError::new(
        StatusCode::GATEWAY_TIMEOUT,
        "timeout",
        format!("the plan took longer than the {} s limit", t.as_secs_f64()),
    )
}

/// The handler.
pub(crate) async fn plan<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
    Query(query): Query<PlanQuery>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Response {
    match plan_inner(state, query.stream, &headers, body).await {
        Ok(r) => r,
        Err(e) => e.into_response(),
    }
}

async fn plan_inner<S: ServedScenario>(
    state: Arc<AppState<S>>,
    stream: bool,
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let refuse = |reason: &'static str, e: ApiError| {
        state.metrics.record_refused(reason);
        e
    };
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            refuse(
                "too_large",
                ApiError::too_large(format!(
                    "the body is over the {}-byte cap",
                    state.config.limits.max_body_bytes
                )),
            )
        } else {
            refuse("bad_request", ApiError::bad_request(e.body_text()))
        }
    })?;
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("application/json");
    let req: PlanRequest = if let Some(b) = crate::multipart::boundary(content_type) {
        crate::multipart::plan_request(&body, &b).map_err(|e| refuse("bad_request", e))?
    } else if content_type.trim_start().starts_with("application/json") {
        serde_json::from_slice(&body)
            .map_err(|e| refuse("bad_request", ApiError::bad_request(format!("body: {e}"))))?
    } else {
        return Err(refuse(
            "bad_request",
            ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                "send the hand-over as application/json or multipart/form-data",
            ),
        ));
    };
    let job = state.job(&req).map_err(|e| {
        let reason = if e.status == StatusCode::PAYLOAD_TOO_LARGE {
            "too_large"
        } else {
            "bad_request"
        };
        refuse(reason, e)
    })?;
    let permit = state.slot()?;
    let recorder = step_llm::Recorder::new();
    let planner = state.planner(&job, &recorder)?;
    let timeout = state.config.limits.plan_timeout;
    if !stream {
        let started = Instant::now();
        let run = planner.run(job.method, &job.hand_over);
        let outcome = tokio::time::timeout(timeout, run).await;
        drop(permit);
        let took = started.elapsed();
        return match outcome {
            Err(_) => {
                state.finish(&job, Err("timeout"), &recorder, took);
                Err(timeout_error(timeout))
            }
            Ok(Err(e)) => {
                state.finish(&job, Err("error"), &recorder, took);
                Err(planner_error(e))
            }
            Ok(Ok(result)) => {
                let summary = state.finish(&job, Ok(&result), &recorder, took);
                let v = plan_json_in(state.config.scenario.as_ref(), &result, &summary, took);
                Ok(axum::Json(v).into_response())
            }
        };
    }
    let (tx, rx) = mpsc::unbounded_channel::<String>();
    let events = {
        let tx = tx.clone();
        let scenario = state.config.scenario.clone();
        PlanEvents::new(move |e: PlanEventOf<S>| {
            let _ = tx.send(sse(e.name(), &event_view(scenario.as_ref(), e)));
        })
    };
    let worker = state.clone();
    tokio::spawn(async move {
        let _permit = permit;
        let started = Instant::now();
        let run = planner.run_with_events(job.method, &job.hand_over, &events);
        let outcome = tokio::time::timeout(timeout, run).await;
        let took = started.elapsed();
        let last = match outcome {
            Err(_) => {
                worker.finish(&job, Err("timeout"), &recorder, took);
                sse("error", &timeout_error(timeout).body())
            }
            Ok(Err(e)) => {
                worker.finish(&job, Err("error"), &recorder, took);
                sse("error", &planner_error(e).body())
            }
            Ok(Ok(result)) => {
                let summary = worker.finish(&job, Ok(&result), &recorder, took);
                let scenario = worker.config.scenario.as_ref();
                sse("done", &plan_json_in(scenario, &result, &summary, took))
            }
        };
        let _ = tx.send(last);
    });
    let body = futures_util::stream::unfold(rx, |mut rx| async move {
        rx.recv()
            .await
            .map(|frame| (Ok::<_, Infallible>(Bytes::from(frame)), rx))
    });
    Ok((
        [
            (header::CONTENT_TYPE, "text/event-stream"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        Body::from_stream(body),
    )
        .into_response())
}

/// An event in the scenario's own words, as the result is written
/// ([`step_eval::plan::result_view`]): steps as texts, states as JSON views.
fn event_view<S: Scenario>(
    scenario: &S,
    e: PlanEventOf<S>,
) -> PlanEvent<serde_json::Value, String, S::Params> {
    match e {
        PlanEvent::TaskEstimated { task, failures } => PlanEvent::TaskEstimated { task, failures },
        PlanEvent::StateEstimated { state, failures } => PlanEvent::StateEstimated {
            state: state.map(|s| state_view(scenario, &s)),
            failures,
        },
        PlanEvent::Rollout { index, trace } => PlanEvent::Rollout {
            index,
            trace: trace_view(scenario, &trace),
        },
        PlanEvent::Step {
            index,
            step,
            params,
            flagged,
            state,
            d_t,
        } => PlanEvent::Step {
            index,
            step: scenario.step_text(&step),
            params,
            flagged,
            state: state.map(|s| state_view(scenario, &s)),
            d_t,
        },
    }
}

/// One server-sent event.
fn sse(name: &str, data: &impl Serialize) -> String {
    let data = serde_json::to_string(data).unwrap_or_else(|e| {
        json!({"error": {"status": 500, "code": "internal", "message": e.to_string()}}).to_string()
    });
    format!("event: {name}\ndata: {data}\n\n")
}
