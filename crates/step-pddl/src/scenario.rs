//! Scenario directories: a scenario is a folder of data, found by name or by path.
//!
//! A scenario directory holds a manifest, `scenario.json` (format `step-scenario/1`), and
//! the files it names, by paths relative to the manifest's folder (no absolute paths, no
//! `..`: a folder is self-contained, so its embedded copy behaves like the folder):
//!
//! ```json
//! {
//!   "format": "step-scenario/1",
//!   "name": "blocksworld",
//!   "description": "The four-operator Blocksworld of the planning competitions",
//!   "engine": "pddl",
//!   "domain": "domain.pddl",
//!   "problem": "problem.pddl",
//!   "tasks": "tasks.json",
//!   "state_view": "state_view.json",
//!   "prompts": "prompts",
//!   "renderer": {"name": "stacks", "class": "block"}
//! }
//! ```
//!
//! * **`engine`**: `pddl` (this crate's generic engine: `domain` and `problem` are
//!   required) or `blocks` (the block world in Rust, `step-world`; `domain` and `problem`
//!   are not allowed, its rules are code).
//! * **`problem`**: the problem file gives the objects, the static atoms and a default
//!   start (`:init`); its `:goal`, if any, is not used (the tasks are the goals).
//! * **`tasks`**: the task file ([`crate::tasks`]); **`state_view`**: the state view
//!   ([`crate::view`]), which also declares the arms and the interchangeable objects.
//! * **`prompts`** (optional): a folder of prompt templates, read as name → text (files
//!   directly in it; hidden files skipped; a folder inside it is an error). When given,
//!   the folder must exist and hold at least one file.
//! * **`renderer`**: an object whose `name` selects a renderer; its other fields belong to
//!   that renderer and are kept as JSON ([`Renderer::fields`]).
//!
//! An unknown field, a missing one or one of the wrong type is an error naming the file
//! and the field.
//!
//! **Finding one** ([`ScenarioDir::find`]): an argument that contains a `/` or names an
//! existing directory is a folder on disk, read through `step-io`; otherwise it is the
//! name of a built-in scenario. Every directory under the workspace's `scenarios/` is
//! embedded into the crate at build time (`build.rs`, generically: a new directory is a
//! new built-in), so the binary works from any folder; files of a built-in are named
//! `scenarios/NAME/FILE` in messages.
//!
//! **Loading a PDDL scenario** ([`PddlScenario::load`]): the world (domain and problem
//! grounded), the state view, the default start, the tasks (validated against the view,
//! see [`crate::tasks`]), the prompt files and the renderer object.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{Map, Value};
use thiserror::Error;

use crate::error::{PddlError, short};
use crate::tasks::PddlTaskSet;
use crate::view::{Arm, StateView, ViewState};
use crate::world::{State, World};

/// An embedded file: its path relative to the scenario's folder, and its bytes.
pub type EmbeddedFile = (&'static str, &'static [u8]);

/// An embedded scenario: its folder's name and its files, sorted by path.
pub type EmbeddedScenario = (&'static str, &'static [EmbeddedFile]);

include!(concat!(env!("OUT_DIR"), "/builtin.rs"));

/// The manifest's file name inside a scenario directory.
pub const MANIFEST_FILE: &str = "scenario.json";

/// The manifest's format tag.
pub const SCENARIO_FORMAT: &str = "step-scenario/1";

