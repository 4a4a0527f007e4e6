//! Datasets of a PDDL scenario: generated, loaded and checked with the generic engine.
//!
//! The directory layout is the block world's (`dataset.json`, `instances.jsonl`,
//! `images/<id>/<k>.png`, `docs/DATASET.md`); `dataset.json` names the scenario
//! (`"scenario": "blocksworld"`), and a line of `instances.jsonl` is in the scenario's
//! own words:
//!
//! * `actions`: the view's step texts (`Pick up block a`, or `Left: … | Right: …`);
//! * `params`: per step, per arm, the ground action the arm took as the domain writes it
//!   (`(pick-up a)`), `null` for an idle arm — the assistance parameters. Optional: a
//!   line without them is checked by asking whether *some* binding gives the next state;
//! * `states`: `S_0..S_n` in the view's JSON form with its hidden keys too (the full
//!   state; the model is shown the visible keys only);
//! * `possible_tasks`: `Tp_0..Tp_n` by the scenario's rule
//!   ([`step_pddl::PddlTaskSet::possible_tasks`]) plus the instance's own task
//!   ([`recorded_possible_tasks`]); optional when reading;
//! * `images`: `I_0..I_n`, drawn by the scenario's renderer ([`crate::stacks`]).
//!
//! [`generate`] records the instances with the [`crate::generic_operators`] (instance
//! `i` builds task `i mod tasks`, operator `i mod operators`, the block world's seeding:
//! [`super::instance_seed`]; the start is the problem's `:init`, or with `"starts":
//! "scrambled"` in `scenario.json` a seeded random walk from it
//! ([`crate::generic_operators::scrambled_start`]), at `d_T` of at least the task file's
//! `min_goal_distance`, and at least 1, from the goal), in parallel, written in index
//! order: same seed, same bytes.
//! [`check`] replays every step with the engine ([`StateView::apply`]), compares each next
//! state with the recorded one, recomputes every `Tp`, checks the last state against the
//! task's goal up to relabeling (`d_T = 0`), decodes every image, and checks the counts.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{Map, Value};
use step_pddl::{
    ActionId, PddlScenario, PddlTask, Starts, State, StateView, Step, ViewState, tokens,
};

use super::check::{LineSummary, check_lines, check_png, problem};
use super::format::{dataset_dir, lines, parse_meta_of, read_text};
use super::generate::{
    DatasetSummary, GenerateConfig, Generated, MAX_ATTEMPTS, instance_id, instance_seed,
    progress_bar, write_dataset,
};
use super::{
    CheckReport, DatasetError, DatasetMeta, Distribution, INSTANCES_FILE, ImageSize, META_FILE,
    Problem, Stats,
};
use crate::generic_operators::scrambled_start;
use crate::operators::{Operator, operators};
use crate::outdir::Staged;
use crate::render::RenderOptions;
use crate::stacks::{Renderer, StacksError, ViewBoxes};

/// The scenario's name, as `dataset.json` records it.
fn name(scn: &PddlScenario) -> &str {
    &scn.manifest().name
}

/// The renderer the scenario's manifest selects.
pub fn renderer(scn: &PddlScenario) -> Result<Renderer, StacksError> {
    Renderer::for_scenario(scn.renderer(), &scn.manifest().file)
}

/// The boxes and arms the scenario's renderer reads (none for the block world's).
pub fn boxes(scn: &PddlScenario, renderer: &Renderer) -> Result<ViewBoxes, StacksError> {
    match renderer {
        Renderer::Stacks(spec) => ViewBoxes::of_view(&scn.view, &spec.class),
        Renderer::Blocks => Ok(ViewBoxes::default()),
    }
}

fn task<'a>(scn: &'a PddlScenario, name: &str) -> Result<&'a PddlTask, String> {
    scn.tasks.get(name).map_err(|e| e.to_string())
}

/// `Tp_k` as recorded: the scenario's `Tp` ([`step_pddl::PddlTaskSet::possible_tasks`])
/// plus the instance's own task, in task-file order — the block world's rule
/// ([`super::recorded_possible_tasks`]): every state of a recording is on the way to its
/// task, even in the middle of an error.
pub fn recorded_possible_tasks(scn: &PddlScenario, state: &ViewState, task: &str) -> Vec<String> {
    let strict = scn.tasks.possible_tasks(&scn.view, state);
    let own = scn.tasks.get(task).ok().map(|t| t.name.as_str());
    scn.tasks
        .names()
        .into_iter()
        .filter(|n| strict.contains(n) || own == Some(*n))
        .map(str::to_string)
        .collect()
}

/// One recorded instance of a PDDL scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct PddlInstance {
    /// Line of `instances.jsonl` (one-based).
    pub line: usize,
    /// Unique identifier.
    pub id: String,
    /// Who recorded it.
    pub operator: String,
    /// The task (task-file spelling).
    pub task: String,
    /// Arm actions made only because of an operator error, if known.
    pub operator_errors: Option<u32>,
    /// `A_1..A_n` as texts.
    pub actions: Vec<String>,
    /// `A_1..A_n` read by the view.
    pub steps: Vec<Step>,
    /// The ground action of each arm of each step (`None`: idle); empty when the line
    /// has no `params`.
    pub params: Vec<Vec<Option<ActionId>>>,
    /// `S_0..S_n` (visible and hidden values).
    pub states: Vec<ViewState>,
    /// `Tp_0..Tp_n` (task-file spelling); empty when the line has none.
    pub possible_tasks: Vec<Vec<String>>,
    /// `I_0..I_n`, relative to the dataset directory; empty without images.
    pub images: Vec<String>,
}

