//! Storyboards: the ground-truth hand-over state beside the states a method predicted,
//! as one PNG, for `step plan --storyboard` and the HTML report, in any scenario.
//!
//! Each state is drawn by the scenario's renderer ([`RecordedScenario::drawer`]: the block
//! world's camera, with its arms' modes; or the manifest's, `stacks` for Blocksworld). The
//! report reads stored plans back in the scenario's types ([`stored_plan`]).

use std::path::{Path, PathBuf};

use rusqlite::{Connection, OptionalExtension, params};
use serde_json::Value;
use step_planner::{PlanResult, PlanResultOf};
use step_scenario::Scenario;
use step_sim::render::{RenderOptions, storyboard_of};

use crate::error::EvalError;
use crate::handover::cut;
use crate::recorded::{RecordedScenario, Recordings};
use crate::run::RESULTS_DB;

/// A plan in its scenario's own words: states in the view's JSON, steps as step texts,
/// parameters as they serialize ([`crate::plan::result_view`]); what the results store.
pub type PlanView = PlanResult<Value, String, Value>;

/// Draws one state of a scenario as a storyboard panel (the error says why it cannot).
pub type Drawer<'a, S> =
    Box<dyn Fn(&<S as Scenario>::State, &RenderOptions) -> Result<tiny_skia::Pixmap, String> + 'a>;

/// A plan as the results store it, read back in the scenario's types: as it serializes
/// (the block world's), or from its own words ([`PlanView`]: a PDDL scenario's states
/// read through its view, its steps through its step texts). `None` if it reads as
/// neither.
pub fn stored_plan<S: Scenario>(scn: &S, text: &str) -> Option<PlanResultOf<S>> {
    if let Ok(plan) = serde_json::from_str::<PlanResultOf<S>>(text) {
        return Some(plan);
    }
    let v: PlanView = serde_json::from_str(text).ok()?;
    let state = |j: &Value| scn.read_state_json(&j.to_string(), &[]).ok();
    let steps: Vec<S::Step> = v
        .steps
        .iter()
        .map(|t| scn.parse_step(t).ok())
        .collect::<Option<_>>()?;
    Some(PlanResult {
        method: v.method,
        task: v.task,
        state: v.state.as_ref().and_then(state),
        params: vec![None; steps.len()],
        steps,
        states: v.states.iter().map(state).collect::<Option<_>>()?,
        flags: v.flags,
        d_t: v.d_t,
        rollouts: Vec::new(),
        failures: v.failures,
        options: v.options,
        label: v.label,
    })
}

/// Folder of the report's storyboards, inside the run directory.
pub const STORYBOARDS_DIR: &str = "storyboards";

/// How many units the report draws.
pub const REPORT_STORYBOARDS: usize = 3;

/// A storyboard PNG: `truth` (if known) and then every predicted state of `plan`. A
/// predicted state that cannot exist has no layout to draw; it is left out and named in
/// the returned notes.
pub fn storyboard<S: RecordedScenario>(
    scn: &S,
    truth: Option<&S::State>,
    plan: &PlanResultOf<S>,
    opts: &RenderOptions,
) -> Result<(Vec<u8>, Vec<String>), EvalError> {
    storyboard_drawn::<S>(&scn.drawer()?, truth, plan, opts).map(|(png, skipped, _)| (png, skipped))
}

/// A storyboard's PNG, the notes on the states left out, and the indices (into
/// `plan.states`) of the predicted states drawn.
type Drawn = (Vec<u8>, Vec<String>, Vec<usize>);

/// [`storyboard`], with the indices of the predicted states drawn.
fn storyboard_drawn<S: Scenario>(
    draw: &Drawer<'_, S>,
    truth: Option<&S::State>,
    plan: &PlanResultOf<S>,
    opts: &RenderOptions,
) -> Result<Drawn, EvalError> {
    let draw = |s: &S::State| draw(s, opts);
    let mut drawn = Vec::new();
    let mut panels = Vec::new();
    let mut labels = Vec::new();
    let mut skipped = Vec::new();
    if let Some(t) = truth {
        let panel = draw(t).map_err(|e| EvalError::Storyboard {
            message: format!("the ground truth S_k cannot be drawn: {e}"),
        })?;
        panels.push(panel);
        labels.push("ground truth S_k".to_string());
    }
    for (i, s) in plan.states.iter().enumerate() {
        let d = plan
            .d_t
            .get(i)
            .map(|d| format!(", d_T {d}"))
            .unwrap_or_default();
        let label = if i == 0 {
            format!("estimated S_k{d}")
        } else {
            format!("after step {i}{d}")
        };
        // A state that cannot exist, or that no layout realises, cannot be drawn.
        match draw(s) {
            Ok(panel) => {
                panels.push(panel);
                labels.push(label);
                drawn.push(i);
            }
            Err(e) => skipped.push(format!("{label} is not drawn: {e}")),
        }
    }
    if panels.is_empty() {
        return Err(EvalError::Storyboard {
            message: "nothing to draw: no ground truth and no drawable predicted state".into(),
        });
    }
    let png = storyboard_of(&panels, &labels, opts).map_err(|e| EvalError::Storyboard {
        message: e.to_string(),
    })?;
    Ok((png, skipped, drawn))
}

