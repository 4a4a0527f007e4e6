//! `step eval`, `step report`, `step demo`: thin glue over `step_eval` (flags → config →
//! library call → printed summary).
//!
//! `step eval` exit codes: 0 every unit done; 1 some unit failed or is pending, the run
//! stopped at `--max-cost`, or another `step eval` holds the run directory (refused at
//! once: the run is in use, which is not bad input); 2 bad input; 130 interrupted by
//! Ctrl-C (everything finished is saved, the units in flight are pending, and the same
//! command continues).

use std::path::PathBuf;

use anyhow::Context;
use step_eval::EvalError;

use crate::scenario_arg::ScenarioArg;
use step_eval::demo::{DEMO_INSTANCES, run_demo as demo};
use step_eval::report::write_report;
use step_eval::run::{EvalConfig, RunSummary, Stop};
use step_planner::{Propagation, Schedule, StateEstimation, StateText};

/// `step eval` flags.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The dataset directory.
    #[arg(long)]
    pub dataset: PathBuf,
    /// The scenario the dataset is of (default: the one its dataset.json names).
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// The run directory (created; an existing run with the same configuration resumes).
    #[arg(long)]
    pub out: PathBuf,
    /// Methods, comma-separated: baseline, step, step-verified (STEP with each step
    /// checked by the rules, one corrective re-ask), hybrid (STEP's perception + the
    /// symbolic planner).
    #[arg(long, value_delimiter = ',', default_value = "baseline,step")]
    pub methods: Vec<String>,
    /// Task completions in %, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "30,50,70,90")]
    pub completion: Vec<u32>,
    /// Models, comma-separated: sim, oracle, or profile names of step.toml.
    #[arg(long, value_delimiter = ',', default_value = "sim")]
    pub model: Vec<String>,
    /// STEP's max rollouts, comma-separated (one unit per value).
    #[arg(long, value_delimiter = ',', default_value = "3")]
    pub rollouts: Vec<u32>,
    /// Evaluate a seeded sample of this many instances covering every task (so at least
    /// one per task: 8 for the built-in tasks).
    #[arg(long)]
    pub sample: Option<usize>,
    /// Seed of the sample, the simulated model and the executor's draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Units in flight at once (1 to 1024).
    #[arg(long, default_value_t = 4)]
    pub concurrency: usize,
    /// Executor draws of assistance parameters per unit, where the exact expectation is
    /// too large to enumerate (metrics are averaged; 1 to 10000).
    #[arg(long, default_value_t = 5)]
    pub draws: u32,
    /// Config file for real model profiles (default: $STEP_CONFIG, ./step.toml, built-in).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Ablation: give the planners the ground-truth task instead of estimating it.
    #[arg(long)]
    pub gt_task: bool,
    /// Ablation: give STEP the ground-truth current state instead of estimating it.
    #[arg(long)]
    pub gt_state: bool,
    /// The order of STEP's queries: sequential (the paper's), concurrent, pipelined,
    /// speculative or streaming. Time only: the results are identical.
    #[arg(long, default_value = "concurrent")]
    pub schedule: Schedule,
    /// STEP's state propagation: two-step (the paper's), or the output-changing
    /// extensions fused, batched, rule-guided.
    #[arg(long, default_value = "two-step")]
    pub propagation: Propagation,
    /// How states are written in STEP's prompts and answers: json (the paper's) or
    /// compact (an extension).
    #[arg(long, default_value = "json")]
    pub state_text: StateText,
    /// How the current state is estimated (step, step-verified, hybrid): chain (the
    /// paper's regions → block questions → JSON) or one-call (an extension: the state
    /// straight from the image).
    #[arg(long, default_value = "chain")]
    pub state_estimation: StateEstimation,
    /// Also run again the units whose answers stayed invalid after the re-asks (model
    /// failures) or whose planner run failed, asking the model afresh for the failed
    /// stages. Units whose model call failed (pending) are always retried.
    #[arg(long)]
    pub retry_failed: bool,
    /// Start no new unit once the run's recorded spend (every call so far, at the
    /// step.toml prices) reaches this many USD; units in flight finish and are saved.
    #[arg(long, value_name = "USD")]
    pub max_cost: Option<f64>,
    /// Print the estimated units, calls, tokens and USD per model of the units this
    /// command would run, and stop: no model is called, nothing is written, no key needed.
    #[arg(long)]
    pub dry_run: bool,
    /// Print the run summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// No progress bar, no summary text.
    #[arg(long)]
    pub quiet: bool,
}

