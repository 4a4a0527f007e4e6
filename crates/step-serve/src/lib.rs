//! # step-serve: STEP as a service for a robot cell
//!
//! The paper's setting is live: an operator teleoperates two arms, hands over
//! mid-assembly, and the robot must start assisting on the first predicted step. This
//! crate is the long-running service a robot controller (a ROS 2 node, a PLC bridge, a
//! Python script) calls, and the page a person at the cell watches.
//!
//! [`app`] builds the one [`axum::Router`] of the service from an [`AppState`]; the
//! binary (`step serve`) binds it with [`serve`], tests drive it with
//! `tower::ServiceExt::oneshot`. The routes ([`ROUTES`], documented in
//! `GET /openapi.json`, [`openapi::document`]):
//!
//! | route | what |
//! | --- | --- |
//! | `POST /v1/plan` | one hand-over → exactly the JSON of `step plan --json` ([`step_eval::plan`]) |
//! | `POST /v1/plan?stream=true` | the same as server-sent events while the plan forms: `task_estimated`, `state_estimated`, `rollout`, `step` (each as soon as it is final), then `done` with the JSON above, or `error` |
//! | `POST /v1/render` | a state → the camera's view of it (PNG), by the scenario's renderer |
//! | `GET /v1/tasks`, `/v1/schema` | the tasks (as `step domain tasks --json`), the state's JSON Schema |
//! | `GET /v1/options` | the scenario served, the methods (from [`step_planner::Method`]), the models (`sim`, `oracle`, the config's profiles), the schedules and modes, the limits |
//! | `GET /v1/instances`, `/v1/instances/{id}` | the served dataset's instances and a hand-over cut from one (the page's "pick an instance") |
//! | `GET /healthz`, `/metrics`, `/openapi.json`, `/` | liveness, Prometheus text, OpenAPI 3.1, the operator page |
//!
//! # Any scenario
//!
//! [`ServeConfig`], [`AppState`] and every handler are generic over the scenario (the
//! block world by default): the planner plans in it, step lists are read with its step
//! texts, results and events are written in its words
//! ([`step_eval::plan::result_view`]), and tasks, schema, render and the OpenAPI
//! document are its own. [`ServedScenario`] is what the service needs beyond
//! [`step_scenario::Scenario`] (the tasks' goals, the arms, drawing), one impl per
//! engine. [`AnyServeConfig::open`] picks the scenario as `step serve` does: the one a
//! dataset's `dataset.json` names, or `--scenario`; [`with_serve_config!`] runs generic
//! code on it.
//!
//! # Safe by default
//!
//! Bodies, images and step lists are capped ([`Limits`]; 413), at most
//! [`Limits::max_concurrent_plans`] plans run at once (503 with `Retry-After` past that),
//! every plan has a timeout (504, or an `error` event), a configured token is required as
//! `Authorization: Bearer` on every route but `/healthz` and the page's static HTML at
//! `/` (401; the page asks for the token and sends it with every request it makes), and no CORS header is sent
//! unless an origin is configured. A model's API key stays inside the model client: no
//! body, error or metric carries it (tests/security.rs serves a key through a fake
//! endpoint and looks for it everywhere). [`AppState::drain`] makes plan routes answer 503
//! while the plans in flight finish (SIGTERM in `step serve`).
//!
//! The simulated model `sim` plans from the request only (it sees the image through the
//! served dataset's scene index); the oracle, which is handed the ground truth, plans only
//! a dataset instance named by id.

mod api;
pub mod bench;
mod error;
pub mod metrics;
mod multipart;
pub mod openapi;
mod plan;
pub mod scenario;

