//! A scenario written as data (`step_pddl::PddlScenario`: a PDDL domain, a problem, a
//! task file, a state view and prompts) behind the [`Scenario`] trait.
//!
//! * A **state** is the view's [`ViewState`]: every object's attribute values, hidden
//!   slots included, canonical (read back through the view), so equal states are equal
//!   values. The rules run on the ground atoms it stands for.
//! * A **step** is the view's [`Step`]: one action text per arm with its objects; its
//!   text is the view's (`Pick up block a`, or `Left: … | Right: …` for two arms).
//! * The **assistance parameters** of an outcome are the ground action each arm takes
//!   (`(stack a b)`; `None` for a no-op): the bindings the step's text leaves open.
//! * The **compact form** is one line per visible object, `key: value; value`.
//! * `d_T` is the task's [`step_pddl::ViewGoal`] distance (the view's `d` minimised over
//!   the interchangeable objects); the planner is `step_pddl::search` (A* with `h_max`).
//!
//! Not generic yet: a state's hidden slots read from a model's answer are the default
//! start's (the block world recovers its arms from the action history; a PDDL scenario
//! whose hidden part changes along a plan would need the same from its data).

use std::sync::Arc;

use rand::Rng;

use serde_json::Value;
use step_pddl::search::{SearchOptions, plan};
use step_pddl::tasks::PddlTask;
use step_pddl::{PddlScenario, Step, ViewState};

use crate::{Scenario, ScenarioError, Solution};

/// A scenario loaded from a scenario directory.
#[derive(Debug, Clone)]
pub struct PddlWorld {
    inner: Arc<PddlScenario>,
    schema: Value,
    prompts: Vec<(String, String)>,
}

impl PddlWorld {
    /// The scenario behind the trait. Fails only if its JSON Schema cannot be built.
    pub fn new(inner: Arc<PddlScenario>) -> Result<Self, ScenarioError> {
        let schema = step_pddl::schema::state_schema(&inner.world, &inner.view)
            .map_err(|e| ScenarioError::State(e.to_string()))?;
        let prompts = inner
            .prompts
            .iter()
            .map(|(n, t)| (n.clone(), t.clone()))
            .collect();
        Ok(Self {
            inner,
            schema,
            prompts,
        })
    }

    /// The loaded scenario.
    pub fn scenario(&self) -> &PddlScenario {
        &self.inner
    }

    /// The default start (the problem's `:init`) as a state.
    pub fn start(&self) -> ViewState {
        self.inner.start_view.clone()
    }

    /// The visible slot of object `object` (its index in [`Scenario::objects`]): its index
    /// among all slots, and the slot.
    fn visible_slot(&self, object: usize) -> Option<(usize, &step_pddl::view::Slot)> {
        self.visible().nth(object)
    }

    /// The indices of the visible slots.
    fn visible(&self) -> impl Iterator<Item = (usize, &step_pddl::view::Slot)> {
        let view = &self.inner.view;
        view.slots
            .iter()
            .enumerate()
            .filter(|(_, s)| !view.classes.get(s.class).is_some_and(|c| c.hidden))
    }

    fn atoms(&self, state: &ViewState) -> Option<step_pddl::State> {
        self.inner.view.to_state(&self.inner.world, state).ok()
    }

    fn shown(&self, atoms: &step_pddl::State) -> Option<ViewState> {
        self.inner.view.of_state(&self.inner.world, atoms).ok()
    }

    /// A state from the JSON view, hidden slots from the default start, checked legal.
    fn read_value(&self, json: &Value) -> Result<ViewState, ScenarioError> {
        self.inner
            .state_from_json(json)
            .map(|(_, shown)| shown)
            .map_err(|e| ScenarioError::State(e.to_string()))
    }
}

impl Scenario for PddlWorld {
    type State = ViewState;
    type Step = Step;
    type Params = Vec<Option<String>>;
    type Task = PddlTask;
    type SolveOptions = SearchOptions;
    type Target = step_pddl::ViewGoal;

    fn name(&self) -> &str {
        &self.inner.manifest().name
    }

    fn tasks(&self) -> &[PddlTask] {
        &self.inner.tasks.tasks
    }

