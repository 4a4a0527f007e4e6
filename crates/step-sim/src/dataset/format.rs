//! The on-disk records and their strict, field-naming parser.
//!
//! Lines are parsed as JSON values first and then field by field, so an error names the
//! exact field (`actions[3]`, `states[2].blocks`) rather than a serde column.

use std::collections::BTreeSet;
use std::path::Path;

use serde::Serialize;
use serde_json::{Map, Value};
use step_world::rules::outcomes;
use step_world::{Arms, AssistanceParams, State, StepAction, TaskSet};

use super::{DatasetError, DatasetMeta, FORMAT, INSTANCES_FILE, Instance, META_FILE};
use crate::geometry::Layout;

/// One state as written: the SPEC's block JSON, the arms, the poses.
#[derive(Debug, Serialize)]
pub(crate) struct StateOut<'a> {
    pub blocks: &'a State,
    pub arms: &'a Arms,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub poses: Option<&'a Layout>,
}

/// One line of `instances.jsonl` as written.
#[derive(Debug, Serialize)]
pub(crate) struct InstanceOut<'a> {
    pub id: &'a str,
    pub operator: &'a str,
    pub task: &'a str,
    pub operator_errors: Option<u32>,
    pub actions: &'a [StepAction],
    pub params: &'a [AssistanceParams],
    pub states: Vec<StateOut<'a>>,
    pub possible_tasks: &'a [Vec<String>],
    pub images: &'a [String],
}

impl<'a> InstanceOut<'a> {
    pub fn from_instance(i: &'a Instance) -> Self {
        InstanceOut {
            id: &i.id,
            operator: &i.operator,
            task: &i.task,
            operator_errors: i.operator_errors,
            actions: &i.actions,
            params: &i.params,
            states: i
                .states
                .iter()
                .enumerate()
                .map(|(k, s)| StateOut {
                    blocks: s,
                    arms: &s.arms,
                    poses: i.poses.get(k).and_then(Option::as_ref),
                })
                .collect(),
            possible_tasks: &i.possible_tasks,
            images: &i.images,
        }
    }
}

/// A text file of the dataset in `dir`, through `step_io` (a regular file inside `dir`,
/// at most `kind`'s cap, a BOM dropped, bad UTF-8 named by its line).
pub(crate) fn read_text(
    dir: &Path,
    name: &str,
    kind: step_io::Kind,
) -> Result<String, DatasetError> {
    step_io::read_text_in(dir, &dir.join(name), kind).map_err(DatasetError::from)
}

/// `dir` is a directory, or the error says what it is.
pub(crate) fn dataset_dir(dir: &Path) -> Result<(), DatasetError> {
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => Err(DatasetError::io(dir, "not a directory")),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            Err(DatasetError::io(dir, "no such directory"))
        }
        Err(e) => Err(DatasetError::io(dir, e)),
    }
}

/// Non-empty lines with their one-based numbers.
pub(crate) fn lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty())
}

fn known_task(tasks: &TaskSet, name: &str) -> Result<String, String> {
    tasks
        .get(name)
        .map(|t| t.name.clone())
        .map_err(|e| e.to_string())
}

/// Read and validate `dataset.json`.
pub(crate) fn read_meta(dir: &Path, tasks: &TaskSet) -> Result<DatasetMeta, DatasetError> {
    let text = read_text(dir, META_FILE, step_io::Kind::DatasetMeta)?;
    parse_meta(&text, tasks)
}

/// The fields of `dataset.json`.
const META_FIELDS: [&str; 8] = [
    "format",
    "generator",
    "counts",
    "tasks",
    "operators",
    "example_pool",
    "image_size",
    "scenario",
];

/// The `scenario` field of a `dataset.json` text ([`super::BLOCKS_SCENARIO`] when absent).
pub(crate) fn meta_scenario(text: &str) -> Result<String, DatasetError> {
    let value: Value = serde_json::from_str(text).map_err(|e| DatasetError::Field {
        file: META_FILE.into(),
        line: e.line(),
        field: "-".into(),
        message: e.to_string(),
    })?;
    let obj = value.as_object().ok_or_else(|| DatasetError::Field {
        file: META_FILE.into(),
        line: 1,
        field: "-".into(),
        message: "dataset.json must be a JSON object".into(),
    })?;
    Ok(meta_field::<String>(obj, "scenario")?.unwrap_or_else(|| super::BLOCKS_SCENARIO.into()))
}

/// One top-level field of `dataset.json`, typed; `None` when absent or null.
fn meta_field<T: serde::de::DeserializeOwned>(
    obj: &Map<String, Value>,
    name: &str,
) -> Result<Option<T>, DatasetError> {
    match get(obj, name) {
        None => Ok(None),
        Some(v) => serde_json::from_value(v.clone())
            .map(Some)
            .map_err(|e| DatasetError::Field {
                file: META_FILE.into(),
                line: 1,
                field: name.into(),
                message: e.to_string(),
            }),
    }
}