/// Where `step eval` recorded the dataset of a run, as an absolute path (not part of the
/// configuration fingerprint: the dataset is identified by its hashes there). Runs made
/// before [`DATASET_REL_KEY`] existed hold the path as given, relative to where `step
/// eval` ran.
pub(crate) const DATASET_DIR_KEY: &str = "dataset_dir";

/// The same dataset relative to the run directory, so a run and its dataset moved
/// together still find each other.
pub(crate) const DATASET_REL_KEY: &str = "dataset_dir_relative";

/// `to` relative to `from` (both absolute and canonical): `../ds` from `/a/run` to `/a/ds`.
pub(crate) fn relative_path(from: &Path, to: &Path) -> Option<PathBuf> {
    use std::path::Component;
    let a: Vec<Component> = from.components().collect();
    let b: Vec<Component> = to.components().collect();
    // Different roots or prefixes (another drive): no relative path.
    if a.first() != b.first() {
        return None;
    }
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut out = PathBuf::new();
    for _ in common..a.len() {
        out.push("..");
    }
    for c in b.iter().skip(common) {
        out.push(c.as_os_str());
    }
    if out.as_os_str().is_empty() {
        out.push(".");
    }
    Some(out)
}

/// The run's dataset: the first of (the path relative to the run directory, the
/// absolute path, the path as recorded by older runs) that holds the dataset the run was
/// made from (its `instances.jsonl` hash matches the run's). `Err` is the warning to
/// show when none does.
pub(crate) fn find_dataset(
    run_dir: &Path,
    conn: &Connection,
) -> Result<Result<crate::recorded::AnyRecordings, String>, EvalError> {
    let db = run_dir.join(RESULTS_DB);
    let value = |key: &str| -> Result<Option<String>, EvalError> {
        conn.query_row(
            "SELECT value FROM run_config WHERE key = ?1",
            params![key],
            |r| r.get(0),
        )
        .optional()
        .map_err(|e| EvalError::db(&db, e))
    };
    let recorded = value(DATASET_DIR_KEY)?;
    let mut candidates = Vec::new();
    if let Some(rel) = value(DATASET_REL_KEY)? {
        candidates.push(run_dir.join(rel));
    }
    if let Some(abs) = &recorded {
        candidates.push(PathBuf::from(abs));
    }
    let Some(shown) = recorded else {
        return Ok(Err("the run does not record its dataset".into()));
    };
    let want: Option<String> = value("config")?
        .and_then(|c| serde_json::from_str::<serde_json::Value>(&c).ok())
        .and_then(|c| {
            c.get("dataset")
                .and_then(|d| d.as_str())
                .map(str::to_string)
        });
    let mut why = Vec::new();
    for dir in candidates {
        let file = dir.join(step_sim::dataset::INSTANCES_FILE);
        if !file.is_file() {
            why.push(format!(
                "{} has no {}",
                dir.display(),
                step_sim::dataset::INSTANCES_FILE
            ));
            continue;
        }
        if let Some(want) = &want
            && crate::run::file_hash(&file, step_io::Kind::DatasetLines)
                .ok()
                .as_ref()
                != Some(want)
        {
            why.push(format!(
                "{} is another dataset (its instances differ)",
                dir.display()
            ));
            continue;
        }
        match crate::recorded::open(&dir, None) {
            Ok(ds) => return Ok(Ok(ds)),
            Err(e) => why.push(e.to_string()),
        }
    }
    Ok(Err(format!(
        "the run's dataset ({shown}) was not found: {}",
        why.join("; ")
    )))
}

/// One storyboard of the report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportStoryboard {
    /// The PNG, relative to the run directory.
    pub image: String,
    /// The unit, the model and the tasks.
    pub title: String,
    /// Each panel, left to right: what it shows, with the action that led to it and its
    /// `d_T`.
    pub panels: Vec<String>,
}

/// The report's storyboards, or why there are none.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReportStoryboards {
    /// The storyboards drawn.
    pub boards: Vec<ReportStoryboard>,
    /// Why storyboards are missing (the dataset was not found), for the user.
    pub warning: Option<String>,
}

/// Each drawn panel's description for the report, left to right: what it shows, the
/// step that led to it and its `d_T`.
fn panel_descriptions<S: Scenario>(
    scn: &S,
    truth: bool,
    plan: &PlanResultOf<S>,
    drawn: &[usize],
) -> Vec<String> {
    let mut out = Vec::new();
    if truth {
        out.push("ground truth S_k (the true state at the hand-over)".to_string());
    }
    for &i in drawn {
        let d = plan
            .d_t
            .get(i)
            .map(|d| format!(", d_T {d}"))
            .unwrap_or_default();
        out.push(match i.checked_sub(1) {
            None => format!("estimated S_k{d}"),
            Some(step) => {
                let action = plan
                    .steps
                    .get(step)
                    .map_or_else(|| "(no step recorded)".to_string(), |s| scn.step_text(s));
                format!("after step {i}, {action}{d}")
            }
        });
    }
    out
}

