//! # The dataset: recorded teleoperation instances on disk
//!
//! The paper evaluated on 495 instances from 19 operators; that dataset is not public, so
//! [`generate`] makes one of the same shape with the simulated [`crate::operators`], and
//! [`Dataset::load`] reads it — or a user's own recording in the same format — for
//! everything downstream. The format is documented in `docs/DATASET.md`:
//!
//! * `dataset.json` — the format tag, how it was made (generator, version, seed), counts,
//!   the operators with their styles, the example pool, the task list, the image size, and
//!   the scenario (absent: the block world, [`BLOCKS_SCENARIO`]; a PDDL scenario's datasets
//!   are made, read and checked by [`pddl`]);
//! * `instances.jsonl` — one instance a line: `id`, `operator`, `task`, `operator_errors`,
//!   `actions` (`A_1..A_n`), `params` (assistance parameters of each step), `states`
//!   (`S_0..S_n`: blocks, arms, poses), `possible_tasks` (`Tp_0..Tp_n`), `images`
//!   (`I_0..I_n`, paths relative to the dataset directory);
//! * `images/<id>/<k>.png` — the camera view of `S_k`.
//!
//! Conventions: `actions[i]` is `A_{i+1}` and takes `states[i]` (`S_i`) to `states[i+1]`;
//! `Tp_k` follows [`recorded_possible_tasks`]. The example pool (instances that may serve as
//! in-context examples) is a set of operators, disjoint from the evaluated instances.
//!
//! A malformed line is a [`DatasetError::Field`] naming the file, the line and the field;
//! [`check()`] goes further: it replays every step with the rules, re-reads every pose,
//! recomputes every `Tp` and decodes every image, and lists every problem it finds.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use step_world::{AssistanceParams, State, StepAction, TaskSet};

use crate::geometry::Layout;
use crate::operators::OperatorStyle;

mod check;
mod format;
mod generate;
pub mod pddl;
mod stats;

pub use check::{CheckReport, Problem, check, check_with_tasks};
pub use generate::{
    DatasetSummary, GenerateConfig, MAX_ATTEMPTS, generate, instance_id, instance_seed,
};
pub use stats::{Distribution, Stats};

/// Format tag of `dataset.json`.
pub const FORMAT: &str = "step-dataset/1";

/// Name of the dataset description file.
pub const META_FILE: &str = "dataset.json";

/// Name of the instances file.
pub const INSTANCES_FILE: &str = "instances.jsonl";

/// The rule that picks the example pool of a generated dataset, as recorded in
/// `dataset.json`.
pub const EXAMPLE_POOL_RULE: &str = "the first `example_operators` operators (op00, op01, ...) are the \
in-context example pool; every instance of every other operator is evaluated";

/// Everything that can go wrong making, reading or checking a dataset. Each variant names
/// what a user needs to find the problem: the file, the line, the field.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file or directory that cannot be read or written.
    #[error("{file}: {message}")]
    Io {
        /// The file.
        file: String,
        /// What happened.
        message: String,
    },
    /// The output directory could not be prepared or put in place.
    #[error(transparent)]
    OutDir(#[from] crate::outdir::OutDirError),
    /// A malformed record: `instances.jsonl:17: field actions[3]: ...`.
    #[error("{file}:{line}: field {field}: {message}")]
    Field {
        /// The file: its path in the dataset directory when the dataset was loaded from one
        /// (`DIR/instances.jsonl`, see [`DatasetError::in_dir`]), else its name.
        file: String,
        /// One-based line number (1 for `dataset.json` as a whole when the parser gives no
        /// line).
        line: usize,
        /// The field, with indices: `actions[3]`, `states[2].blocks`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A generation setting that cannot work.
    #[error("config: {field}: {message}")]
    Config {
        /// The setting.
        field: String,
        /// Why.
        message: String,
    },
    /// An instance that could not be generated.
    #[error("instance {index} ({task}, operator {operator}): {message}")]
    Generate {
        /// Its index.
        index: usize,
        /// Its task.
        task: String,
        /// Its operator.
        operator: String,
        /// Why.
        message: String,
    },
}

impl From<step_io::ReadError> for DatasetError {
    fn from(e: step_io::ReadError) -> Self {
        DatasetError::Io {
            file: e.file,
            message: e.reason.to_string(),
        }
    }
}

impl DatasetError {
    /// A [`DatasetError::Field`] naming its file by its path in `dir`
    /// (`runs/ds/instances.jsonl:3: ...`), so the message says which dataset is wrong.
    pub fn in_dir(self, dir: &Path) -> Self {
        match self {
            DatasetError::Field {
                file,
                line,
                field,
                message,
            } => DatasetError::Field {
                file: dir.join(file).display().to_string(),
                line,
                field,
                message,
            },
            other => other,
        }
    }

    pub(crate) fn io(file: &Path, e: impl std::fmt::Display) -> Self {
        DatasetError::Io {
            file: file.display().to_string(),
            message: e.to_string(),
        }
    }
}

/// How a generated dataset was made.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratorInfo {
    /// `step-sim`.
    pub name: String,
    /// The crate version that wrote it.
    pub version: String,
    /// The seed.
    pub seed: u64,
}

