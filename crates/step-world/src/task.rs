//! The tasks: goal structures loaded from a scenario's data file, validated at load.
//!
//! The block scenario's eight tasks live in `scenarios/blocks/tasks.json` (built into the
//! binary; another file can be loaded with [`TaskSet::load`]). Each task is a full goal
//! state of all five blocks plus optional *claims* that the loader verifies, so the file
//! carries its own design constraints (SPEC §2.5):
//!
//! * `shares_prefix: [{task, placements}]` — some construction order of both goals starts
//!   with the same `placements` blocks in the same states;
//! * `base_differs_from: {task, levels}` — the two goals differ, and only in blocks below
//!   support level `levels` (0 = on the table);
//! * `single_column: true` — one block on the table, every other on exactly one block, and
//!   no block carrying two.
//!
//! Every file also declares `min_goal_distance`: any two goals are at least that far apart
//! under `d_T`. Every goal must be complete (no block held), legal, and buildable from the
//! start layout by the rules. A file that breaks any of these is an error naming the task
//! and, where there is one, the block.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::action::{ArmAction, StepAction};
use crate::block::{BlockId, BlockState, Location, Orientation, TopFace, normalise};
use crate::distance::Goal;
use crate::error::WorldError;
use crate::rules::{ArmParams, AssistanceParams, apply, placement_into};
use crate::state::State;
use crate::text::echo;

/// The built-in block scenario's task file.
pub const BUILTIN_TASKS: &str = include_str!("../../../scenarios/blocks/tasks.json");

/// Format tag of a task file.
pub const TASK_FORMAT: &str = "step-tasks/1";

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TaskFile {
    format: String,
    scenario: String,
    min_goal_distance: u32,
    tasks: Vec<TaskEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TaskEntry {
    name: String,
    description: String,
    goal: serde_json::Value,
    #[serde(default)]
    claims: Claims,
}

/// Design constraints a task file states about a goal, checked at load.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Claims {
    /// Goals this one shares a construction prefix with.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shares_prefix: Vec<PrefixClaim>,
    /// A goal this one differs from only in its base.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_differs_from: Option<BaseClaim>,
    /// The goal is one column.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub single_column: bool,
}

/// `shares_prefix` entry.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrefixClaim {
    /// The other task.
    pub task: String,
    /// At least this many placements in common.
    pub placements: usize,
}

/// `base_differs_from` entry.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaseClaim {
    /// The other task.
    pub task: String,
    /// Differences only below this support level.
    pub levels: usize,
}

/// One task: a name, a description and a goal.
#[derive(Debug, Clone)]
pub struct Task {
    /// The name, exactly as the paper writes it (e.g. `Low base tuning fork`).
    pub name: String,
    /// One line describing the structure.
    pub description: String,
    /// The goal state (all five blocks placed, arms free).
    pub goal: State,
    /// The goal's relabelings, for `d_T` and `Tp`.
    pub relabeled: Goal,
    /// The claims the file made about this goal (all verified).
    pub claims: Claims,
}

impl Task {
    /// `d_T(S, T)`.
    pub fn distance(&self, s: &State) -> u32 {
        self.relabeled.distance(s)
    }
}

/// A scenario's tasks, validated.
#[derive(Debug, Clone)]
pub struct TaskSet {
    /// The scenario name (e.g. `blocks`).
    pub scenario: String,
    /// The tasks in file order.
    pub tasks: Vec<Task>,
    /// The minimum `d_T` between two goals that the file declares and the loader checked.
    pub min_goal_distance: u32,
}

/// The start layout used to check that a goal is buildable: every block lying on its face
/// on the table, arms free.
pub fn flat_start() -> State {
    State::from_blocks([BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel); 5])
}

impl TaskSet {
    /// The built-in block scenario.
    pub fn builtin() -> Result<TaskSet, WorldError> {
        Self::from_json(BUILTIN_TASKS, "scenarios/blocks/tasks.json")
    }

    /// Load and validate a task file.
    pub fn load(path: &Path) -> Result<TaskSet, WorldError> {
        let shown = path.display().to_string();
        let text = step_io::read_text(path, step_io::Kind::Scenario).map_err(|e| {
            WorldError::BadTaskFile {
                path: shown.clone(),
                task: "-".into(),
                reason: e.reason.to_string(),
            }
        })?;
        Self::from_json(&text, &shown)
    }

