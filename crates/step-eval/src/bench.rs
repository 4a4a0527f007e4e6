//! `step bench latency`: how long STEP takes per hand-over against the baseline, how
//! much of that each schedule and each output-changing mode saves, and what the modes
//! cost in quality, with the simulated model behind the latency model (GPT-4o-like
//! delays, real sleeps) so the figures measure the schedule.
//!
//! Modes ([`MODES`]), each run over the same hand-overs: the baseline; STEP under each
//! [`Schedule`] with the paper's two-step JSON propagation (all give the same plans); and
//! STEP under the streaming schedule with each output-changing [`Propagation`] and
//! [`StateText`]. A first pass without any delay measures the local overhead per call
//! (prompt rendering, parsing, `d_T`, rules, the simulated answers themselves), one
//! hand-over after another, and scores every mode's plans with the evaluation's metrics
//! on `quality_instances` hand-overs: the quality side of each mode, on the simulated
//! model. The timed pass then runs every mode's hand-overs at once (`parallel` at a
//! time): each hand-over is timed on its own, and they spend nearly all of their time
//! waiting on the latency model's sleeps, so running them together measures the same
//! thing in a fraction of the wall time.
//!
//! The library runs the bench and returns a [`BenchReport`]; the binary prints it.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use futures_util::StreamExt;
use step_llm::{
    CallRecord, ChatModel, LatencyModel, LatencyProfile, PriceTable, Recorder, Selection,
    critical_path_calls, summarise,
};
use step_planner::{
    ExamplePoolOf, HandOverOf, Method, PipelineConfig, PlanResultOf, Planner, Propagation,
    SIM_LABEL, SceneIndex, Schedule, SimModel, SimProfile, StateEstimation, StateText,
};
use step_scenario::Scenario;
use step_sim::dataset::GenerateConfig;

use crate::recorded::{AnyScenario, Recordings};

use crate::error::EvalError;
use crate::metrics::score_plan;

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// Hand-overs to time (the first evaluated instances of the dataset).
    pub instances: usize,
    /// Hand-overs to score each mode's plans on (without delay; at least `instances`).
    pub quality_instances: usize,
    /// Task completion (%) at which each instance is handed over.
    pub completion: u32,
    /// Seed of the simulated model and of the generated dataset.
    pub seed: u64,
    /// Use this dataset instead of generating one into a temporary directory.
    pub dataset: Option<PathBuf>,
    /// The scenario (`--scenario NAME|DIR`): the one to generate the dataset of, or, with
    /// `dataset`, the one it must be of. `None`: the block world, or the one the given
    /// dataset's `dataset.json` names.
    pub scenario: Option<String>,
    /// The simulated endpoint's delays.
    pub latency: LatencyProfile,
    /// Rollouts per STEP run.
    pub rollouts: u32,
    /// The modes, in table order.
    pub modes: Vec<Mode>,
    /// Timed hand-overs in flight at once (at least 1).
    pub parallel: usize,
    /// Show progress on stderr: bars on a terminal, and a line per finished pass and mode
    /// (on a terminal above the bar, elsewhere alone), so a long bench is never silent.
    pub progress: bool,
}

impl BenchConfig {
    /// The defaults of `step bench latency`: 6 hand-overs timed at 50 %, 48 scored,
    /// GPT-4o-like delays with prompt prefill ([`LatencyProfile::gpt_4o_prefill`]), every
    /// mode, all timed hand-overs of all modes at once.
    pub fn new() -> Self {
        BenchConfig {
            instances: 6,
            quality_instances: 48,
            completion: 50,
            seed: 0,
            dataset: None,
            scenario: None,
            latency: LatencyProfile::gpt_4o_prefill(),
            rollouts: 3,
            modes: MODES.to_vec(),
            parallel: 64,
            progress: false,
        }
    }
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self::new()
    }
}

/// One benchmarked mode: a method and, for STEP, a schedule, a propagation and a state
/// text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mode {
    /// The row label.
    pub label: &'static str,
    /// Baseline or STEP.
    pub method: Method,
    /// The order of the queries.
    pub schedule: Schedule,
    /// How states are propagated.
    pub propagation: Propagation,
    /// How states are written.
    pub state_text: StateText,
    /// How the current state is estimated.
    pub state_estimation: StateEstimation,
}

