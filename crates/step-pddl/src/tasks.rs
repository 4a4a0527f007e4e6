//! The tasks of a PDDL scenario: named goals in the state view's JSON form, validated at
//! load, with `d_T` and the possible tasks `Tp`.
//!
//! The task file has the block world's format (`step-tasks/1`):
//!
//! ```json
//! {
//!   "format": "step-tasks/1",
//!   "scenario": "blocksworld",
//!   "min_goal_distance": 2,
//!   "neutral": [{"class": "block", "values": {"location": "table"}}],
//!   "tasks": [
//!     {"name": "Tower", "description": "All five blocks in one tower.",
//!      "goal": {"block a": {"location": "table"}, "block b": {"location": "block a"}, "...": {}}}
//!   ]
//! }
//! ```
//!
//! A goal gives every visible object's attributes (the view's keys and attributes; hidden
//! objects such as arms' modes are not part of a goal). At load, each goal must be a legal
//! state of the view (its hidden objects taken from the default start, it reads back
//! through the view as written) and reachable from the default start (an optimal plan
//! by [`crate::search::plan`] within its default bound; a legal view state may still be
//! unbuildable, such as a cycle of blocks); no two goals may be equal under the permutations of the
//! declared interchangeable objects (`d_T` between them at least 1); and when
//! `min_goal_distance` is given, the default start (the problem's `:init`) must be at least
//! that far from every goal under `d_T`, so no task is done before it starts. (The block
//! world's own file uses the same field for the distance between any two goals; here
//! goals of one-attribute objects, such as Blocksworld's towers, may differ in a single
//! block's location.)
//!
//! ## `Tp`: the tasks still possible from a state
//!
//! The block world defines `Tp(S)` (SPEC §2.6) as the tasks of which `S` is an
//! intermediate state: some relabeling of the goal agrees with every *non-neutral* block
//! of `S`, where a neutral block is one in a start pose (held, or lying on the table). The
//! generic definition keeps that meaning and takes "neutral" from data:
//!
//! * the task file's `neutral` lists, per class, partial attribute values
//!   (`{"location": "table"}`); an object whose values match one of its class's entries
//!   (every attribute the entry names, compared as tokens) is neutral;
//! * without a `neutral` field, an object is neutral when its values are those of the
//!   default start.
//!
//! `T ∈ Tp(S)` iff some permutation of `T`'s goal (over the interchangeable objects) gives
//! every non-neutral visible object of `S` exactly its values in `S`. The default start
//! must be consistent with every task (checked at load), as SPEC §2.6 asks of a start.
//!
//! Why not "the goal is still reachable from `S`" (a search by [`crate::search`])? In a
//! reversible domain such as Blocksworld every goal is reachable from every state, so that
//! test would call every task possible everywhere and say nothing about what has been
//! built. Reachability is the right test only for irreversible steps; consistency is the
//! one that tells tasks apart as a structure grows, and it costs one scan of the goal's
//! permutations.

use std::collections::BTreeSet;

use serde_json::Value;

use crate::error::short;
use crate::pattern::tokens;
use crate::scenario::ScenarioError;
use crate::search::{self, SearchOptions};
use crate::view::{StateView, ViewGoal, ViewState};
use crate::world::World;

/// The format tag of a task file.
pub const TASK_FORMAT: &str = "step-tasks/1";

/// One task: a name, a description, and its goal.
#[derive(Debug, Clone)]
pub struct PddlTask {
    /// The name as the file writes it.
    pub name: String,
    /// One line describing the goal.
    pub description: String,
    /// The goal's visible values (hidden slots `None`), canonical.
    pub goal: ViewState,
    /// The goal under every permutation, for `d_T` and the planner.
    pub view_goal: ViewGoal,
}

impl PddlTask {
    /// `d_T(S, T)`.
    pub fn distance(&self, view: &StateView, s: &ViewState) -> u32 {
        self.view_goal.distance(view, s)
    }
}

