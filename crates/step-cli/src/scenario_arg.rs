//! `--scenario NAME|DIR`: the one flag that picks a scenario, shared by the commands that
//! take one.
//!
//! A built-in name (every folder under `scenarios/`, embedded in the binary) or a scenario
//! folder on disk (an argument with a `/`, or an existing directory): see
//! `step_pddl::scenario`. Without the flag the scenario is the built-in `blocks`, exactly
//! as before the flag existed (its tasks from `step_world::TaskSet::builtin`); a command
//! that reads a dataset takes the scenario its `dataset.json` names
//! (`step_eval::recorded::dataset_scenario`). Loading is `step_eval::recorded::AnyScenario`'s,
//! so every command reads a scenario the same way.

use anyhow::Result;
use clap::Args;
use step_eval::recorded::AnyScenario;

/// The `--scenario` flag.
#[derive(Args, Clone, Debug, Default)]
pub struct ScenarioArg {
    /// The scenario: the name of a built-in one (a folder under the repository's
    /// scenarios/, embedded in the binary) or a scenario folder with a scenario.json
    /// (default: blocks; for a command that reads a dataset, the one its dataset.json
    /// names).
    #[arg(long, value_name = "NAME|DIR")]
    pub scenario: Option<String>,
}

impl ScenarioArg {
    /// Load the scenario (the built-in block world when the flag is not given).
    pub fn load(&self) -> Result<AnyScenario> {
        Ok(AnyScenario::find(self.scenario.as_deref())?)
    }
}
