//! `step serve`: STEP as a long-running service for a robot cell (thin glue over
//! `step_serve`), and `step bench serve`, its load test.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use step_llm::{StepConfig, process_env};
use step_serve::{AnyServeConfig, AppState, Limits, ServeConfig, ServedScenario, Token};

use crate::scenario_arg::ScenarioArg;

/// What `step serve` and `step bench serve` share: what is served, and how.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeArgs {
    /// The model of a request that names none: `sim` (the truth-blind simulated model,
    /// no key needed), `oracle` or a profile of the config.
    #[arg(long, default_value = "sim")]
    pub model: String,
    /// A dataset: the images `sim` can see, the example pool, and the instances the page
    /// offers. Its `dataset.json` names its scenario, which is then served.
    #[arg(long)]
    pub scenes: Option<PathBuf>,
    /// The scenario served (with --scenes: it must be the dataset's).
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Config file (default: $STEP_CONFIG, ./step.toml, the built-in profiles).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Put `sim` behind the latency model at this scale (1.0: GPT-4o-like timing), to
    /// watch the stream as it would arrive from a real model.
    #[arg(long)]
    pub sim_latency: Option<f64>,
    /// Largest request body, bytes.
    #[arg(long, default_value_t = Limits::default().max_body_bytes)]
    pub max_body: usize,
    /// Largest image, bytes.
    #[arg(long, default_value_t = Limits::default().max_image_bytes)]
    pub max_image: usize,
    /// Most steps in a hand-over.
    #[arg(long, default_value_t = Limits::default().max_steps)]
    pub max_steps: usize,
    /// Plans running at once; more are answered 503 with Retry-After.
    #[arg(long, default_value_t = Limits::default().max_concurrent_plans)]
    pub max_concurrent: usize,
    /// Seconds a plan may take before it is abandoned (504).
    #[arg(long, default_value_t = Limits::default().plan_timeout.as_secs_f64())]
    pub timeout: f64,
}

/// `step serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeCmdArgs {
    #[command(flatten)]
    pub serve: ServeArgs,
    /// Address to listen on. Anything but a loopback address needs --token.
    #[arg(long, default_value = "127.0.0.1:8780")]
    pub addr: String,
    /// Require `Authorization: Bearer TOKEN` on every route but /healthz (default: the
    /// STEP_SERVE_TOKEN variable).
    #[arg(long)]
    pub token: Option<String>,
    /// Allow cross-origin requests from this one origin (default: no CORS headers).
    #[arg(long)]
    pub cors: Option<String>,
    /// Seconds the plans in flight may take to finish after SIGTERM or Ctrl-C.
    #[arg(long, default_value_t = 30.0)]
    pub grace: f64,
}

/// `step bench serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchServeArgs {
    #[command(flatten)]
    pub serve: ServeArgs,
    /// Concurrent clients.
    #[arg(long, default_value_t = 8)]
    pub clients: usize,
    /// Hand-overs each client sends, one after another.
    #[arg(long, default_value_t = 50)]
    pub requests: usize,
    /// The method planned.
    #[arg(long, default_value = "step")]
    pub method: String,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

fn seconds(flag: &str, s: f64) -> Result<Duration> {
    if !(s.is_finite() && s > 0.0) {
        bail!("{flag}: {s} is not a positive number of seconds");
    }
    Ok(Duration::from_secs_f64(s))
}

/// The served scenario (the dataset's, with `--scenes`) and what is served, checked;
/// with the plan timeout (the flags go onto the scenario's configuration by [`settle`]).
fn config(a: &ServeArgs) -> Result<(AnyServeConfig, Duration)> {
    let step_config = StepConfig::discover(a.config.as_deref())?;
    let known =
        a.model == "sim" || a.model == "oracle" || step_config.profiles.contains_key(&a.model);
    if !known {
        let names: Vec<&str> = step_config.profiles.keys().map(String::as_str).collect();
        bail!(
            "--model: unknown model `{}` (expected sim, oracle or a profile: {})",
            a.model,
            names.join(", ")
        );
    }
    if let Some(s) = a.sim_latency
        && !(s.is_finite() && s >= 0.0)
    {
        bail!("--sim-latency: {s} is not a scale of 0 or more");
    }
    for (flag, v) in [
        ("--max-body", a.max_body),
        ("--max-image", a.max_image),
        ("--max-steps", a.max_steps),
        ("--max-concurrent", a.max_concurrent),
    ] {
        if v == 0 {
            bail!("{flag}: must be at least 1");
        }
    }
    let plan_timeout = seconds("--timeout", a.timeout)?;
    let any = AnyServeConfig::open(
        a.scenes.as_deref(),
        a.scenario.scenario.as_deref(),
        step_config,
    )?;
    if a.scenes.is_none() && a.model == "sim" {
        eprintln!(
            "note: no --scenes: the simulated model sees no image and the page offers no instances"
        );
    }
    Ok((any, plan_timeout))
}