    /// Parse and validate a task file's text; `path` names it in errors.
    pub fn from_json(text: &str, path: &str) -> Result<TaskSet, WorldError> {
        let err = |task: &str, reason: String| WorldError::BadTaskFile {
            path: path.to_string(),
            task: task.to_string(),
            reason,
        };
        let file: TaskFile = serde_json::from_str(text).map_err(|e| err("-", e.to_string()))?;
        if file.format != TASK_FORMAT {
            return Err(err(
                "-",
                format!("format `{}` is not `{TASK_FORMAT}`", echo(&file.format)),
            ));
        }
        let mut tasks: Vec<Task> = Vec::new();
        for entry in file.tasks {
            let name = entry.name.trim().to_string();
            if name.is_empty() {
                return Err(err("-", "a task has an empty name".into()));
            }
            if tasks.iter().any(|t| normalise(&t.name) == normalise(&name)) {
                return Err(err(&name, "the name appears twice".into()));
            }
            let goal: State =
                serde_json::from_value(entry.goal).map_err(|e| err(&name, format!("goal: {e}")))?;
            for (b, bs) in goal.iter() {
                if let Location::Gripper(_) = bs.location {
                    return Err(err(
                        &name,
                        format!("block {b}: a goal cannot have a held block"),
                    ));
                }
            }
            goal.validate().map_err(|e| err(&name, e.to_string()))?;
            build_order(&goal).map_err(|reason| err(&name, reason))?;
            tasks.push(Task {
                name,
                description: entry.description,
                relabeled: Goal::new(&goal),
                goal,
                claims: entry.claims,
            });
        }
        if tasks.is_empty() {
            return Err(err("-", "no tasks".into()));
        }
        let set = TaskSet {
            scenario: file.scenario,
            tasks,
            min_goal_distance: file.min_goal_distance,
        };
        set.check_claims()
            .map_err(|(task, reason)| err(&task, reason))?;
        Ok(set)
    }

    fn check_claims(&self) -> Result<(), (String, String)> {
        for (i, a) in self.tasks.iter().enumerate() {
            for b in self.tasks.iter().skip(i + 1) {
                let d = b.relabeled.distance(&a.goal);
                if d < self.min_goal_distance {
                    return Err((
                        a.name.clone(),
                        format!(
                            "its goal is only {d} from {}'s under d_T (min_goal_distance is {})",
                            b.name, self.min_goal_distance
                        ),
                    ));
                }
            }
            let other = |name: &str| self.get(name).map_err(|e| (a.name.clone(), e.to_string()));
            for claim in &a.claims.shares_prefix {
                let b = other(&claim.task)?;
                let shared = shared_prefix(&a.goal, &b.relabeled);
                if shared < claim.placements {
                    return Err((
                        a.name.clone(),
                        format!(
                            "shares a prefix of {shared} placements with {}, not {}",
                            b.name, claim.placements
                        ),
                    ));
                }
            }
            if let Some(claim) = &a.claims.base_differs_from {
                let b = other(&claim.task)?;
                check_base_differs(&a.goal, b, claim.levels).map_err(|r| (a.name.clone(), r))?;
            }
            if a.claims.single_column {
                check_single_column(&a.goal).map_err(|r| (a.name.clone(), r))?;
            }
        }
        Ok(())
    }

    /// The task called `name`, matched ignoring case and spacing.
    pub fn get(&self, name: &str) -> Result<&Task, WorldError> {
        self.index_of(name).map(|i| &self.tasks[i])
    }

    /// Position of the task called `name`, matched ignoring case and spacing.
    pub fn index_of(&self, name: &str) -> Result<usize, WorldError> {
        let n = normalise(name);
        self.tasks
            .iter()
            .position(|t| normalise(&t.name) == n)
            .ok_or_else(|| WorldError::UnknownTask {
                name: name.to_string(),
                known: self.names().join(", "),
            })
    }

    /// The task names in file order.
    pub fn names(&self) -> Vec<&str> {
        self.tasks.iter().map(|t| t.name.as_str()).collect()
    }

    /// `Tp(S)`: the names of the tasks `S` is an intermediate state of, in file order.
    pub fn possible_tasks(&self, s: &State) -> Vec<&str> {
        self.tasks
            .iter()
            .filter(|t| t.relabeled.consistent(s))
            .map(|t| t.name.as_str())
            .collect()
    }
}

