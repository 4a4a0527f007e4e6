//! `step dataset check`: everything a dataset claims, verified.
//!
//! Unlike [`super::Dataset::load`], which stops at the first malformed line, the check reads
//! every line and lists every problem: schema errors (file, line, field), then for each
//! instance a replay of every step with [`step_world::apply`] and the recorded parameters
//! against the recorded states, the poses read back with [`crate::geometry::to_abstract`],
//! `Tp` recomputed with [`super::recorded_possible_tasks`], the final state at `d_T = 0`,
//! and every image decoded as a PNG of the recorded size.

use std::collections::BTreeSet;
use std::fmt;
use std::path::Path;

use rayon::prelude::*;
use step_world::{ArmMode, State, TaskSet, apply};

use super::format::{dataset_dir, line_id, lines, parse_instance, parse_meta, read_text};
use super::{
    DatasetError, DatasetMeta, INSTANCES_FILE, ImageSize, Instance, META_FILE,
    recorded_possible_tasks,
};
use crate::geometry::to_abstract;

/// One problem found by [`check()`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// The instance id, or `file:line` when the line has no readable id.
    pub instance: String,
    /// The step `k` (of `S_k`, `A_k`, `I_k`) when the problem is at one.
    pub step: Option<usize>,
    /// The field, with indices (`actions[3]`, `states[4].poses`, `images[2]`).
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "instance {}", self.instance)?;
        if let Some(k) = self.step {
            write!(f, ", step {k}")?;
        }
        write!(f, ", field {}: {}", self.field, self.message)
    }
}

/// What [`check()`] looked at and found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CheckReport {
    /// Lines read.
    pub instances: usize,
    /// Steps replayed.
    pub steps: usize,
    /// Images decoded.
    pub images: usize,
    /// Every problem, in file order.
    pub problems: Vec<Problem>,
}

impl CheckReport {
    /// No problems?
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

pub(crate) fn problem(
    instance: &str,
    step: Option<usize>,
    field: impl Into<String>,
    message: impl Into<String>,
) -> Problem {
    Problem {
        instance: instance.to_string(),
        step,
        field: field.into(),
        message: message.into(),
    }
}

/// Check the dataset in `dir` against the built-in tasks. An `Err` only when the directory
/// cannot be read at all; everything else is a [`Problem`] in the report.
pub fn check(dir: &Path) -> Result<CheckReport, DatasetError> {
    let tasks = TaskSet::builtin().map_err(|e| DatasetError::Io {
        file: "scenarios/blocks/tasks.json".into(),
        message: e.to_string(),
    })?;
    check_with_tasks(dir, &tasks)
}

/// [`check()`] against a task set of your own.
pub fn check_with_tasks(dir: &Path, tasks: &TaskSet) -> Result<CheckReport, DatasetError> {
    check_lines(
        dir,
        |text: &str| parse_meta(text, tasks),
        |raw: &str, line: usize| {
            parse_instance(raw, line, tasks).map_err(|e| match e {
                DatasetError::Field { field, message, .. } => {
                    (field, format!("{INSTANCES_FILE}:{line}: {message}"))
                }
                other => ("-".to_string(), other.to_string()),
            })
        },
        |i: &Instance| LineSummary::of(i),
        |inst, image_size| check_instance(dir, inst, tasks, image_size),
    )
}

/// The check of every scenario's dataset: `dataset.json` read by `meta`, each line of
/// `instances.jsonl` by `parse` (an unreadable one is a problem naming its instance, field
/// and step: `(field, message)`), the counts cross-checked with `dataset.json` through
/// `summary`, and every readable instance checked by `check_one` in parallel (its steps,
/// images and problems).
pub(crate) fn check_lines<I: Sync>(
    dir: &Path,
    meta: impl FnOnce(&str) -> Result<DatasetMeta, DatasetError>,
    parse: impl Fn(&str, usize) -> Result<I, (String, String)>,
    summary: impl for<'a> Fn(&'a I) -> LineSummary<'a>,
    check_one: impl Fn(&I, Option<ImageSize>) -> (usize, usize, Vec<Problem>) + Sync,
) -> Result<CheckReport, DatasetError> {
    dataset_dir(dir)?;
    let mut report = CheckReport::default();
    let meta = match read_text(dir, META_FILE, step_io::Kind::DatasetMeta).and_then(|t| meta(&t)) {
        Ok(m) => Some(m),
        Err(e) => {
            report
                .problems
                .push(problem(META_FILE, None, "-", e.to_string()));
            None
        }
    };
    let text = match read_text(dir, INSTANCES_FILE, step_io::Kind::DatasetLines) {
        Ok(t) => t,
        Err(e) => {
            report
                .problems
                .push(problem(INSTANCES_FILE, None, "-", e.to_string()));
            return Ok(report);
        }
    };
    let mut instances = Vec::new();
    let mut unreadable = 0;
    for (line, raw) in lines(&text) {
        report.instances += 1;
        match parse(raw, line) {
            Ok(i) => instances.push(i),
            Err((field, message)) => {
                unreadable += 1;
                let label = line_id(raw).unwrap_or_else(|| format!("{INSTANCES_FILE}:{line}"));
                let step = step_of_field(&field);
                report.problems.push(problem(&label, step, field, message));
            }
        }
    }
    if let Some(meta) = &meta {
        let lines: Vec<LineSummary<'_>> = instances.iter().map(&summary).collect();
        check_meta(meta, &lines, unreadable, &mut report);
    }
    let image_size = meta.as_ref().and_then(|m| m.image_size);
    let per_instance: Vec<(usize, usize, Vec<Problem>)> = instances
        .par_iter()
        .map(|inst| check_one(inst, image_size))
        .collect();
    for (steps, images, problems) in per_instance {
        report.steps += steps;
        report.images += images;
        report.problems.extend(problems);
    }
    Ok(report)
}