/// Draw storyboards of a few STEP units of the run (at 50 % completion first, then
/// others) into `RUN/storyboards/` (built aside and renamed into place). Without the
/// dataset there is nothing to compare with: none, and the warning says why.
pub fn report_storyboards(run_dir: &Path) -> Result<ReportStoryboards, EvalError> {
    let db = run_dir.join(RESULTS_DB);
    let conn = Connection::open(&db).map_err(|e| EvalError::db(&db, e))?;
    let ds = match find_dataset(run_dir, &conn)? {
        Ok(ds) => ds,
        Err(warning) => {
            return Ok(ReportStoryboards {
                boards: Vec::new(),
                warning: Some(format!("no storyboards: {warning}")),
            });
        }
    };
    let mut stmt = conn
        .prepare(
            "SELECT unit_id, instance, completion, label, plan FROM units
             WHERE method = 'step' AND status = 'ok' AND plan IS NOT NULL
             ORDER BY completion != 50, rollouts DESC, idx LIMIT ?1",
        )
        .map_err(|e| EvalError::db(&db, e))?;
    let rows: Vec<StoredUnit> = stmt
        .query_map(params![REPORT_STORYBOARDS as i64], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
        })
        .and_then(|rows| rows.collect())
        .map_err(|e| EvalError::db(&db, e))?;
    crate::with_recordings!(ds, ds => draw_units(run_dir, &ds, rows))
}

/// A stored unit the report may draw: id, instance, completion, label, plan JSON.
type StoredUnit = (String, String, u32, String, String);

/// The report's storyboards of `rows` against the truth of `ds`.
fn draw_units<S: RecordedScenario>(
    run_dir: &Path,
    ds: &Recordings<S>,
    rows: Vec<StoredUnit>,
) -> Result<ReportStoryboards, EvalError> {
    let scn = ds.scenario.as_ref();
    let draw = scn.drawer()?;
    let staged = step_sim::outdir::Staged::begin(&run_dir.join(STORYBOARDS_DIR), |_| Ok(()))?;
    let opts = RenderOptions {
        width: 320,
        height: 240,
    };
    let mut boards = Vec::new();
    for (i, (unit, instance, completion, label, plan)) in rows.into_iter().enumerate() {
        let Some(inst) = ds.get(&instance) else {
            continue;
        };
        let Some(plan) = stored_plan(scn, &plan) else {
            continue;
        };
        let truth = inst.state(cut(inst.len(), completion));
        let Ok((png, skipped, drawn)) = storyboard_drawn::<S>(&draw, truth, &plan, &opts) else {
            continue;
        };
        let file = format!("{i}.png");
        let path = staged.path().join(&file);
        std::fs::write(&path, png).map_err(|e| EvalError::io(&path, e))?;
        let mut title = format!(
            "{unit} — {label}; task {} (true: {})",
            plan.task.as_deref().unwrap_or("not estimated"),
            inst.task
        );
        if !skipped.is_empty() {
            title.push_str(&format!("; {}", skipped.join("; ")));
        }
        boards.push(ReportStoryboard {
            image: format!("{STORYBOARDS_DIR}/{file}"),
            title,
            panels: panel_descriptions(scn, truth.is_some(), &plan, &drawn),
        });
    }
    staged.commit()?;
    Ok(ReportStoryboards {
        boards,
        warning: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use step_world::task::flat_start;
    use step_world::{BlockId, Orientation, State};

    fn plan(states: Vec<State>) -> PlanResult {
        PlanResult {
            method: "step".into(),
            task: None,
            state: states.first().copied(),
            steps: Vec::new(),
            states,
            params: Vec::new(),
            flags: Vec::new(),
            d_t: Vec::new(),
            rollouts: Vec::new(),
            failures: Vec::new(),
            options: Default::default(),
            label: "test".into(),
        }
    }

    #[test]
    fn illegal_predicted_states_are_left_out_and_named() {
        let good = flat_start();
        let mut bad = flat_start();
        // Standing on the table at a spot: no such state.
        bad.block_mut(BlockId::ALL[2]).orientation = Orientation::Stand;
        bad.block_mut(BlockId::ALL[2]).specific_location = step_world::SpecificLocation::Left;
        let opts = RenderOptions {
            width: 80,
            height: 60,
        };
        let b = step_scenario::Blocks::without_tasks();
        let (png, skipped) = storyboard(&b, Some(&good), &plan(vec![good, bad]), &opts).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert_eq!(skipped.len(), 1);
        assert!(
            skipped[0].starts_with("after step 1 is not drawn"),
            "{skipped:?}"
        );
        assert!(storyboard(&b, None, &plan(vec![bad]), &opts).is_err());
    }
}