/// Parse and validate `dataset.json` field by field, so a bad value names its field. Task
/// names are matched ignoring case and spacing and stored as the task set spells them.
pub(crate) fn parse_meta(text: &str, tasks: &TaskSet) -> Result<DatasetMeta, DatasetError> {
    parse_meta_of(text, super::BLOCKS_SCENARIO, &|name| {
        known_task(tasks, name)
    })
}

/// [`parse_meta`] for any scenario: `scenario` is the one the dataset must be of, `task`
/// resolves a task name to its spelling in the scenario's task file.
pub(crate) fn parse_meta_of(
    text: &str,
    scenario: &str,
    task: &dyn Fn(&str) -> Result<String, String>,
) -> Result<DatasetMeta, DatasetError> {
    let err = |line: usize, field: &str, message: String| DatasetError::Field {
        file: META_FILE.into(),
        line,
        field: field.into(),
        message,
    };
    let value: Value = serde_json::from_str(text).map_err(|e| err(e.line(), "-", e.to_string()))?;
    let obj = value
        .as_object()
        .ok_or_else(|| err(1, "-", "dataset.json must be a JSON object".into()))?;
    if let Some(key) = obj.keys().find(|k| !META_FIELDS.contains(&k.as_str())) {
        return Err(err(
            1,
            key,
            format!("unknown field (known: {})", META_FIELDS.join(", ")),
        ));
    }
    let required = |name: &str| err(1, name, "missing".into());
    let format: String = meta_field(obj, "format")?
        .ok_or_else(|| err(1, "format", format!("missing; expected \"{FORMAT}\"")))?;
    if format != FORMAT {
        return Err(err(1, "format", format!("`{format}` is not `{FORMAT}`")));
    }
    let meta = DatasetMeta {
        format,
        generator: meta_field(obj, "generator")?,
        counts: meta_field(obj, "counts")?,
        tasks: meta_field(obj, "tasks")?.ok_or_else(|| required("tasks"))?,
        operators: meta_field(obj, "operators")?.ok_or_else(|| required("operators"))?,
        example_pool: meta_field(obj, "example_pool")?.ok_or_else(|| required("example_pool"))?,
        image_size: meta_field(obj, "image_size")?,
        scenario: meta_field(obj, "scenario")?,
    };
    let mut meta = meta;
    if meta.scenario_name() != scenario {
        return Err(err(
            1,
            "scenario",
            format!(
                "the dataset is of scenario `{}`, not `{scenario}` (read it with `--scenario {}`)",
                meta.scenario_name(),
                meta.scenario_name()
            ),
        ));
    }
    for (i, t) in meta.tasks.iter_mut().enumerate() {
        t.name = task(&t.name).map_err(|m| err(1, &format!("tasks[{i}].name"), m))?;
    }
    let mut ids = BTreeSet::new();
    for (i, o) in meta.operators.iter().enumerate() {
        if o.id.trim().is_empty() {
            return Err(err(
                1,
                &format!("operators[{i}].id"),
                "empty operator id".into(),
            ));
        }
        if !ids.insert(o.id.as_str()) {
            return Err(err(
                1,
                &format!("operators[{i}].id"),
                format!("operator `{}` appears twice", o.id),
            ));
        }
    }
    for (i, o) in meta.example_pool.operators.iter().enumerate() {
        if !ids.contains(o.as_str()) {
            return Err(err(
                1,
                &format!("example_pool.operators[{i}]"),
                format!("`{o}` is not one of the operators"),
            ));
        }
    }
    Ok(meta)
}

/// What is wrong where inside one line: `(field, message)`.
type FieldError = (String, String);

fn fe(field: impl Into<String>, message: impl Into<String>) -> FieldError {
    // A parser's message may echo a key or value with a line break in it (serde's
    // "unknown field `\n`"): escaped, so the error stays one line.
    let message: String = message.into();
    (
        field.into(),
        step_world::text::visible(&message).into_owned(),
    )
}

const INSTANCE_FIELDS: [&str; 9] = [
    "id",
    "operator",
    "task",
    "operator_errors",
    "actions",
    "params",
    "states",
    "possible_tasks",
    "images",
];

fn get<'a>(obj: &'a Map<String, Value>, name: &str) -> Option<&'a Value> {
    obj.get(name).filter(|v| !v.is_null())
}

fn string_field(obj: &Map<String, Value>, name: &str) -> Result<String, FieldError> {
    match get(obj, name) {
        Some(Value::String(s)) if !s.trim().is_empty() => Ok(s.clone()),
        Some(Value::String(_)) => Err(fe(name, "must not be empty")),
        Some(other) => Err(fe(name, format!("expected a string, found `{other}`"))),
        None => Err(fe(name, "missing")),
    }
}