use std::collections::BTreeMap;
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{HeaderValue, Method as HttpMethod, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use step_eval::recorded::Recordings;
use step_llm::{ChatModel, StepConfig};
use step_planner::{ExamplePoolOf, SceneIndex};
use step_scenario::{Blocks, PddlWorld, Scenario};
use step_sim::dataset::Dataset;
use step_world::TaskSet;
use tokio::sync::Semaphore;

pub use error::ApiError;
pub use metrics::Metrics;
pub use plan::{PlanRequest, Steps};
pub use scenario::ServedScenario;

/// Every route of the service, as (method, path): the router and the OpenAPI document
/// are both checked against this list (tests/openapi.rs).
pub const ROUTES: [(&str, &str); 12] = [
    ("GET", "/"),
    ("GET", "/healthz"),
    ("GET", "/metrics"),
    ("GET", "/openapi.json"),
    ("GET", "/v1/tasks"),
    ("GET", "/v1/schema"),
    ("GET", "/v1/options"),
    ("GET", "/v1/instances"),
    ("GET", "/v1/instances/{id}"),
    ("POST", "/v1/plan"),
    ("POST", "/v1/render"),
    ("OPTIONS", "/v1/plan"),
];

/// The caps of the service.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Largest request body, in bytes (413 past it).
    pub max_body_bytes: usize,
    /// Largest image, decoded, in bytes (413 past it).
    pub max_image_bytes: usize,
    /// Most steps in a hand-over (413 past it).
    pub max_steps: usize,
    /// Plans running at once; more get 503 with `Retry-After`.
    pub max_concurrent_plans: usize,
    /// A plan still running after this is abandoned (504, or an `error` event).
    pub plan_timeout: Duration,
    /// The `Retry-After` of a 503, in seconds.
    pub retry_after_secs: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_body_bytes: 8 * 1024 * 1024,
            max_image_bytes: 4 * 1024 * 1024,
            max_steps: 200,
            max_concurrent_plans: 32,
            plan_timeout: Duration::from_secs(120),
            retry_after_secs: 1,
        }
    }
}

/// A bearer token the service requires. Never printed.
#[derive(Clone, PartialEq, Eq)]
pub struct Token(String);

impl Token {
    /// A token; blank is none.
    pub fn new(token: impl Into<String>) -> Option<Self> {
        let t = token.into();
        let t = t.trim();
        (!t.is_empty()).then(|| Self(t.to_string()))
    }

    /// Whether `given` is this token (compared in time independent of where they differ).
    fn matches(&self, given: &str) -> bool {
        let (a, b) = (self.0.as_bytes(), given.as_bytes());
        a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
    }
}

impl fmt::Debug for Token {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Token([redacted])")
    }
}

/// How to read environment variables (the model profiles' keys): the process
/// environment in the binary, a map in tests.
pub type Env = Arc<dyn Fn(&str) -> Option<String> + Send + Sync>;

/// What the service serves: the scenario (the block world unless said otherwise), the
/// dataset the simulated model sees and the page picks instances from, the model
/// profiles, the defaults and the limits.
pub struct ServeConfig<S: ServedScenario = Blocks> {
    /// The scenario: its tasks, rules, step texts, state view, prompts and renderer.
    pub scenario: Arc<S>,
    /// The dataset of `--scenes`: its instances (the page's picker; the oracle's truth).
    pub dataset: Option<Arc<Recordings<S>>>,
    /// The images the simulated model can see.
    pub scenes: Arc<SceneIndex<S>>,
    /// The in-context examples.
    pub pool: Arc<ExamplePoolOf<S>>,
    /// The model profiles and prices.
    pub step_config: StepConfig,
    /// Where profile keys are read from.
    pub env: Env,
    /// The model of a request that names none (`sim`, `oracle` or a profile).
    pub default_model: String,
    /// `sim` behind the latency model at this scale (1.0: GPT-4o-like timing), so the
    /// stream and the page can be watched as they would be with a real model.
    pub sim_latency: Option<f64>,
    /// The caps.
    pub limits: Limits,
    /// A bearer token required on every route but `/healthz`.
    pub token: Option<Token>,
    /// The one origin allowed cross-origin requests (none: no CORS headers at all).
    pub cors_origin: Option<String>,
}

impl<S: ServedScenario> Clone for ServeConfig<S> {
    fn clone(&self) -> Self {
        Self {
            scenario: self.scenario.clone(),
            dataset: self.dataset.clone(),
            scenes: self.scenes.clone(),
            pool: self.pool.clone(),
            step_config: self.step_config.clone(),
            env: self.env.clone(),
            default_model: self.default_model.clone(),
            sim_latency: self.sim_latency,
            limits: self.limits.clone(),
            token: self.token.clone(),
            cors_origin: self.cors_origin.clone(),
        }
    }
}

impl ServeConfig<Blocks> {
    /// The block world with `tasks`, the given profiles, an empty scene index, no
    /// dataset, `sim` as the default model and the default limits (tests and embedders
    /// fill in the rest).
    pub fn new(tasks: Arc<TaskSet>, step_config: StepConfig) -> Self {
        Self::bare(Arc::new(Blocks::new(tasks)), step_config)
    }