/// `step report` flags.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// The run directory of `step eval`.
    pub run: PathBuf,
    /// Print report.json instead of the Markdown.
    #[arg(long)]
    pub json: bool,
    /// Write the files, print nothing.
    #[arg(long)]
    pub quiet: bool,
}

/// `step demo` flags.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output directory (`dataset/` and `run/` with the report).
    #[arg(long, default_value = "step-demo")]
    pub out: PathBuf,
    /// Instances of the demo dataset (CI uses fewer).
    #[arg(long, default_value_t = DEMO_INSTANCES)]
    pub instances: usize,
    /// Seed of the demo dataset and of the run (the simulated model, the executor).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// No progress bars and no report text: print only the report's path.
    #[arg(long)]
    pub quiet: bool,
    /// The scenario to demonstrate (default: the block world).
    #[command(flatten)]
    pub scenario: ScenarioArg,
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

fn exit_code(s: &RunSummary) -> i32 {
    if s.units_failed > 0 || s.incomplete {
        1
    } else {
        0
    }
}

fn describe(s: &RunSummary) -> String {
    let mut text = format!(
        "{}: {} units ({} run now, {} already done), {} failed, {} with a failed stage, {} pending, {:.1} s",
        s.run_dir.display(),
        s.units_total,
        s.units_run,
        s.units_skipped,
        s.units_failed,
        s.units_with_stage_failures,
        s.units_pending,
        s.seconds
    );
    if s.spent_usd > 0.0 {
        text.push_str(&format!("; recorded spend ${:.4}", s.spent_usd));
    }
    text
}

/// What the user must know about a run that is not finished, for stderr.
fn warnings(s: &RunSummary) -> Vec<String> {
    let mut out = Vec::new();
    if s.units_pending > 0 {
        out.push(format!(
            "{} units pending: not scored (a model call failed{}); run the same `step eval` again to retry them",
            s.units_pending,
            s.first_pending_error
                .as_deref()
                .map(|e| format!(", first: {e}"))
                .unwrap_or_default()
        ));
    }
    match &s.stop {
        Some(Stop::MaxCost { cap_usd, spent_usd }) => out.push(format!(
            "stopped: the run's recorded spend ${spent_usd:.4} reached --max-cost ${cap_usd:.4}; \
             no new unit was started, everything is saved; run `step eval` again with a higher \
             --max-cost (or none) to continue"
        )),
        Some(Stop::Interrupted { abandoned }) => out.push(format!(
            "interrupted: everything finished is saved, {abandoned} units in flight were \
             abandoned and are pending; run the same `step eval` again to continue"
        )),
        None => {}
    }
    out
}

/// Completes at the first Ctrl-C (SIGINT) after this call: the handler is installed at
/// once, so an interrupt during setup is not lost.
#[cfg(unix)]
fn interrupt() -> anyhow::Result<impl std::future::Future<Output = ()>> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut sigint = signal(SignalKind::interrupt()).context("cannot listen for Ctrl-C")?;
    Ok(async move {
        sigint.recv().await;
    })
}

#[cfg(not(unix))]
fn interrupt() -> anyhow::Result<impl std::future::Future<Output = ()>> {
    Ok(async {
        let _ = tokio::signal::ctrl_c().await;
    })
}