/// Everything that can go wrong finding or loading a scenario. Every variant names the
/// file; `Field` names the field, `At` the line and column.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ScenarioError {
    /// A field of a scenario file: `scenario.json: renderer.name: missing`.
    #[error("{file}: {field}: {message}")]
    Field {
        /// The file.
        file: String,
        /// The field, with indices (`tasks[2].goal.block a.location`).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A place in a scenario file (JSON syntax).
    #[error("{file}:{line}:{column}: {message}")]
    At {
        /// The file.
        file: String,
        /// One-based line.
        line: u32,
        /// One-based column.
        column: u32,
        /// What was expected.
        message: String,
    },
    /// A file that cannot be read.
    #[error("{file}: {message}")]
    Io {
        /// The file.
        file: String,
        /// What happened.
        message: String,
    },
    /// A name that is neither a directory nor a built-in scenario.
    #[error(
        "scenario `{}`: no such directory, and no built-in scenario of that name (built in: {known})",
        short(.name)
    )]
    Unknown {
        /// The name as given.
        name: String,
        /// The built-in names, comma-separated.
        known: String,
    },
    /// A task name that is not in the task file.
    #[error("unknown task `{}` (the tasks: {known})", short(.name))]
    UnknownTask {
        /// The name as given.
        name: String,
        /// The task names, comma-separated.
        known: String,
    },
    /// The domain, problem or state view (these name their file themselves).
    #[error(transparent)]
    Pddl(#[from] PddlError),
}

impl ScenarioError {
    pub(crate) fn field(
        file: &str,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> ScenarioError {
        ScenarioError::Field {
            file: file.to_string(),
            field: field.into(),
            message: message.into(),
        }
    }

    pub(crate) fn json(file: &str, e: &serde_json::Error) -> ScenarioError {
        ScenarioError::At {
            file: file.to_string(),
            line: e.line() as u32,
            column: e.column() as u32,
            message: e.to_string(),
        }
    }
}

/// Where a scenario's files come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// A built-in scenario, embedded at build time from `scenarios/NAME/`.
    Builtin {
        /// Its directory name.
        name: String,
        /// Its files: (path relative to the folder, bytes), sorted.
        files: &'static [EmbeddedFile],
    },
    /// A folder on disk.
    Dir(PathBuf),
}

impl Source {
    /// The names of the built-in scenarios, sorted.
    pub fn builtin_names() -> Vec<&'static str> {
        BUILTIN.iter().map(|(n, _)| *n).collect()
    }

    /// The built-in scenario called `name`.
    pub fn builtin(name: &str) -> Option<Source> {
        BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, files)| Source::Builtin {
                name: (*n).to_string(),
                files,
            })
    }

    /// `NAME|DIR`: a folder when `arg` contains a `/` or is an existing directory (or is
    /// a folder's `scenario.json`), else a built-in name.
    pub fn find(arg: &str) -> Result<Source, ScenarioError> {
        let path = Path::new(arg);
        // The manifest itself names its folder.
        if path.is_file() && path.file_name().is_some_and(|n| n == MANIFEST_FILE) {
            let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
            return Ok(Source::Dir(dir.unwrap_or(Path::new(".")).to_path_buf()));
        }
        if arg.contains('/') || arg.contains(std::path::MAIN_SEPARATOR) || path.is_dir() {
            return Ok(Source::Dir(path.to_path_buf()));
        }
        Source::builtin(arg).ok_or_else(|| ScenarioError::Unknown {
            name: arg.to_string(),
            known: Source::builtin_names().join(", "),
        })
    }

    /// How a file of the scenario is named in messages: `scenarios/NAME/FILE` for a
    /// built-in, the path on disk otherwise.
    pub fn shown(&self, rel: &str) -> String {
        match self {
            Source::Builtin { name, .. } => format!("scenarios/{name}/{rel}"),
            Source::Dir(dir) => dir.join(rel).display().to_string(),
        }
    }

    /// The bytes of the file at `rel` (relative to the scenario's folder).
    pub fn read_bytes(&self, rel: &str, kind: step_io::Kind) -> Result<Vec<u8>, ScenarioError> {
        match self {
            Source::Builtin { files, .. } => files
                .iter()
                .find(|(p, _)| *p == rel)
                .map(|(_, b)| b.to_vec())
                .ok_or_else(|| ScenarioError::Io {
                    file: self.shown(rel),
                    message: "no such file in the built-in scenario".into(),
                }),
            Source::Dir(dir) => step_io::read_bytes(&dir.join(rel), kind).map_err(io_err),
        }
    }

    /// The text of the file at `rel`: UTF-8, a byte-order mark dropped.
    pub fn read_text(&self, rel: &str, kind: step_io::Kind) -> Result<String, ScenarioError> {
        match self {
            Source::Builtin { .. } => {
                let bytes = self.read_bytes(rel, kind)?;
                step_io::text_from_bytes(bytes, Path::new(&self.shown(rel))).map_err(io_err)
            }
            Source::Dir(dir) => step_io::read_text(&dir.join(rel), kind).map_err(io_err),
        }
    }

    /// The names of the files directly in folder `rel` (hidden ones skipped), sorted; a
    /// folder inside it is an error. `None`: the folder does not exist.
    pub fn list(&self, rel: &str) -> Result<Option<Vec<String>>, ScenarioError> {
        match self {
            Source::Builtin { files, .. } => {
                let prefix = format!("{rel}/");
                let mut out = Vec::new();
                for (p, _) in files.iter() {
                    let Some(rest) = p.strip_prefix(&prefix) else {
                        continue;
                    };
                    if let Some((sub, _)) = rest.split_once('/') {
                        return Err(nested(&self.shown(&format!("{rel}/{sub}"))));
                    }
                    out.push(rest.to_string());
                }
                Ok(if out.is_empty() { None } else { Some(out) })
            }
            Source::Dir(dir) => {
                let path = dir.join(rel);
                if !path.is_dir() {
                    return Ok(None);
                }
                let entries = std::fs::read_dir(&path).map_err(|e| ScenarioError::Io {
                    file: path.display().to_string(),
                    message: e.to_string(),
                })?;
                let mut out = Vec::new();
                for e in entries {
                    let e = e.map_err(|e| ScenarioError::Io {
                        file: path.display().to_string(),
                        message: e.to_string(),
                    })?;
                    let name = e.file_name().to_string_lossy().into_owned();
                    if name.starts_with('.') {
                        continue;
                    }
                    if e.path().is_dir() {
                        return Err(nested(&e.path().display().to_string()));
                    }
                    out.push(name);
                }
                out.sort();
                Ok(Some(out))
            }
        }
    }
}

