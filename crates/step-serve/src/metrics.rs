//! `GET /metrics`: the service's counters in the Prometheus text format (0.0.4).
//!
//! Requests by route and status and their latency; plans by method, model and outcome,
//! their latency, the plans in flight and those refused; the model calls the plans made,
//! their cache hits, errors, tokens and cost (at the config's prices). Labels are
//! route templates, method and model names and fixed reasons: never a request's content,
//! never a key.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use std::time::Duration;

use step_llm::CallSummary;

/// Upper bounds of the latency histograms' buckets, in seconds.
pub const BUCKETS: [f64; 14] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];

#[derive(Debug, Default, Clone)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

impl Histogram {
    fn observe(&mut self, d: Duration) {
        let s = d.as_secs_f64();
        for (i, b) in BUCKETS.iter().enumerate() {
            if s <= *b {
                self.counts[i] += 1;
            }
        }
        self.count += 1;
        self.sum += s;
    }

    fn write(&self, out: &mut String, name: &str) {
        for (i, b) in BUCKETS.iter().enumerate() {
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {}", self.counts[i]);
        }
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {}", self.count);
        let _ = writeln!(out, "{name}_sum {}", self.sum);
        let _ = writeln!(out, "{name}_count {}", self.count);
    }
}

#[derive(Debug, Default)]
struct Inner {
    requests: BTreeMap<(String, u16), u64>,
    request_latency: Histogram,
    plans: BTreeMap<(String, String, &'static str), u64>,
    plan_latency: Histogram,
    refused: BTreeMap<&'static str, u64>,
    stage_failures: BTreeMap<String, u64>,
    calls: u64,
    cache_hits: u64,
    call_errors: u64,
    tokens_in: u64,
    tokens_out: u64,
    cost_usd: f64,
}

/// The service's counters.
#[derive(Debug, Default)]
pub struct Metrics(Mutex<Inner>);

impl Metrics {
    fn with(&self, f: impl FnOnce(&mut Inner)) {
        let mut g = match self.0.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        };
        f(&mut g);
    }

    /// One answered request.
    pub fn record_request(&self, route: &str, status: u16, took: Duration) {
        self.with(|m| {
            *m.requests.entry((route.to_string(), status)).or_default() += 1;
            m.request_latency.observe(took);
        });
    }

    /// One finished plan (`outcome`: `ok`, `stage_failure`, `error`, `timeout`) and
    /// the calls it made.
    pub fn record_plan(
        &self,
        method: &str,
        model: &str,
        outcome: &'static str,
        took: Duration,
        calls: &CallSummary,
        stage_failure_kinds: &[String],
    ) {
        self.with(|m| {
            *m.plans
                .entry((method.to_string(), model.to_string(), outcome))
                .or_default() += 1;
            m.plan_latency.observe(took);
            m.calls += calls.calls as u64;
            m.cache_hits += calls.cache_hits as u64;
            m.call_errors += calls.errors as u64;
            m.tokens_in += calls.tokens_in;
            m.tokens_out += calls.tokens_out;
            m.cost_usd += calls.cost_usd;
            for k in stage_failure_kinds {
                *m.stage_failures.entry(k.clone()).or_default() += 1;
            }
        });
    }

    /// A plan request refused before planning (`busy`, `draining`, `too_large`,
    /// `bad_request`).
    pub fn record_refused(&self, reason: &'static str) {
        self.with(|m| *m.refused.entry(reason).or_default() += 1);
    }

    /// The Prometheus text, with the plans in flight now.
    pub fn render(&self, in_flight: usize) -> String {
        let mut out = String::new();
        self.with(|m| {
            let head = |out: &mut String, name: &str, kind: &str, help: &str| {
                let _ = writeln!(out, "# HELP {name} {help}");
                let _ = writeln!(out, "# TYPE {name} {kind}");
            };
            head(&mut out, "step_http_requests_total", "counter", "HTTP requests answered, by route template and status.");
            for ((route, status), n) in &m.requests {
                let _ = writeln!(out, "step_http_requests_total{{route=\"{route}\",status=\"{status}\"}} {n}");
            }
            head(&mut out, "step_http_request_duration_seconds", "histogram", "Time to the response head of every request (a stream's head comes first).");
            m.request_latency.write(&mut out, "step_http_request_duration_seconds");
            head(&mut out, "step_plans_total", "counter", "Plans finished, by method, model and outcome (ok, stage_failure, error, timeout).");
            for ((method, model, outcome), n) in &m.plans {
                let _ = writeln!(out, "step_plans_total{{method=\"{method}\",model=\"{model}\",outcome=\"{outcome}\"}} {n}");
            }
            head(&mut out, "step_plan_duration_seconds", "histogram", "Wall time of a plan, from its start to its last event.");
            m.plan_latency.write(&mut out, "step_plan_duration_seconds");
            head(&mut out, "step_plans_in_flight", "gauge", "Plans running now.");
            let _ = writeln!(out, "step_plans_in_flight {in_flight}");
            head(&mut out, "step_plans_refused_total", "counter", "Plan requests refused before planning, by reason.");
            for (reason, n) in &m.refused {
                let _ = writeln!(out, "step_plans_refused_total{{reason=\"{reason}\"}} {n}");
            }
            head(&mut out, "step_stage_failures_total", "counter", "Stages that failed inside finished plans, by kind (model, call, input).");
            for (kind, n) in &m.stage_failures {
                let _ = writeln!(out, "step_stage_failures_total{{kind=\"{kind}\"}} {n}");
            }
            head(&mut out, "step_model_calls_total", "counter", "Model calls made by plans.");
            let _ = writeln!(out, "step_model_calls_total {}", m.calls);
            head(&mut out, "step_model_cache_hits_total", "counter", "Model calls answered from the cache.");
            let _ = writeln!(out, "step_model_cache_hits_total {}", m.cache_hits);
            head(&mut out, "step_model_call_errors_total", "counter", "Model calls that failed.");
            let _ = writeln!(out, "step_model_call_errors_total {}", m.call_errors);
            head(&mut out, "step_model_tokens_total", "counter", "Model tokens, by direction.");
            let _ = writeln!(out, "step_model_tokens_total{{direction=\"in\"}} {}", m.tokens_in);
            let _ = writeln!(out, "step_model_tokens_total{{direction=\"out\"}} {}", m.tokens_out);
            head(&mut out, "step_model_cost_usd_total", "counter", "Model cost in USD at the config's prices.");
            let _ = writeln!(out, "step_model_cost_usd_total {}", m.cost_usd);
        });
        out
    }
}