/// A loaded dataset of a PDDL scenario.
#[derive(Debug, Clone)]
pub struct PddlDataset {
    /// The directory.
    pub dir: PathBuf,
    /// `dataset.json`.
    pub meta: DatasetMeta,
    /// The instances in file order.
    pub instances: Vec<PddlInstance>,
}

#[derive(Serialize)]
struct InstanceOut<'a> {
    id: &'a str,
    operator: &'a str,
    task: &'a str,
    operator_errors: Option<u32>,
    actions: &'a [String],
    params: Vec<Vec<Option<String>>>,
    states: Vec<Value>,
    possible_tasks: &'a [Vec<String>],
    images: &'a [String],
}

fn instance_out<'a>(scn: &PddlScenario, i: &'a PddlInstance) -> InstanceOut<'a> {
    InstanceOut {
        id: &i.id,
        operator: &i.operator,
        task: &i.task,
        operator_errors: i.operator_errors,
        actions: &i.actions,
        params: i
            .params
            .iter()
            .map(|p| {
                p.iter()
                    .map(|a| a.map(|a| scn.world.action_text(a)))
                    .collect()
            })
            .collect(),
        states: i.states.iter().map(|s| scn.view.to_json(s, true)).collect(),
        possible_tasks: &i.possible_tasks,
        images: &i.images,
    }
}

/// Build instance `index`: record it, render and write its images.
fn build_instance(
    scn: &PddlScenario,
    config: &GenerateConfig,
    ops: &[Operator],
    renderer: &Renderer,
    boxes: &ViewBoxes,
    out: &Path,
    index: usize,
) -> Result<PddlInstance, DatasetError> {
    let task = scn
        .tasks
        .tasks
        .get(index % scn.tasks.tasks.len().max(1))
        .ok_or_else(|| DatasetError::Config {
            field: "tasks".into(),
            message: format!("the scenario {} has no tasks", name(scn)),
        })?;
    let op = ops
        .get(index % ops.len().max(1))
        .ok_or_else(|| DatasetError::Config {
            field: "operators".into(),
            message: "no operators".into(),
        })?;
    let gen_err = |message: String| DatasetError::Generate {
        index,
        task: task.name.clone(),
        operator: op.id.clone(),
        message,
    };
    // A start must be as far from the goal as the task file asks, and not at it.
    let min_d = scn.tasks.min_goal_distance.unwrap_or(1).max(1);
    let far = |s: &State| {
        scn.view
            .of_state(&scn.world, s)
            .is_ok_and(|v| task.view_goal.distance(&scn.view, &v) >= min_d)
    };
    let mut last = String::new();
    let mut found = None;
    for attempt in 0..MAX_ATTEMPTS {
        let mut rng = ChaCha8Rng::seed_from_u64(instance_seed(config.seed, index, attempt));
        let start = match scn.manifest().starts {
            Starts::Init => scn.start.clone(),
            Starts::Scrambled => scrambled_start(&scn.world, &scn.view, &mut rng, &far),
        };
        if !far(&start) {
            last = "the start is already at the goal".into();
            continue;
        }
        match op.perform_pddl(&scn.world, &scn.view, &task.view_goal, &start, &mut rng) {
            Ok(ep) => {
                found = Some(ep);
                break;
            }
            Err(e) => last = e.to_string(),
        }
    }
    let ep =
        found.ok_or_else(|| gen_err(format!("{MAX_ATTEMPTS} attempts failed; last: {last}")))?;
    let mut raw: Vec<&State> = vec![&ep.start];
    raw.extend(ep.steps.iter().map(|s| &s.state));
    let states = raw
        .iter()
        .enumerate()
        .map(|(k, s)| {
            scn.view
                .of_state(&scn.world, s)
                .map_err(|e| gen_err(format!("S_{k} has no view: {e}")))
        })
        .collect::<Result<Vec<ViewState>, DatasetError>>()?;
    let id = instance_id(index);
    let mut images = Vec::new();
    if config.images {
        let dir = out.join("images").join(&id);
        std::fs::create_dir_all(&dir).map_err(|e| DatasetError::io(&dir, e))?;
        let opts = RenderOptions {
            width: config.width,
            height: config.height,
        };
        let mut previous: Option<(Value, Vec<u8>)> = None;
        for (k, s) in states.iter().enumerate() {
            let json = scn.view.to_json(s, false);
            // An idle step changes nothing the renderer reads: reuse the bytes.
            let bytes = match &previous {
                Some((j, b)) if *j == json => b.clone(),
                _ => renderer
                    .render_png(&json, boxes, &opts)
                    .map_err(|e| gen_err(format!("rendering S_{k}: {e}")))?,
            };
            let rel = format!("images/{id}/{k}.png");
            let path = out.join(&rel);
            std::fs::write(&path, &bytes).map_err(|e| DatasetError::io(&path, e))?;
            images.push(rel);
            previous = Some((json, bytes));
        }
    }
    Ok(PddlInstance {
        line: index + 1,
        id,
        operator: op.id.clone(),
        task: task.name.clone(),
        operator_errors: Some(ep.operator_errors),
        actions: ep
            .steps
            .iter()
            .map(|s| scn.view.step_text(&s.step))
            .collect(),
        steps: ep.steps.iter().map(|s| s.step.clone()).collect(),
        params: ep.steps.iter().map(|s| s.actions.clone()).collect(),
        possible_tasks: states
            .iter()
            .map(|s| recorded_possible_tasks(scn, s, &task.name))
            .collect(),
        states,
        images,
    })
}