fn nested(shown: &str) -> ScenarioError {
    ScenarioError::Io {
        file: shown.to_string(),
        message: "a folder inside the prompts folder is not read (put templates directly in it)"
            .into(),
    }
}

fn io_err(e: step_io::ReadError) -> ScenarioError {
    ScenarioError::Io {
        file: e.file,
        message: e.reason.to_string(),
    }
}

/// Which implementation of the world a scenario uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// This crate's generic engine, from a PDDL domain and problem.
    Pddl,
    /// The block world in Rust (`step-world`).
    Blocks,
}

impl Engine {
    /// The manifest's word for it.
    pub fn as_str(self) -> &'static str {
        match self {
            Engine::Pddl => "pddl",
            Engine::Blocks => "blocks",
        }
    }
}

/// The renderer a scenario selects: its `name`, and its other fields, which belong to
/// that renderer.
#[derive(Debug, Clone, PartialEq)]
pub struct Renderer {
    /// Which renderer (`blocks`, `stacks`).
    pub name: String,
    /// The renderer's own fields (everything but `name`).
    pub fields: Map<String, Value>,
}

/// Where a generated dataset's instances start (`scenario.json`'s `starts`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Starts {
    /// Every instance starts at the problem's `:init`, the workstation the prompts
    /// describe (as the paper's cell starts from one known layout): the action log then
    /// implies the state, and the hidden part of a state is recovered from it.
    #[default]
    Init,
    /// Each instance starts from a seeded random walk from `:init` (more varied starts;
    /// the action log alone no longer implies the state, so a model must read it from
    /// the image).
    Scrambled,
}

impl Starts {
    /// The manifest's word for it.
    pub fn as_str(self) -> &'static str {
        match self {
            Starts::Init => "init",
            Starts::Scrambled => "scrambled",
        }
    }
}

