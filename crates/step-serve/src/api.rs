//! The small routes: the page, health, metrics, the OpenAPI document, tasks, schema,
//! options, dataset instances, rendering.

use std::sync::Arc;

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use base64::Engine as _;
use serde::Deserialize;
use serde_json::{Value, json};
use step_planner::{Method, Propagation, Schedule, StateEstimation, StateText};
use step_sim::render::RenderOptions;

use crate::error::ApiError;
use crate::{AppState, ServedScenario};

/// The operator page: one HTML file with its script, no build step.
pub(crate) const PAGE: &str = include_str!("page/index.html");

pub(crate) async fn page() -> Html<&'static str> {
    Html(PAGE)
}

pub(crate) async fn health<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
) -> Json<Value> {
    Json(json!({
        "status": if state.draining() { "draining" } else { "ok" },
        "plans_in_flight": state.plans_in_flight(),
    }))
}

pub(crate) async fn metrics<S: ServedScenario>(State(state): State<Arc<AppState<S>>>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        state.metrics.render(state.plans_in_flight()),
    )
        .into_response()
}

/// The document, with the served scenario's state schema.
pub(crate) async fn openapi<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
) -> Json<Value> {
    Json(crate::openapi::document_for(state.config.scenario.as_ref()))
}

/// As `step domain tasks --json` (with the served `--scenario`).
pub(crate) async fn tasks<S: ServedScenario>(State(state): State<Arc<AppState<S>>>) -> Json<Value> {
    Json(Value::Array(state.config.scenario.tasks_json()))
}

/// As `step domain schema` (with the served `--scenario`).
pub(crate) async fn schema<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
) -> Json<Value> {
    Json(state.config.scenario.state_schema())
}

fn forms<T: std::fmt::Display>(all: &[T]) -> Vec<String> {
    all.iter().map(ToString::to_string).collect()
}

/// What a request may name: methods, models, schedules and modes, and the limits.
pub(crate) async fn options<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
) -> Json<Value> {
    let c = &state.config;
    let l = &c.limits;
    let simulated: Vec<&String> = c
        .step_config
        .profiles
        .iter()
        .filter(|(_, p)| p.simulated)
        .map(|(n, _)| n)
        .collect();
    let scenario = c.scenario.as_ref();
    // A step to show as the form of one: the served dataset's first, else the idle step.
    let step_example = c
        .dataset
        .as_ref()
        .and_then(|d| d.evaluated().find_map(|i| i.actions.first().cloned()))
        .or_else(|| scenario.idle_step())
        .map(|s| scenario.step_text(&s));
    Json(json!({
        "scenario": {
            "name": scenario.name(),
            "renderer": scenario.renderer(),
            "arms": scenario.arm_names(),
            "objects": (0..scenario.objects().len()).map(|i| scenario.object_key(i)).collect::<Vec<_>>(),
            "tasks": scenario.task_names(),
            "step_example": step_example,
        },
        "methods": forms(Method::ALL),
        "models": state.model_names(),
        "default_model": c.default_model,
        "simulated_profiles": simulated,
        "schedules": forms(Schedule::ALL),
        "propagations": forms(Propagation::ALL),
        "state_texts": forms(StateText::ALL),
        "state_estimations": forms(StateEstimation::ALL),
        "dataset": c.dataset.as_ref().map(|d| d.dir.display().to_string()),
        "sim_latency": c.sim_latency,
        "limits": {
            "max_body_bytes": l.max_body_bytes,
            "max_image_bytes": l.max_image_bytes,
            "max_steps": l.max_steps,
            "max_concurrent_plans": l.max_concurrent_plans,
            "plan_timeout_s": l.plan_timeout.as_secs_f64(),
        },
    }))
}

fn no_dataset() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "no_dataset",
        "this server serves no dataset (start it with --scenes DIR)",
    )
}