    /// The served block-world dataset: its instances, its images (what `sim` sees) and
    /// its example pool.
    pub fn with_dataset(self, ds: Dataset) -> Result<Self, step_eval::EvalError> {
        self.with_recordings(Recordings::from_blocks(ds))
    }
}

impl<S: ServedScenario> ServeConfig<S> {
    /// `scenario` with the given profiles, an empty scene index, no dataset, `sim` as
    /// the default model and the default limits. Fails if the scenario's renderer
    /// cannot be built.
    pub fn of_scenario(
        scenario: Arc<S>,
        step_config: StepConfig,
    ) -> Result<Self, step_eval::EvalError> {
        scenario
            .check_renderer()
            .map_err(|message| step_eval::EvalError::Config {
                field: "scenario".into(),
                message,
            })?;
        Ok(Self::bare(scenario, step_config))
    }

    fn bare(scenario: Arc<S>, step_config: StepConfig) -> Self {
        Self {
            scenario,
            dataset: None,
            scenes: Arc::new(SceneIndex::default()),
            pool: Arc::new(ExamplePoolOf::<S>::default()),
            step_config,
            env: Arc::new(|_| None),
            default_model: "sim".into(),
            sim_latency: None,
            limits: Limits::default(),
            token: None,
            cors_origin: None,
        }
    }

    /// The served dataset: its instances, its images (what `sim` sees) and its example
    /// pool. The scenario becomes the one the dataset is read with.
    pub fn with_recordings(mut self, ds: Recordings<S>) -> Result<Self, step_eval::EvalError> {
        self.scenes = Arc::new(step_eval::handover::scene_index(&ds)?);
        self.pool = Arc::new(step_eval::handover::example_pool(&ds)?);
        self.scenario = ds.scenario.clone();
        self.dataset = Some(Arc::new(ds));
        Ok(self)
    }
}

/// A service's configuration of either engine: what `step serve --scenario`,
/// `--scenes` give. [`with_serve_config!`](crate::with_serve_config) runs generic code on
/// it; this and that macro are the one place the service matches on the engine.
pub enum AnyServeConfig {
    /// The block world.
    Blocks(ServeConfig<Blocks>),
    /// A scenario of the generic engine.
    Pddl(ServeConfig<PddlWorld>),
}

/// Runs `$body` with `$c` bound to the [`ServeConfig`] inside an [`AnyServeConfig`],
/// whichever its scenario.
#[macro_export]
macro_rules! with_serve_config {
    ($any:expr, $c:ident => $body:expr) => {
        match $any {
            $crate::AnyServeConfig::Blocks($c) => $body,
            $crate::AnyServeConfig::Pddl($c) => $body,
        }
    };
}

impl AnyServeConfig {
    /// The configuration of a service of `scenario` (`NAME|DIR`; `None`: the block world,
    /// exactly as before scenarios existed), with `step_config`'s profiles. With a
    /// dataset (`--scenes`), the scenario is the one its `dataset.json` names, and a
    /// `scenario` given too must be that one ([`step_eval::recorded::open`]).
    pub fn open(
        scenes: Option<&std::path::Path>,
        scenario: Option<&str>,
        step_config: StepConfig,
    ) -> Result<AnyServeConfig, step_eval::EvalError> {
        use step_eval::recorded::{AnyRecordings, AnyScenario};
        Ok(match scenes {
            Some(dir) => match step_eval::recorded::open(dir, scenario)? {
                AnyRecordings::Blocks(r) => AnyServeConfig::Blocks(
                    ServeConfig::of_scenario(r.scenario.clone(), step_config)?
                        .with_recordings(r)?,
                ),
                AnyRecordings::Pddl(r) => AnyServeConfig::Pddl(
                    ServeConfig::of_scenario(r.scenario.clone(), step_config)?
                        .with_recordings(r)?,
                ),
            },
            None => match AnyScenario::find(scenario)? {
                AnyScenario::Blocks { world, .. } => {
                    AnyServeConfig::Blocks(ServeConfig::of_scenario(world, step_config)?)
                }
                AnyScenario::Pddl(world) => {
                    AnyServeConfig::Pddl(ServeConfig::of_scenario(world, step_config)?)
                }
            },
        })
    }

    /// The served scenario's name.
    pub fn scenario_name(&self) -> &str {
        with_serve_config!(self, c => c.scenario.name())
    }
}