/// A one-arm construction of `goal` from [`flat_start`], bottom level first: the proof that
/// a goal is buildable. Returns the steps, or why a block cannot be placed.
pub fn build_order(goal: &State) -> Result<Vec<(StepAction, AssistanceParams)>, String> {
    let mut order: Vec<BlockId> = BlockId::ALL.to_vec();
    let mut levels = Vec::new();
    for b in BlockId::ALL {
        levels.push(
            goal.level(b)
                .ok_or_else(|| format!("block {b} has no support level"))?,
        );
    }
    order.sort_by_key(|b| levels.get(b.index()).copied().unwrap_or(0));
    let mut s = flat_start();
    let mut steps = Vec::new();
    for b in order {
        let (place, params) =
            placement_into(b, goal.block(b)).ok_or_else(|| format!("block {b} is not placed"))?;
        for (action, p) in [
            (ArmAction::Pick(b), ArmParams::None),
            (place, params),
            (ArmAction::Withdraw, ArmParams::None),
        ] {
            let step = StepAction::new(action, ArmAction::Idle);
            let ap = AssistanceParams {
                left: p,
                right: ArmParams::None,
            };
            s = apply(&s, &step, &ap).map_err(|e| format!("block {b} cannot be built: {e}"))?;
            steps.push((step, ap));
        }
    }
    if s.blocks != goal.blocks {
        return Err("the construction does not reach the goal".into());
    }
    Ok(steps)
}

