//! `step eval`, `step report`, `step demo`: thin glue over `step_eval` (flags → config →
//! library call → printed summary).

use std::path::PathBuf;

use anyhow::Context;
use step_eval::demo::{DEMO_INSTANCES, run_demo as demo};
use step_eval::report::write_report;
use step_eval::run::{EvalConfig, RunSummary};
use step_planner::{Propagation, Schedule, StateText};

/// `step eval` flags.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The dataset directory.
    #[arg(long)]
    pub dataset: PathBuf,
    /// The run directory (created; an existing run with the same configuration resumes).
    #[arg(long)]
    pub out: PathBuf,
    /// Methods, comma-separated: baseline, step.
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
    /// Evaluate a seeded sample of this many instances covering every task.
    #[arg(long)]
    pub sample: Option<usize>,
    /// Seed of the sample, the simulated model and the executor's draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Units in flight at once.
    #[arg(long, default_value_t = 4)]
    pub concurrency: usize,
    /// Executor draws of assistance parameters per unit (metrics are averaged).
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
    /// The order of STEP's queries: sequential (the paper's), concurrent, pipelined or
    /// speculative. Time only: the results are identical.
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
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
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
    format!(
        "{}: {} units ({} run now, {} already done), {} failed, {} with a failed stage, {:.1} s",
        s.run_dir.display(),
        s.units_total,
        s.units_run,
        s.units_skipped,
        s.units_failed,
        s.units_with_stage_failures,
        s.seconds
    )
}

impl EvalArgs {
    /// The library configuration.
    pub fn to_config(&self) -> EvalConfig {
        EvalConfig {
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
            ..EvalConfig::new(self.dataset.clone(), self.out.clone())
        }
    }
}

/// `step eval`: 0 all units done, 1 some failed, 2 bad input.
pub fn run_eval(a: &EvalArgs) -> anyhow::Result<i32> {
    let config = a.to_config();
    let summary = runtime()?.block_on(step_eval::run::run_eval(&config))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if !a.quiet {
        println!("{}", describe(&summary));
        println!("report: step report {}", summary.run_dir.display());
    }
    Ok(exit_code(&summary))
}

/// `step report RUN`: writes report.md and report.json, prints one of them.
pub fn run_report(a: &ReportArgs) -> anyhow::Result<i32> {
    let files = write_report(&a.run)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&files.report)?);
    } else if !a.quiet {
        print!("{}", files.text);
    }
    Ok(0)
}

/// `step demo`: generate, evaluate, report; prints the report.
pub fn run_demo(a: &DemoArgs) -> anyhow::Result<i32> {
    let s = runtime()?.block_on(demo(&a.out, a.instances, !a.quiet))?;
    print!("{}", s.report.text);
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
