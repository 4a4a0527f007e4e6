//! A scripted OpenAI-compatible server on `127.0.0.1`, for tests and benchmarks.
//!
//! It answers `POST /v1/chat/completions` from rules (first match wins, else a default
//! reply), returns `n` choices with token logprobs, and can misbehave on demand: queued
//! [`Fault`]s are served one per request before any rule (429 with `Retry-After`, 500, a
//! stall, a cut connection, a non-JSON body), and [`Behaviour`] flags make it a weaker
//! server (ignores `n`, no logprobs, minimal fields, extra latency). Every request body
//! and its headers are logged, and counted, for assertions.
//!
//! ```no_run
//! # async fn demo() -> std::io::Result<()> {
//! use step_llm::fake_server::{FakeReply, FakeServer};
//! let server = FakeServer::start().await?;
//! server.reply_when_contains("which task", FakeReply::text("tower"));
//! let url = server.base_url(); // http://127.0.0.1:PORT/v1
//! # let _ = url; Ok(()) }
//! ```

use std::collections::{BTreeMap, VecDeque};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use axum::body::{Body, Bytes};
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

/// One scripted choice.
#[derive(Debug, Clone, PartialEq)]
pub struct FakeChoice {
    /// The text.
    pub text: String,
    /// Per-token logprobs to return; `None` = one token per word at -0.1 each.
    pub logprobs: Option<Vec<f64>>,
}

/// A scripted reply: choice `i` of a request for `n` is `choices[i % len]`.
#[derive(Debug, Clone, PartialEq)]
pub struct FakeReply {
    /// The choices to cycle through.
    pub choices: Vec<FakeChoice>,
}

impl FakeReply {
    /// Every choice is `text`.
    pub fn text(text: impl Into<String>) -> Self {
        Self {
            choices: vec![FakeChoice {
                text: text.into(),
                logprobs: None,
            }],
        }
    }

    /// Choices with explicit total logprobs (one token each).
    pub fn scored(choices: &[(&str, f64)]) -> Self {
        Self {
            choices: choices
                .iter()
                .map(|(t, lp)| FakeChoice {
                    text: (*t).to_owned(),
                    logprobs: Some(vec![*lp]),
                })
                .collect(),
        }
    }
}

/// A misbehaviour for one request.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// 429 with an optional `Retry-After` (seconds).
    RateLimited {
        /// Seconds to send in `Retry-After`.
        retry_after_secs: Option<u64>,
    },
    /// 500.
    ServerError,
    /// Any status and body.
    Status {
        /// HTTP status.
        status: u16,
        /// Body text.
        body: String,
    },
    /// Wait this long before answering normally (past the client's timeout).
    Stall(Duration),
    /// Send headers and half a body, then drop the connection.
    CutConnection,
    /// 200 with a body that is not JSON.
    NonJson,
}

/// Server-wide behaviour flags.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Behaviour {
    /// Extra latency before every answer.
    pub latency: Duration,
    /// Always return one choice, whatever `n` says.
    pub ignore_n: bool,
    /// Never return logprobs.
    pub no_logprobs: bool,
    /// Omit `id`, `object`, `created`, `model`, `usage`; finish reason `eos_token`.
    pub minimal_fields: bool,
}

/// A request as received.
#[derive(Debug, Clone)]
pub struct ReceivedRequest {
    /// Request path.
    pub path: String,
    /// Headers, lower-case names.
    pub headers: BTreeMap<String, String>,
    /// Raw body.
    pub raw: String,
    /// Body parsed as JSON (`Null` if it was not JSON).
    pub body: Value,
}

type Pred = Arc<dyn Fn(&Value) -> bool + Send + Sync>;
type Reply = Arc<dyn Fn(&Value) -> FakeReply + Send + Sync>;

struct Shared {
    rules: Mutex<Vec<(Pred, Reply)>>,
    default: Mutex<FakeReply>,
    faults: Mutex<VecDeque<Fault>>,
    behaviour: Mutex<Behaviour>,
    log: Mutex<Vec<ReceivedRequest>>,
    count: AtomicUsize,
    in_flight: AtomicUsize,
    max_in_flight: AtomicUsize,
}

/// Decrements the in-flight gauge however the handler ends (the client may hang up).
struct InFlight<'a>(&'a AtomicUsize);

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A running fake server; stops when dropped.
pub struct FakeServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
    task: tokio::task::JoinHandle<()>,
}

