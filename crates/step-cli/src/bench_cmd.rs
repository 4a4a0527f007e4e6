//! `step bench latency`: how long STEP takes per hand-over against the baseline, and how
//! much of that each schedule saves, with the simulated model behind the latency model
//! (GPT-4o-like delays, real sleeps) so the figures measure the schedule.
//!
//! Modes, each run over the same hand-overs one instance after another: the baseline,
//! and STEP under each [`Schedule`]: the paper's sequential one, concurrent, pipelined
//! and speculative (all give the same plans). A second pass without any delay measures
//! the local overhead per call (prompt rendering, parsing, `d_T`, rules, the simulated
//! answers themselves).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use step_llm::{
    CallRecord, ChatModel, LatencyModel, LatencyProfile, PriceTable, Recorder, Selection,
    critical_path_calls, summarise,
};
use step_planner::{
    ExamplePool, HandOver, Method, PipelineConfig, Planner, Schedule, SimModel, SimProfile,
};
use step_sim::dataset::{Dataset, GenerateConfig, generate};
use step_world::TaskSet;

/// `step bench latency`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchLatencyArgs {
    /// Hand-overs to time (the first evaluated instances of the dataset).
    #[arg(long, default_value_t = 6)]
    pub instances: usize,
    /// Task completion (%) at which each instance is handed over.
    #[arg(long, default_value_t = 50)]
    pub completion: u32,
    /// The model (only `sim`: the simulated model behind the latency model).
    #[arg(long, default_value = "sim")]
    pub model: String,
    /// Seed of the simulated model and of the generated dataset.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use this dataset instead of generating a small one into a temporary directory.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Multiplies every simulated delay (1.0: GPT-4o-like; small values for quick checks).
    #[arg(long, default_value_t = 1.0)]
    pub latency_scale: f64,
    /// Simulated time to first token, ms (default: GPT-4o, approximately).
    #[arg(long)]
    pub latency_base_ms: Option<u64>,
    /// Simulated decoding time per output token, ms (default: GPT-4o, approximately).
    #[arg(long)]
    pub latency_per_token_ms: Option<u64>,
    /// Rollouts per STEP run.
    #[arg(long, default_value_t = 3)]
    pub rollouts: u32,
}

/// One benchmarked mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// The AntGPT-style baseline.
    Baseline,
    /// STEP, the paper's one-call-at-a-time schedule.
    StepSequential,
    /// STEP, the concurrent schedule.
    StepConcurrent,
    /// STEP, the pipelined schedule (first action prediction alongside state estimation).
    StepPipelined,
    /// STEP, the speculative schedule (propagation along rule-guessed states, checked).
    StepSpeculative,
}

impl Mode {
    /// Every mode, in table order.
    pub const ALL: [Mode; 5] = [
        Mode::Baseline,
        Mode::StepSequential,
        Mode::StepConcurrent,
        Mode::StepPipelined,
        Mode::StepSpeculative,
    ];

    fn label(self) -> &'static str {
        match self {
            Mode::Baseline => "baseline",
            Mode::StepSequential => "step-sequential",
            Mode::StepConcurrent => "step-concurrent",
            Mode::StepPipelined => "step-pipelined",
            Mode::StepSpeculative => "step-speculative",
        }
    }

    fn method(self) -> Method {
        match self {
            Mode::Baseline => Method::Baseline,
            Mode::StepSequential
            | Mode::StepConcurrent
            | Mode::StepPipelined
            | Mode::StepSpeculative => Method::Step,
        }
    }

    fn schedule(self) -> Schedule {
        match self {
            Mode::StepSequential => Schedule::Sequential,
            Mode::Baseline | Mode::StepConcurrent => Schedule::Concurrent,
            Mode::StepPipelined => Schedule::Pipelined,
            Mode::StepSpeculative => Schedule::Speculative,
        }
    }
}