/// A previous dataset (or nothing) at `out` may be replaced; anything else is the user's.
fn is_dataset(out: &Path) -> Result<(), String> {
    if out.join(META_FILE).is_file() {
        Ok(())
    } else {
        Err(format!("not empty and not a dataset (no {META_FILE})"))
    }
}

/// Generate a dataset of `scn` into `out`, as [`super::generate`] does for the block
/// world: built aside and renamed into place, same config and scenario, same bytes.
pub fn generate(
    scn: &PddlScenario,
    config: &GenerateConfig,
    out: &Path,
    progress: bool,
) -> Result<DatasetSummary, DatasetError> {
    let started = Instant::now();
    config.validate()?;
    if scn.tasks.tasks.is_empty() {
        return Err(DatasetError::Config {
            field: "tasks".into(),
            message: format!("the scenario {} has no tasks", name(scn)),
        });
    }
    let config_err = |e: StacksError| DatasetError::Config {
        field: "renderer".into(),
        message: e.to_string(),
    };
    let renderer = renderer(scn).map_err(config_err)?;
    let boxes = boxes(scn, &renderer).map_err(config_err)?;
    let staged = Staged::begin(out, is_dataset)?;
    let dir = staged.path().to_path_buf();
    let ops = operators(config.operators);
    let bar = progress_bar(config.instances, progress);
    let built: Result<Vec<PddlInstance>, DatasetError> = (0..config.instances)
        .into_par_iter()
        .map(|i| {
            let r = build_instance(scn, config, &ops, &renderer, &boxes, &dir, i);
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    let instances = built?;

    let names = scn.tasks.names();
    write_dataset(
        Generated {
            staged,
            out,
            started,
            config,
            ops: &ops,
            task_names: &names,
            scenario: Some(name(scn).to_string()),
        },
        &instances,
        |inst| serde_json::to_string(&instance_out(scn, inst)),
        |inst| (inst.task.as_str(), inst.actions.len(), inst.images.len()),
    )
}

/// A field error of one line: (field, message).
type FieldError = (String, String);

fn fe(field: impl Into<String>, message: impl Into<String>) -> FieldError {
    (field.into(), message.into())
}

fn strings(obj: &Map<String, Value>, name: &str) -> Result<Vec<String>, FieldError> {
    let arr = obj
        .get(name)
        .ok_or_else(|| fe(name, "missing"))?
        .as_array()
        .ok_or_else(|| fe(name, "expected an array"))?;
    arr.iter()
        .enumerate()
        .map(|(i, v)| {
            v.as_str()
                .map(str::to_string)
                .ok_or_else(|| fe(format!("{name}[{i}]"), "expected a string"))
        })
        .collect()
}

fn string(obj: &Map<String, Value>, name: &str) -> Result<String, FieldError> {
    obj.get(name)
        .ok_or_else(|| fe(name, "missing"))?
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| fe(name, "expected a string"))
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

/// Parse one line of a PDDL scenario's `instances.jsonl`.
fn parse_fields(scn: &PddlScenario, raw: &str, line: usize) -> Result<PddlInstance, FieldError> {
    let value: Value = serde_json::from_str(raw).map_err(|e| fe("-", e.to_string()))?;
    let obj = value
        .as_object()
        .ok_or_else(|| fe("-", "a line must be a JSON object"))?;
    if let Some(k) = obj.keys().find(|k| !INSTANCE_FIELDS.contains(&k.as_str())) {
        return Err(fe(
            k.as_str(),
            format!("unknown field (known: {})", INSTANCE_FIELDS.join(", ")),
        ));
    }
    let id = string(obj, "id")?;
    if id.trim().is_empty() || id.contains(['/', '\\']) || id.starts_with('.') {
        return Err(fe("id", format!("`{id}` cannot name an image directory")));
    }
    let operator = string(obj, "operator")?;
    let task_name = task(scn, &string(obj, "task")?)
        .map_err(|m| fe("task", m))?
        .name
        .clone();
    let operator_errors = match obj.get("operator_errors") {
        None | Some(Value::Null) => None,
        Some(v) => Some(
            v.as_u64()
                .and_then(|n| u32::try_from(n).ok())
                .ok_or_else(|| fe("operator_errors", "expected a count"))?,
        ),
    };
    let actions = strings(obj, "actions")?;
    let steps = actions
        .iter()
        .enumerate()
        .map(|(i, a)| {
            scn.view
                .parse_step(&scn.world, a)
                .map_err(|e| fe(format!("actions[{i}]"), e.to_string()))
        })
        .collect::<Result<Vec<Step>, FieldError>>()?;
    let states_raw = obj
        .get("states")
        .ok_or_else(|| fe("states", "missing"))?
        .as_array()
        .ok_or_else(|| fe("states", "expected an array"))?;
    if states_raw.len() != actions.len() + 1 {
        return Err(fe(
            "states",
            format!(
                "{} states for {} actions (expected one more state than actions)",
                states_raw.len(),
                actions.len()
            ),
        ));
    }
    let states = states_raw
        .iter()
        .enumerate()
        .map(|(k, v)| {
            scn.view
                .read_json(&scn.world, v, true)
                .map_err(|e| fe(format!("states[{k}]"), e.to_string()))
        })
        .collect::<Result<Vec<ViewState>, FieldError>>()?;
    let params = match obj.get("params") {
        None | Some(Value::Null) => Vec::new(),
        Some(v) => {
            let arr = v
                .as_array()
                .ok_or_else(|| fe("params", "expected an array"))?;
            if arr.len() != actions.len() {
                return Err(fe(
                    "params",
                    format!("{} params for {} actions", arr.len(), actions.len()),
                ));
            }
            let mut out = Vec::with_capacity(arr.len());
            for (i, (p, step)) in arr.iter().zip(&steps).enumerate() {
                let per_arm = p
                    .as_array()
                    .ok_or_else(|| fe(format!("params[{i}]"), "expected an array, one per arm"))?;
                if per_arm.len() != step.arms.len() {
                    return Err(fe(
                        format!("params[{i}]"),
                        format!("{} entries for {} arms", per_arm.len(), step.arms.len()),
                    ));
                }
                let mut acts = Vec::with_capacity(per_arm.len());
                for (arm, (g, a)) in per_arm.iter().zip(&step.arms).enumerate() {
                    let field = format!("params[{i}][{arm}]");
                    let text = match g {
                        Value::Null => {
                            acts.push(None);
                            continue;
                        }
                        Value::String(t) => t,
                        _ => return Err(fe(field, "expected a ground action or null")),
                    };
                    let cands = scn.view.candidates(arm, a);
                    let found = cands
                        .iter()
                        .copied()
                        .find(|c| tokens(&scn.world.action_text(*c)) == tokens(text))
                        .ok_or_else(|| {
                            fe(
                                field.clone(),
                                format!(
                                    "`{text}` is not a ground action of `{}`",
                                    scn.view.arm_action_text(a)
                                ),
                            )
                        })?;
                    acts.push(Some(found));
                }
                out.push(acts);
            }
            out
        }
    };
    let possible_tasks = match obj.get("possible_tasks") {
        None | Some(Value::Null) => Vec::new(),
        Some(v) => {
            let arr = v
                .as_array()
                .ok_or_else(|| fe("possible_tasks", "expected an array"))?;
            if arr.len() != states.len() {
                return Err(fe(
                    "possible_tasks",
                    format!("{} entries for {} states", arr.len(), states.len()),
                ));
            }
            let mut out = Vec::with_capacity(arr.len());
            for (k, tp) in arr.iter().enumerate() {
                let field = format!("possible_tasks[{k}]");
                let names = tp
                    .as_array()
                    .ok_or_else(|| fe(field.clone(), "expected an array of task names"))?;
                let mut list = Vec::with_capacity(names.len());
                for n in names {
                    let n = n
                        .as_str()
                        .ok_or_else(|| fe(field.clone(), "expected task names"))?;
                    list.push(task(scn, n).map_err(|m| fe(field.clone(), m))?.name.clone());
                }
                out.push(list);
            }
            out
        }
    };
    let images = match obj.get("images") {
        None | Some(Value::Null) => Vec::new(),
        Some(_) => strings(obj, "images")?,
    };
    if !images.is_empty() && images.len() != states.len() {
        return Err(fe(
            "images",
            format!("{} images for {} states", images.len(), states.len()),
        ));
    }
    for (k, rel) in images.iter().enumerate() {
        if Path::new(rel).is_absolute() || rel.split(['/', '\\']).any(|p| p == "..") {
            return Err(fe(
                format!("images[{k}]"),
                "must be a path inside the dataset directory",
            ));
        }
    }
    Ok(PddlInstance {
        line,
        id,
        operator,
        task: task_name,
        operator_errors,
        actions,
        steps,
        params,
        states,
        possible_tasks,
        images,
    })
}

fn parse_line(scn: &PddlScenario, raw: &str, line: usize) -> Result<PddlInstance, DatasetError> {
    parse_fields(scn, raw, line).map_err(|(field, message)| DatasetError::Field {
        file: INSTANCES_FILE.into(),
        line,
        field,
        message,
    })
}

fn read_meta(scn: &PddlScenario, text: &str) -> Result<DatasetMeta, DatasetError> {
    parse_meta_of(text, name(scn), &|n| task(scn, n).map(|t| t.name.clone()))
}

impl PddlDataset {
    /// Load `dir` as a dataset of `scn`: a malformed line is a [`DatasetError::Field`]
    /// naming the line and the field.
    pub fn load(dir: &Path, scn: &PddlScenario) -> Result<PddlDataset, DatasetError> {
        dataset_dir(dir)?;
        let meta_text = read_text(dir, META_FILE, step_io::Kind::DatasetMeta)?;
        let meta = read_meta(scn, &meta_text).map_err(|e| e.in_dir(dir))?;
        let text = read_text(dir, INSTANCES_FILE, step_io::Kind::DatasetLines)?;
        let mut instances = Vec::new();
        for (line, raw) in lines(&text) {
            instances.push(parse_line(scn, raw, line).map_err(|e| e.in_dir(dir))?);
        }
        Ok(PddlDataset {
            dir: dir.to_path_buf(),
            meta,
            instances,
        })
    }

    /// Is `inst` in the in-context example pool?
    pub fn is_example(&self, inst: &PddlInstance) -> bool {
        self.meta.example_pool.operators.contains(&inst.operator)
    }

    /// The in-context example pool, in file order.
    pub fn example_pool(&self) -> impl Iterator<Item = &PddlInstance> {
        self.instances.iter().filter(|i| self.is_example(i))
    }

    /// The evaluated instances (all but the example pool), in file order.
    pub fn evaluated(&self) -> impl Iterator<Item = &PddlInstance> {
        self.instances.iter().filter(|i| !self.is_example(i))
    }

    /// The instance with this id.
    pub fn get(&self, id: &str) -> Option<&PddlInstance> {
        self.instances.iter().find(|i| i.id == id)
    }

    /// The full path of `I_k` of `inst`, if the dataset has images.
    pub fn image_path(&self, inst: &PddlInstance, k: usize) -> Option<PathBuf> {
        inst.images.get(k).map(|p| self.dir.join(p))
    }

    /// The numbers `step dataset stats` prints.
    pub fn stats(&self, scn: &PddlScenario) -> Stats {
        let is_example = |i: &PddlInstance| self.is_example(i);
        let lengths: Vec<u64> = self
            .instances
            .iter()
            .map(|i| i.actions.len() as u64)
            .collect();
        let errors: Vec<u64> = self
            .instances
            .iter()
            .filter_map(|i| i.operator_errors.map(u64::from))
            .collect();
        let steps: usize = self.instances.iter().map(|i| i.actions.len()).sum();
        let noop = scn.view.actions.iter().position(|a| a.noop);
        let both = self
            .instances
            .iter()
            .flat_map(|i| i.steps.iter())
            .filter(|s| s.arms.iter().filter(|a| Some(a.action) != noop).count() >= 2)
            .count();
        Stats {
            instances: self.instances.len(),
            example_pool: self.instances.iter().filter(|i| is_example(i)).count(),
            evaluated: self.instances.iter().filter(|i| !is_example(i)).count(),
            per_task: scn
                .tasks
                .tasks
                .iter()
                .map(|t| {
                    (
                        t.name.clone(),
                        self.instances.iter().filter(|i| i.task == t.name).count(),
                    )
                })
                .collect(),
            per_operator: self
                .meta
                .operators
                .iter()
                .map(|o| {
                    (
                        o.id.clone(),
                        self.instances.iter().filter(|i| i.operator == o.id).count(),
                    )
                })
                .collect(),
            length: Distribution::of(&lengths),
            operator_errors: Distribution::of(&errors),
            both_arms_pct: if steps == 0 {
                0.0
            } else {
                100.0 * both as f64 / steps as f64
            },
            states_tp_without_task: self
                .instances
                .iter()
                .map(|i| {
                    i.possible_tasks
                        .iter()
                        .filter(|tp| !tp.contains(&i.task))
                        .count()
                })
                .sum(),
            states: self.instances.iter().map(|i| i.states.len()).sum(),
        }
    }
}

/// The values in which two view states differ, as `key.attribute: a vs b`.
fn view_diff(view: &StateView, a: &ViewState, b: &ViewState, a_says: &str, b_says: &str) -> String {
    let mut out = Vec::new();
    for ((slot, x), y) in view.slots.iter().zip(&a.values).zip(&b.values) {
        let attrs = view
            .classes
            .get(slot.class)
            .map(|c| c.attributes.clone())
            .unwrap_or_default();
        match (x, y) {
            (Some(x), Some(y)) => {
                for ((name, p), q) in attrs.iter().zip(x).zip(y) {
                    if p != q {
                        out.push(format!(
                            "{}.{name}: {a_says} `{p}`, {b_says} `{q}`",
                            slot.key
                        ));
                    }
                }
            }
            (None, None) => {}
            _ => out.push(format!("{}: given on one side only", slot.key)),
        }
    }
    out.join("; ")
}

/// Replay one instance: (steps replayed, images decoded, problems).
fn check_instance(
    scn: &PddlScenario,
    dir: &Path,
    inst: &PddlInstance,
    image_size: Option<ImageSize>,
) -> (usize, usize, Vec<Problem>) {
    let (world, view) = (&scn.world, &scn.view);
    let id = inst.id.as_str();
    let mut out = Vec::new();
    let mut states: Vec<Option<State>> = Vec::with_capacity(inst.states.len());
    for (k, v) in inst.states.iter().enumerate() {
        match view.to_state(world, v) {
            Ok(s) => states.push(Some(s)),
            Err(e) => {
                out.push(problem(id, Some(k), format!("states[{k}]"), e.to_string()));
                states.push(None);
            }
        }
    }
    for (i, step) in inst.steps.iter().enumerate() {
        let k = i + 1;
        let (Some(Some(prev)), Some(recorded)) = (states.get(i), inst.states.get(k)) else {
            continue;
        };
        let next = match inst.params.get(i) {
            Some(acts) => match view.apply(world, prev, step, acts) {
                Ok(n) => n,
                Err(r) => {
                    out.push(problem(
                        id,
                        Some(k),
                        format!("actions[{i}]"),
                        format!(
                            "`{}` does not apply to states[{i}] with params[{i}]: {}",
                            inst.actions.get(i).map(String::as_str).unwrap_or("?"),
                            view.describe(world, step, &r)
                        ),
                    ));
                    continue;
                }
            },
            None => {
                // No params: some binding must give the recorded state.
                let outcomes = view.outcomes(world, prev, step);
                if outcomes.is_empty() {
                    let why = view
                        .explain(world, prev, step)
                        .map(|r| view.describe(world, step, &r))
                        .unwrap_or_default();
                    out.push(problem(
                        id,
                        Some(k),
                        format!("actions[{i}]"),
                        format!(
                            "`{}` does not apply to states[{i}]: {why}",
                            inst.actions.get(i).map(String::as_str).unwrap_or("?")
                        ),
                    ));
                    continue;
                }
                let hit = outcomes
                    .iter()
                    .find(|o| view.of_state(world, &o.next).ok().as_ref() == Some(recorded));
                match hit.or(outcomes.first()) {
                    Some(o) => o.next.clone(),
                    None => continue,
                }
            }
        };
        match view.of_state(world, &next) {
            Ok(got) if got == *recorded => {}
            Ok(got) => out.push(problem(
                id,
                Some(k),
                format!("states[{k}]"),
                format!(
                    "`{}` from states[{i}] does not give the recorded state: {}",
                    inst.actions.get(i).map(String::as_str).unwrap_or("?"),
                    view_diff(view, &got, recorded, "the step gives", "the record says")
                ),
            )),
            Err(e) => out.push(problem(id, Some(k), format!("states[{k}]"), e.to_string())),
        }
    }
    let n = inst.states.len().saturating_sub(1);
    for (k, (tp, s)) in inst.possible_tasks.iter().zip(&inst.states).enumerate() {
        let want = recorded_possible_tasks(scn, s, &inst.task);
        if *tp != want {
            out.push(problem(
                id,
                Some(k),
                format!("possible_tasks[{k}]"),
                format!(
                    "recorded [{}], the rule gives [{}]",
                    tp.join(", "),
                    want.join(", ")
                ),
            ));
        }
    }
    if let (Ok(task), Some(last)) = (task(scn, &inst.task), inst.states.last()) {
        let d = task.view_goal.distance(view, last);
        if d != 0 {
            let nearest = task
                .view_goal
                .relabelings()
                .iter()
                .min_by_key(|g| view.distance(last, g))
                .map(|g| view_diff(view, last, g, "the state has", "the goal wants"))
                .unwrap_or_default();
            out.push(problem(
                id,
                Some(n),
                format!("states[{n}]"),
                format!(
                    "the last state is at d_T = {d} from the goal of {} ({nearest})",
                    task.name
                ),
            ));
        }
    }
    let mut images = 0;
    for (k, rel) in inst.images.iter().enumerate() {
        images += 1;
        if let Err(m) = check_png(dir, &dir.join(rel), image_size) {
            out.push(problem(id, Some(k), format!("images[{k}]"), m));
        }
    }
    (inst.steps.len(), images, out)
}

/// Check the dataset of `scn` in `dir`: every line read, every step replayed with the
/// engine, every last state against its task's goal, every image decoded, the counts. An
/// `Err` only when the directory cannot be read at all.
pub fn check(dir: &Path, scn: &PddlScenario) -> Result<CheckReport, DatasetError> {
    check_lines(
        dir,
        |text: &str| read_meta(scn, text),
        |raw: &str, line: usize| {
            parse_fields(scn, raw, line)
                .map_err(|(field, message)| (field, format!("{INSTANCES_FILE}:{line}: {message}")))
        },
        |i| LineSummary {
            id: &i.id,
            operator: &i.operator,
            task: &i.task,
            steps: i.actions.len(),
            images: i.images.len(),
        },
        |inst, image_size| check_instance(scn, dir, inst, image_size),
    )
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use serde_json::json;

    use super::*;

    /// The built-in Blocksworld scenario (`scenarios/blocksworld`).
    pub(crate) fn scenario() -> PddlScenario {
        PddlScenario::find("blocksworld").unwrap()
    }

    fn config(images: bool) -> GenerateConfig {
        GenerateConfig {
            seed: 3,
            instances: 12,
            images,
            width: 320,
            height: 240,
            ..GenerateConfig::default()
        }
    }

    fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
        let mut out = BTreeMap::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    let rel = p.strip_prefix(dir).unwrap().display().to_string();
                    out.insert(rel, std::fs::read(&p).unwrap());
                }
            }
        }
        out
    }

    #[test]
    fn the_same_seed_gives_the_same_bytes_and_the_dataset_checks() {
        let scn = scenario();
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let summary = generate(&scn, &config(true), &a, false).unwrap();
        generate(&scn, &config(true), &b, false).unwrap();
        let (fa, fb) = (files(&a), files(&b));
        assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
        assert!(fa == fb, "two generations with one seed differ");
        assert_eq!(summary.instances, 12);
        assert_eq!(summary.images, summary.steps + 12);
        let n = scn.tasks.tasks.len();
        assert_eq!(summary.per_task.len(), n);
        for (i, (name, count)) in summary.per_task.iter().enumerate() {
            assert_eq!(*name, scn.tasks.tasks[i].name);
            assert_eq!(*count, 12 / n + usize::from(i < 12 % n), "{name}");
        }
        let other = tmp.path().join("c");
        generate(
            &scn,
            &GenerateConfig {
                seed: 4,
                ..config(false)
            },
            &other,
            false,
        )
        .unwrap();
        assert_ne!(
            fa.get("instances.jsonl"),
            files(&other).get("instances.jsonl")
        );

        let report = check(&a, &scn).unwrap();
        assert!(report.ok(), "{:?}", report.problems);
        assert_eq!(report.instances, 12);
        assert_eq!(report.steps, summary.steps);
        assert_eq!(report.images, summary.images);

        // dataset.json names the scenario; the block world's loader refuses it by name.
        let meta: Value = serde_json::from_slice(&fa["dataset.json"]).unwrap();
        assert_eq!(meta["scenario"], "blocksworld");
        assert_eq!(crate::dataset::scenario_of(&a).unwrap(), "blocksworld");
        let e = crate::dataset::Dataset::load(&a).unwrap_err().to_string();
        assert!(e.contains("scenario") && e.contains("blocksworld"), "{e}");

        // A line: step texts, ground actions, view states with every key.
        let text = String::from_utf8(fa["instances.jsonl"].clone()).unwrap();
        let first: Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
        let action = first["actions"][0].as_str().unwrap();
        assert!(
            ["Pick up", "Put down", "Stack", "Unstack"]
                .iter()
                .any(|p| action.starts_with(p)),
            "{action}"
        );
        assert!(first["states"][0]["block a"]["location"].is_string());
        // Tp_0 holds the instance's own task; Tp of the last state is exactly it, or more
        // tasks the built structure is on the way to.
        let tp = first["possible_tasks"].as_array().unwrap();
        assert_eq!(tp.len(), first["states"].as_array().unwrap().len());
        for t in tp {
            assert!(t.as_array().unwrap().contains(&first["task"]), "{t}");
        }

        let ds = PddlDataset::load(&a, &scn).unwrap();
        assert_eq!(ds.example_pool().count() + ds.evaluated().count(), 12);
        assert!(
            ds.example_pool()
                .all(|i| ["op00", "op01", "op02", "op03"].contains(&i.operator.as_str()))
        );
        let inst = ds.get("0004").unwrap();
        let img = ds.image_path(inst, 1).unwrap();
        assert!(img.ends_with("images/0004/1.png") && img.is_file());
        let stats = ds.stats(&scn);
        assert_eq!(stats.instances, 12);
        assert_eq!(stats.example_pool + stats.evaluated, 12);
        assert_eq!(stats.both_arms_pct, 0.0);
        assert!(stats.length.unwrap().min > 0);
        // Every start is as far from its goal as the task file asks.
        let min_d = scn.tasks.min_goal_distance.unwrap();
        for inst in &ds.instances {
            let goal = &scn.tasks.get(&inst.task).unwrap().view_goal;
            assert!(
                goal.distance(&scn.view, &inst.states[0]) >= min_d,
                "{}",
                inst.id
            );
        }
    }

    /// The built-in Blocksworld folder copied to `dir`, its `scenario.json` edited by `f`.
    fn blocksworld_copy(dir: &Path, f: impl Fn(&mut Value)) -> Result<PddlScenario, String> {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/blocksworld");
        let mut stack = vec![(src, dir.to_path_buf())];
        while let Some((from, to)) = stack.pop() {
            std::fs::create_dir_all(&to).unwrap();
            for e in std::fs::read_dir(&from).unwrap() {
                let p = e.unwrap().path();
                let dest = to.join(p.file_name().unwrap());
                if p.is_dir() {
                    stack.push((p, dest));
                } else {
                    std::fs::copy(&p, dest).unwrap();
                }
            }
        }
        let manifest = dir.join("scenario.json");
        let mut v: Value = serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(&manifest, v.to_string()).unwrap();
        PddlScenario::find(dir.to_str().unwrap()).map_err(|e| e.to_string())
    }

    #[test]
    fn instances_start_at_init_unless_the_scenario_scrambles_them() {
        let tmp = tempfile::tempdir().unwrap();
        // Blocksworld starts where its prompts say the workstation starts: `:init`.
        let scn = scenario();
        let init = generate(&scn, &config(false), &tmp.path().join("init"), false).unwrap();
        let ds = PddlDataset::load(&init.dir, &scn).unwrap();
        assert!(ds.instances.iter().all(|i| i.states[0] == scn.start_view));
        // The same folder with `"starts": "scrambled"`: seeded random walks from it.
        let scrambled = blocksworld_copy(&tmp.path().join("scn"), |v| {
            v["starts"] = "scrambled".into();
        })
        .unwrap();
        let out = generate(&scrambled, &config(false), &tmp.path().join("s"), false).unwrap();
        let ds = PddlDataset::load(&out.dir, &scrambled).unwrap();
        let distinct: std::collections::BTreeSet<String> = ds
            .instances
            .iter()
            .map(|i| format!("{:?}", i.states[0]))
            .collect();
        assert!(distinct.len() > 1, "{distinct:?}");
        assert!(check(&out.dir, &scrambled).unwrap().ok());
        // Any other word is refused, naming the file and the field.
        let e = blocksworld_copy(&tmp.path().join("bad"), |v| {
            v["starts"] = "random".into();
        })
        .unwrap_err();
        assert!(
            e.contains("scenario.json") && e.contains("starts") && e.contains("random"),
            "{e}"
        );
    }

    fn rewrite(dir: &Path, line: usize, f: impl Fn(&mut Value)) {
        let path = dir.join(INSTANCES_FILE);
        let text = std::fs::read_to_string(&path).unwrap();
        let mut out = String::new();
        for (i, l) in text.lines().enumerate() {
            if i == line {
                let mut v: Value = serde_json::from_str(l).unwrap();
                f(&mut v);
                out.push_str(&serde_json::to_string(&v).unwrap());
            } else {
                out.push_str(l);
            }
            out.push('\n');
        }
        std::fs::write(&path, out).unwrap();
    }

    #[test]
    fn check_names_the_instance_and_field_of_a_wrong_action_or_state() {
        let scn = scenario();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        generate(&scn, &config(false), &dir, false).unwrap();
        // A wrong state: S_1 of instance 0002 moved elsewhere.
        rewrite(&dir, 2, |v| {
            let s = &mut v["states"][1];
            let cur = s["block a"]["location"].as_str().unwrap().to_string();
            s["block a"]["location"] = json!(if cur == "gripper" { "table" } else { "gripper" });
        });
        let report = check(&dir, &scn).unwrap();
        assert!(
            report
                .problems
                .iter()
                .any(|p| p.instance == "0002" && p.field.starts_with("states[")),
            "{:?}",
            report.problems
        );
        // A wrong action: the first step of instance 0005 replaced by one that does not apply.
        rewrite(&dir, 5, |v| {
            v["actions"][0] = json!("Put down block a");
            v["params"][0] = json!(["(put-down a)"]);
        });
        let report = check(&dir, &scn).unwrap();
        let p = report
            .problems
            .iter()
            .find(|p| p.instance == "0005")
            .unwrap_or_else(|| panic!("{:?}", report.problems));
        assert_eq!(p.field, "actions[0]");
        assert_eq!(p.step, Some(1));
        assert!(p.message.contains("does not apply"), "{}", p.message);
        // An unknown task and a miscount are named too.
        rewrite(&dir, 7, |v| v["task"] = json!("Pyramid"));
        let report = check(&dir, &scn).unwrap();
        assert!(
            report.problems.iter().any(|p| p.instance == "0007"
                && p.field == "task"
                && p.message.contains("Pyramid")),
            "{:?}",
            report.problems
        );
        let e = PddlDataset::load(&dir, &scn).unwrap_err().to_string();
        // Loading stops at the first malformed line (a wrong state still parses).
        assert!(
            e.contains("instances.jsonl:8") && e.contains("field task"),
            "{e}"
        );
    }

    #[test]
    fn a_final_state_off_the_goal_is_caught() {
        let scn = scenario();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        generate(&scn, &config(false), &dir, false).unwrap();
        // Drop the last step (Blocksworld has no idle step): the last state misses the goal.
        rewrite(&dir, 0, |v| {
            v["actions"].as_array_mut().unwrap().pop();
            v["params"].as_array_mut().unwrap().pop();
            v["states"].as_array_mut().unwrap().pop();
            v["possible_tasks"].as_array_mut().unwrap().pop();
        });
        let report = check(&dir, &scn).unwrap();
        assert!(
            report.problems.iter().any(|p| p.instance == "0000"
                && p.message.contains("d_T")
                && p.field.starts_with("states[")),
            "{:?}",
            report.problems
        );
        assert!(
            report.problems.iter().any(|p| p.field == "counts.steps"),
            "{:?}",
            report.problems
        );
    }

    #[test]
    fn a_wrong_tp_is_caught() {
        let scn = scenario();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        generate(&scn, &config(false), &dir, false).unwrap();
        rewrite(&dir, 3, |v| v["possible_tasks"][1] = json!([]));
        let report = check(&dir, &scn).unwrap();
        assert!(
            report.problems.iter().any(|p| p.instance == "0003"
                && p.field == "possible_tasks[1]"
                && p.step == Some(1)),
            "{:?}",
            report.problems
        );
    }
}