/// Cross-checks with `dataset.json`. Counts that depend on the content of lines that could
/// not be read (`unreadable`) are not compared: the line's own problem says enough.
/// What [`check_meta`] needs of a readable line, whatever the scenario.
pub(crate) struct LineSummary<'a> {
    pub id: &'a str,
    pub operator: &'a str,
    pub task: &'a str,
    pub steps: usize,
    pub images: usize,
}

impl<'a> LineSummary<'a> {
    fn of(i: &'a Instance) -> Self {
        LineSummary {
            id: &i.id,
            operator: &i.operator,
            task: &i.task,
            steps: i.len(),
            images: i.images.len(),
        }
    }
}

/// Unique ids, listed operators, and the counts `dataset.json` records.
pub(crate) fn check_meta(
    meta: &DatasetMeta,
    instances: &[LineSummary<'_>],
    unreadable: usize,
    report: &mut CheckReport,
) {
    let mut ids = BTreeSet::new();
    let listed: BTreeSet<&str> = meta.operators.iter().map(|o| o.id.as_str()).collect();
    for i in instances {
        if !ids.insert(i.id) {
            report
                .problems
                .push(problem(i.id, None, "id", "the id appears twice"));
        }
        if !listed.contains(i.operator) {
            report.problems.push(problem(
                i.id,
                None,
                "operator",
                format!(
                    "`{}` is not one of the operators of {META_FILE}",
                    i.operator
                ),
            ));
        }
    }
    if let Some(c) = &meta.counts {
        let steps: usize = instances.iter().map(|i| i.steps).sum();
        let images: usize = instances.iter().map(|i| i.images).sum();
        for (field, recorded, actual, needs_all) in [
            ("counts.instances", c.instances, report.instances, false),
            ("counts.operators", c.operators, meta.operators.len(), false),
            ("counts.steps", c.steps, steps, true),
            ("counts.images", c.images, images, true),
        ] {
            if recorded != actual && !(needs_all && unreadable > 0) {
                report.problems.push(problem(
                    META_FILE,
                    None,
                    field,
                    format!("records {recorded}, found {actual}"),
                ));
            }
        }
    }
    for t in meta.tasks.iter().filter(|_| unreadable == 0) {
        let actual = instances.iter().filter(|i| i.task == t.name).count();
        if actual != t.instances {
            report.problems.push(problem(
                META_FILE,
                None,
                format!("tasks[{}]", t.name),
                format!("records {} instances, found {actual}", t.instances),
            ));
        }
    }
}

/// Replay, poses, Tp, final state and images of one instance.
fn check_instance(
    dir: &Path,
    inst: &Instance,
    tasks: &TaskSet,
    image_size: Option<ImageSize>,
) -> (usize, usize, Vec<Problem>) {
    let id = inst.id.as_str();
    let mut out = Vec::new();
    if let Some(s0) = inst.states.first()
        && (s0.arms.left != ArmMode::Free || s0.arms.right != ArmMode::Free)
    {
        out.push(problem(
            id,
            Some(0),
            "states[0].arms",
            "both arms must be free at the start",
        ));
    }
    for (k, s) in inst.states.iter().enumerate() {
        if let Err(e) = s.validate() {
            out.push(problem(id, Some(k), format!("states[{k}]"), e.to_string()));
        }
    }
    for (i, (a, p)) in inst.actions.iter().zip(&inst.params).enumerate() {
        let k = i + 1;
        let (Some(prev), Some(recorded)) = (inst.states.get(i), inst.states.get(k)) else {
            continue;
        };
        match apply(prev, a, p) {
            Err(e) => out.push(problem(
                id,
                Some(k),
                format!("actions[{i}]"),
                format!("`{a}` is not executable from states[{i}]: {e}"),
            )),
            Ok(next) if next.blocks != recorded.blocks => out.push(problem(
                id,
                Some(k),
                format!("states[{k}].blocks"),
                block_diff(&next, recorded, "replay gives", "recorded"),
            )),
            Ok(next) if next.arms != recorded.arms => out.push(problem(
                id,
                Some(k),
                format!("states[{k}].arms"),
                format!(
                    "replay gives left {}, right {}; recorded left {}, right {}",
                    next.arms.left, next.arms.right, recorded.arms.left, recorded.arms.right
                ),
            )),
            Ok(_) => {}
        }
    }
    for (k, (s, pose)) in inst.states.iter().zip(&inst.poses).enumerate() {
        if let Some(layout) = pose {
            match to_abstract(layout, s.arms) {
                Ok(read) if read.blocks == s.blocks => {}
                Ok(read) => out.push(problem(
                    id,
                    Some(k),
                    format!("states[{k}].poses"),
                    block_diff(&read, s, "poses read", "blocks say"),
                )),
                Err(e) => out.push(problem(
                    id,
                    Some(k),
                    format!("states[{k}].poses"),
                    e.to_string(),
                )),
            }
        }
    }
    for (k, (s, tp)) in inst.states.iter().zip(&inst.possible_tasks).enumerate() {
        let expected = recorded_possible_tasks(tasks, s, &inst.task);
        if *tp != expected {
            out.push(problem(
                id,
                Some(k),
                format!("possible_tasks[{k}]"),
                format!(
                    "recorded [{}], the rule gives [{}]",
                    tp.join(", "),
                    expected.join(", ")
                ),
            ));
        }
    }
    if let (Some(last), Ok(task)) = (inst.states.last(), tasks.get(&inst.task)) {
        let d = task.distance(last);
        if d != 0 {
            let n = inst.states.len() - 1;
            out.push(problem(
                id,
                Some(n),
                format!("states[{n}]"),
                format!("the final state is d_T = {d} from {}, not 0", task.name),
            ));
        }
    }
    let mut images = 0;
    for (k, rel) in inst.images.iter().enumerate() {
        images += 1;
        if let Err(m) = check_png(dir, &dir.join(rel), image_size) {
            out.push(problem(
                id,
                Some(k),
                format!("images[{k}]"),
                format!("{rel}: {m}"),
            ));
        }
    }
    (inst.actions.len(), images, out)
}

/// The step a field refers to: `actions[i]` and `params[i]` are step `i + 1`; `states[k]`,
/// `possible_tasks[k]` and `images[k]` are step `k`.
pub(crate) fn step_of_field(field: &str) -> Option<usize> {
    let (name, rest) = field.split_once('[')?;
    let index: usize = rest.split_once(']')?.0.parse().ok()?;
    match name {
        "actions" | "params" => Some(index + 1),
        "states" | "possible_tasks" | "images" => Some(index),
        _ => None,
    }
}

/// The blocks in which `a` and `b` differ, each with both values.
fn block_diff(a: &State, b: &State, a_says: &str, b_says: &str) -> String {
    a.iter()
        .zip(b.iter())
        .filter(|((_, x), (_, y))| x != y)
        .map(|((blk, x), (_, y))| {
            format!(
                "block {blk}: {a_says} {}, {b_says} {}",
                describe(x),
                describe(y)
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

fn describe(b: &step_world::BlockState) -> String {
    format!(
        "({}, {}, {}, {})",
        b.location, b.orientation, b.top_face, b.specific_location
    )
}

/// Read the PNG through `step_io` (a regular file inside the dataset, within the image
/// caps) and decode it whole; check its size when one is recorded.
pub(crate) fn check_png(dir: &Path, path: &Path, size: Option<ImageSize>) -> Result<(), String> {
    let png = step_io::read_png(path, Some(dir)).map_err(|e| e.reason.to_string())?;
    let (w, h) = (png.width, png.height);
    if let Some(s) = size
        && (w, h) != (s.width, s.height)
    {
        return Err(format!(
            "{w}×{h}, but dataset.json records {}×{}",
            s.width, s.height
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_name_their_step() {
        assert_eq!(step_of_field("actions[3]"), Some(4));
        assert_eq!(step_of_field("params[0]"), Some(1));
        assert_eq!(step_of_field("states[2].blocks"), Some(2));
        assert_eq!(step_of_field("images[5]"), Some(5));
        assert_eq!(step_of_field("possible_tasks[0][1]"), Some(0));
        assert_eq!(step_of_field("task"), None);
        assert_eq!(step_of_field("-"), None);
    }

    #[test]
    fn problems_print_instance_step_and_field() {
        let p = problem("0003", Some(2), "images[2]", "missing");
        assert_eq!(
            p.to_string(),
            "instance 0003, step 2, field images[2]: missing"
        );
        let q = problem("0003", None, "task", "unknown");
        assert_eq!(q.to_string(), "instance 0003, field task: unknown");
    }
}