/// The text of the last user message of a chat body (text parts joined).
pub fn last_user_text(body: &Value) -> String {
    body.get("messages")
        .and_then(Value::as_array)
        .and_then(|ms| {
            ms.iter()
                .rev()
                .find(|m| m.get("role").and_then(Value::as_str) == Some("user"))
        })
        .and_then(|m| m.get("content"))
        .map(|c| match c {
            Value::String(s) => s.clone(),
            Value::Array(parts) => parts
                .iter()
                .filter_map(|p| p.get("text").and_then(Value::as_str))
                .collect::<Vec<_>>()
                .join("\n"),
            _ => String::new(),
        })
        .unwrap_or_default()
}

impl FakeServer {
    /// Binds `127.0.0.1:0` and serves in the background (needs a tokio runtime).
    pub async fn start() -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            rules: Mutex::new(Vec::new()),
            default: Mutex::new(FakeReply::text("ok")),
            faults: Mutex::new(VecDeque::new()),
            behaviour: Mutex::new(Behaviour::default()),
            log: Mutex::new(Vec::new()),
            count: AtomicUsize::new(0),
            in_flight: AtomicUsize::new(0),
            max_in_flight: AtomicUsize::new(0),
        });
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let app = Router::new().fallback(handle).with_state(shared.clone());
        let task = tokio::spawn(async move {
            if let Err(e) = axum::serve(listener, app).await {
                tracing::warn!("fake server stopped: {e}");
            }
        });
        Ok(Self { addr, shared, task })
    }

    /// `http://127.0.0.1:PORT/v1`.
    pub fn base_url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Answers requests whose last user message contains `needle`.
    pub fn reply_when_contains(&self, needle: &str, reply: FakeReply) {
        let needle = needle.to_owned();
        self.reply_when(
            move |b| last_user_text(b).contains(&needle),
            move |_| reply.clone(),
        );
    }

    /// Answers requests matching `pred` with `reply(body)`.
    pub fn reply_when(
        &self,
        pred: impl Fn(&Value) -> bool + Send + Sync + 'static,
        reply: impl Fn(&Value) -> FakeReply + Send + Sync + 'static,
    ) {
        if let Ok(mut r) = self.shared.rules.lock() {
            r.push((Arc::new(pred), Arc::new(reply)));
        }
    }

    /// The reply when no rule matches (initially `"ok"`).
    pub fn set_default(&self, reply: FakeReply) {
        if let Ok(mut d) = self.shared.default.lock() {
            *d = reply;
        }
    }

    /// Queues a fault for the next request (faults are served in order, one each).
    pub fn push_fault(&self, fault: Fault) {
        if let Ok(mut f) = self.shared.faults.lock() {
            f.push_back(fault);
        }
    }

    /// Queues `times` copies of a fault.
    pub fn push_faults(&self, fault: Fault, times: usize) {
        for _ in 0..times {
            self.push_fault(fault.clone());
        }
    }

    /// Sets the behaviour flags.
    pub fn set_behaviour(&self, behaviour: Behaviour) {
        if let Ok(mut b) = self.shared.behaviour.lock() {
            *b = behaviour;
        }
    }

    /// Requests received so far (faulted ones included).
    pub fn request_count(&self) -> usize {
        self.shared.count.load(Ordering::SeqCst)
    }

    /// The most requests that were being handled at the same time.
    pub fn max_in_flight(&self) -> usize {
        self.shared.max_in_flight.load(Ordering::SeqCst)
    }

    /// The received requests, in arrival order.
    pub fn requests(&self) -> Vec<ReceivedRequest> {
        self.shared
            .log
            .lock()
            .map(|l| l.clone())
            .unwrap_or_default()
    }

    /// Stops serving.
    pub fn stop(self) {
        self.task.abort();
    }
}

impl Drop for FakeServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

