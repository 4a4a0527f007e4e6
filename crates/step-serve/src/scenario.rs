//! What the service needs of a scenario beyond the planner's [`Scenario`] trait: the
//! tasks with their goals (`GET /v1/tasks`), the arms' names (the page's columns of
//! assistance parameters) and the camera's view of a state (`POST /v1/render`).
//!
//! These live here, not in `step-scenario`, because they reach above it: drawing is
//! `step-sim`'s. One implementation per engine, each a few direct calls: [`Blocks`] (the
//! block world's camera, [`step_sim::render`]) and [`PddlWorld`] (any scenario folder,
//! drawn by the renderer its manifest names, [`step_sim::stacks`]). Everything else the
//! service does goes through [`Scenario`] and is written once.

use serde_json::{Value, json};
use step_scenario::{Blocks, PddlWorld, Scenario};
use step_sim::render::{RenderOptions, render_state_png};
use step_sim::stacks::StacksError;

/// A scenario the service can serve (see the module docs).
pub trait ServedScenario: Scenario {
    /// The tasks as `step domain tasks --json --scenario` lists them: name,
    /// description, and the goal in the state's JSON view.
    fn tasks_json(&self) -> Vec<Value>;

    /// The arms' names, in step order (`left`, `right`; Blocksworld's one `gripper`).
    fn arm_names(&self) -> Vec<String>;

    /// Checks that the scenario's renderer can be built (a bad manifest fails at
    /// start-up, not on the first render).
    fn check_renderer(&self) -> Result<(), String>;

    /// The camera's view of a state given in the JSON view: read as the scenario reads
    /// a state (a state that breaks a rule is refused, naming the rule), drawn by its
    /// renderer. The error is one line, for a 400 answer.
    fn render_png(&self, state: &Value, opts: &RenderOptions) -> Result<Vec<u8>, RenderRefusal>;
}

/// Why a state was not drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderRefusal {
    /// The state is not a state of the scenario, or breaks its rules.
    #[error("state: {0}")]
    State(String),
    /// The size is out of the renderer's bounds.
    #[error("width and height: {0}")]
    Size(String),
}

impl ServedScenario for Blocks {
    fn tasks_json(&self) -> Vec<Value> {
        self.task_set()
            .tasks
            .iter()
            .map(|t| json!({"name": t.name, "description": t.description, "goal": t.goal}))
            .collect()
    }

    fn arm_names(&self) -> Vec<String> {
        vec!["left".into(), "right".into()]
    }

    fn check_renderer(&self) -> Result<(), String> {
        Ok(())
    }

    fn render_png(&self, state: &Value, opts: &RenderOptions) -> Result<Vec<u8>, RenderRefusal> {
        let state = step_world::State::from_json(&state.to_string())
            .map_err(|e| RenderRefusal::State(e.to_string()))?;
        // An estimated state may break the rules (a model's perception error); the
        // renderer lays out legal states only, so the answer names the rule.
        state
            .validate()
            .map_err(|e| RenderRefusal::State(format!("{e}: it cannot be drawn")))?;
        render_state_png(&state, opts).map_err(|e| match e {
            step_sim::render::RenderError::BadSize { .. } => RenderRefusal::Size(e.to_string()),
            e => RenderRefusal::State(format!("cannot be drawn: {e}")),
        })
    }
}

impl ServedScenario for PddlWorld {
    fn tasks_json(&self) -> Vec<Value> {
        let scn = self.scenario();
        scn.tasks
            .tasks
            .iter()
            .map(|t| {
                json!({
                    "name": t.name,
                    "description": t.description,
                    "goal": scn.view.to_json(&t.goal, false),
                })
            })
            .collect()
    }

    fn arm_names(&self) -> Vec<String> {
        self.scenario()
            .view
            .arms
            .iter()
            .map(|a| a.name.clone())
            .collect()
    }

    fn check_renderer(&self) -> Result<(), String> {
        let scn = self.scenario();
        let renderer = step_sim::dataset::pddl::renderer(scn).map_err(|e| e.to_string())?;
        step_sim::dataset::pddl::boxes(scn, &renderer).map_err(|e| e.to_string())?;
        Ok(())
    }

    fn render_png(&self, state: &Value, opts: &RenderOptions) -> Result<Vec<u8>, RenderRefusal> {
        let scn = self.scenario();
        // Read through the view: legal, canonical, hidden slots from the default start
        // unless all are given (as `step render --scenario` reads a state file).
        let (_, shown) = scn.state_from_json(state).map_err(|e| {
            let e = e.to_string();
            let e = e.strip_prefix("state: ").unwrap_or(&e);
            RenderRefusal::State(format!("{e}: it cannot be drawn"))
        })?;
        let bad_manifest = |e: StacksError| RenderRefusal::State(e.to_string());
        let renderer = step_sim::dataset::pddl::renderer(scn).map_err(bad_manifest)?;
        let boxes = step_sim::dataset::pddl::boxes(scn, &renderer).map_err(bad_manifest)?;
        renderer
            .render_png(&scn.view.to_json(&shown, false), &boxes, opts)
            .map_err(|e| match e {
                StacksError::Render(step_sim::render::RenderError::BadSize { .. }) => {
                    RenderRefusal::Size(e.to_string())
                }
                e => RenderRefusal::State(format!("cannot be drawn: {e}")),
            })
    }
}