/// A neutral pattern: objects of `class` whose attributes match `values`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Neutral {
    /// Index into the view's classes.
    pub class: usize,
    /// (attribute index, value tokens).
    pub values: Vec<(usize, Vec<String>)>,
}

/// A scenario's tasks, validated.
#[derive(Debug, Clone)]
pub struct PddlTaskSet {
    /// The `scenario` the file names.
    pub scenario: String,
    /// The tasks in file order.
    pub tasks: Vec<PddlTask>,
    /// The least `d_T` from the default start to each goal, if the file sets one.
    pub min_goal_distance: Option<u32>,
    /// The declared neutral patterns (`None`: neutral means "as in the default start").
    pub neutral: Option<Vec<Neutral>>,
    /// The default start's values (for the default neutrality).
    start: ViewState,
}

const FIELDS: [&str; 6] = [
    "format",
    "scenario",
    "min_goal_distance",
    "neutral",
    "tasks",
    "$comment",
];

fn normalise(name: &str) -> String {
    tokens(name).join(" ")
}

impl PddlTaskSet {
    /// Read and validate a task file for `view` over `world`; `start` is the default start
    /// as the view shows it. `file` names the file in errors.
    pub fn parse(
        text: &str,
        file: &str,
        world: &World,
        view: &StateView,
        start: &ViewState,
    ) -> Result<PddlTaskSet, ScenarioError> {
        let err = |field: String, message: String| ScenarioError::field(file, field, message);
        let v: Value = serde_json::from_str(text).map_err(|e| ScenarioError::json(file, &e))?;
        let obj = v
            .as_object()
            .ok_or_else(|| err("-".into(), "expected a JSON object".into()))?;
        if let Some(k) = obj.keys().find(|k| !FIELDS.contains(&k.as_str())) {
            return Err(err(
                short(k),
                format!("unknown field (expected {})", FIELDS[..5].join(", ")),
            ));
        }
        match obj.get("format") {
            Some(Value::String(f)) if f == TASK_FORMAT => {}
            Some(Value::String(f)) => {
                return Err(err(
                    "format".into(),
                    format!("`{}` is not `{TASK_FORMAT}`", short(f)),
                ));
            }
            _ => return Err(err("format".into(), format!("expected `{TASK_FORMAT}`"))),
        }
        let scenario = match obj.get("scenario") {
            Some(Value::String(s)) => s.clone(),
            Some(_) => return Err(err("scenario".into(), "expected a string".into())),
            None => return Err(err("scenario".into(), "missing".into())),
        };
        let min_goal_distance =
            match obj.get("min_goal_distance") {
                None => None,
                Some(x) => Some(x.as_u64().and_then(|n| u32::try_from(n).ok()).ok_or_else(
                    || err("min_goal_distance".into(), "expected a whole number".into()),
                )?),
            };
        let neutral = match obj.get("neutral") {
            None => None,
            Some(n) => Some(read_neutral(n, file, world, view)?),
        };
        let entries = obj
            .get("tasks")
            .ok_or_else(|| err("tasks".into(), "missing".into()))?
            .as_array()
            .ok_or_else(|| err("tasks".into(), "expected a list of tasks".into()))?;
        let mut tasks: Vec<PddlTask> = Vec::new();
        for (i, e) in entries.iter().enumerate() {
            let at = format!("tasks[{i}]");
            let t = e
                .as_object()
                .ok_or_else(|| err(at.clone(), "expected an object".into()))?;
            if let Some(k) = t
                .keys()
                .find(|k| !["name", "description", "goal"].contains(&k.as_str()))
            {
                return Err(err(
                    format!("{at}.{}", short(k)),
                    "unknown field (expected name, description, goal)".into(),
                ));
            }
            let string = |key: &str| match t.get(key) {
                Some(Value::String(s)) => Ok(s.trim().to_string()),
                Some(_) => Err(err(format!("{at}.{key}"), "expected a string".into())),
                None => Err(err(format!("{at}.{key}"), "missing".into())),
            };
            let name = string("name")?;
            if tokens(&name).is_empty() {
                return Err(err(
                    format!("{at}.name"),
                    "a name needs a letter or digit".into(),
                ));
            }
            let at = format!("{at} ({})", short(&name));
            if tasks.iter().any(|x| normalise(&x.name) == normalise(&name)) {
                return Err(err(format!("{at}.name"), "the name appears twice".into()));
            }
            let description = string("description")?;
            let goal_json = t
                .get("goal")
                .ok_or_else(|| err(format!("{at}.goal"), "missing".into()))?;
            let goal = view
                .read_json(world, goal_json, false)
                .map_err(|e| err(format!("{at}.goal"), e.to_string()))?;
            // Legal: with the start's hidden objects, it reads back as written.
            let mut full = goal.clone();
            for (slot, s) in full.values.iter_mut().zip(&start.values) {
                if slot.is_none() {
                    slot.clone_from(s);
                }
            }
            view.to_state(world, &full).map_err(|e| {
                err(
                    format!("{at}.goal"),
                    format!("not a legal state of the view: {e}"),
                )
            })?;
            let view_goal = view
                .goal(world, &goal)
                .map_err(|e| err(format!("{at}.goal"), e.to_string()))?;
            // Reachable from the start (a legal view state may still be unbuildable: a
            // cycle of blocks, two blocks in one hand).
            let start_state = view
                .to_state(world, start)
                .map_err(|e| err("-".into(), format!("the default start: {e}")))?;
            search::plan(
                world,
                view,
                &start_state,
                &view_goal.atoms(),
                &SearchOptions::default(),
            )
            .map_err(|e| {
                err(
                    format!("{at}.goal"),
                    format!("cannot be reached from the default start: {e}"),
                )
            })?;
            for other in &tasks {
                if other.view_goal.distance(view, &goal) == 0 {
                    return Err(err(
                        format!("{at}.goal"),
                        format!(
                            "the same goal as `{}` under the permutations of the interchangeable objects",
                            short(&other.name)
                        ),
                    ));
                }
            }
            if let Some(min) = min_goal_distance {
                let d = view_goal.distance(view, start);
                if d < min {
                    return Err(err(
                        format!("{at}.goal"),
                        format!(
                            "only {d} from the default start under d_T (min_goal_distance is {min})"
                        ),
                    ));
                }
            }
            tasks.push(PddlTask {
                name,
                description,
                goal,
                view_goal,
            });
        }
        if tasks.is_empty() {
            return Err(err("tasks".into(), "no tasks".into()));
        }
        let set = PddlTaskSet {
            scenario,
            tasks,
            min_goal_distance,
            neutral,
            start: start.clone(),
        };
        let possible = set.possible_tasks(view, start);
        if let Some(t) = set
            .tasks
            .iter()
            .find(|t| !possible.contains(&t.name.as_str()))
        {
            return Err(err(
                "neutral".into(),
                format!(
                    "the default start is not an intermediate state of `{}`: some object of the start is not neutral",
                    short(&t.name)
                ),
            ));
        }
        Ok(set)
    }

