//! `step`: the command-line front end of STEP-rs.
//!
//! Thin glue: clap parses the flags, each subcommand module validates them into library
//! calls and prints the result. Exit codes: 0 success, 1 the command ran and found a
//! problem (a rule violation, a failed check, a failed model call), 2 bad input (a missing
//! file, bad JSON, an unknown task, a bad flag).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod bench_cmd;
mod dataset_cmd;
mod domain_cmd;
mod domain_pddl;
mod eval_cmd;
mod logging;
mod model_cmd;
mod output;
mod plan_cmd;
mod render_cmd;
mod scenario_arg;
mod serve_cmd;
mod signals;
mod sim_cmd;

/// STEP: state-aware task estimation and planning for human-robot hand-overs.
#[derive(Parser)]
#[command(name = "step", version, about, propagate_version = true)]
struct Cli {
    /// More log output on stderr (-v info, -vv debug, -vvv trace; warnings are always
    /// shown). RUST_LOG, when set, takes precedence.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Benchmarks that need the whole stack (see BENCHMARKS.md).
    #[command(subcommand)]
    Bench(BenchCmd),
    /// The world model: tasks, the state schema, rule checks, the symbolic planner, PDDL.
    #[command(subcommand)]
    Domain(domain_cmd::DomainCmd),
    /// Synthetic datasets: generate, check, stats.
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCmd),
    /// The offline demo: a small dataset, baseline and STEP with the simulated model and the
    /// oracle at four completions, and the report.
    Demo(eval_cmd::DemoArgs),
    /// Evaluate methods on a dataset (resumable); results in RUN/results.sqlite and .jsonl.
    Eval(Box<eval_cmd::EvalArgs>),
    /// Write the report of a run: report.md, report.json and report.html with the paper's
    /// tables, the plots and the storyboards.
    ///
    /// Into RUN: report.md (printed), report.json, report.html with the plots
    /// (RUN/plots/*.png) and storyboards of a few units (RUN/storyboards/*.png: the true
    /// hand-over state beside STEP's predicted states), and SIM.md when a table shows the
    /// simulated model. The storyboards need the run's dataset, which is found from any
    /// folder and after the run and its dataset are moved together; without it the report
    /// says so and has none.
    Report(eval_cmd::ReportArgs),
    /// Plan one hand-over with STEP or the baseline (sim, oracle or a real model).
    Plan(Box<plan_cmd::PlanArgs>),
    /// Render a state as the workstation camera sees it (PNG).
    Render(render_cmd::RenderArgs),
    /// STEP as a service: an HTTP API for a robot cell and the operator page.
    Serve(Box<serve_cmd::ServeCmdArgs>),
    /// Model endpoints.
    #[command(subcommand)]
    Model(ModelCmd),
    /// The simulated model.
    #[command(subcommand)]
    Sim(SimCmd),
}

#[derive(Subcommand)]
enum SimCmd {
    /// Serve the simulated model as an OpenAI-compatible endpoint (see the `sim-http`
    /// profile of step.toml).
    Serve(sim_cmd::SimServeArgs),
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Time per hand-over of the baseline and STEP in each schedule, under a latency model.
    Latency(Box<bench_cmd::BenchLatencyArgs>),
    /// A bounded load test of `step serve` on 127.0.0.1: N clients × M hand-overs.
    Serve(Box<serve_cmd::BenchServeArgs>),
}

#[derive(Subcommand)]
enum ModelCmd {
    /// One tiny call to a model endpoint: latency and the capabilities it shows.
    Ping {
        /// Model profile from step.toml (default: the config's default profile, or
        /// OPENAI_BASE_URL / OPENAI_API_KEY).
        #[arg(long)]
        model: Option<String>,
        /// Config file (default: $STEP_CONFIG, ./step.toml, the built-in profiles).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// Samples per probe (default: the pipeline's n, 5).
        #[arg(long)]
        n: Option<u32>,
    },
}

fn main() -> ExitCode {
    output::install();
    let cli = Cli::parse();
    logging::init(cli.verbose);
    let result = match &cli.command {
        Command::Bench(BenchCmd::Latency(args)) => bench_cmd::run_latency_cmd(args),
        Command::Bench(BenchCmd::Serve(args)) => serve_cmd::run_bench(args),
        Command::Domain(cmd) => domain_cmd::run(cmd),
        Command::Dataset(cmd) => dataset_cmd::run(cmd),
        Command::Demo(args) => eval_cmd::run_demo(args),
        Command::Eval(args) => eval_cmd::run_eval(args),
        Command::Report(args) => eval_cmd::run_report(args),
        Command::Plan(args) => plan_cmd::run(args),
        Command::Render(args) => render_cmd::run(args),
        Command::Serve(args) => serve_cmd::run_serve(args),
        Command::Sim(SimCmd::Serve(args)) => sim_cmd::run_serve(args),
        Command::Model(ModelCmd::Ping { model, config, n }) => {
            let n = n.unwrap_or_else(|| step_planner::PipelineConfig::default().n);
            step_eval::options::check_samples(n)
                .map_err(anyhow::Error::from)
                .and_then(|()| model_cmd::run_ping(model.as_deref(), config.as_deref(), n))
        }
    };
    match result {
        Ok(code) => ExitCode::from(u8::try_from(code).unwrap_or(1)),
        Err(e) => {
            // One line, each cause once (an error type that also prints its source
            // would otherwise show it twice).
            let message = step_world::text::cause_chain(e.as_ref());
            eprintln!("error: {}", step_world::text::echo_message(&message));
            ExitCode::from(2)
        }
    }
}