impl Mode {
    const fn step(
        label: &'static str,
        schedule: Schedule,
        propagation: Propagation,
        state_text: StateText,
    ) -> Self {
        Mode {
            label,
            method: Method::Step,
            schedule,
            propagation,
            state_text,
            state_estimation: StateEstimation::Chain,
        }
    }

    /// Whether this is the paper's method (two-step propagation of JSON states), in any
    /// schedule.
    pub fn paper_faithful(&self) -> bool {
        self.method == Method::Step
            && self.propagation == Propagation::TwoStep
            && self.state_text == StateText::Json
            && self.state_estimation == StateEstimation::Chain
    }
}

/// Every mode, in table order.
pub const MODES: [Mode; 14] = [
    Mode {
        label: "baseline",
        method: Method::Baseline,
        schedule: Schedule::Concurrent,
        propagation: Propagation::TwoStep,
        state_text: StateText::Json,
        state_estimation: StateEstimation::Chain,
    },
    Mode::step(
        "step-sequential",
        Schedule::Sequential,
        Propagation::TwoStep,
        StateText::Json,
    ),
    Mode::step(
        "step-concurrent",
        Schedule::Concurrent,
        Propagation::TwoStep,
        StateText::Json,
    ),
    Mode::step(
        "step-pipelined",
        Schedule::Pipelined,
        Propagation::TwoStep,
        StateText::Json,
    ),
    Mode::step(
        "step-speculative",
        Schedule::Speculative,
        Propagation::TwoStep,
        StateText::Json,
    ),
    Mode::step(
        "step-streaming",
        Schedule::Streaming,
        Propagation::TwoStep,
        StateText::Json,
    ),
    Mode::step(
        "fused",
        Schedule::Streaming,
        Propagation::Fused,
        StateText::Json,
    ),
    Mode::step(
        "batched",
        Schedule::Streaming,
        Propagation::Batched,
        StateText::Json,
    ),
    Mode::step(
        "compact",
        Schedule::Streaming,
        Propagation::TwoStep,
        StateText::Compact,
    ),
    Mode::step(
        "rule-guided",
        Schedule::Streaming,
        Propagation::RuleGuided,
        StateText::Json,
    ),
    Mode::step(
        "rule-guided+compact",
        Schedule::Streaming,
        Propagation::RuleGuided,
        StateText::Compact,
    ),
    Mode {
        label: "step-verified",
        method: Method::StepVerified,
        schedule: Schedule::Concurrent,
        propagation: Propagation::TwoStep,
        state_text: StateText::Json,
        state_estimation: StateEstimation::Chain,
    },
    Mode {
        label: "hybrid",
        method: Method::Hybrid,
        schedule: Schedule::Concurrent,
        propagation: Propagation::TwoStep,
        state_text: StateText::Json,
        state_estimation: StateEstimation::Chain,
    },
    Mode {
        label: "hybrid-one-call",
        method: Method::Hybrid,
        schedule: Schedule::Concurrent,
        propagation: Propagation::TwoStep,
        state_text: StateText::Json,
        state_estimation: StateEstimation::OneCall,
    },
];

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

/// The quality of one mode's plans: the evaluation's metrics, averaged over hand-overs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Quality {
    /// Hand-overs scored.
    pub units: usize,
    /// Mean executability, %.
    pub executability: f64,
    /// Mean final error (`d_T` of the executed plan's final state).
    pub final_error: f64,
    /// Mean LCS with the recorded remaining actions, %.
    pub lcs: f64,
    /// Mean plan length.
    pub steps: f64,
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
    /// The plans' quality (from the pass without delay).
    pub quality: Quality,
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
pub fn aggregate(mode: Mode, samples: &[Sample], quality: Quality) -> ModeStats {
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
        quality,
    }
}

