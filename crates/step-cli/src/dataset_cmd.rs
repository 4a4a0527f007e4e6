//! `step dataset ...`: generate, check and describe datasets (thin glue over
//! `step_sim::dataset`).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use step_sim::dataset::pddl::{self, PddlDataset};
use step_sim::dataset::{
    CheckReport, Dataset, DatasetSummary, GenerateConfig, Stats, check_with_tasks, generate,
};

use crate::output;
use step_eval::recorded::AnyScenario;

use crate::scenario_arg::ScenarioArg;

/// The `dataset` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum DatasetCmd {
    /// Generate a synthetic dataset with simulated operators.
    Generate(GenerateArgs),
    /// Validate a dataset: schema, replay of every step, poses, Tp, images.
    Check {
        /// The dataset directory.
        dir: PathBuf,
        /// The scenario (default: the one dataset.json names); a folder for a scenario
        /// that is not built in.
        #[command(flatten)]
        scenario: ScenarioArg,
    },
    /// Instances per task and operator, lengths, error actions.
    Stats {
        /// The dataset directory.
        dir: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// The scenario (default: the one dataset.json names).
        #[command(flatten)]
        scenario: ScenarioArg,
    },
}

/// `step dataset generate` flags.
#[derive(Debug, clap::Args)]
pub struct GenerateArgs {
    /// Output directory (created; a previous dataset in it is replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Master seed: same seed, same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of instances.
    #[arg(long, default_value_t = 495)]
    pub instances: usize,
    /// Number of simulated operators.
    #[arg(long, default_value_t = 19)]
    pub operators: usize,
    /// The first this many operators are the in-context example pool.
    #[arg(long, default_value_t = 4)]
    pub example_operators: usize,
    /// Skip rendering images (the `images` field of every instance is then empty).
    #[arg(long)]
    pub no_images: bool,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// The scenario whose tasks the operators build (default: blocks).
    #[command(flatten)]
    pub scenario: ScenarioArg,
}

impl GenerateArgs {
    /// The library configuration these flags ask for.
    pub fn config(&self) -> GenerateConfig {
        GenerateConfig {
            seed: self.seed,
            instances: self.instances,
            operators: self.operators,
            example_operators: self.example_operators,
            images: !self.no_images,
            width: self.width,
            height: self.height,
        }
    }
}

/// The scenario a dataset is read with (see `step_eval::recorded::dataset_scenario`).
fn dataset_scenario(dir: &std::path::Path, arg: &ScenarioArg) -> anyhow::Result<AnyScenario> {
    Ok(step_eval::recorded::dataset_scenario(
        dir,
        arg.scenario.as_deref(),
    )?)
}

/// Run a `dataset` subcommand; the exit code is 0 on success, 1 when `check` finds
/// problems.
pub fn run(cmd: &DatasetCmd) -> anyhow::Result<i32> {
    match cmd {
        DatasetCmd::Generate(args) => {
            let summary: DatasetSummary = match args.scenario.load()? {
                AnyScenario::Blocks { .. } => generate(&args.config(), &args.out, true),
                AnyScenario::Pddl(w) => {
                    pddl::generate(w.scenario(), &args.config(), &args.out, true)
                }
            }
            .with_context(|| format!("generating into {}", args.out.display()))?;
            let mut text = format!(
                "wrote {} instances ({} steps, {} images) to {} in {:.1} s\n",
                summary.instances,
                summary.steps,
                summary.images,
                summary.dir.display(),
                summary.seconds
            );
            for (task, n) in &summary.per_task {
                writeln!(text, "  {task:<22} {n}")?;
            }
            output::print(&text)?;
            Ok(0)
        }
        DatasetCmd::Check { dir, scenario } => {
            let report: CheckReport = match dataset_scenario(dir, scenario)? {
                AnyScenario::Blocks { world, .. } => check_with_tasks(dir, world.task_set())?,
                AnyScenario::Pddl(w) => pddl::check(dir, w.scenario())?,
            };
            let mut text = String::new();
            for p in &report.problems {
                writeln!(text, "{p}")?;
            }
            writeln!(
                text,
                "{}: {} instances, {} steps, {} images checked, {} problem(s)",
                dir.display(),
                report.instances,
                report.steps,
                report.images,
                report.problems.len()
            )?;
            output::print(&text)?;
            Ok(if report.ok() { 0 } else { 1 })
        }
        DatasetCmd::Stats {
            dir,
            json,
            scenario,
        } => {
            let stats = match dataset_scenario(dir, scenario)? {
                AnyScenario::Blocks { world, .. } => Stats::of(&Dataset::load_with_tasks(
                    dir,
                    world.task_set().as_ref().clone(),
                )?),
                AnyScenario::Pddl(w) => PddlDataset::load(dir, w.scenario())?.stats(w.scenario()),
            };
            let text = if *json {
                serde_json::to_string_pretty(&stats)? + "\n"
            } else {
                format!("{stats}\n")
            };
            output::print(&text)?;
            Ok(0)
        }
    }
}
