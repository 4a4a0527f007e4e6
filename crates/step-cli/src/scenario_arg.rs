//! `--scenario NAME|DIR`: the one flag that picks a scenario, shared by the commands that
//! take one.
//!
//! A built-in name (every folder under `scenarios/`, embedded in the binary) or a scenario
//! folder on disk (an argument with a `/`, or an existing directory): see
//! `step_pddl::scenario`. Without the flag the scenario is the built-in `blocks`, exactly
//! as before the flag existed (its tasks from `step_world::TaskSet::builtin`).

use anyhow::Result;
use clap::Args;
use step_pddl::{Engine, PddlScenario, ScenarioDir, Source};
use step_world::TaskSet;

/// The scenario when `--scenario` is not given.
pub const DEFAULT_SCENARIO: &str = "blocks";

/// The `--scenario` flag.
#[derive(Args, Clone, Debug, Default)]
pub struct ScenarioArg {
    /// The scenario: the name of a built-in one (a folder under the repository's
    /// scenarios/, embedded in the binary) or a scenario folder with a scenario.json
    /// (default: blocks).
    #[arg(long, value_name = "NAME|DIR")]
    pub scenario: Option<String>,
}

/// A scenario loaded for a command.
pub enum Loaded {
    /// The block world in Rust (engine `blocks`): its folder and its tasks.
    Blocks {
        /// The folder and manifest (its prompts and renderer, for the commands that
        /// render or prompt).
        #[allow(dead_code)]
        dir: Box<ScenarioDir>,
        /// The tasks.
        tasks: TaskSet,
    },
    /// A scenario of the generic engine.
    Pddl(Box<PddlScenario>),
}

impl ScenarioArg {
    /// The scenario's folder and manifest. The default is the built-in, even when the
    /// working folder has a `blocks` directory.
    pub fn dir(&self) -> Result<ScenarioDir> {
        let source = match &self.scenario {
            Some(arg) => Source::find(arg)?,
            None => Source::builtin(DEFAULT_SCENARIO).ok_or_else(|| {
                anyhow::anyhow!("the built-in scenario `{DEFAULT_SCENARIO}` is missing")
            })?,
        };
        Ok(ScenarioDir::open(source)?)
    }

    /// Load the scenario: the block world's tasks, or the whole PDDL scenario.
    pub fn load(&self) -> Result<Loaded> {
        if self.scenario.is_none() {
            let dir = self.dir()?;
            return Ok(Loaded::Blocks {
                dir: Box::new(dir),
                tasks: TaskSet::builtin()?,
            });
        }
        let dir = self.dir()?;
        Ok(match dir.manifest.engine {
            Engine::Blocks => {
                let (text, file) = dir.tasks_text()?;
                let tasks = TaskSet::from_json(&text, &file)?;
                Loaded::Blocks {
                    dir: Box::new(dir),
                    tasks,
                }
            }
            Engine::Pddl => Loaded::Pddl(Box::new(PddlScenario::load(dir)?)),
        })
    }
}