/// Counts recorded in `dataset.json` (checked against `instances.jsonl`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    /// Instances.
    pub instances: usize,
    /// Operators.
    pub operators: usize,
    /// Steps over all instances.
    pub steps: usize,
    /// Image files (0 without images).
    pub images: usize,
}

/// Instances of one task.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskCount {
    /// The task's name.
    pub name: String,
    /// How many instances build it.
    pub instances: usize,
}

/// One operator of the dataset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorInfo {
    /// Its identifier, as used in `instances.jsonl`.
    pub id: String,
    /// How it works in words (simulated operators).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// Its style parameters (simulated operators).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub style: Option<OperatorStyle>,
}

/// The in-context example pool: the instances of these operators.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExamplePool {
    /// The selection rule in words.
    pub rule: String,
    /// The operators whose instances form the pool.
    pub operators: Vec<String>,
}

/// Size of the images, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageSize {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

/// The contents of `dataset.json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetMeta {
    /// [`FORMAT`].
    pub format: String,
    /// How it was made; absent for a user's own recording.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<GeneratorInfo>,
    /// Counts; optional for a user's own recording.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counts: Option<Counts>,
    /// The tasks with their instance counts, in task-file order.
    pub tasks: Vec<TaskCount>,
    /// The operators.
    pub operators: Vec<OperatorInfo>,
    /// The example pool.
    pub example_pool: ExamplePool,
    /// Size of every image; absent when there are no images.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size: Option<ImageSize>,
    /// The scenario the dataset is of (`blocksworld`); absent means the block world
    /// ([`BLOCKS_SCENARIO`]), so datasets written before scenarios load unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario: Option<String>,
}

/// The scenario of a dataset whose `dataset.json` names none: the block world.
pub const BLOCKS_SCENARIO: &str = "blocks";

impl DatasetMeta {
    /// The scenario's name ([`BLOCKS_SCENARIO`] when `dataset.json` names none).
    pub fn scenario_name(&self) -> &str {
        self.scenario.as_deref().unwrap_or(BLOCKS_SCENARIO)
    }
}

/// The scenario a dataset directory is of, from its `dataset.json` (`scenario`, absent:
/// [`BLOCKS_SCENARIO`]), read before anything else so a command can load the scenario
/// that checks the rest.
pub fn scenario_of(dir: &Path) -> Result<String, DatasetError> {
    format::dataset_dir(dir)?;
    let text = format::read_text(dir, META_FILE, step_io::Kind::DatasetMeta)?;
    format::meta_scenario(&text).map_err(|e| e.in_dir(dir))
}