/// The measurements of one hand-over in one mode.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Wall time of the run.
    pub wall: Duration,
    /// Calls made.
    pub calls: usize,
    /// Calls on the longest chain ([`critical_path_calls`]).
    pub chain_calls: usize,
    /// Union of the call intervals, ms.
    pub critical_path_ms: u64,
    /// Input tokens.
    pub tokens_in: u64,
    /// Output tokens.
    pub tokens_out: u64,
}

impl Sample {
    fn from_records(wall: Duration, records: &[CallRecord]) -> Self {
        let s = summarise(records, &PriceTable::default());
        Sample {
            wall,
            calls: records.len(),
            chain_calls: critical_path_calls(records),
            critical_path_ms: s.critical_path_ms,
            tokens_in: records.iter().map(|r| r.tokens_in).sum(),
            tokens_out: records.iter().map(|r| r.tokens_out).sum(),
        }
    }
}

/// Per-mode aggregates.
#[derive(Debug, Clone, PartialEq)]
pub struct ModeStats {
    /// The mode.
    pub mode: Mode,
    /// Median seconds per hand-over.
    pub median_s: f64,
    /// 90th percentile (nearest rank) seconds per hand-over.
    pub p90_s: f64,
    /// Mean calls on the longest chain per hand-over.
    pub chain_calls: f64,
    /// Mean critical-path seconds per hand-over.
    pub critical_path_s: f64,
    /// Mean calls per hand-over.
    pub calls: f64,
    /// Mean input tokens per hand-over.
    pub tokens_in: f64,
    /// Mean output tokens per hand-over.
    pub tokens_out: f64,
}

/// Nearest-rank percentile `p` (0..=100) of `xs` (sorted here); 0 for no values.
pub fn percentile(xs: &[f64], p: f64) -> f64 {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil() as usize;
    let i = rank.clamp(1, v.len()) - 1;
    v.get(i).copied().unwrap_or(0.0)
}

/// Aggregates the samples of one mode.
pub fn aggregate(mode: Mode, samples: &[Sample]) -> ModeStats {
    let secs: Vec<f64> = samples.iter().map(|s| s.wall.as_secs_f64()).collect();
    let n = samples.len().max(1) as f64;
    let mean = |f: &dyn Fn(&Sample) -> f64| samples.iter().map(f).sum::<f64>() / n;
    ModeStats {
        mode,
        median_s: percentile(&secs, 50.0),
        p90_s: percentile(&secs, 90.0),
        chain_calls: mean(&|s| s.chain_calls as f64),
        critical_path_s: mean(&|s| s.critical_path_ms as f64 / 1000.0),
        calls: mean(&|s| s.calls as f64),
        tokens_in: mean(&|s| s.tokens_in as f64),
        tokens_out: mean(&|s| s.tokens_out as f64),
    }
}

/// The table printed by the command.
pub fn render_table(stats: &[ModeStats]) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "{:<16} {:>9} {:>9} {:>11} {:>9} {:>7} {:>10} {:>10}\n",
        "mode", "median s", "p90 s", "chain calls", "crit. s", "calls", "tokens in", "tokens out"
    ));
    for s in stats {
        out.push_str(&format!(
            "{:<16} {:>9.2} {:>9.2} {:>11.1} {:>9.2} {:>7.1} {:>10.0} {:>10.0}\n",
            s.mode.label(),
            s.median_s,
            s.p90_s,
            s.chain_calls,
            s.critical_path_s,
            s.calls,
            s.tokens_in,
            s.tokens_out
        ));
    }
    let median = |m: Mode| stats.iter().find(|s| s.mode == m).map(|s| s.median_s);
    let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => format!("{:.2}", a / b),
        _ => "n/a".to_string(),
    };
    let base = median(Mode::Baseline);
    let seq = median(Mode::StepSequential);
    let mut to_base = Vec::new();
    let mut to_seq = Vec::new();
    for m in Mode::ALL.into_iter().skip(1) {
        to_base.push(format!("{} {}", m.label(), ratio(median(m), base)));
        if m != Mode::StepSequential {
            to_seq.push(format!("{} {}", m.label(), ratio(median(m), seq)));
        }
    }
    out.push_str(&format!(
        "median / baseline: {}\nmedian / step-sequential: {}\n",
        to_base.join(", "),
        to_seq.join(", ")
    ));
    out
}