    fn task_name<'t>(&self, task: &'t PddlTask) -> &'t str {
        &task.name
    }

    fn task_description<'t>(&self, task: &'t PddlTask) -> &'t str {
        &task.description
    }

    fn find_task(&self, name: &str) -> Result<&PddlTask, ScenarioError> {
        self.inner
            .tasks
            .get(name)
            .map_err(|e| ScenarioError::Task(e.to_string()))
    }

    fn goal_distance(&self, task: &PddlTask, state: &ViewState) -> u32 {
        task.distance(&self.inner.view, state)
    }

    fn distance(&self, a: &ViewState, b: &ViewState) -> u32 {
        self.inner.view.distance(a, b)
    }

    fn target(&self, state: &ViewState) -> Result<step_pddl::ViewGoal, ScenarioError> {
        self.inner
            .view
            .goal(&self.inner.world, state)
            .map_err(|e| ScenarioError::State(e.to_string()))
    }

    fn target_distance(&self, target: &step_pddl::ViewGoal, state: &ViewState) -> u32 {
        target.distance(&self.inner.view, state)
    }

    fn step_text(&self, step: &Step) -> String {
        self.inner.view.step_text(step)
    }

    fn parse_step(&self, text: &str) -> Result<Step, ScenarioError> {
        self.inner
            .view
            .parse_step(&self.inner.world, text)
            .map_err(|e| ScenarioError::Step(e.to_string()))
    }

    /// The visible objects' labels (`a` for the object `a` shown as `block a`).
    fn objects(&self) -> Vec<String> {
        self.visible()
            .map(|(_, s)| self.inner.view.label(s.object))
            .collect()
    }

    fn state_json(&self, state: &ViewState) -> String {
        let v = self.inner.view.to_json(state, false);
        serde_json::to_string_pretty(&v).unwrap_or_else(|_| v.to_string())
    }

    fn read_state_json(&self, json: &str, _history: &[Step]) -> Result<ViewState, ScenarioError> {
        let v: Value = serde_json::from_str(json)
            .map_err(|e| ScenarioError::State(format!("not JSON: {e}")))?;
        self.read_value(&v)
    }

    fn state_compact(&self, state: &ViewState) -> String {
        self.visible()
            .map(|(i, slot)| {
                let values = state
                    .values
                    .get(i)
                    .and_then(|v| v.as_ref())
                    .map(|v| v.join("; "))
                    .unwrap_or_default();
                format!("{}: {values}", slot.key)
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// A line `key: …` whose key is a visible object's (case and spacing forgiven).
    fn is_compact_line(&self, line: &str) -> bool {
        let Some((key, _)) = line.split_once(':') else {
            return false;
        };
        let key = step_pddl::tokens(key);
        self.visible()
            .any(|(_, s)| step_pddl::tokens(&s.key) == key)
    }

    fn read_state_compact(
        &self,
        lines: &str,
        _history: &[Step],
    ) -> Result<ViewState, ScenarioError> {
        let view = &self.inner.view;
        let mut obj = serde_json::Map::new();
        for line in lines.lines().filter(|l| !l.trim().is_empty()) {
            let (key, rest) = line
                .split_once(':')
                .ok_or_else(|| ScenarioError::State(format!("not `key: values`: {line}")))?;
            let key_tokens = step_pddl::tokens(key);
            let slot = view
                .slots
                .iter()
                .find(|s| step_pddl::tokens(&s.key) == key_tokens)
                .ok_or_else(|| {
                    ScenarioError::State(format!("`{}` is not an object", key.trim()))
                })?;
            let class = view
                .classes
                .get(slot.class)
                .ok_or_else(|| ScenarioError::State(format!("`{}` has no class", slot.key)))?;
            let values: Vec<&str> = rest.split(';').map(str::trim).collect();
            if values.len() != class.attributes.len() {
                return Err(ScenarioError::State(format!(
                    "{}: expected {} values ({}), found {}",
                    slot.key,
                    class.attributes.len(),
                    class.attributes.join("; "),
                    values.len()
                )));
            }
            let fields: serde_json::Map<String, Value> = class
                .attributes
                .iter()
                .zip(values)
                .map(|(a, v)| (a.clone(), Value::String(v.to_string())))
                .collect();
            obj.insert(slot.key.clone(), Value::Object(fields));
        }
        self.read_value(&Value::Object(obj))
    }

    fn state_schema(&self) -> Value {
        self.schema.clone()
    }

    fn same_objects(&self, a: &ViewState, b: &ViewState) -> bool {
        self.visible()
            .all(|(i, _)| a.values.get(i) == b.values.get(i))
    }

    fn with_hidden_after(&self, state: &ViewState, _history: &[Step]) -> ViewState {
        state.clone()
    }

    /// One sentence per visible object that changes: `block a goes from table to block b.`
    fn describe_change(&self, before: &ViewState, after: &ViewState) -> String {
        let view = &self.inner.view;
        let mut out = Vec::new();
        for (i, slot) in self.visible() {
            let (Some(Some(x)), Some(Some(y))) = (before.values.get(i), after.values.get(i)) else {
                continue;
            };
            if x == y {
                continue;
            }
            let attributes = view
                .classes
                .get(slot.class)
                .map(|c| c.attributes.clone())
                .unwrap_or_default();
            let changes: Vec<String> = attributes
                .iter()
                .zip(x.iter().zip(y))
                .filter(|(_, (p, q))| p != q)
                .map(|(a, (p, q))| {
                    if attributes.len() == 1 {
                        format!("from {p} to {q}")
                    } else {
                        format!("{a} from {p} to {q}")
                    }
                })
                .collect();
            let mut sentence = format!("{} goes {}.", slot.key, changes.join(", "));
            if let Some(first) = sentence.get(..1) {
                sentence = first.to_uppercase() + sentence.get(1..).unwrap_or("");
            }
            out.push(sentence);
        }
        if out.is_empty() {
            "No object changes.".to_string()
        } else {
            out.join(" ")
        }
    }

    fn outcomes(&self, state: &ViewState, step: &Step) -> Vec<(Self::Params, ViewState)> {
        let (world, view) = (&self.inner.world, &self.inner.view);
        let Some(atoms) = self.atoms(state) else {
            return Vec::new();
        };
        view.outcomes(world, &atoms, step)
            .into_iter()
            .filter_map(|o| {
                let params = o
                    .actions
                    .iter()
                    .map(|a| a.map(|a| world.action_text(a)))
                    .collect();
                self.shown(&o.next).map(|next| (params, next))
            })
            .collect()
    }

    /// `ARM: ground action` for each arm that acts.
    fn params_lines(&self, params: &Self::Params) -> Vec<String> {
        let arms = &self.inner.view.arms;
        params
            .iter()
            .enumerate()
            .filter_map(|(i, a)| {
                let name = arms.get(i).map_or("arm", |arm| arm.name.as_str());
                a.as_ref().map(|a| format!("{name}: {a}"))
            })
            .collect()
    }

    fn explain(&self, state: &ViewState, step: &Step) -> Option<String> {
        let (world, view) = (&self.inner.world, &self.inner.view);
        let Some(atoms) = self.atoms(state) else {
            return Some("the state is not a legal state of the scenario".into());
        };
        view.explain(world, &atoms, step)
            .map(|r| view.describe(world, step, &r))
    }

    /// The outcome nearest to the goal (`d_T`), the first on ties.
    fn best_outcome(&self, task: &PddlTask, state: &ViewState, step: &Step) -> Option<ViewState> {
        self.outcomes(state, step)
            .into_iter()
            .map(|(_, s)| s)
            .min_by_key(|s| self.goal_distance(task, s))
    }

    fn solve(
        &self,
        state: &ViewState,
        task: &PddlTask,
        options: &SearchOptions,
    ) -> Result<Solution<Self>, ScenarioError> {
        let (world, view) = (&self.inner.world, &self.inner.view);
        let start = view
            .to_state(world, state)
            .map_err(|e| ScenarioError::Unsolvable(format!("an illegal start: {e}")))?;
        let found = plan(world, view, &start, &task.view_goal.atoms(), options)
            .map_err(|e| ScenarioError::Unsolvable(e.to_string()))?;
        let mut states = Vec::with_capacity(found.states.len());
        for s in &found.states {
            states.push(self.shown(s).ok_or_else(|| {
                ScenarioError::Unsolvable("a planned state the view cannot show".into())
            })?);
        }
        let (steps, params) = found
            .steps
            .into_iter()
            .map(|(step, actions)| {
                let p = actions
                    .iter()
                    .map(|a| a.map(|a| world.action_text(a)))
                    .collect();
                (step, p)
            })
            .unzip();
        Ok(Solution {
            steps,
            params,
            states,
        })
    }

    fn solve_option_texts(&self, options: &SearchOptions) -> Vec<(String, String)> {
        vec![
            ("heuristic".to_string(), format!("{:?}", options.heuristic)),
            (
                "max_expansions".to_string(),
                options.max_expansions.to_string(),
            ),
        ]
    }

    fn prompt_sources(&self) -> Vec<(String, String)> {
        self.prompts.clone()
    }

    fn renderer(&self) -> &str {
        &self.inner.renderer().name
    }

    // --- what the simulated model knows ---

    fn object_attributes(&self, object: usize) -> Vec<String> {
        self.visible_slot(object)
            .and_then(|(_, slot)| self.inner.view.classes.get(slot.class))
            .map(|c| c.attributes.clone())
            .unwrap_or_default()
    }

    fn object_values(&self, state: &ViewState, object: usize) -> Vec<String> {
        self.visible_slot(object)
            .and_then(|(i, _)| state.values.get(i))
            .and_then(Clone::clone)
            .unwrap_or_default()
    }

    /// The view's values of the attribute over every object of the class
    /// ([`step_pddl::StateView::attribute_values`]), sorted.
    fn attribute_values(&self, object: usize, attribute: &str) -> Vec<String> {
        let Some((_, slot)) = self.visible_slot(object) else {
            return Vec::new();
        };
        self.inner
            .view
            .attribute_values(&self.inner.world, slot.class, attribute)
            .unwrap_or_default()
    }

    fn with_value(
        &self,
        state: &ViewState,
        object: usize,
        attribute: &str,
        value: &str,
    ) -> Option<ViewState> {
        let (i, _) = self.visible_slot(object)?;
        let k = self
            .object_attributes(object)
            .iter()
            .position(|a| a == attribute)?;
        if !self
            .attribute_values(object, attribute)
            .iter()
            .any(|v| v == value)
        {
            return None;
        }
        let mut next = state.clone();
        let slot = next.values.get_mut(i)?.as_mut()?.get_mut(k)?;
        *slot = value.to_string();
        Some(next)
    }

    /// The view's key (`block a`).
    fn object_key(&self, object: usize) -> String {
        self.visible_slot(object)
            .map(|(_, s)| s.key.clone())
            .unwrap_or_default()
    }

    /// Reads [`Scenario::describe_change`]'s sentences (`Block a goes from table to
    /// gripper.`, `Key goes attribute from p to q, …`) back.
    fn read_change(&self, before: &ViewState, description: &str) -> Option<ViewState> {
        let text = description.trim();
        if text == "No object changes." || text.ends_with("nothing changes.") {
            return Some(before.clone());
        }
        let keys: Vec<(usize, Vec<String>)> = (0..self.objects().len())
            .map(|i| (i, step_pddl::tokens(&self.object_key(i))))
            .collect();
        let mut after = before.clone();
        let mut read = 0;
        for sentence in text.split_terminator(". ").map(|s| s.trim_end_matches('.')) {
            let (key, changes) = sentence.trim().split_once(" goes ")?;
            let key = step_pddl::tokens(key);
            let (object, _) = keys.iter().find(|(_, k)| *k == key)?;
            let attributes = self.object_attributes(*object);
            for change in changes.split(", ") {
                let (attribute, rest) = match change.strip_prefix("from ") {
                    Some(rest) if attributes.len() == 1 => (attributes.first()?.as_str(), rest),
                    _ => {
                        let (a, rest) = change.split_once(" from ")?;
                        (a.trim(), rest)
                    }
                };
                let (_, to) = rest.split_once(" to ")?;
                after = self.with_value(&after, *object, attribute, to.trim())?;
            }
            read += 1;
        }
        (read > 0).then_some(after)
    }

    /// `T ∈ Tp(S)` by the task file's neutral poses
    /// ([`step_pddl::tasks::PddlTaskSet::possible_tasks`]).
    fn task_consistent(&self, task: &PddlTask, state: &ViewState) -> bool {
        self.inner
            .tasks
            .possible_tasks(&self.inner.view, state)
            .contains(&task.name.as_str())
    }

    /// The problem's `:init`.
    fn described_start(&self) -> ViewState {
        self.start()
    }

    /// One arm's action text with any objects it can take (of those a ground action
    /// stands for), the other arms doing nothing when the view has a no-op text.
    fn random_step(&self, rng: &mut dyn rand::RngCore) -> Step {
        let view = &self.inner.view;
        let mut entries: Vec<(usize, usize, Vec<step_pddl::ObjectId>)> = view
            .index_entries()
            .filter(|(_, actions)| !actions.is_empty())
            .map(|((e, arm, args), _)| (arm, e, args.clone()))
            .collect();
        entries.sort_unstable();
        entries.dedup();
        let noop = view.actions.iter().position(|a| a.noop);
        let idle = |_| step_pddl::view::ArmStep {
            action: noop.unwrap_or(0),
            args: Vec::new(),
        };
        let mut arms: Vec<step_pddl::view::ArmStep> = (0..view.arms.len()).map(idle).collect();
        if let Some((arm, e, args)) = entries.get(rng.random_range(0..entries.len().max(1)))
            && let Some(a) = arms.get_mut(*arm)
        {
            *a = step_pddl::view::ArmStep {
                action: *e,
                args: args.clone(),
            };
        }
        Step { arms }
    }

    /// Every arm on the view's no-op text, if it has one.
    fn idle_step(&self) -> Option<Step> {
        let view = &self.inner.view;
        let noop = view.actions.iter().position(|a| a.noop)?;
        Some(Step {
            arms: (0..view.arms.len())
                .map(|_| step_pddl::view::ArmStep {
                    action: noop,
                    args: Vec::new(),
                })
                .collect(),
        })
    }
}