/// One recorded instance: a task built by an operator from a start layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    /// Line of `instances.jsonl` it came from (one-based).
    pub line: usize,
    /// Unique identifier.
    pub id: String,
    /// Who recorded it.
    pub operator: String,
    /// The task `T` (a name of the task set).
    pub task: String,
    /// Arm actions made only because of an operator error, if known.
    pub operator_errors: Option<u32>,
    /// `A_1..A_n`: `actions[i]` takes `states[i]` to `states[i + 1]`.
    pub actions: Vec<StepAction>,
    /// The assistance parameters of each step (inferred from the states when a line omits
    /// them).
    pub params: Vec<AssistanceParams>,
    /// `S_0..S_n`, with the arms' modes.
    pub states: Vec<State>,
    /// The physical layout of each state, when recorded.
    pub poses: Vec<Option<Layout>>,
    /// `Tp_0..Tp_n`.
    pub possible_tasks: Vec<Vec<String>>,
    /// `I_0..I_n` as paths relative to the dataset directory; empty without images.
    pub images: Vec<String>,
}

impl Instance {
    /// `n`, the number of recorded steps.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// No steps at all?
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// `S_k` for `k = 0..=n`.
    pub fn state(&self, k: usize) -> Option<&State> {
        self.states.get(k)
    }

    /// `A_k` for `k = 1..=n` (one-based, as in the paper).
    pub fn action(&self, k: usize) -> Option<&StepAction> {
        k.checked_sub(1).and_then(|i| self.actions.get(i))
    }

    /// `A_1..A_k`, the actions given at completion step `k` (clamped to `n`).
    pub fn history(&self, k: usize) -> &[StepAction] {
        self.actions.get(..k.min(self.actions.len())).unwrap_or(&[])
    }

    /// `A_{k+1}..A_n`, the actions still to come after `S_k`.
    pub fn remaining(&self, k: usize) -> &[StepAction] {
        self.actions.get(k.min(self.actions.len())..).unwrap_or(&[])
    }

    /// `Tp_k`.
    pub fn possible_tasks_at(&self, k: usize) -> Option<&[String]> {
        self.possible_tasks.get(k).map(Vec::as_slice)
    }

    /// The path of `I_k` relative to the dataset directory, if there are images.
    pub fn image(&self, k: usize) -> Option<&str> {
        self.images.get(k).map(String::as_str)
    }

    /// `S_n`.
    pub fn final_state(&self) -> Option<&State> {
        self.states.last()
    }
}

/// A loaded dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The directory it was loaded from.
    pub dir: PathBuf,
    /// `dataset.json`.
    pub meta: DatasetMeta,
    /// The tasks the instances refer to.
    pub tasks: TaskSet,
    /// The instances in file order.
    pub instances: Vec<Instance>,
}

impl Dataset {
    /// Load `dir` (its `dataset.json` and `instances.jsonl`) against the built-in tasks.
    pub fn load(dir: &Path) -> Result<Dataset, DatasetError> {
        let tasks = TaskSet::builtin().map_err(|e| DatasetError::Io {
            file: "scenarios/blocks/tasks.json".into(),
            message: e.to_string(),
        })?;
        Self::load_with_tasks(dir, tasks)
    }

    /// Load `dir` against a task set of your own.
    pub fn load_with_tasks(dir: &Path, tasks: TaskSet) -> Result<Dataset, DatasetError> {
        format::dataset_dir(dir)?;
        let meta = format::read_meta(dir, &tasks).map_err(|e| e.in_dir(dir))?;
        let text = format::read_text(dir, INSTANCES_FILE, step_io::Kind::DatasetLines)?;
        let mut instances = Vec::new();
        for (line, raw) in format::lines(&text) {
            instances.push(format::parse_instance(raw, line, &tasks).map_err(|e| e.in_dir(dir))?);
        }
        format::check_cross(&meta, &instances).map_err(|(line, field, message)| {
            DatasetError::Field {
                file: INSTANCES_FILE.into(),
                line,
                field,
                message,
            }
            .in_dir(dir)
        })?;
        Ok(Dataset {
            dir: dir.to_path_buf(),
            meta,
            tasks,
            instances,
        })
    }