/// A checked `scenario.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifest {
    /// The manifest's file as messages name it.
    pub file: String,
    /// The scenario's name.
    pub name: String,
    /// One line about it.
    pub description: String,
    /// Its engine.
    pub engine: Engine,
    /// The domain file (engine `pddl`).
    pub domain: Option<String>,
    /// The problem file (engine `pddl`): objects, static atoms, default start.
    pub problem: Option<String>,
    /// The task file.
    pub tasks: String,
    /// The state view file.
    pub state_view: String,
    /// The prompts folder, if any.
    pub prompts: Option<String>,
    /// The renderer.
    pub renderer: Renderer,
    /// Where generated instances start (engine `pddl`).
    pub starts: Starts,
}

const MANIFEST_FIELDS: [&str; 12] = [
    "format",
    "name",
    "description",
    "engine",
    "domain",
    "problem",
    "tasks",
    "state_view",
    "prompts",
    "renderer",
    "starts",
    "$comment",
];

impl Manifest {
    /// Read and check a manifest's text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Manifest, ScenarioError> {
        let v: Value = serde_json::from_str(text).map_err(|e| ScenarioError::json(file, &e))?;
        let obj = v
            .as_object()
            .ok_or_else(|| ScenarioError::field(file, "-", "expected a JSON object"))?;
        if let Some(k) = obj.keys().find(|k| !MANIFEST_FIELDS.contains(&k.as_str())) {
            return Err(ScenarioError::field(
                file,
                short(k),
                format!(
                    "unknown field (expected {})",
                    MANIFEST_FIELDS[..11].join(", ")
                ),
            ));
        }
        let string = |key: &str| -> Result<Option<String>, ScenarioError> {
            match obj.get(key) {
                None => Ok(None),
                Some(Value::String(s)) => Ok(Some(s.clone())),
                Some(_) => Err(ScenarioError::field(file, key, "expected a string")),
            }
        };
        let required = |key: &str| -> Result<String, ScenarioError> {
            string(key)?.ok_or_else(|| ScenarioError::field(file, key, "missing"))
        };
        let path = |key: &str, p: Option<String>| -> Result<Option<String>, ScenarioError> {
            p.map(|p| relative(&p).map_err(|m| ScenarioError::field(file, key, m)))
                .transpose()
        };
        let format = required("format")?;
        if format != SCENARIO_FORMAT {
            return Err(ScenarioError::field(
                file,
                "format",
                format!("`{}` is not `{SCENARIO_FORMAT}`", short(&format)),
            ));
        }
        let name = required("name")?;
        if name.trim().is_empty() {
            return Err(ScenarioError::field(file, "name", "empty"));
        }
        let description = required("description")?;
        let engine = match required("engine")?.as_str() {
            "pddl" => Engine::Pddl,
            "blocks" => Engine::Blocks,
            other => {
                return Err(ScenarioError::field(
                    file,
                    "engine",
                    format!("`{}` is neither `pddl` nor `blocks`", short(other)),
                ));
            }
        };
        let domain = path("domain", string("domain")?)?;
        let problem = path("problem", string("problem")?)?;
        match engine {
            Engine::Pddl => {
                for (key, v) in [("domain", &domain), ("problem", &problem)] {
                    if v.is_none() {
                        return Err(ScenarioError::field(
                            file,
                            key,
                            "missing (engine `pddl` needs a domain and a problem)",
                        ));
                    }
                }
            }
            Engine::Blocks => {
                for (key, v) in [("domain", &domain), ("problem", &problem)] {
                    if v.is_some() {
                        return Err(ScenarioError::field(
                            file,
                            key,
                            "only for engine `pddl` (the block world's rules are built in)",
                        ));
                    }
                }
            }
        }
        let tasks = path("tasks", Some(required("tasks")?))?.unwrap_or_default();
        let state_view = path("state_view", Some(required("state_view")?))?.unwrap_or_default();
        let prompts = path("prompts", string("prompts")?)?;
        let renderer = match obj.get("renderer") {
            None => return Err(ScenarioError::field(file, "renderer", "missing")),
            Some(Value::Object(r)) => {
                let name = match r.get("name") {
                    Some(Value::String(s)) if !s.trim().is_empty() => s.clone(),
                    Some(_) => {
                        return Err(ScenarioError::field(
                            file,
                            "renderer.name",
                            "expected a renderer's name",
                        ));
                    }
                    None => return Err(ScenarioError::field(file, "renderer.name", "missing")),
                };
                let mut fields = r.clone();
                fields.remove("name");
                Renderer { name, fields }
            }
            Some(_) => {
                return Err(ScenarioError::field(
                    file,
                    "renderer",
                    "expected an object with a `name`",
                ));
            }
        };
        let starts = match string("starts")?.as_deref() {
            None | Some("init") => Starts::Init,
            Some("scrambled") => Starts::Scrambled,
            Some(other) => {
                return Err(ScenarioError::field(
                    file,
                    "starts",
                    format!("`{}` is neither `init` nor `scrambled`", short(other)),
                ));
            }
        };
        Ok(Manifest {
            starts,
            file: file.to_string(),
            name,
            description,
            engine,
            domain,
            problem,
            tasks,
            state_view,
            prompts,
            renderer,
        })
    }
}