fn array_field<'a>(
    obj: &'a Map<String, Value>,
    name: &str,
) -> Result<Option<&'a Vec<Value>>, FieldError> {
    match get(obj, name) {
        None => Ok(None),
        Some(Value::Array(a)) => Ok(Some(a)),
        Some(other) => Err(fe(name, format!("expected an array, found `{other}`"))),
    }
}

/// Parse one line of `instances.jsonl`.
pub(crate) fn parse_instance(
    raw: &str,
    line: usize,
    tasks: &TaskSet,
) -> Result<Instance, DatasetError> {
    if raw.len() > step_io::DATASET_LINE_CAP {
        return Err(DatasetError::Field {
            file: INSTANCES_FILE.into(),
            line,
            field: "-".into(),
            message: format!(
                "the line is {} bytes, over the {} cap of a dataset line",
                raw.len(),
                step_io::human_size(step_io::DATASET_LINE_CAP as u64)
            ),
        });
    }
    parse_instance_fields(raw, line, tasks).map_err(|(field, message)| DatasetError::Field {
        file: INSTANCES_FILE.into(),
        line,
        field,
        message,
    })
}

/// The id of a line, if it has one (for labelling a problem in a line that fails).
pub(crate) fn line_id(raw: &str) -> Option<String> {
    let v: Value = serde_json::from_str(raw).ok()?;
    v.get("id").and_then(Value::as_str).map(str::to_string)
}

fn parse_instance_fields(raw: &str, line: usize, tasks: &TaskSet) -> Result<Instance, FieldError> {
    let value: Value =
        serde_json::from_str(raw).map_err(|e| fe("-", format!("not a JSON object: {e}")))?;
    let obj = value
        .as_object()
        .ok_or_else(|| fe("-", "each line must be one JSON object"))?;
    if let Some(k) = obj.keys().find(|k| !INSTANCE_FIELDS.contains(&k.as_str())) {
        return Err(fe(
            k.as_str(),
            format!("unknown field (known: {})", INSTANCE_FIELDS.join(", ")),
        ));
    }
    let id = string_field(obj, "id")?;
    let operator = string_field(obj, "operator")?;
    let task_text = string_field(obj, "task")?;
    let task = known_task(tasks, &task_text).map_err(|m| fe("task", m))?;
    let operator_errors = match get(obj, "operator_errors") {
        None => None,
        Some(v) => Some(
            v.as_u64()
                .and_then(|n| u32::try_from(n).ok())
                .ok_or_else(|| fe("operator_errors", format!("expected a count, found `{v}`")))?,
        ),
    };
    let raw_actions = array_field(obj, "actions")?.ok_or_else(|| fe("actions", "missing"))?;
    let mut actions = Vec::with_capacity(raw_actions.len());
    for (i, a) in raw_actions.iter().enumerate() {
        let f = format!("actions[{i}]");
        let text = a.as_str().ok_or_else(|| {
            fe(
                &f,
                format!("expected a step text `Left: ... | Right: ...`, found `{a}`"),
            )
        })?;
        actions.push(
            text.parse::<StepAction>()
                .map_err(|e| fe(&f, e.to_string()))?,
        );
    }
    let raw_states = array_field(obj, "states")?.ok_or_else(|| fe("states", "missing"))?;
    if raw_states.len() != actions.len() + 1 {
        return Err(fe(
            "states",
            format!(
                "{} states for {} actions (S_0..S_n needs {})",
                raw_states.len(),
                actions.len(),
                actions.len() + 1
            ),
        ));
    }
    let mut states = Vec::with_capacity(raw_states.len());
    let mut poses = Vec::with_capacity(raw_states.len());
    for (k, s) in raw_states.iter().enumerate() {
        let f = format!("states[{k}]");
        let so = s
            .as_object()
            .ok_or_else(|| fe(&f, "expected an object with `blocks`, `arms`, `poses`"))?;
        if let Some(key) = so
            .keys()
            .find(|x| !["blocks", "arms", "poses"].contains(&x.as_str()))
        {
            return Err(fe(
                format!("{f}.{key}"),
                "unknown field (known: blocks, arms, poses)",
            ));
        }
        let blocks_v = get(so, "blocks").ok_or_else(|| fe(format!("{f}.blocks"), "missing"))?;
        let blocks: State = serde_json::from_value(blocks_v.clone())
            .map_err(|e| fe(format!("{f}.blocks"), e.to_string()))?;
        let arms = match get(so, "arms") {
            Some(v) => serde_json::from_value::<Arms>(v.clone())
                .map_err(|e| fe(format!("{f}.arms"), e.to_string()))?,
            None => Arms::after(actions.get(..k).unwrap_or(&[])),
        };
        let pose = match get(so, "poses") {
            Some(v) => Some(
                serde_json::from_value::<Layout>(v.clone())
                    .map_err(|e| fe(format!("{f}.poses"), e.to_string()))?,
            ),
            None => None,
        };
        states.push(blocks.with_arms(arms));
        poses.push(pose);
    }
    let params = match array_field(obj, "params")? {
        Some(raw) => {
            if raw.len() != actions.len() {
                return Err(fe(
                    "params",
                    format!("{} entries for {} actions", raw.len(), actions.len()),
                ));
            }
            let mut out = Vec::with_capacity(raw.len());
            for (i, p) in raw.iter().enumerate() {
                out.push(
                    serde_json::from_value::<AssistanceParams>(p.clone())
                        .map_err(|e| fe(format!("params[{i}]"), e.to_string()))?,
                );
            }
            out
        }
        None => infer_params(&actions, &states)?,
    };
    let possible_tasks = match array_field(obj, "possible_tasks")? {
        Some(raw) => {
            if raw.len() != states.len() {
                return Err(fe(
                    "possible_tasks",
                    format!("{} entries for {} states", raw.len(), states.len()),
                ));
            }
            let mut out = Vec::with_capacity(raw.len());
            for (k, tp) in raw.iter().enumerate() {
                let f = format!("possible_tasks[{k}]");
                let list = tp
                    .as_array()
                    .ok_or_else(|| fe(&f, "expected an array of task names"))?;
                let mut names = Vec::with_capacity(list.len());
                for (j, n) in list.iter().enumerate() {
                    let name = n
                        .as_str()
                        .ok_or_else(|| fe(format!("{f}[{j}]"), "expected a task name"))?;
                    names.push(known_task(tasks, name).map_err(|m| fe(format!("{f}[{j}]"), m))?);
                }
                out.push(names);
            }
            out
        }
        None => states
            .iter()
            .map(|s| super::recorded_possible_tasks(tasks, s, &task))
            .collect(),
    };
    let images = match array_field(obj, "images")? {
        None => Vec::new(),
        Some(raw) => {
            if !raw.is_empty() && raw.len() != states.len() {
                return Err(fe(
                    "images",
                    format!("{} images for {} states (or none)", raw.len(), states.len()),
                ));
            }
            let mut out = Vec::with_capacity(raw.len());
            for (k, p) in raw.iter().enumerate() {
                let f = format!("images[{k}]");
                let path = p
                    .as_str()
                    .ok_or_else(|| fe(&f, "expected a relative path"))?;
                let rel = Path::new(path);
                if path.is_empty()
                    || rel.is_absolute()
                    || rel
                        .components()
                        .any(|c| !matches!(c, std::path::Component::Normal(_)))
                {
                    return Err(fe(
                        &f,
                        format!("`{path}` must be a relative path inside the dataset directory"),
                    ));
                }
                out.push(path.to_string());
            }
            out
        }
    };
    Ok(Instance {
        line,
        id,
        operator,
        task,
        operator_errors,
        actions,
        params,
        states,
        poses,
        possible_tasks,
        images,
    })
}