    /// The task called `name`, matched ignoring case and spacing.
    pub fn get(&self, name: &str) -> Result<&PddlTask, ScenarioError> {
        let n = normalise(name);
        self.tasks
            .iter()
            .find(|t| normalise(&t.name) == n)
            .ok_or_else(|| ScenarioError::UnknownTask {
                name: name.to_string(),
                known: self.names().join(", "),
            })
    }

    /// The task names in file order.
    pub fn names(&self) -> Vec<&str> {
        self.tasks.iter().map(|t| t.name.as_str()).collect()
    }

    /// Is slot `slot` with `values` neutral (a start pose)?
    pub fn is_neutral(&self, view: &StateView, slot: usize, values: &[String]) -> bool {
        match &self.neutral {
            None => self
                .start
                .values
                .get(slot)
                .and_then(|v| v.as_deref())
                .is_some_and(|s| {
                    s.len() == values.len()
                        && s.iter().zip(values).all(|(a, b)| tokens(a) == tokens(b))
                }),
            Some(patterns) => {
                let Some(class) = view.slots.get(slot).map(|s| s.class) else {
                    return false;
                };
                patterns.iter().any(|p| {
                    p.class == class
                        && p.values
                            .iter()
                            .all(|(ai, want)| values.get(*ai).is_some_and(|v| tokens(v) == *want))
                })
            }
        }
    }