/// A path relative to the scenario's folder, `/`-separated, without `.` parts.
fn relative(p: &str) -> Result<String, String> {
    if p.starts_with('/') || p.starts_with('\\') || p.contains(':') {
        return Err(format!(
            "`{}`: a path relative to the scenario's folder",
            short(p)
        ));
    }
    let mut parts = Vec::new();
    for part in p.split(['/', '\\']) {
        match part {
            "" | "." => {}
            ".." => {
                return Err(format!(
                    "`{}`: `..` is not allowed (a scenario's folder is self-contained)",
                    short(p)
                ));
            }
            x => parts.push(x),
        }
    }
    if parts.is_empty() {
        return Err("an empty path".into());
    }
    Ok(parts.join("/"))
}

/// A scenario's folder and its checked manifest.
#[derive(Debug, Clone)]
pub struct ScenarioDir {
    /// Where its files come from.
    pub source: Source,
    /// Its manifest.
    pub manifest: Manifest,
}

impl ScenarioDir {
    /// Open `NAME|DIR` (see [`Source::find`]) and read its manifest.
    pub fn find(arg: &str) -> Result<ScenarioDir, ScenarioError> {
        ScenarioDir::open(Source::find(arg)?)
    }

    /// Read the manifest of `source`.
    pub fn open(source: Source) -> Result<ScenarioDir, ScenarioError> {
        let text = source.read_text(MANIFEST_FILE, step_io::Kind::Scenario)?;
        let manifest = Manifest::parse(&text, &source.shown(MANIFEST_FILE))?;
        Ok(ScenarioDir { source, manifest })
    }

    /// How a file of the scenario is named in messages.
    pub fn shown(&self, rel: &str) -> String {
        self.source.shown(rel)
    }

    /// The text of a scenario file (a data file: task file, state view).
    pub fn read_text(&self, rel: &str) -> Result<String, ScenarioError> {
        self.source.read_text(rel, step_io::Kind::Scenario)
    }

    /// The task file's text and its name in messages.
    pub fn tasks_text(&self) -> Result<(String, String), ScenarioError> {
        let rel = &self.manifest.tasks;
        Ok((self.read_text(rel)?, self.shown(rel)))
    }

    /// The prompt templates, file name → text (empty without a `prompts` field).
    pub fn prompts(&self) -> Result<BTreeMap<String, String>, ScenarioError> {
        let mut out = BTreeMap::new();
        let Some(folder) = &self.manifest.prompts else {
            return Ok(out);
        };
        let names = self.source.list(folder)?.ok_or_else(|| {
            ScenarioError::field(
                &self.manifest.file,
                "prompts",
                format!("`{}`: no such folder, or an empty one", short(folder)),
            )
        })?;
        if names.is_empty() {
            return Err(ScenarioError::field(
                &self.manifest.file,
                "prompts",
                format!("`{}` holds no template", short(folder)),
            ));
        }
        for name in names {
            let rel = format!("{folder}/{name}");
            let text = self.source.read_text(&rel, step_io::Kind::Template)?;
            out.insert(name, text);
        }
        Ok(out)
    }
}

