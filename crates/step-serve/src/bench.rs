//! `step bench serve`: a bounded load test of the service on 127.0.0.1.
//!
//! The service runs in this process on a free loopback port; `clients` concurrent HTTP
//! clients (real connections, keep-alive) each send `requests` hand-overs, cut from the
//! served dataset's instances in turn at 50 % completion and sent as steps + base64
//! PNG, and wait for each answer before sending the next. The report: plans per second,
//! p50 / p99 / max latency, errors (any non-200 answer or transport failure) and the
//! process's resident memory before and after. Nothing is sent anywhere but the
//! loopback address, and the test stops by itself after `clients × requests` plans.

use std::sync::Arc;
use std::time::{Duration, Instant};

use base64::Engine as _;
use serde::Serialize;
use serde_json::json;
use step_eval::EvalError;
use tokio::net::TcpListener;

use crate::{AppState, ServeConfig, ServedScenario};

/// What was measured.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    /// Concurrent clients.
    pub clients: usize,
    /// Hand-overs per client.
    pub requests_per_client: usize,
    /// Plans answered with 200.
    pub ok: usize,
    /// Anything else (non-200 answers, transport errors).
    pub errors: usize,
    /// The first error, if any.
    pub first_error: Option<String>,
    /// Wall time of the whole run, seconds.
    pub wall_s: f64,
    /// Plans per second.
    pub plans_per_s: f64,
    /// Latency percentiles, milliseconds.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Maximum.
    pub max_ms: f64,
    /// Resident memory before the run (after start-up), KiB (None where /proc is absent).
    pub rss_before_kib: Option<u64>,
    /// Resident memory after the run, KiB.
    pub rss_after_kib: Option<u64>,
    /// The method and model planned.
    pub method: String,
    /// The model.
    pub model: String,
}

/// This process's resident set size, KiB (Linux `/proc/self/status`).
pub fn rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Errors of the load test itself (not of the requests, which it counts).
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The served dataset could not be cut into hand-overs.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// No dataset, or one without instances to send.
    #[error("the load test needs a served dataset with instances (--scenes DIR)")]
    NoInstances,
    /// Binding or serving failed.
    #[error("the server: {0}")]
    Io(#[from] std::io::Error),
    /// The HTTP client could not be built.
    #[error("the HTTP client: {0}")]
    Client(String),
}

/// Runs the load test against the service for `config` (see the module docs).
pub async fn load<S: ServedScenario>(
    config: ServeConfig<S>,
    clients: usize,
    requests: usize,
    method: &str,
) -> Result<LoadReport, BenchError> {
    let ds = config.dataset.clone().ok_or(BenchError::NoInstances)?;
    let mut bodies = Vec::new();
    for inst in ds.evaluated().filter(|i| i.len() >= 2) {
        let h = step_eval::handover::hand_over(ds.as_ref(), inst, 50)?;
        let steps: Vec<String> = h.actions.iter().map(|s| ds.scenario.step_text(s)).collect();
        let body = json!({
            "steps": steps,
            "image_png_base64": base64::engine::general_purpose::STANDARD.encode(&h.image_png),
            "method": method,
            "model": config.default_model,
        });
        bodies.push(Arc::new(body.to_string()));
    }
    if bodies.is_empty() {
        return Err(BenchError::NoInstances);
    }
    let model = config.default_model.clone();
    let state = AppState::new(config);
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let url = format!("http://{}/v1/plan", listener.local_addr()?);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(crate::serve(listener, crate::app(state), async move {
        let _ = stopped.await;
    }));
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .map_err(|e| BenchError::Client(e.to_string()))?;
    let rss_before_kib = rss_kib();
    let started = Instant::now();
    let mut tasks = Vec::new();
    for c in 0..clients {
        let client = client.clone();
        let url = url.clone();
        let bodies = bodies.clone();
        tasks.push(tokio::spawn(async move {
            let mut lat = Vec::with_capacity(requests);
            let mut errors = 0usize;
            let mut first_error = None;
            for r in 0..requests {
                let body = bodies[(c * requests + r) % bodies.len()].clone();
                let t0 = Instant::now();
                let sent = client
                    .post(&url)
                    .header("content-type", "application/json")
                    .body((*body).clone())
                    .send()
                    .await;
                let outcome = match sent {
                    Ok(resp) if resp.status().is_success() => {
                        resp.bytes().await.map(|_| ()).map_err(|e| e.to_string())
                    }
                    Ok(resp) => Err(format!("HTTP {}", resp.status())),
                    Err(e) => Err(e.to_string()),
                };
                match outcome {
                    Ok(()) => lat.push(t0.elapsed().as_secs_f64() * 1e3),
                    Err(e) => {
                        errors += 1;
                        first_error.get_or_insert(e);
                    }
                }
            }
            (lat, errors, first_error)
        }));
    }
    let mut lat = Vec::new();
    let mut errors = 0;
    let mut first_error = None;
    for t in tasks {
        match t.await {
            Ok((l, e, f)) => {
                lat.extend(l);
                errors += e;
                if first_error.is_none() {
                    first_error = f;
                }
            }
            Err(e) => {
                errors += requests;
                first_error.get_or_insert(e.to_string());
            }
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let rss_after_kib = rss_kib();
    let _ = stop.send(());
    let _ = server.await;
    lat.sort_by(f64::total_cmp);
    Ok(LoadReport {
        clients,
        requests_per_client: requests,
        ok: lat.len(),
        errors,
        first_error,
        wall_s: wall,
        plans_per_s: if wall > 0.0 {
            lat.len() as f64 / wall
        } else {
            0.0
        },
        p50_ms: percentile(&lat, 50.0),
        p99_ms: percentile(&lat, 99.0),
        max_ms: lat.last().copied().unwrap_or(0.0),
        rss_before_kib,
        rss_after_kib,
        method: method.to_string(),
        model,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(super::percentile(&v, 50.0), 50.0);
        assert_eq!(super::percentile(&v, 99.0), 99.0);
        assert_eq!(super::percentile(&[3.0], 99.0), 3.0);
        assert_eq!(super::percentile(&[], 50.0), 0.0);
    }
}
