//! `step bench latency`: flags → [`step_eval::bench::BenchConfig`] → the library's
//! bench → its report on stdout (see `step_eval::bench` and BENCHMARKS.md).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use step_eval::bench::{BenchConfig, chosen_modes, run_latency};
use step_llm::LatencyProfile;

/// `step bench latency`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchLatencyArgs {
    /// Hand-overs to time (the first evaluated instances of the dataset).
    #[arg(long, default_value_t = 6)]
    pub instances: usize,
    /// The scenario to generate the dataset of, or that --dataset is of (default: the
    /// block world, or the one the dataset's dataset.json names).
    #[command(flatten)]
    pub scenario: crate::scenario_arg::ScenarioArg,
    /// Timed hand-overs in flight at once (each is timed on its own; they mostly wait on
    /// the latency model's sleeps).
    #[arg(long, default_value_t = 64)]
    pub parallel: usize,
    /// Hand-overs to score each mode's plans on (without delay; at least `--instances`).
    #[arg(long, default_value_t = 48)]
    pub quality_instances: usize,
    /// Task completion (%) at which each instance is handed over.
    #[arg(long, default_value_t = 50)]
    pub completion: u32,
    /// The model (only `sim`: the simulated model behind the latency model).
    #[arg(long, default_value = "sim")]
    pub model: String,
    /// Seed of the simulated model and of the generated dataset.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use this dataset instead of generating one into a temporary directory.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Multiplies every simulated delay (1.0: GPT-4o-like; small values for quick checks).
    #[arg(long, default_value_t = 1.0)]
    pub latency_scale: f64,
    /// Simulated time to first token of a short prompt, ms (default: GPT-4o,
    /// approximately: 650).
    #[arg(long)]
    pub latency_base_ms: Option<u64>,
    /// Simulated prefill time per input token, text and image tokens alike, µs (default:
    /// GPT-4o, approximately: 125; 0 leaves prefill out, as the first figures did).
    #[arg(long)]
    pub latency_prefill_us: Option<u64>,
    /// Simulated fixed time per image on top of its tokens' prefill, ms (default: 0).
    #[arg(long)]
    pub latency_per_image_ms: Option<u64>,
    /// Simulated decoding time per output token, ms (default: GPT-4o, approximately: 11).
    #[arg(long)]
    pub latency_per_token_ms: Option<u64>,
    /// Rollouts per STEP run.
    #[arg(long, default_value_t = 3)]
    pub rollouts: u32,
    /// Only these modes, comma-separated (default: all; see the table's first column).
    #[arg(long, value_delimiter = ',')]
    pub modes: Vec<String>,
    /// No progress on stderr (by default: bars on a terminal, and a line per finished
    /// mode everywhere).
    #[arg(long)]
    pub quiet: bool,
}

/// GPT-4o with prefill (`LatencyProfile::gpt_4o_prefill`), each figure overridable.
fn latency_profile(a: &BenchLatencyArgs) -> LatencyProfile {
    let mut p = LatencyProfile::gpt_4o_prefill();
    if let Some(ms) = a.latency_base_ms {
        p.base = Duration::from_millis(ms);
    }
    if let Some(us) = a.latency_prefill_us {
        p.per_input_token = Duration::from_micros(us);
    }
    if let Some(ms) = a.latency_per_image_ms {
        p.per_image = Duration::from_millis(ms);
    }
    if let Some(ms) = a.latency_per_token_ms {
        p.per_output_token = Duration::from_millis(ms);
    }
    p.with_scale(a.latency_scale)
}

/// Run `step bench latency`; returns the exit code.
pub fn run_latency_cmd(a: &BenchLatencyArgs) -> Result<i32> {
    if a.model != "sim" {
        bail!(
            "--model {}: only `sim` is supported (the latency model stands in for the endpoint); \
             on a real model compare the modes with `step eval --model PROFILE --propagation …`",
            a.model
        );
    }
    let config = BenchConfig {
        instances: a.instances,
        quality_instances: a.quality_instances,
        completion: a.completion,
        seed: a.seed,
        dataset: a.dataset.clone(),
        scenario: a.scenario.scenario.clone(),
        latency: latency_profile(a),
        rollouts: a.rollouts,
        modes: chosen_modes(&a.modes)?,
        parallel: a.parallel,
        // Bars on a terminal, a line per finished mode everywhere (step_eval::bench).
        progress: !a.quiet,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let report = runtime.block_on(run_latency(&config))?;
    crate::output::print(&report.render())?;
    Ok(0)
}