impl EvalArgs {
    /// The library configuration.
    pub fn to_config(&self) -> EvalConfig {
        EvalConfig {
            scenario: self.scenario.scenario.clone(),
            methods: self.methods.clone(),
            completions: self.completion.clone(),
            models: self.model.clone(),
            rollouts: self.rollouts.clone(),
            sample: self.sample,
            seed: self.seed,
            concurrency: self.concurrency,
            draws: self.draws,
            model_config: self.config.clone(),
            progress: !self.quiet && !self.json,
            stop_after: None,
            gt_task: self.gt_task,
            gt_state: self.gt_state,
            schedule: self.schedule,
            propagation: self.propagation,
            state_text: self.state_text,
            state_estimation: self.state_estimation,
            retry_failed: self.retry_failed,
            max_cost: self.max_cost,
            ..EvalConfig::new(self.dataset.clone(), self.out.clone())
        }
    }
}

/// `step eval`: see the module docs for the exit codes.
pub fn run_eval(a: &EvalArgs) -> anyhow::Result<i32> {
    let config = a.to_config();
    let rt = runtime()?;
    if a.dry_run {
        let estimate = rt.block_on(step_eval::estimate::dry_run(&config))?;
        let text = if a.json {
            serde_json::to_string_pretty(&estimate)? + "\n"
        } else {
            estimate.render()
        };
        crate::output::print(&text)?;
        return Ok(0);
    }
    let result = rt.block_on(async {
        let stop = interrupt()?;
        anyhow::Ok(step_eval::run::run_eval_until(&config, stop).await)
    })?;
    let summary = match result {
        Err(e @ EvalError::RunInUse { .. }) => {
            eprintln!("error: {e}");
            return Ok(1);
        }
        r => r?,
    };
    if a.json {
        crate::output::print(&(serde_json::to_string_pretty(&summary)? + "\n"))?;
    } else if !a.quiet {
        crate::output::print(&format!(
            "{}\nreport: step report {}\n",
            describe(&summary),
            summary.run_dir.display()
        ))?;
    }
    for w in warnings(&summary) {
        eprintln!("{w}");
    }
    if matches!(summary.stop, Some(Stop::Interrupted { .. })) {
        return Ok(130);
    }
    Ok(exit_code(&summary))
}

/// `step report RUN`: writes report.md and report.json, prints one of them.
pub fn run_report(a: &ReportArgs) -> anyhow::Result<i32> {
    let files = write_report(&a.run)?;
    for w in &files.warnings {
        eprintln!("warning: {w}");
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&files.report)?);
    } else if !a.quiet {
        print!("{}", files.text);
    }
    Ok(0)
}

/// `step demo`: generate, evaluate, report; prints the report (with `--quiet`, only its
/// path).
pub fn run_demo(a: &DemoArgs) -> anyhow::Result<i32> {
    let s = runtime()?.block_on(demo(
        &a.out,
        a.instances,
        a.seed,
        !a.quiet,
        a.scenario.scenario.as_deref(),
    ))?;
    for w in &s.report.warnings {
        eprintln!("warning: {w}");
    }
    if a.quiet {
        crate::output::print(&format!("{}\n", s.report.markdown.display()))?;
        return Ok(exit_code(&s.run));
    }
    crate::output::print(&s.report.text)?;
    eprintln!(
        "{} instances generated in {:.1} s; {}",
        s.dataset.instances,
        s.dataset.seconds,
        describe(&s.run)
    );
    eprintln!("report: {}", s.report.markdown.display());
    Ok(exit_code(&s.run))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        eval: EvalArgs,
    }

    #[test]
    fn eval_flags_parse_into_the_config() {
        let cli = Cli::try_parse_from([
            "step",
            "--dataset",
            "d",
            "--out",
            "r",
            "--model",
            "sim,oracle",
            "--rollouts",
            "1,2,3",
            "--completion",
            "50",
            "--sample",
            "8",
            "--seed",
            "3",
        ])
        .unwrap();
        let c = cli.eval.to_config();
        assert_eq!(c.models, ["sim", "oracle"]);
        assert_eq!(c.rollouts, [1, 2, 3]);
        assert_eq!(c.completions, [50]);
        assert_eq!(c.methods, ["baseline", "step"]);
        assert_eq!(c.sample, Some(8));
        assert_eq!(c.draws, 5);
    }
}
