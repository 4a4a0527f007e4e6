//! `step demo`: the whole evaluation offline in a few minutes.
//!
//! Generates a small synthetic dataset covering every task, evaluates the baseline and
//! STEP (1, 2 and 3 rollouts) with the simulated model and the oracle at 30/50/70/90 %
//! completion, and writes the report. Everything is seeded: the same size and seed give
//! the same `results.jsonl`. The figures come from the *simulated model* and say so.
//!
//! `scenario` picks the scenario (`step demo --scenario NAME|DIR`; the block world by
//! default): its dataset comes from its generator, and the run and the report are of it.
//!
//! Interrupted at any moment, the demo leaves nothing in the way of the next: the dataset
//! is built aside and renamed into place ([`step_sim::outdir`]), the run resumes, and the
//! report's files are replaced whole.

use std::path::{Path, PathBuf};

use step_sim::dataset::{DatasetSummary, GenerateConfig};

use crate::error::EvalError;
use crate::recorded::AnyScenario;
use crate::report::{ReportFiles, write_report};
use crate::run::{EvalConfig, ORACLE_MODEL, RunSummary, SIM_MODEL, run_eval};

/// Default number of instances of the demo dataset.
pub const DEMO_INSTANCES: usize = 48;

/// What the demo made.
#[derive(Debug, Clone)]
pub struct DemoSummary {
    /// The generated dataset.
    pub dataset: DatasetSummary,
    /// The evaluation run.
    pub run: RunSummary,
    /// The report.
    pub report: ReportFiles,
}

/// The demo's dataset settings for `instances` instances (one example operator in six),
/// with dataset seed 0.
pub fn demo_dataset_config(instances: usize) -> GenerateConfig {
    demo_dataset_config_seeded(instances, 0)
}

/// The demo's dataset settings for `instances` instances and dataset seed `seed`.
pub fn demo_dataset_config_seeded(instances: usize, seed: u64) -> GenerateConfig {
    GenerateConfig {
        seed,
        instances,
        operators: 6,
        example_operators: 1,
        images: true,
        width: 320,
        height: 240,
    }
}

/// The demo's evaluation settings.
pub fn demo_eval_config(dataset: PathBuf, run: PathBuf, concurrency: usize) -> EvalConfig {
    EvalConfig {
        models: vec![SIM_MODEL.into(), ORACLE_MODEL.into()],
        rollouts: vec![1, 2, 3],
        concurrency,
        ..EvalConfig::new(dataset, run)
    }
}

/// Runs the demo of `scenario` (`None`: the block world) into `out_dir` (`dataset/`,
/// `run/` with the report), with `instances` dataset instances and `seed` as the
/// dataset's seed and the run's (the simulated model's and the executor's). A previous demo's run directory is reused (finished units
/// are skipped) when the size and seed are the same; the dataset is regenerated
/// identically.
pub async fn run_demo(
    out_dir: &Path,
    instances: usize,
    seed: u64,
    progress: bool,
    scenario: Option<&str>,
) -> Result<DemoSummary, EvalError> {
    crate::options::check_instances(instances)?;
    let ds_dir = out_dir.join("dataset");
    let run_dir = out_dir.join("run");
    let world = AnyScenario::find(scenario)?;
    let dataset = crate::recorded::generate(
        &world,
        &demo_dataset_config_seeded(instances, seed),
        &ds_dir,
        progress,
    )?;
    let config = EvalConfig {
        progress,
        seed,
        scenario: scenario.map(str::to_string),
        ..demo_eval_config(ds_dir, run_dir.clone(), 4)
    };
    let run = run_eval(&config).await?;
    let report = write_report(&run_dir)?;
    Ok(DemoSummary {
        dataset,
        run,
        report,
    })
}