    /// `Tp(S)`: the names of the tasks `s` is an intermediate state of, in file order.
    pub fn possible_tasks(&self, view: &StateView, s: &ViewState) -> Vec<&str> {
        let hidden = |slot: usize| {
            view.slots
                .get(slot)
                .and_then(|sl| view.classes.get(sl.class))
                .is_none_or(|c| c.hidden)
        };
        self.tasks
            .iter()
            .filter(|t| {
                t.view_goal.relabelings().iter().any(|g| {
                    s.values
                        .iter()
                        .zip(&g.values)
                        .enumerate()
                        .all(|(i, (x, y))| {
                            if hidden(i) {
                                return true;
                            }
                            let Some(x) = x else { return true };
                            self.is_neutral(view, i, x) || Some(x) == y.as_ref()
                        })
                })
            })
            .map(|t| t.name.as_str())
            .collect()
    }
}

fn read_neutral(
    n: &Value,
    file: &str,
    world: &World,
    view: &StateView,
) -> Result<Vec<Neutral>, ScenarioError> {
    let err = |field: String, message: String| ScenarioError::field(file, field, message);
    let list = n
        .as_array()
        .ok_or_else(|| err("neutral".into(), "expected a list".into()))?;
    let mut out = Vec::new();
    for (i, e) in list.iter().enumerate() {
        let at = format!("neutral[{i}]");
        let o = e
            .as_object()
            .ok_or_else(|| err(at.clone(), "expected {\"class\", \"values\"}".into()))?;
        if let Some(k) = o
            .keys()
            .find(|k| !["class", "values"].contains(&k.as_str()))
        {
            return Err(err(
                format!("{at}.{}", short(k)),
                "unknown field (expected class, values)".into(),
            ));
        }
        let cname = o
            .get("class")
            .and_then(Value::as_str)
            .ok_or_else(|| err(format!("{at}.class"), "expected a class's name".into()))?;
        let class = view
            .classes
            .iter()
            .position(|c| c.name == cname)
            .ok_or_else(|| {
                err(
                    format!("{at}.class"),
                    format!("`{}` is not a class of the view", short(cname)),
                )
            })?;
        let c = view
            .classes
            .get(class)
            .ok_or_else(|| err(format!("{at}.class"), "no such class".into()))?;
        if c.hidden {
            return Err(err(
                format!("{at}.class"),
                "a hidden class is never compared, so it needs no neutral values".into(),
            ));
        }
        let values = o
            .get("values")
            .and_then(Value::as_object)
            .ok_or_else(|| err(format!("{at}.values"), "expected an object".into()))?;
        if values.is_empty() {
            return Err(err(
                format!("{at}.values"),
                "empty: it would make every object neutral".into(),
            ));
        }
        let mut vs = Vec::new();
        for (a, v) in values {
            let field = format!("{at}.values.{}", short(a));
            let ai = c
                .attributes
                .iter()
                .position(|x| x == a)
                .ok_or_else(|| err(field.clone(), "not an attribute of the class".into()))?;
            let v = v
                .as_str()
                .ok_or_else(|| err(field.clone(), "expected a string".into()))?;
            let known: BTreeSet<Vec<String>> = view
                .attribute_values(world, class, a)?
                .iter()
                .map(|x| tokens(x))
                .collect();
            if !known.contains(&tokens(v)) {
                return Err(err(
                    field,
                    format!("`{}` is not a value the attribute can take", short(v)),
                ));
            }
            vs.push((ai, tokens(v)));
        }
        out.push(Neutral { class, values: vs });
    }
    Ok(out)
}