/// Size of the largest support-closed set of blocks (a construction prefix) in which `a`
/// and some relabeling of `b` agree.
pub fn shared_prefix(a: &State, b: &Goal) -> usize {
    let mut best = 0;
    for g in b.relabelings() {
        let mut same: Vec<bool> = a.blocks.iter().zip(g.iter()).map(|(x, y)| x == y).collect();
        loop {
            let mut changed = false;
            for (i, bs) in a.blocks.iter().enumerate() {
                let unsupported = bs.location.base().is_some_and(|base| {
                    base.blocks()
                        .any(|x| !same.get(x.index()).copied().unwrap_or(false))
                });
                if unsupported && let Some(s) = same.get_mut(i).filter(|s| **s) {
                    *s = false;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        best = best.max(same.iter().filter(|&&x| x).count());
    }
    best
}

fn check_base_differs(a: &State, b: &Task, levels: usize) -> Result<(), String> {
    let d = b.relabeled.distance(a);
    if d == 0 {
        return Err(format!("its goal is the same as {}'s", b.name));
    }
    let ok = b.relabeled.relabelings().any(|g| {
        crate::distance::block_distance(&a.blocks, g) == d
            && BlockId::ALL.iter().all(|&x| {
                let same = a.block(x) == g.get(x.index()).unwrap_or(a.block(x));
                let low = a.level(x).is_some_and(|l| l < levels);
                same || low
            })
    });
    if ok {
        Ok(())
    } else {
        Err(format!(
            "differs from {} above support level {levels}, not only in its base",
            b.name
        ))
    }
}

fn check_single_column(g: &State) -> Result<(), String> {
    let mut on_table = 0;
    for (b, bs) in g.iter() {
        match bs.location {
            Location::Table => on_table += 1,
            Location::On(crate::block::Base::One(_)) => {}
            _ => return Err(format!("block {b} is not in a single column")),
        }
        if g.resting_on(b).count() > 1 {
            return Err(format!("block {b} carries more than one block"));
        }
    }
    if on_table == 1 {
        Ok(())
    } else {
        Err(format!(
            "{on_table} blocks stand on the table, a column has one"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER_NAMES: [&str; 8] = [
        "Tuning fork",
        "Low base tuning fork",
        "Bridge",
        "Arch",
        "Snake",
        "Horse",
        "Frame",
        "Stacking",
    ];

    #[test]
    fn the_builtin_file_has_the_paper_tasks_and_passes_its_checks() {
        let set = TaskSet::builtin().unwrap();
        assert_eq!(set.names(), PAPER_NAMES);
        assert_eq!(set.min_goal_distance, 2);
        for t in &set.tasks {
            assert_eq!(t.distance(&t.goal), 0);
            assert_eq!(
                set.possible_tasks(&t.goal).first().copied(),
                Some(t.name.as_str())
            );
        }
        // A start layout is consistent with every task.
        assert_eq!(set.possible_tasks(&flat_start()).len(), 8);
    }

    #[test]
    fn arch_prefix_with_bridge_and_horse() {
        let set = TaskSet::builtin().unwrap();
        let arch = set.get("arch").unwrap();
        for other in ["Bridge", "Horse"] {
            assert!(shared_prefix(&arch.goal, &set.get(other).unwrap().relabeled) >= 3);
        }
        assert!(shared_prefix(&arch.goal, &set.get("Stacking").unwrap().relabeled) < 3);
    }

    fn file_with(edit: impl FnOnce(&mut serde_json::Value)) -> Result<TaskSet, WorldError> {
        let mut v: serde_json::Value = serde_json::from_str(BUILTIN_TASKS).unwrap();
        edit(&mut v);
        TaskSet::from_json(&v.to_string(), "t.json")
    }

    #[test]
    fn a_bad_file_names_task_and_block() {
        let e = file_with(|v| v["tasks"][7]["goal"]["block 3"]["location"] = "block 3".into())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("t.json") && e.contains("Stacking") && e.contains("block 3"),
            "{e}"
        );

        let e = file_with(|v| v["tasks"][2]["goal"]["block 4"]["location"] = "block 9".into())
            .unwrap_err()
            .to_string();
        assert!(e.contains("Bridge") && e.contains("block 9"), "{e}");

        let e = file_with(|v| {
            v["tasks"][0]["goal"]["block 5"] = serde_json::json!({
                "location": "left gripper", "orientation": "NA", "top_face": "NA",
                "specific_location": "NA"});
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("Tuning fork") && e.contains("block 5") && e.contains("held"),
            "{e}"
        );
    }

    #[test]
    fn claims_are_checked() {
        // Make Horse equal to Bridge but one attribute: too close.
        let e = file_with(|v| v["tasks"][5]["goal"] = v["tasks"][2]["goal"].clone())
            .unwrap_err()
            .to_string();
        assert!(e.contains("Bridge") && e.contains("d_T"), "{e}");
        // Claim a longer prefix than there is.
        let e = file_with(|v| v["tasks"][3]["claims"]["shares_prefix"][0]["placements"] = 4.into())
            .unwrap_err()
            .to_string();
        assert!(e.contains("Arch") && e.contains("prefix of 3"), "{e}");
        // A column claim on a non-column.
        let e = file_with(|v| v["tasks"][2]["claims"]["single_column"] = true.into())
            .unwrap_err()
            .to_string();
        assert!(e.contains("Bridge") && e.contains("column"), "{e}");
        // Base claim where the tops differ too.
        let e = file_with(|v| {
            v["tasks"][1]["goal"]["block 5"]["orientation"] = "lie on side".into();
            v["tasks"][1]["goal"]["block 5"]["top_face"] = "perpendicular".into();
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("Low base tuning fork") && e.contains("base"),
            "{e}"
        );
    }

    #[test]
    fn a_megabyte_in_a_task_file_or_name_is_echoed_short() {
        let big = "y".repeat(1 << 20);
        let e = file_with(|v| v["tasks"][2]["goal"]["block 4"]["top_face"] = big.clone().into())
            .unwrap_err()
            .to_string();
        assert!(
            e.len() < 600
                && e.contains("Bridge")
                && e.contains("block 4")
                && e.contains("top_face"),
            "{e}"
        );
        let e = file_with(|v| v["tasks"][2]["name"] = big.clone().into())
            .unwrap_err()
            .to_string();
        assert!(e.len() < 600 && e.contains("t.json"), "{e}");
        let e = file_with(|v| v["format"] = big.clone().into())
            .unwrap_err()
            .to_string();
        assert!(e.len() < 600 && e.contains("format"), "{e}");
        let e = TaskSet::builtin()
            .unwrap()
            .get(&big)
            .unwrap_err()
            .to_string();
        assert!(e.len() < 600 && e.contains("Stacking"), "{e}");
    }

    #[test]
    fn unknown_task_lists_the_known_ones() {
        let set = TaskSet::builtin().unwrap();
        assert!(set.get("  low BASE   tuning Fork").is_ok());
        let e = set.get("Pyramid").unwrap_err().to_string();
        assert!(e.contains("Pyramid") && e.contains("Stacking"), "{e}");
    }
}