    /// Is `inst` in the in-context example pool?
    pub fn is_example(&self, inst: &Instance) -> bool {
        self.meta.example_pool.operators.contains(&inst.operator)
    }

    /// The in-context example pool, in file order.
    pub fn example_pool(&self) -> impl Iterator<Item = &Instance> {
        self.instances.iter().filter(|i| self.is_example(i))
    }

    /// The evaluated instances (all but the example pool), in file order.
    pub fn evaluated(&self) -> impl Iterator<Item = &Instance> {
        self.instances.iter().filter(|i| !self.is_example(i))
    }

    /// The instance with this id.
    pub fn get(&self, id: &str) -> Option<&Instance> {
        self.instances.iter().find(|i| i.id == id)
    }

    /// The full path of `I_k` of `inst`, if the dataset has images.
    pub fn image_path(&self, inst: &Instance, k: usize) -> Option<PathBuf> {
        inst.image(k).map(|p| self.dir.join(p))
    }
}

/// Parse one line of `instances.jsonl` (`line` is its one-based number, for errors)
/// against `tasks`, as [`Dataset::load`] does: a line over
/// [`step_io::DATASET_LINE_CAP`] bytes, or a malformed one, is a
/// [`DatasetError::Field`] naming the line and the field.
pub fn parse_instance_line(
    raw: &str,
    line: usize,
    tasks: &TaskSet,
) -> Result<Instance, DatasetError> {
    format::parse_instance(raw, line, tasks)
}

/// Parse the text of `dataset.json` against `tasks`, as [`Dataset::load`] does.
pub fn parse_meta_text(text: &str, tasks: &TaskSet) -> Result<DatasetMeta, DatasetError> {
    format::parse_meta(text, tasks)
}

/// `Tp_k` as recorded: the tasks `S_k` is an intermediate state of
/// ([`TaskSet::possible_tasks`]), plus the instance's own task, in task-file order. The
/// own task is always possible: the recording is a construction of it, so every state on
/// the way is one of its intermediate states even when the strict rule says otherwise (a
/// state in the middle of an operator's error fits no structure, or fits another one).
/// The one rule used by [`generate`] and [`check()`].
pub fn recorded_possible_tasks(tasks: &TaskSet, state: &State, task: &str) -> Vec<String> {
    let strict = tasks.possible_tasks(state);
    tasks
        .names()
        .into_iter()
        .filter(|n| strict.contains(n) || tasks.get(task).is_ok_and(|t| t.name == *n))
        .map(str::to_string)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use step_world::task::flat_start;

    #[test]
    fn tp_is_the_strict_rule_or_the_instance_task() {
        let tasks = TaskSet::builtin().unwrap();
        assert_eq!(
            recorded_possible_tasks(&tasks, &flat_start(), "Bridge").len(),
            8
        );
        // A goal is an intermediate state of its own task.
        let arch = tasks.get("Arch").unwrap();
        let tp = recorded_possible_tasks(&tasks, &arch.goal, "Arch");
        assert!(tp.contains(&"Arch".to_string()), "{tp:?}");
        // Five standing blocks fit no structure: the annotator records the task.
        let mut s = flat_start();
        for b in step_world::BlockId::ALL {
            s.block_mut(b).orientation = step_world::Orientation::Stand;
        }
        assert!(tasks.possible_tasks(&s).is_empty());
        assert_eq!(recorded_possible_tasks(&tasks, &s, "Snake"), ["Snake"]);
        // One standing block fits the structures with posts, not the Tuning fork: the
        // instance's own task is added, in file order.
        let mut s = flat_start();
        s.block_mut(step_world::BlockId::ALL[0]).orientation = step_world::Orientation::Stand;
        let strict = tasks.possible_tasks(&s);
        assert!(
            !strict.contains(&"Tuning fork") && strict.contains(&"Bridge"),
            "{strict:?}"
        );
        let tp = recorded_possible_tasks(&tasks, &s, "Tuning fork");
        assert_eq!(tp.first().map(String::as_str), Some("Tuning fork"));
        assert_eq!(tp.len(), strict.len() + 1);
    }
}