/// The service's state, built once and shared by every request.
pub struct AppState<S: ServedScenario = Blocks> {
    config: ServeConfig<S>,
    metrics: Metrics,
    slots: Arc<Semaphore>,
    draining: AtomicBool,
    /// Model clients by profile name, built on first use.
    clients: Mutex<BTreeMap<String, Arc<dyn ChatModel>>>,
}

impl<S: ServedScenario> AppState<S> {
    /// The state for `config`.
    pub fn new(config: ServeConfig<S>) -> Arc<Self> {
        let slots = Arc::new(Semaphore::new(config.limits.max_concurrent_plans.max(1)));
        Arc::new(Self {
            config,
            metrics: Metrics::default(),
            slots,
            draining: AtomicBool::new(false),
            clients: Mutex::new(BTreeMap::new()),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ServeConfig<S> {
        &self.config
    }

    /// The metrics.
    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// From now on, plan requests are refused (503) while the plans in flight finish.
    pub fn drain(&self) {
        self.draining.store(true, Ordering::SeqCst);
    }

    /// Whether [`Self::drain`] was called.
    pub fn draining(&self) -> bool {
        self.draining.load(Ordering::SeqCst)
    }

    /// Plans running now.
    pub fn plans_in_flight(&self) -> usize {
        self.config.limits.max_concurrent_plans.max(1) - self.slots.available_permits()
    }
}

/// The service's router (see the crate docs), built once for `state`.
pub fn app<S: ServedScenario>(state: Arc<AppState<S>>) -> Router {
    let body_limit = state.config.limits.max_body_bytes;
    Router::new()
        .route("/", get(api::page))
        .route("/healthz", get(api::health::<S>))
        .route("/metrics", get(api::metrics::<S>))
        .route("/openapi.json", get(api::openapi::<S>))
        .route("/v1/tasks", get(api::tasks::<S>))
        .route("/v1/schema", get(api::schema::<S>))
        .route("/v1/options", get(api::options::<S>))
        .route("/v1/instances", get(api::instances::<S>))
        .route("/v1/instances/{id}", get(api::instance::<S>))
        .route(
            "/v1/plan",
            post(plan::plan::<S>).options(api::preflight::<S>),
        )
        .route("/v1/render", post(api::render::<S>))
        .fallback(api::not_found)
        .method_not_allowed_fallback(api::method_not_allowed)
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(middleware::from_fn_with_state(state.clone(), guard::<S>))
        .with_state(state)
}

/// Every request: the bearer token (not on `/healthz`), CORS headers when an origin is
/// configured, and the request metrics.
async fn guard<S: ServedScenario>(
    State(state): State<Arc<AppState<S>>>,
    req: Request,
    next: Next,
) -> Response {
    let started = std::time::Instant::now();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |m| m.as_str().to_string());
    let path = req.uri().path().to_string();
    let preflight = req.method() == HttpMethod::OPTIONS;
    let mut resp = match &state.config.token {
        // `/` is the page's static HTML (no data): a browser cannot send a bearer token
        // when it opens a page, so the page asks for the token and sends it itself.
        Some(token) if path != "/healthz" && path != "/" && !preflight => {
            let given = req
                .headers()
                .get(header::AUTHORIZATION)
                .and_then(|v| v.to_str().ok())
                .and_then(|v| {
                    let (scheme, rest) = v.trim().split_once(' ')?;
                    scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim())
                });
            match given {
                Some(g) if token.matches(g) => next.run(req).await,
                Some(_) => ApiError::new(
                    StatusCode::UNAUTHORIZED,
                    "unauthorized",
                    "the bearer token is wrong",
                )
                .into_response(),
                None => ApiError::new(
                    StatusCode::UNAUTHORIZED,
                    "unauthorized",
                    "this server requires `Authorization: Bearer <token>`",
                )
                .into_response(),
            }
        }
        _ => next.run(req).await,
    };
    if let Some(origin) = &state.config.cors_origin
        && let Ok(v) = HeaderValue::from_str(origin)
    {
        let h = resp.headers_mut();
        h.insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, v);
        h.insert(header::VARY, HeaderValue::from_static("Origin"));
    }
    state
        .metrics
        .record_request(&route, resp.status().as_u16(), started.elapsed());
    resp
}

/// Serves `router` on `listener` until `shutdown` resolves, then stops accepting
/// connections and waits for the requests in flight (streams included) to finish (the
/// model server's [`step_llm::serve::serve`], one way of serving for both).
pub use step_llm::serve::serve;