/// A loaded scenario of the generic engine.
#[derive(Debug, Clone)]
pub struct PddlScenario {
    /// Its folder and manifest.
    pub dir: ScenarioDir,
    /// The grounded domain and problem.
    pub world: World,
    /// The state view (with the arms and the interchangeable objects).
    pub view: StateView,
    /// The default start: the problem's `:init`.
    pub start: State,
    /// The default start as the view shows it.
    pub start_view: ViewState,
    /// The tasks, validated.
    pub tasks: PddlTaskSet,
    /// The prompt templates, file name → text.
    pub prompts: BTreeMap<String, String>,
}

impl PddlScenario {
    /// Find `NAME|DIR` and load it; it must be a `pddl` scenario.
    pub fn find(arg: &str) -> Result<PddlScenario, ScenarioError> {
        PddlScenario::load(ScenarioDir::find(arg)?)
    }

    /// Load the scenario of `dir`: ground its domain and problem, read its view and its
    /// tasks (validated), its prompts.
    pub fn load(dir: ScenarioDir) -> Result<PddlScenario, ScenarioError> {
        let m = &dir.manifest;
        if m.engine != Engine::Pddl {
            return Err(ScenarioError::field(
                &m.file,
                "engine",
                format!("`{}`, not `pddl`", m.engine.as_str()),
            ));
        }
        let (Some(domain), Some(problem)) = (&m.domain, &m.problem) else {
            return Err(ScenarioError::field(
                &m.file,
                "domain",
                "engine `pddl` needs a domain and a problem",
            ));
        };
        let domain_text = dir.source.read_text(domain, step_io::Kind::Pddl)?;
        let problem_text = dir.source.read_text(problem, step_io::Kind::Pddl)?;
        let world = World::parse(
            &domain_text,
            &dir.shown(domain),
            &problem_text,
            &dir.shown(problem),
        )?;
        let view_file = dir.shown(&m.state_view);
        let view = StateView::parse(&dir.read_text(&m.state_view)?, &view_file, &world)?;
        let start = world.initial_state().clone();
        let problem_file = dir.shown(problem);
        let start_view = view.of_state(&world, &start).map_err(|e| {
            ScenarioError::field(
                &problem_file,
                ":init",
                format!("the view cannot show the start: {e}"),
            )
        })?;
        let back = view.to_state(&world, &start_view).map_err(|e| {
            ScenarioError::field(
                &problem_file,
                ":init",
                format!("the start is not a legal state of the view: {e}"),
            )
        })?;
        if back != start {
            return Err(ScenarioError::field(
                &problem_file,
                ":init",
                format!(
                    "the start does not read back through the view: it lists {}, its view values make {}",
                    short(&world.state_text(&start)),
                    short(&world.state_text(&back))
                ),
            ));
        }
        let (tasks_text, tasks_file) = dir.tasks_text()?;
        let tasks = PddlTaskSet::parse(&tasks_text, &tasks_file, &world, &view, &start_view)?;
        if tasks.scenario != m.name {
            return Err(ScenarioError::field(
                &tasks_file,
                "scenario",
                format!(
                    "`{}`, but the manifest names the scenario `{}`",
                    short(&tasks.scenario),
                    short(&m.name)
                ),
            ));
        }
        let prompts = dir.prompts()?;
        Ok(PddlScenario {
            dir,
            world,
            view,
            start,
            start_view,
            tasks,
            prompts,
        })
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.dir.manifest
    }

    /// The renderer object.
    pub fn renderer(&self) -> &Renderer {
        &self.dir.manifest.renderer
    }