/// The flags' model, latency and limits on a scenario's configuration.
fn settle<S: ServedScenario>(
    mut c: ServeConfig<S>,
    a: &ServeArgs,
    plan_timeout: Duration,
) -> ServeConfig<S> {
    c.env = Arc::new(process_env);
    c.default_model = a.model.clone();
    c.sim_latency = a.sim_latency;
    c.limits = Limits {
        max_body_bytes: a.max_body,
        max_image_bytes: a.max_image,
        max_steps: a.max_steps,
        max_concurrent_plans: a.max_concurrent,
        plan_timeout,
        retry_after_secs: 1,
    };
    c
}

/// Serves until SIGTERM or Ctrl-C, then lets the plans in flight finish within
/// `--grace`; returns the exit code (0, or 1 if plans were cut off by the grace period).
pub fn run_serve(a: &ServeCmdArgs) -> Result<i32> {
    let addr: SocketAddr = a
        .addr
        .parse()
        .with_context(|| format!("--addr: `{}` is not an address like 127.0.0.1:8780", a.addr))?;
    let token = a
        .token
        .clone()
        .or_else(|| process_env("STEP_SERVE_TOKEN"))
        .and_then(Token::new);
    if !addr.ip().is_loopback() && token.is_none() {
        bail!(
            "--addr {addr} is reachable from other machines: give --token (or STEP_SERVE_TOKEN) so every request must carry it"
        );
    }
    let (any, plan_timeout) = config(&a.serve)?;
    let grace = seconds("--grace", a.grace)?;
    step_serve::with_serve_config!(any, c => {
        serve(settle(c, &a.serve, plan_timeout), addr, a, token, grace)
    })
}

/// `step serve` in one scenario.
fn serve<S: ServedScenario>(
    mut c: ServeConfig<S>,
    addr: SocketAddr,
    a: &ServeCmdArgs,
    token: Option<Token>,
    grace: Duration,
) -> Result<i32> {
    c.token = token;
    c.cors_origin = a.cors.clone();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("cannot listen on {addr}"))?;
        let bound = listener.local_addr()?;
        let state = AppState::new(c);
        let router = step_serve::app(state.clone());
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(step_serve::serve(listener, router, async move {
            let _ = stop_rx.await;
        }));
        let mut out = std::io::stdout();
        writeln!(
            out,
            "step serve: listening on http://{bound} (scenario {}, model {}; the page is at http://{bound}/); SIGTERM or Ctrl-C to stop",
            state.config().scenario.name(),
            state.config().default_model
        )?;
        out.flush()?;
        crate::signals::shutdown_signal().await;
        state.drain();
        let _ = stop_tx.send(());
        eprintln!(
            "step serve: stopping: no new plans; waiting up to {:.0} s for {} in flight",
            grace.as_secs_f64(),
            state.plans_in_flight()
        );
        match tokio::time::timeout(grace, server).await {
            Ok(Ok(Ok(()))) => {
                eprintln!("step serve: stopped");
                Ok(0)
            }
            Ok(Ok(Err(e))) => Err(e).context("serving"),
            Ok(Err(e)) => Err(anyhow::Error::new(e)).context("the server task"),
            Err(_) => {
                eprintln!(
                    "step serve: {} plan(s) still running after the {:.0} s grace period: stopped anyway",
                    state.plans_in_flight(),
                    grace.as_secs_f64()
                );
                Ok(1)
            }
        }
    })
}

/// `step bench serve`: the load test; prints its report.
pub fn run_bench(a: &BenchServeArgs) -> Result<i32> {
    let (any, plan_timeout) = config(&a.serve)?;
    let method: step_planner::Method = a.method.parse().map_err(anyhow::Error::msg)?;
    if a.clients == 0 || a.requests == 0 {
        bail!("--clients and --requests: at least 1 each");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let r = step_serve::with_serve_config!(any, c => runtime.block_on(step_serve::bench::load(
        settle(c, &a.serve, plan_timeout),
        a.clients,
        a.requests,
        method.as_str(),
    )))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        let kib = |v: Option<u64>| {
            v.map_or("n/a".to_string(), |k| {
                format!("{:.1} MiB", k as f64 / 1024.0)
            })
        };
        println!(
            "step bench serve: {} clients × {} hand-overs, {} on {} over HTTP on 127.0.0.1",
            r.clients, r.requests_per_client, r.method, r.model
        );
        println!(
            "plans: {} ok, {} errors{}",
            r.ok,
            r.errors,
            r.first_error
                .as_deref()
                .map(|e| format!(" (first: {e})"))
                .unwrap_or_default()
        );
        println!(
            "throughput: {:.1} plans/s over {:.2} s; latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            r.plans_per_s, r.wall_s, r.p50_ms, r.p99_ms, r.max_ms
        );
        println!(
            "memory (RSS): {} before, {} after",
            kib(r.rss_before_kib),
            kib(r.rss_after_kib)
        );
        println!("target: ≥ 200 plans/s at p99 < 50 ms (sim, 2 cores, release build)");
    }
    Ok(if r.errors == 0 { 0 } else { 1 })
}