/// The table printed by the command, with the ratios and the targets.
pub fn render_table(stats: &[ModeStats]) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "{:<20} {:>8} {:>7} {:>6} {:>7} {:>6} {:>9} {:>8} | {:>6} {:>6} {:>6} {:>5}\n",
        "mode",
        "median s",
        "p90 s",
        "chain",
        "crit. s",
        "calls",
        "tok. in",
        "tok. out",
        "exec%",
        "f.err",
        "lcs%",
        "steps"
    ));
    for s in stats {
        let q = &s.quality;
        out.push_str(&format!(
            "{:<20} {:>8.2} {:>7.2} {:>6.1} {:>7.2} {:>6.1} {:>9.0} {:>8.0} | {:>6.1} {:>6.2} {:>6.1} {:>5.1}\n",
            s.mode.label,
            s.median_s,
            s.p90_s,
            s.chain_calls,
            s.critical_path_s,
            s.calls,
            s.tokens_in,
            s.tokens_out,
            q.executability,
            q.final_error,
            q.lcs,
            q.steps
        ));
    }
    let median = |label: &str| {
        stats
            .iter()
            .find(|s| s.mode.label == label)
            .map(|s| s.median_s)
    };
    let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => Some(a / b),
        _ => None,
    };
    let show = |r: Option<f64>| r.map_or_else(|| "n/a".to_string(), |r| format!("{r:.2}"));
    let base = median("baseline");
    let seq = median("step-sequential");
    let mut to_base = Vec::new();
    let mut to_seq = Vec::new();
    for s in stats.iter().filter(|s| s.mode.method != Method::Baseline) {
        to_base.push(format!(
            "{} {}",
            s.mode.label,
            show(ratio(Some(s.median_s), base))
        ));
        if s.mode.method == Method::Step && s.mode.label != "step-sequential" {
            to_seq.push(format!(
                "{} {}",
                s.mode.label,
                show(ratio(Some(s.median_s), seq))
            ));
        }
    }
    out.push_str(&format!(
        "median / baseline: {}\nmedian / step-sequential: {}\n",
        to_base.join(", "),
        to_seq.join(", ")
    ));
    // The targets of issue 7: the best paper-faithful schedule ≤ 0.5 × sequential, the
    // fastest mode ≤ 2 × baseline.
    let verdict = |r: Option<f64>, target: f64| match r {
        Some(r) if r <= target => format!("{r:.2} (target ≤ {target}: met)"),
        Some(r) => format!("{r:.2} (target ≤ {target}: NOT met)"),
        None => "n/a".to_string(),
    };
    let fastest = |pred: &dyn Fn(&Mode) -> bool| {
        stats
            .iter()
            .filter(|s| pred(&s.mode) && s.mode.label != "step-sequential")
            .min_by(|a, b| a.median_s.total_cmp(&b.median_s))
    };
    if let Some(f) = fastest(&|m: &Mode| m.paper_faithful()) {
        out.push_str(&format!(
            "paper-faithful: fastest schedule {} / sequential {}\n",
            f.mode.label,
            verdict(ratio(Some(f.median_s), seq), 0.5)
        ));
    }
    if let Some(f) = fastest(&|m: &Mode| m.method == Method::Step) {
        out.push_str(&format!(
            "fastest STEP mode {} / baseline {}\n",
            f.mode.label,
            verdict(ratio(Some(f.median_s), base), 2.0)
        ));
    }
    // Issue 14's target: hybrid ≤ 1.5 × baseline (its floor is the chain of task ∥
    // state estimation; the planner takes milliseconds).
    for s in stats.iter().filter(|s| s.mode.method == Method::Hybrid) {
        out.push_str(&format!(
            "{} / baseline {}\n",
            s.mode.label,
            verdict(ratio(Some(s.median_s), base), 1.5)
        ));
    }
    out
}