    /// The arms, in step order.
    pub fn arms(&self) -> &[Arm] {
        &self.view.arms
    }

    /// A state from its JSON in the view's form: the visible objects are required; the
    /// hidden ones (the arms' modes) are read when all are given, else taken from the
    /// default start. Checked legal (it reads back as given).
    pub fn state_from_json(&self, json: &Value) -> Result<(State, ViewState), PddlError> {
        let hidden_keys: Vec<String> = self
            .view
            .keys(true)
            .into_iter()
            .filter(|k| !self.view.keys(false).contains(k))
            .collect();
        let all_hidden = !hidden_keys.is_empty()
            && json
                .as_object()
                .is_some_and(|o| hidden_keys.iter().all(|k| o.contains_key(k)));
        let mut v = self.view.read_json(&self.world, json, all_hidden)?;
        if !all_hidden {
            for (slot, start) in v.values.iter_mut().zip(&self.start_view.values) {
                if slot.is_none() {
                    slot.clone_from(start);
                }
            }
        }
        let s = self.view.to_state(&self.world, &v)?;
        let shown = self.view.of_state(&self.world, &s)?;
        Ok((s, shown))
    }
}

impl PddlScenario {
    /// The scenario's own domain file, as written.
    pub fn domain_text(&self) -> Result<String, ScenarioError> {
        let rel = self.dir.manifest.domain.as_deref().unwrap_or("domain.pddl");
        self.dir.source.read_text(rel, step_io::Kind::Pddl)
    }

    /// A PDDL problem for `task` from `start`: the scenario's objects, its static atoms
    /// and `start`'s atoms as `:init`, and the task's goal as the task file writes it (the
    /// atoms its values assert). With interchangeable objects, any relabeling of that goal
    /// also completes the task; a classical planner given this file plans to this one.
    pub fn problem_text(&self, start: &State, task: &crate::tasks::PddlTask) -> String {
        let world = &self.world;
        let domain = world.domain();
        let problem = world.problem();
        let mut out = String::new();
        out.push_str(&format!(
            ";; Task `{}`: {}\n;; The goal as the task file writes it; any relabeling of the interchangeable\n;; objects completes the task too.\n",
            task.name, task.description
        ));
        out.push_str(&format!(
            "(define (problem {})\n  (:domain {})\n",
            slug(&task.name),
            domain.name
        ));
        let objects: Vec<&crate::domain::ObjectDef> = problem
            .objects
            .iter()
            .skip(domain.constants.len())
            .collect();
        if !objects.is_empty() {
            out.push_str("  (:objects");
            let typed = domain.has(":typing");
            let mut i = 0;
            while let Some(first) = objects.get(i) {
                let mut j = i;
                while objects.get(j).is_some_and(|o| o.ty == first.ty) {
                    out.push(' ');
                    out.push_str(objects.get(j).map(|o| o.name.as_str()).unwrap_or(""));
                    j += 1;
                }
                if typed {
                    out.push_str(" - ");
                    out.push_str(domain.type_name(first.ty));
                }
                i = j;
            }
            out.push_str(")\n");
        }
        out.push_str("  (:init");
        for (pred, args) in &problem.init {
            if world.is_fluent(*pred) {
                continue;
            }
            let f = crate::world::Fact {
                pred: *pred,
                args: args
                    .iter()
                    .map(|a| crate::world::ObjectId(*a as u32))
                    .collect(),
            };
            out.push_str("\n    ");
            out.push_str(&world.fact_text(&f));
        }
        for a in start.atoms() {
            out.push_str("\n    ");
            out.push_str(&world.atom_text(a));
        }
        out.push_str(")\n  (:goal (and");
        if let Some(goal) = task.view_goal.core_states().first() {
            for a in goal.atoms() {
                out.push(' ');
                out.push_str(&world.atom_text(a));
            }
        }
        out.push_str(")))\n");
        out
    }
}