/// Parameters for a line that records none: for each step, the first outcome (in the
/// rules' fixed order) that reaches the recorded next state.
fn infer_params(
    actions: &[StepAction],
    states: &[State],
) -> Result<Vec<AssistanceParams>, FieldError> {
    let mut out = Vec::with_capacity(actions.len());
    for (i, (a, pair)) in actions.iter().zip(states.windows(2)).enumerate() {
        let [prev, next] = pair else { continue };
        let found = outcomes(prev, a)
            .into_iter()
            .find(|(_, s)| s == next)
            .map(|(p, _)| p)
            .ok_or_else(|| {
                fe(
                    format!("actions[{i}]"),
                    format!(
                        "no assistance parameters make `{a}` take states[{i}] to states[{}]",
                        i + 1
                    ),
                )
            })?;
        out.push(found);
    }
    Ok(out)
}

/// Checks across lines and against `dataset.json`: unique ids, known operators.
/// Returns `(line, field, message)` of the first failure.
pub(crate) fn check_cross(
    meta: &DatasetMeta,
    instances: &[Instance],
) -> Result<(), (usize, String, String)> {
    let mut seen = BTreeSet::new();
    let listed: BTreeSet<&str> = meta.operators.iter().map(|o| o.id.as_str()).collect();
    for inst in instances {
        if !seen.insert(inst.id.as_str()) {
            return Err((
                inst.line,
                "id".into(),
                format!("`{}` appears twice", inst.id),
            ));
        }
        if !listed.contains(inst.operator.as_str()) {
            return Err((
                inst.line,
                "operator".into(),
                format!(
                    "`{}` is not one of the operators of {META_FILE}",
                    inst.operator
                ),
            ));
        }
    }
    Ok(())
}