struct Inputs {
    tasks: Arc<TaskSet>,
    pool: Arc<ExamplePool>,
    hand_overs: Vec<HandOver>,
}

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> Result<Self> {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let dir =
            std::env::temp_dir().join(format!("step-bench-latency-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).with_context(|| format!("{}", dir.display()))?;
        Ok(TempDir(dir))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        // Best effort: a leftover temp dir is harmless.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn load_inputs(a: &BenchLatencyArgs, dir: &Path) -> Result<Inputs> {
    let ds = Dataset::load(dir).with_context(|| format!("{}", dir.display()))?;
    let pool = step_eval::handover::example_pool(&ds)?;
    let mut hand_overs = Vec::new();
    for inst in ds.evaluated() {
        if hand_overs.len() >= a.instances {
            break;
        }
        if inst.len() < 2 {
            continue;
        }
        hand_overs.push(step_eval::handover::hand_over(&ds, inst, a.completion)?);
    }
    if hand_overs.is_empty() {
        bail!("{}: no evaluated instance to hand over", dir.display());
    }
    Ok(Inputs {
        tasks: Arc::new(ds.tasks.clone()),
        pool: Arc::new(pool),
        hand_overs,
    })
}

fn latency_profile(a: &BenchLatencyArgs) -> LatencyProfile {
    let mut p = LatencyProfile::gpt_4o();
    if let Some(ms) = a.latency_base_ms {
        p.base = Duration::from_millis(ms);
    }
    if let Some(ms) = a.latency_per_token_ms {
        p.per_output_token = Duration::from_millis(ms);
    }
    p.with_scale(a.latency_scale)
}

/// Runs every hand-over in `mode`, one after another, on `sim` behind `latency`.
fn run_mode(
    runtime: &tokio::runtime::Runtime,
    inputs: &Inputs,
    a: &BenchLatencyArgs,
    mode: Mode,
    latency: LatencyProfile,
) -> Result<Vec<Sample>> {
    let mut samples = Vec::new();
    for h in &inputs.hand_overs {
        let recorder = Recorder::new();
        let sim: Arc<dyn ChatModel> = Arc::new(SimModel::new(
            a.seed,
            SimProfile::default(),
            Arc::clone(&inputs.tasks),
        ));
        let model: Arc<dyn ChatModel> = Arc::new(LatencyModel::new(sim, latency));
        let config = PipelineConfig {
            max_rollouts: a.rollouts,
            schedule: mode.schedule(),
            ..PipelineConfig::default()
        };
        let planner = Planner::llm(
            model,
            recorder.clone(),
            Selection::MaxLogprob,
            Arc::clone(&inputs.tasks),
            Arc::clone(&inputs.pool),
            config,
        )?;
        let started = Instant::now();
        runtime.block_on(planner.run(mode.method(), h))?;
        let wall = started.elapsed();
        samples.push(Sample::from_records(wall, &recorder.take()));
    }
    Ok(samples)
}

/// Run `step bench latency`; returns the exit code.
pub fn run_latency(a: &BenchLatencyArgs) -> Result<i32> {
    if a.model != "sim" {
        bail!(
            "--model {}: only `sim` is supported (the latency model stands in for the endpoint)",
            a.model
        );
    }
    if a.instances == 0 {
        bail!("--instances must be at least 1");
    }
    let _temp;
    let dir = match &a.dataset {
        Some(d) => d.clone(),
        None => {
            let t = TempDir::new()?;
            let dir = t.0.join("dataset");
            let config = GenerateConfig {
                seed: a.seed,
                // Enough for the evaluated instances plus an example pool (the first 4 of
                // 19 operators).
                instances: (a.instances * 2).max(40),
                width: 320,
                height: 240,
                ..GenerateConfig::default()
            };
            generate(&config, &dir, false).context("generating the benchmark dataset")?;
            _temp = t;
            dir
        }
    };
    let inputs = load_inputs(a, &dir)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let latency = latency_profile(a);
    println!(
        "step bench latency: {} hand-overs at {} %, model sim (seed {}) behind the latency \
         model (base {} ms + {} ms/output token, scale {})",
        inputs.hand_overs.len(),
        a.completion,
        a.seed,
        latency.base.as_millis(),
        latency.per_output_token.as_millis(),
        latency.scale
    );
    let mut stats = Vec::new();
    for mode in Mode::ALL {
        let samples = run_mode(&runtime, &inputs, a, mode, latency)?;
        stats.push(aggregate(mode, &samples));
    }
    print!("{}", render_table(&stats));

    // Local overhead: the same runs without any delay.
    let mut calls = 0usize;
    let mut wall = Duration::ZERO;
    for mode in Mode::ALL {
        for s in run_mode(&runtime, &inputs, a, mode, LatencyProfile::zero())? {
            calls += s.calls;
            wall += s.wall;
        }
    }
    let per_call_ms = if calls == 0 {
        0.0
    } else {
        wall.as_secs_f64() * 1000.0 / calls as f64
    };
    println!(
        "local overhead (no delay): {calls} calls in {:.3} s, {per_call_ms:.3} ms per call \
         (target < 5 ms){}",
        wall.as_secs_f64(),
        if per_call_ms < 5.0 {
            ""
        } else {
            "  OVER TARGET"
        }
    );
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_is_nearest_rank() {
        let xs: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(percentile(&xs, 50.0), 5.0);
        assert_eq!(percentile(&xs, 90.0), 9.0);
        assert_eq!(percentile(&xs, 100.0), 10.0);
        assert_eq!(percentile(&[3.0], 90.0), 3.0);
        assert_eq!(percentile(&[], 50.0), 0.0);
    }

    #[test]
    fn table_has_every_mode_and_the_ratios() {
        let s = |wall_ms: u64, calls: usize| Sample {
            wall: Duration::from_millis(wall_ms),
            calls,
            chain_calls: calls,
            critical_path_ms: wall_ms,
            tokens_in: 100,
            tokens_out: 10,
        };
        let stats = vec![
            aggregate(Mode::Baseline, &[s(1000, 2), s(1000, 2)]),
            aggregate(Mode::StepSequential, &[s(8000, 20), s(8000, 20)]),
            aggregate(Mode::StepConcurrent, &[s(4000, 20), s(4000, 20)]),
            aggregate(Mode::StepPipelined, &[s(3000, 21), s(3000, 21)]),
            aggregate(Mode::StepSpeculative, &[s(2000, 25), s(2000, 25)]),
        ];
        let t = render_table(&stats);
        for m in Mode::ALL {
            assert!(t.contains(m.label()), "{t}");
        }
        assert!(t.contains("median / baseline: step-sequential 8.00"), "{t}");
        assert!(
            t.contains(
                "median / step-sequential: step-concurrent 0.50, step-pipelined 0.38, \
                 step-speculative 0.25"
            ),
            "{t}"
        );
    }

    #[test]
    fn runs_end_to_end_on_a_tiny_dataset_with_tiny_delays() {
        let a = BenchLatencyArgs {
            instances: 2,
            completion: 50,
            model: "sim".into(),
            seed: 1,
            dataset: None,
            latency_scale: 0.001,
            latency_base_ms: None,
            latency_per_token_ms: None,
            rollouts: 1,
        };
        assert_eq!(run_latency(&a).unwrap(), 0);
        let bad = BenchLatencyArgs {
            model: "gpt-4o".into(),
            ..a
        };
        assert!(run_latency(&bad).is_err());
    }
}