async fn handle(
    State(shared): State<Arc<Shared>>,
    uri: axum::http::Uri,
    headers: HeaderMap,
    body: Bytes,
) -> Response {
    let raw = String::from_utf8_lossy(&body).into_owned();
    let parsed: Value = serde_json::from_str(&raw).unwrap_or(Value::Null);
    let hdrs = headers
        .iter()
        .map(|(k, v)| {
            (
                k.as_str().to_ascii_lowercase(),
                String::from_utf8_lossy(v.as_bytes()).into_owned(),
            )
        })
        .collect();
    if let Ok(mut log) = shared.log.lock() {
        log.push(ReceivedRequest {
            path: uri.path().to_owned(),
            headers: hdrs,
            raw: raw.clone(),
            body: parsed.clone(),
        });
    }
    shared.count.fetch_add(1, Ordering::SeqCst);
    let now = shared.in_flight.fetch_add(1, Ordering::SeqCst) + 1;
    shared.max_in_flight.fetch_max(now, Ordering::SeqCst);
    let _guard = InFlight(&shared.in_flight);
    let behaviour = shared
        .behaviour
        .lock()
        .map(|b| b.clone())
        .unwrap_or_default();
    if !behaviour.latency.is_zero() {
        tokio::time::sleep(behaviour.latency).await;
    }
    let fault = shared.faults.lock().ok().and_then(|mut f| f.pop_front());
    match fault {
        Some(Fault::RateLimited { retry_after_secs }) => {
            let body = json!({"error": {"message": "rate limited", "type": "rate_limit"}});
            let mut resp = (StatusCode::TOO_MANY_REQUESTS, axum::Json(body)).into_response();
            if let Some(s) = retry_after_secs
                && let Ok(v) = header::HeaderValue::from_str(&s.to_string())
            {
                resp.headers_mut().insert(header::RETRY_AFTER, v);
            }
            return resp;
        }
        Some(Fault::ServerError) => {
            return (StatusCode::INTERNAL_SERVER_ERROR, "internal error").into_response();
        }
        Some(Fault::Status { status, body }) => {
            let code = StatusCode::from_u16(status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
            return (code, body).into_response();
        }
        Some(Fault::Stall(d)) => tokio::time::sleep(d).await,
        Some(Fault::CutConnection) => {
            let chunks: Vec<Result<Bytes, std::io::Error>> = vec![
                Ok(Bytes::from_static(b"{\"choices\":[{\"message\":")),
                Err(std::io::Error::other("connection cut by fake server")),
            ];
            return (
                StatusCode::OK,
                [(header::CONTENT_TYPE, "application/json")],
                Body::from_stream(futures_util::stream::iter(chunks)),
            )
                .into_response();
        }
        Some(Fault::NonJson) => {
            return (
                StatusCode::OK,
                [(header::CONTENT_TYPE, "text/html")],
                "<html><body>502 Bad Gateway from a proxy</body></html>",
            )
                .into_response();
        }
        None => {}
    }
    if uri.path() != "/v1/chat/completions" {
        return (StatusCode::NOT_FOUND, "not found").into_response();
    }
    if parsed.is_null() {
        return (StatusCode::BAD_REQUEST, "body is not JSON").into_response();
    }
    let reply = {
        let rule = shared.rules.lock().ok().and_then(|rules| {
            rules
                .iter()
                .find(|(p, _)| p(&parsed))
                .map(|(_, r)| r.clone())
        });
        match rule {
            Some(r) => r(&parsed),
            None => shared
                .default
                .lock()
                .map(|d| d.clone())
                .unwrap_or_else(|_| FakeReply::text("ok")),
        }
    };
    axum::Json(completion_body(&parsed, &raw, &reply, &behaviour)).into_response()
}

fn completion_body(req: &Value, raw: &str, reply: &FakeReply, b: &Behaviour) -> Value {
    let n = if b.ignore_n {
        1
    } else {
        req.get("n")
            .and_then(Value::as_u64)
            .unwrap_or(1)
            .clamp(1, 128) as usize
    };
    let want_logprobs =
        req.get("logprobs").and_then(Value::as_bool) == Some(true) && !b.no_logprobs;
    let mut completion_tokens = 0usize;
    let choices: Vec<Value> = (0..n)
        .map(|i| {
            let c = reply
                .choices
                .get(i % reply.choices.len().max(1))
                .cloned()
                .unwrap_or(FakeChoice {
                    text: String::new(),
                    logprobs: None,
                });
            let words: Vec<&str> = c.text.split_whitespace().collect();
            let lps = c
                .logprobs
                .clone()
                .unwrap_or_else(|| vec![-0.1; words.len().max(1)]);
            completion_tokens += lps.len();
            let mut choice = json!({
                "index": i,
                "message": {"role": "assistant", "content": c.text},
                "finish_reason": if b.minimal_fields { "eos_token" } else { "stop" },
            });
            if want_logprobs && let Some(obj) = choice.as_object_mut() {
                let content: Vec<Value> = lps
                    .iter()
                    .enumerate()
                    .map(|(k, lp)| json!({"token": format!("t{k}"), "logprob": lp, "bytes": null, "top_logprobs": []}))
                    .collect();
                obj.insert("logprobs".into(), json!({"content": content}));
            }
            choice
        })
        .collect();
    if b.minimal_fields {
        return json!({"choices": choices});
    }
    let prompt_tokens = raw.len() / 4;
    json!({
        "id": "chatcmpl-fake",
        "object": "chat.completion",
        "created": 0,
        "model": req.get("model").cloned().unwrap_or(Value::Null),
        "choices": choices,
        "usage": {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens,
        }
    })
}
