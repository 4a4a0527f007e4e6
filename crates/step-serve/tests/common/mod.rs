//! Shared fixtures: a small generated dataset, the service over it, one-shot requests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::sync::Arc;

use axum::Router;
use axum::body::{Body, to_bytes};
use axum::http::{Request, StatusCode};
use serde_json::Value;
use step_serve::{AppState, ServeConfig};
use step_sim::dataset::{Dataset, GenerateConfig, generate};
use tower::ServiceExt;

pub fn dataset(dir: &Path) -> Dataset {
    generate(
        &GenerateConfig {
            seed: 3,
            instances: 10,
            operators: 3,
            example_operators: 1,
            images: true,
            width: 96,
            height: 72,
        },
        dir,
        false,
    )
    .unwrap();
    Dataset::load(dir).unwrap()
}

pub fn config(dir: &Path) -> ServeConfig {
    let tasks = Arc::new(step_world::TaskSet::builtin().unwrap());
    ServeConfig::new(tasks, step_llm::StepConfig::builtin().unwrap())
        .with_dataset(dataset(dir))
        .unwrap()
}

pub struct Answer {
    pub status: StatusCode,
    pub headers: axum::http::HeaderMap,
    pub body: Vec<u8>,
}

impl Answer {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

pub async fn send(app: &Router, req: Request<Body>) -> Answer {
    let resp = app.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let headers = resp.headers().clone();
    let body = to_bytes(resp.into_body(), usize::MAX)
        .await
        .unwrap()
        .to_vec();
    Answer {
        status,
        headers,
        body,
    }
}

pub async fn get(app: &Router, path: &str) -> Answer {
    send(app, Request::get(path).body(Body::empty()).unwrap()).await
}

pub async fn post_json(app: &Router, path: &str, body: &Value) -> Answer {
    send(
        app,
        Request::post(path)
            .header("content-type", "application/json")
            .body(Body::from(body.to_string()))
            .unwrap(),
    )
    .await
}

/// A hand-over of the served dataset as a plan request body (steps + image).
pub async fn hand_over_body(app: &Router, id: &str) -> Value {
    let h = get(app, &format!("/v1/instances/{id}?completion=50")).await;
    assert_eq!(h.status, StatusCode::OK, "{}", h.text());
    let h = h.json();
    serde_json::json!({"steps": h["steps"], "image_png_base64": h["image_png_base64"]})
}

pub async fn first_instance(app: &Router) -> String {
    let list = get(app, "/v1/instances").await.json();
    list[0]["id"].as_str().unwrap().to_string()
}

pub fn app_of(config: ServeConfig) -> (Router, Arc<AppState>) {
    let state = AppState::new(config);
    (step_serve::app(state.clone()), state)
}

/// The server-sent events of a stream body, as (name, data).
pub fn events(body: &str) -> Vec<(String, Value)> {
    body.split("\n\n")
        .filter(|f| !f.trim().is_empty())
        .map(|f| {
            let mut name = String::new();
            let mut data = String::new();
            for line in f.lines() {
                if let Some(n) = line.strip_prefix("event: ") {
                    name = n.to_string();
                } else if let Some(d) = line.strip_prefix("data: ") {
                    data.push_str(d);
                }
            }
            (name, serde_json::from_str(&data).unwrap())
        })
        .collect()
}

/// `v` without the wall-clock fields.
pub fn timeless(mut v: Value) -> Value {
    for p in step_eval::plan::WALL_CLOCK_FIELDS {
        if let Some(x) = v.pointer_mut(p) {
            *x = Value::Null;
        }
    }
    v
}

/// Checks `doc` with the openapi-spec-validator (written to `dir/openapi.json`). Skipped,
/// saying so, where it is not installed; never on CI, which installs it (.ci/run).
pub fn assert_valid_openapi(doc: &Value, dir: &Path) {
    let path = dir.join("openapi.json");
    std::fs::write(&path, serde_json::to_string_pretty(doc).unwrap()).unwrap();
    let probe = std::process::Command::new("python3")
        .args(["-c", "import openapi_spec_validator"])
        .status();
    if !matches!(probe, Ok(s) if s.success()) {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must install openapi-spec-validator (.ci/run)"
        );
        eprintln!(
            "SKIPPED: openapi-spec-validator is not installed here (pip install openapi-spec-validator); .ci/run installs it"
        );
        return;
    }
    let out = std::process::Command::new("python3")
        .args(["-m", "openapi_spec_validator"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "openapi-spec-validator: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
