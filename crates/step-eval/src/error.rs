//! The one error type of the evaluation layer.

/// Everything that can go wrong preparing, running or reporting an evaluation. Each
/// variant names what a user needs to act: the file, the instance, the setting.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The dataset could not be read. Transparent: the dataset error names its file, and
    /// a `dataset: {0}` message with the same error as its source printed it twice in a
    /// cause chain.
    #[error(transparent)]
    Dataset(#[from] step_sim::dataset::DatasetError),
    /// A file that cannot be read or written.
    #[error("{file}: {message}")]
    Io {
        /// The file.
        file: String,
        /// What happened.
        message: String,
    },
    /// An instance that cannot be cut at the requested completion.
    #[error("instance {instance}: {message}")]
    Instance {
        /// Its id.
        instance: String,
        /// What is wrong.
        message: String,
    },
    /// A setting that cannot work.
    #[error("config: {field}: {message}")]
    Config {
        /// The setting.
        field: String,
        /// Why.
        message: String,
    },
    /// A command-line option out of its range ([`crate::options`]): `--completion 150: ...`.
    #[error("--{flag} {value}: {message}")]
    Flag {
        /// The option, without its dashes.
        flag: String,
        /// The value given.
        value: String,
        /// What is accepted.
        message: String,
    },
    /// The run directory holds a run made with another configuration.
    #[error(
        "{run}: the run was started with another configuration ({difference}); use a new --out directory"
    )]
    ConfigMismatch {
        /// The run directory.
        run: String,
        /// What differs.
        difference: String,
    },
    /// Another `step eval` holds the run directory's lock.
    #[error(
        "{run} is in use by another `step eval` ({holder} holds its eval.lock); wait for it to finish or stop it, or use another --out directory"
    )]
    RunInUse {
        /// The run directory.
        run: String,
        /// Who holds the lock (`process PID`).
        holder: String,
    },
    /// The results database.
    #[error("results database {file}: {message}")]
    Db {
        /// The database file.
        file: String,
        /// What happened.
        message: String,
    },
    /// A plot could not be drawn.
    #[error("plot {file}: {message}")]
    Plot {
        /// The plot file.
        file: String,
        /// What happened.
        message: String,
    },
    /// A storyboard could not be drawn.
    #[error("storyboard: {message}")]
    Storyboard {
        /// What happened.
        message: String,
    },
    /// A unit's task died (a bug: units never panic by design).
    #[error("unit {unit}: {message}")]
    Runtime {
        /// The unit id, if known.
        unit: String,
        /// What happened.
        message: String,
    },
    /// A scenario folder that cannot be read (its manifest, domain, view, tasks or
    /// prompts), naming the file and the field.
    #[error(transparent)]
    ScenarioDir(#[from] step_pddl::ScenarioError),
    /// A block-world task file that cannot be read.
    #[error(transparent)]
    Tasks(#[from] step_world::WorldError),
    /// A scenario the engine cannot serve (its JSON Schema cannot be built).
    #[error("scenario `{scenario}`: {message}")]
    Scenario {
        /// The scenario's name.
        scenario: String,
        /// What is wrong.
        message: String,
    },
    /// A dataset of a scenario that is not built in, read without `--scenario DIR`.
    #[error(
        "{file}: the dataset is of scenario `{name}`, which is not built in (built in: {known}): give its folder with --scenario DIR"
    )]
    ScenarioNotBuiltIn {
        /// The dataset's `dataset.json`.
        file: String,
        /// The scenario it names.
        name: String,
        /// The built-in scenarios.
        known: String,
    },
    /// A dataset of another scenario than the one asked for.
    #[error("{file}: the dataset is of scenario `{recorded}`, but --scenario gives `{given}`")]
    ScenarioMismatch {
        /// The dataset's `dataset.json`.
        file: String,
        /// The scenario it names.
        recorded: String,
        /// The scenario asked for.
        given: String,
    },
    /// An output directory could not be prepared or put in place.
    #[error(transparent)]
    OutDir(#[from] step_sim::outdir::OutDirError),
    /// The model layer (configuration, client, cache). Transparent, like `Dataset`.
    #[error(transparent)]
    Llm(#[from] step_llm::LlmError),
    /// The planner could not be built. Transparent, like `Dataset`.
    #[error(transparent)]
    Planner(#[from] step_planner::PlannerError),
}

impl From<step_io::ReadError> for EvalError {
    fn from(e: step_io::ReadError) -> Self {
        EvalError::Io {
            file: e.file,
            message: e.reason.to_string(),
        }
    }
}

impl EvalError {
    pub(crate) fn io(file: &std::path::Path, e: impl std::fmt::Display) -> Self {
        EvalError::Io {
            file: file.display().to_string(),
            message: e.to_string(),
        }
    }

    pub(crate) fn db(file: &std::path::Path, e: impl std::fmt::Display) -> Self {
        EvalError::Db {
            file: file.display().to_string(),
            message: e.to_string(),
        }
    }
}