/// The served dataset's instances: id, operator and length (not the task: that is the
/// scorer's).
pub(crate) async fn instances<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
) -> Result<Json<Value>, ApiError> {
    let ds = state.config.dataset.as_ref().ok_or_else(no_dataset)?;
    let v: Vec<Value> = ds
        .instances
        .iter()
        .filter(|i| !ds.is_example(i))
        .map(|i| json!({"id": i.id, "operator": i.operator, "steps": i.len()}))
        .collect();
    Ok(Json(Value::Array(v)))
}

#[derive(Debug, Deserialize)]
pub(crate) struct CompletionQuery {
    completion: Option<u32>,
}

/// The hand-over of one instance at `?completion=` % (default 50): its steps so far and
/// its image, as a plan request takes them.
pub(crate) async fn instance<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
    Path(id): Path<String>,
    Query(q): Query<CompletionQuery>,
) -> Result<Json<Value>, ApiError> {
    let ds = state.config.dataset.as_ref().ok_or_else(no_dataset)?;
    let inst = ds.get(&id).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no instance `{id}`"),
        )
    })?;
    let completion = q.completion.unwrap_or(50);
    step_eval::options::check_completion(completion).map_err(crate::plan::option_error)?;
    let h = step_eval::handover::hand_over(ds.as_ref(), inst, completion)
        .map_err(|e| ApiError::bad_request(e.to_string()))?;
    let scenario = ds.scenario.as_ref();
    let steps: Vec<String> = h.actions.iter().map(|s| scenario.step_text(s)).collect();
    Ok(Json(json!({
        "id": inst.id,
        "completion": completion,
        "k": h.actions.len(),
        "n": inst.len(),
        "steps": steps,
        "image_png_base64": base64::engine::general_purpose::STANDARD.encode(&h.image_png),
    })))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RenderRequest {
    state: Value,
    width: Option<u32>,
    height: Option<u32>,
}

/// A state (the scenario's JSON view) → the camera's view of it, as PNG, drawn by the
/// scenario's renderer (a state that breaks a rule is 400, naming the rule).
pub(crate) async fn render<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::too_large("the body is over the cap")
        } else {
            ApiError::bad_request(e.body_text())
        }
    })?;
    let req: RenderRequest =
        serde_json::from_slice(&body).map_err(|e| ApiError::bad_request(format!("body: {e}")))?;
    let (width, height) = (req.width.unwrap_or(320), req.height.unwrap_or(240));
    if !(16..=1920).contains(&width) || !(16..=1440).contains(&height) {
        return Err(ApiError::bad_request(
            "width and height: 16..=1920 by 16..=1440 pixels",
        ));
    }
    let opts = RenderOptions { width, height };
    // Rendering is CPU work: off the async threads.
    let scenario = state.config.scenario.clone();
    let png = tokio::task::spawn_blocking(move || scenario.render_png(&req.state, &opts))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string()))?
        .map_err(|e| ApiError::bad_request(e.to_string()))?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

/// A CORS preflight: answered for the configured origin only.
pub(crate) async fn preflight<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
) -> Response {
    match &state.config.cors_origin {
        None => ApiError::new(
            StatusCode::FORBIDDEN,
            "cors_disabled",
            "cross-origin requests are not enabled on this server (--cors ORIGIN)",
        )
        .into_response(),
        Some(_) => {
            let mut r = StatusCode::NO_CONTENT.into_response();
            let h = r.headers_mut();
            h.insert(
                header::ACCESS_CONTROL_ALLOW_METHODS,
                HeaderValue::from_static("GET, POST"),
            );
            h.insert(
                header::ACCESS_CONTROL_ALLOW_HEADERS,
                HeaderValue::from_static("authorization, content-type"),
            );
            h.insert(
                header::ACCESS_CONTROL_MAX_AGE,
                HeaderValue::from_static("600"),
            );
            r
        }
    }
}

pub(crate) async fn not_found() -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "not_found",
        "no such route (see /openapi.json)",
    )
}

pub(crate) async fn method_not_allowed() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        "this route does not take that method (see /openapi.json)",
    )
}