/// A name as a PDDL name: lower case, words joined by `-`.
pub fn slug(name: &str) -> String {
    let words: Vec<String> = crate::pattern::tokens(name)
        .into_iter()
        .filter(|w| w.chars().all(char::is_alphanumeric))
        .collect();
    match words.first() {
        None => "task".into(),
        Some(w) if w.starts_with(|c: char| c.is_ascii_digit()) => {
            format!("task-{}", words.join("-"))
        }
        Some(_) => words.join("-"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_paths_are_normalised_and_confined() {
        assert_eq!(relative("./a/./b.json").unwrap(), "a/b.json");
        assert!(relative("/etc/passwd").is_err());
        assert!(relative("../x").unwrap_err().contains(".."));
        assert!(relative("a/../../x").is_err());
        assert!(relative("").is_err());
        assert!(relative("C:/x").is_err());
    }

    fn manifest(edit: impl FnOnce(&mut Map<String, Value>)) -> Result<Manifest, ScenarioError> {
        let mut v = serde_json::json!({
            "format": SCENARIO_FORMAT,
            "name": "x",
            "description": "d",
            "engine": "pddl",
            "domain": "domain.pddl",
            "problem": "problem.pddl",
            "tasks": "tasks.json",
            "state_view": "state_view.json",
            "renderer": {"name": "stacks", "class": "block"}
        });
        if let Some(o) = v.as_object_mut() {
            edit(o);
        }
        Manifest::parse(&v.to_string(), "m/scenario.json")
    }

    #[test]
    fn a_manifest_names_the_file_and_field_of_its_errors() {
        let m = manifest(|_| {}).unwrap();
        assert_eq!(m.renderer.name, "stacks");
        assert_eq!(m.renderer.fields.get("class"), Some(&Value::from("block")));
        assert_eq!(m.prompts, None);
        type Edit = Box<dyn FnOnce(&mut Map<String, Value>)>;
        let cases: Vec<(Edit, &str)> = vec![
            (
                Box::new(|o| {
                    o.insert("colour".into(), "red".into());
                }),
                "m/scenario.json: colour: unknown field",
            ),
            (
                Box::new(|o| {
                    o.remove("tasks");
                }),
                "m/scenario.json: tasks: missing",
            ),
            (
                Box::new(|o| {
                    o.insert("engine".into(), "prolog".into());
                }),
                "m/scenario.json: engine: `prolog`",
            ),
            (
                Box::new(|o| {
                    o.remove("domain");
                }),
                "m/scenario.json: domain: missing",
            ),
            (
                Box::new(|o| {
                    o.insert("engine".into(), "blocks".into());
                }),
                "m/scenario.json: domain: only for engine `pddl`",
            ),
            (
                Box::new(|o| {
                    o.insert("renderer".into(), serde_json::json!({"class": "x"}));
                }),
                "m/scenario.json: renderer.name: missing",
            ),
            (
                Box::new(|o| {
                    o.insert("state_view".into(), 3.into());
                }),
                "m/scenario.json: state_view: expected a string",
            ),
            (
                Box::new(|o| {
                    o.insert("problem".into(), "../p.pddl".into());
                }),
                "m/scenario.json: problem: `../p.pddl`",
            ),
            (
                Box::new(|o| {
                    o.insert("format".into(), "step-scenario/2".into());
                }),
                "m/scenario.json: format:",
            ),
        ];
        for (edit, want) in cases {
            let e = manifest(edit).unwrap_err().to_string();
            assert!(e.starts_with(want), "{e}\nwanted {want}");
        }
        let e = Manifest::parse("{\n  \"name\": \n}", "s.json")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("s.json:3:"), "{e}");
    }

    #[test]
    fn an_unknown_name_lists_the_built_in_ones() {
        let e = Source::find("no-such-scenario").unwrap_err().to_string();
        assert!(
            e.contains("no-such-scenario") && e.contains("blocks"),
            "{e}"
        );
        assert!(matches!(Source::find("./no/such/dir"), Ok(Source::Dir(_))));
    }
}