/// The dataset and the hand-overs the modes run on.
struct Inputs<S: Scenario> {
    ds: Recordings<S>,
    pool: Arc<ExamplePoolOf<S>>,
    /// What the simulated model sees.
    scenes: Arc<SceneIndex<S>>,
    /// (instance id, k, hand-over), in dataset order.
    hand_overs: Vec<(String, usize, HandOverOf<S>)>,
}

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> Result<Self, EvalError> {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let dir =
            std::env::temp_dir().join(format!("step-bench-latency-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| EvalError::io(&dir, e))?;
        Ok(TempDir(dir))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        // Best effort: a leftover temp dir is harmless.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn load_inputs<S: Scenario>(
    a: &BenchConfig,
    ds: Recordings<S>,
    count: usize,
) -> Result<Inputs<S>, EvalError> {
    let pool = crate::handover::example_pool(&ds)?;
    let mut hand_overs = Vec::new();
    for inst in ds.evaluated() {
        if hand_overs.len() >= count {
            break;
        }
        if inst.len() < 2 {
            continue;
        }
        let h = crate::handover::hand_over(&ds, inst, a.completion)?;
        let k = h.actions.len();
        hand_overs.push((inst.id.clone(), k, h));
    }
    if hand_overs.is_empty() {
        return Err(EvalError::Config {
            field: "dataset".into(),
            message: format!("{}: no evaluated instance to hand over", ds.dir.display()),
        });
    }
    Ok(Inputs {
        pool: Arc::new(pool),
        scenes: Arc::new(crate::handover::scene_index(&ds)?),
        ds,
        hand_overs,
    })
}

/// The planner of `mode` over the simulated model behind `latency`.
fn planner<S: Scenario>(
    inputs: &Inputs<S>,
    a: &BenchConfig,
    mode: Mode,
    latency: LatencyProfile,
    recorder: Recorder,
) -> Result<Planner<S>, EvalError> {
    let sim: Arc<dyn ChatModel> = Arc::new(SimModel::in_scenario(
        a.seed,
        SimProfile::default(),
        Arc::clone(&inputs.ds.scenario),
        Arc::clone(&inputs.scenes),
    ));
    let model: Arc<dyn ChatModel> = Arc::new(LatencyModel::new(sim, latency));
    let config = PipelineConfig {
        max_rollouts: a.rollouts,
        schedule: mode.schedule,
        propagation: mode.propagation,
        state_text: mode.state_text,
        state_estimation: mode.state_estimation,
        ..PipelineConfig::default()
    };
    Ok(Planner::llm_in(
        model,
        recorder,
        Selection::MaxLogprob,
        Arc::clone(&inputs.ds.scenario),
        Arc::clone(&inputs.pool),
        config,
    )?
    .labelled(SIM_LABEL))
}

/// What one timed hand-over gives: its sample and its plan.
type Timed<S> = Result<(Sample, PlanResultOf<S>), EvalError>;

/// One hand-over in `mode` behind `latency`: its sample and its plan.
async fn run_one<S: Scenario>(
    inputs: &Inputs<S>,
    a: &BenchConfig,
    mode: Mode,
    latency: LatencyProfile,
    h: &HandOverOf<S>,
) -> Timed<S> {
    let recorder = Recorder::new();
    let planner = planner(inputs, a, mode, latency, recorder.clone())?;
    let started = Instant::now();
    let plan = planner.run(mode.method, h).await?;
    let wall = started.elapsed();
    Ok((Sample::from_records(wall, &recorder.take()), plan))
}

/// The evaluation's metrics of `plans` (in hand-over order), averaged.
fn quality<S: Scenario>(inputs: &Inputs<S>, plans: &[PlanResultOf<S>], seed: u64) -> Quality {
    let mut q = Quality::default();
    for ((id, k, _), plan) in inputs.hand_overs.iter().zip(plans) {
        let Some(m) = inputs
            .ds
            .get(id)
            .and_then(|inst| score_plan(inputs.ds.scenario.as_ref(), inst, *k, plan, seed, id, 5))
        else {
            continue;
        };
        q.units += 1;
        q.executability += m.executability;
        q.final_error += m.final_error;
        q.lcs += m.lcs;
        q.steps += m.predicted as f64;
    }
    if q.units > 0 {
        let n = q.units as f64;
        q.executability /= n;
        q.final_error /= n;
        q.lcs /= n;
        q.steps /= n;
    }
    q
}

/// The modes `names` names (all when empty); an unknown name is an error listing them.
pub fn chosen_modes(names: &[String]) -> Result<Vec<Mode>, EvalError> {
    if names.is_empty() {
        return Ok(MODES.to_vec());
    }
    let mut out = Vec::new();
    for n in names {
        let m = MODES
            .iter()
            .find(|m| m.label.eq_ignore_ascii_case(n.trim()))
            .ok_or_else(|| EvalError::Config {
                field: "modes".into(),
                message: format!(
                    "unknown mode `{n}` (known: {})",
                    MODES.iter().map(|m| m.label).collect::<Vec<_>>().join(", ")
                ),
            })?;
        out.push(*m);
    }
    Ok(out)
}

/// What a bench run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    /// Hand-overs timed per mode.
    pub timed: usize,
    /// Hand-overs scored per mode.
    pub scored: usize,
    /// Task completion %.
    pub completion: u32,
    /// Seed of the simulated model.
    pub seed: u64,
    /// The latency model of the timed pass.
    pub latency: LatencyProfile,
    /// Per mode, in table order.
    pub stats: Vec<ModeStats>,
    /// Calls of the pass without delay.
    pub overhead_calls: usize,
    /// Wall time of the pass without delay.
    pub overhead_wall: Duration,
}

impl BenchReport {
    /// Local overhead per call, ms (the pass without delay).
    pub fn per_call_ms(&self) -> f64 {
        if self.overhead_calls == 0 {
            0.0
        } else {
            self.overhead_wall.as_secs_f64() * 1000.0 / self.overhead_calls as f64
        }
    }

    /// The first line: what was measured, how.
    pub fn header(&self) -> String {
        format!(
            "step bench latency: {} hand-overs timed at {} %, model sim (seed {}) behind the \
             latency model (base {} ms + {} µs/input token + {} ms/image + {} ms/output token, \
             scale {}); quality on {} hand-overs (simulated model)",
            self.timed,
            self.completion,
            self.seed,
            self.latency.base.as_millis(),
            self.latency.per_input_token.as_micros(),
            self.latency.per_image.as_millis(),
            self.latency.per_output_token.as_millis(),
            self.latency.scale,
            self.scored
        )
    }

    /// The whole report as the command prints it: header, table with ratios and
    /// targets, local overhead.
    pub fn render(&self) -> String {
        let per_call_ms = self.per_call_ms();
        format!(
            "{}\n{}local overhead (no delay): {} calls in {:.3} s, {per_call_ms:.3} ms per call \
             (target < 5 ms){}\n",
            self.header(),
            render_table(&self.stats),
            self.overhead_calls,
            self.overhead_wall.as_secs_f64(),
            if per_call_ms < 5.0 {
                ""
            } else {
                "  OVER TARGET"
            }
        )
    }
}

fn bar(show: bool, len: usize, what: &str) -> indicatif::ProgressBar {
    let bar = if show {
        indicatif::ProgressBar::new(len as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} {bar:40} {pos}/{len} {msg}  {elapsed_precise} ETA {eta_precise}",
    ) {
        bar.set_style(style);
    }
    bar.set_message(what.to_string());
    bar
}

/// A progress line on stderr: above the bar on a terminal, alone elsewhere.
fn note(show: bool, bar: &indicatif::ProgressBar, line: String) {
    if !show {
        return;
    }
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// Runs the bench.
pub async fn run_latency(a: &BenchConfig) -> Result<BenchReport, EvalError> {
    use crate::options;
    options::check_instances(a.instances)?;
    options::check_instances_named("quality-instances", a.quality_instances)?;
    options::check_in_flight("parallel", a.parallel)?;
    options::check_completion(a.completion)?;
    options::check_rollouts(a.rollouts)?;
    if a.modes.is_empty() {
        return Err(EvalError::Config {
            field: "modes".into(),
            message: "at least one mode".into(),
        });
    }
    let scored = a.quality_instances.max(a.instances);
    let _temp;
    let dir = match &a.dataset {
        Some(d) => d.clone(),
        None => {
            let t = TempDir::new()?;
            let dir = t.0.join("dataset");
            let config = GenerateConfig {
                seed: a.seed,
                // Enough for the evaluated instances plus an example pool (the first 4 of
                // 19 operators hold about a fifth of the instances).
                instances: (scored * 3 / 2).max(40),
                width: 320,
                height: 240,
                ..GenerateConfig::default()
            };
            let started = Instant::now();
            let scenario = AnyScenario::find(a.scenario.as_deref())?;
            let made = crate::recorded::generate(&scenario, &config, &dir, a.progress)?;
            if a.progress {
                eprintln!(
                    "bench: generated a dataset of {} instances in {:.1} s",
                    made.instances,
                    started.elapsed().as_secs_f64()
                );
            }
            _temp = t;
            dir
        }
    };
    crate::with_recordings!(
        crate::recorded::open(&dir, a.scenario.as_deref())?,
        ds => bench_in(a, load_inputs(a, ds, scored)?).await
    )
}

/// The two passes of the bench over `inputs`.
async fn bench_in<S: Scenario>(
    a: &BenchConfig,
    inputs: Inputs<S>,
) -> Result<BenchReport, EvalError> {
    let timed = a.instances.min(inputs.hand_overs.len());
    // Without delay first, one hand-over after another: the local overhead, and the
    // quality of each mode's plans.
    let mut overhead_calls = 0usize;
    let mut overhead_wall = Duration::ZERO;
    let mut qualities = Vec::new();
    let progress = bar(
        a.progress,
        a.modes.len() * inputs.hand_overs.len(),
        "hand-overs without delay (quality, local overhead)",
    );
    let pass = Instant::now();
    for (m, mode) in a.modes.iter().enumerate() {
        let mut plans = Vec::new();
        for (_, _, h) in &inputs.hand_overs {
            let (sample, plan) = run_one(&inputs, a, *mode, LatencyProfile::zero(), h).await?;
            overhead_calls += sample.calls;
            overhead_wall += sample.wall;
            plans.push(plan);
            progress.inc(1);
        }
        qualities.push(quality(&inputs, &plans, a.seed));
        note(
            a.progress,
            &progress,
            format!(
                "bench: without delay [{}/{}] {}: {} hand-overs, {:.1} s so far",
                m + 1,
                a.modes.len(),
                mode.label,
                inputs.hand_overs.len(),
                pass.elapsed().as_secs_f64()
            ),
        );
    }
    progress.finish_and_clear();
    // Timed: every mode's hand-overs, `parallel` at a time; each is timed on its own.
    let progress = bar(
        a.progress,
        a.modes.len() * timed,
        "hand-overs behind the latency model",
    );
    let pass = Instant::now();
    let left: Vec<std::sync::atomic::AtomicUsize> = a
        .modes
        .iter()
        .map(|_| std::sync::atomic::AtomicUsize::new(timed))
        .collect();
    let finished_modes = std::sync::atomic::AtomicUsize::new(0);
    let jobs = a
        .modes
        .iter()
        .enumerate()
        .flat_map(|(m, mode)| {
            inputs.hand_overs[..timed]
                .iter()
                .map(move |(_, _, h)| (m, *mode, h))
        })
        .map(|(m, mode, h)| {
            let inputs = &inputs;
            let progress = &progress;
            let (left, finished_modes) = (&left, &finished_modes);
            async move {
                let r = run_one(inputs, a, mode, a.latency, h).await;
                progress.inc(1);
                let last = left
                    .get(m)
                    .is_some_and(|l| l.fetch_sub(1, std::sync::atomic::Ordering::Relaxed) == 1);
                if last {
                    let done = finished_modes.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                    note(
                        a.progress,
                        progress,
                        format!(
                            "bench: behind the latency model [{done}/{}] {}: {timed} hand-overs done, {:.1} s so far",
                            a.modes.len(),
                            mode.label,
                            pass.elapsed().as_secs_f64()
                        ),
                    );
                }
                (m, r)
            }
        });
    let results: Vec<(usize, Timed<S>)> = futures_util::stream::iter(jobs)
        .buffered(a.parallel.max(1))
        .collect()
        .await;
    progress.finish_and_clear();
    let mut samples: Vec<Vec<Sample>> = vec![Vec::new(); a.modes.len()];
    for (m, r) in results {
        let (sample, _) = r?;
        if let Some(list) = samples.get_mut(m) {
            list.push(sample);
        }
    }
    let stats = a
        .modes
        .iter()
        .zip(qualities)
        .zip(&samples)
        .map(|((mode, q), s)| aggregate(*mode, s, q))
        .collect();
    Ok(BenchReport {
        timed,
        scored: inputs.hand_overs.len(),
        completion: a.completion,
        seed: a.seed,
        latency: a.latency,
        stats,
        overhead_calls,
        overhead_wall,
    })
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

    fn mode(label: &str) -> Mode {
        *MODES.iter().find(|m| m.label == label).unwrap()
    }

    #[test]
    fn table_has_every_mode_the_ratios_and_the_targets() {
        let s = |wall_ms: u64, calls: usize| Sample {
            wall: Duration::from_millis(wall_ms),
            calls,
            chain_calls: calls,
            critical_path_ms: wall_ms,
            tokens_in: 100,
            tokens_out: 10,
        };
        let q = Quality {
            units: 2,
            executability: 90.0,
            final_error: 1.5,
            lcs: 60.0,
            steps: 7.0,
        };
        let stats = vec![
            aggregate(mode("baseline"), &[s(1000, 2), s(1000, 2)], q),
            aggregate(mode("step-sequential"), &[s(8000, 20), s(8000, 20)], q),
            aggregate(mode("step-concurrent"), &[s(4000, 20), s(4000, 20)], q),
            aggregate(mode("step-speculative"), &[s(3000, 25), s(3000, 25)], q),
            aggregate(mode("rule-guided"), &[s(2500, 10), s(2500, 10)], q),
        ];
        let t = render_table(&stats);
        for m in [
            "baseline",
            "step-sequential",
            "step-concurrent",
            "rule-guided",
        ] {
            assert!(t.lines().any(|l| l.starts_with(m)), "{t}");
        }
        assert!(
            t.contains("|   90.0   1.50   60.0   7.0"),
            "quality columns: {t}"
        );
        assert!(t.contains("median / baseline: step-sequential 8.00"), "{t}");
        assert!(
            t.contains("median / step-sequential: step-concurrent 0.50, step-speculative 0.38"),
            "{t}"
        );
        assert!(
            t.contains("fastest schedule step-speculative / sequential 0.38 (target ≤ 0.5: met)"),
            "{t}"
        );
        assert!(
            t.contains("fastest STEP mode rule-guided / baseline 2.50 (target ≤ 2: NOT met)"),
            "{t}"
        );
    }

    #[test]
    fn the_hybrid_modes_get_issue_14_s_target() {
        let s = |wall_ms: u64| Sample {
            wall: Duration::from_millis(wall_ms),
            calls: 8,
            chain_calls: 3,
            critical_path_ms: wall_ms,
            tokens_in: 100,
            tokens_out: 10,
        };
        let q = Quality::default();
        let stats = vec![
            aggregate(mode("baseline"), &[s(2000)], q),
            aggregate(mode("step-verified"), &[s(20000)], q),
            aggregate(mode("hybrid"), &[s(4000)], q),
            aggregate(mode("hybrid-one-call"), &[s(1800)], q),
        ];
        let t = render_table(&stats);
        assert!(
            t.contains("median / baseline: step-verified 10.00, hybrid 2.00, hybrid-one-call 0.90"),
            "{t}"
        );
        assert!(
            t.contains("hybrid / baseline 2.00 (target ≤ 1.5: NOT met)"),
            "{t}"
        );
        assert!(
            t.contains("hybrid-one-call / baseline 0.90 (target ≤ 1.5: met)"),
            "{t}"
        );
        assert_eq!(
            mode("hybrid-one-call").state_estimation,
            StateEstimation::OneCall
        );
        assert_eq!(mode("hybrid").state_estimation, StateEstimation::Chain);
        assert!(!mode("hybrid").paper_faithful() && !mode("step-verified").paper_faithful());
    }

    #[test]
    fn modes_are_named_once_and_chosen_by_name() {
        for (i, m) in MODES.iter().enumerate() {
            assert!(MODES[..i].iter().all(|o| o.label != m.label && o != m));
        }
        assert_eq!(chosen_modes(&[]).unwrap().len(), MODES.len());
        let two = chosen_modes(&["baseline".into(), "Rule-Guided".into()]).unwrap();
        assert_eq!(two, vec![mode("baseline"), mode("rule-guided")]);
        let e = chosen_modes(&["warp".into()]).unwrap_err().to_string();
        assert!(
            e.contains("warp") && e.contains("rule-guided+compact"),
            "{e}"
        );
        assert!(mode("step-streaming").paper_faithful());
        assert!(!mode("compact").paper_faithful());
        assert!(!mode("baseline").paper_faithful());
    }

    #[tokio::test]
    async fn runs_end_to_end_on_a_tiny_dataset_with_tiny_delays() {
        let a = BenchConfig {
            instances: 2,
            quality_instances: 3,
            seed: 1,
            latency: LatencyProfile::gpt_4o().with_scale(0.001),
            rollouts: 1,
            modes: chosen_modes(&["baseline".into(), "rule-guided+compact".into()]).unwrap(),
            ..BenchConfig::new()
        };
        let r = run_latency(&a).await.unwrap();
        assert_eq!(r.stats.len(), 2);
        assert_eq!(r.timed, 2);
        assert!(r.stats.iter().all(|s| s.calls > 0.0 && s.median_s > 0.0));
        assert!(r.overhead_calls > 0);
        let text = r.render();
        assert!(
            text.starts_with("step bench latency: 2 hand-overs"),
            "{text}"
        );
        assert!(text.contains("local overhead"), "{text}");
        let none = BenchConfig { instances: 0, ..a };
        assert!(run_latency(&none).await.is_err());
    }
}
