//! What the planner is given: the hand-over and the in-context example pool.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use step_world::{State, StepAction};

/// The ground truth of a dataset instance at the hand-over point. Only the `sim` model
/// and the `oracle` estimator read it; the `llm` stages carry it, untouched, inside the
/// simulated model's payload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// The task `T` the operator is building.
    pub task: String,
    /// `S_k`, with the arms' modes.
    #[serde(with = "step_world_record")]
    pub state: State,
    /// The recorded remaining actions `A_{k+1} .. A_n`.
    pub remaining: Vec<StepAction>,
    /// Task completion `k / n` in `0.0 ..= 1.0`.
    pub completion: f64,
}

/// Serialises a state with its arms (the plain state JSON drops them).
mod step_world_record {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use step_world::{State, StateRecord};

    pub fn serialize<S: Serializer>(s: &State, ser: S) -> Result<S::Ok, S::Error> {
        StateRecord::from(*s).serialize(ser)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<State, D::Error> {
        StateRecord::deserialize(d).map(State::from)
    }
}

/// The hand-over: the operator's actions `A_1 .. A_k` and one image `I_k`. The ground
/// truth is shared (`Arc`) because every request's simulated-model payload carries it.
#[derive(Debug, Clone, PartialEq)]
pub struct HandOver {
    /// `A_1 .. A_k`.
    pub actions: Vec<StepAction>,
    /// `I_k`, PNG bytes.
    pub image_png: Vec<u8>,
    /// The instance's ground truth, when the hand-over comes from a dataset.
    pub ground_truth: Option<Arc<GroundTruth>>,
}

/// One in-context example from the example pool: a recorded instance cut at `k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Example {
    /// An identifier (for records).
    pub id: String,
    /// The task.
    pub task: String,
    /// The performed actions `A_1 .. A_k`.
    pub actions: Vec<StepAction>,
    /// `I_k`, PNG bytes.
    #[serde(skip)]
    pub image_png: Vec<u8>,
    /// `S_0 .. S_n`.
    pub states: Vec<State>,
    /// The future actions `A_{k+1} .. A_n`.
    pub remaining: Vec<StepAction>,
}

impl Example {
    /// `S_k`, the state shown in the image.
    pub fn current_state(&self) -> Option<&State> {
        self.states.get(self.actions.len())
    }

    /// The transition `(A_1..A_{j-1}, S_{j-1}, A_j, S_j)` for the first future action
    /// `j = k + 1`, used as the state-propagation example.
    pub fn first_transition(&self) -> Option<(Vec<StepAction>, State, StepAction, State)> {
        let k = self.actions.len();
        let step = *self.remaining.first()?;
        let before = *self.states.get(k)?;
        let after = *self.states.get(k + 1)?;
        Some((self.actions.clone(), before, step, after))
    }
}

/// The example pool and the documented selection rule.
///
/// * Task estimation: up to `n` examples across tasks, round-robin over the tasks in
///   the order of `task_order` (the task file's order), each task's examples in pool
///   order — so every task is shown before any task is shown twice.
/// * Action prediction, state propagation: the first `n` examples of the estimated task
///   in pool order.
/// * State generation: the first `n` examples of the pool with a current state.
///
/// The pool is the caller's (SPEC §3: disjoint from evaluated instances by operator);
/// the rule depends only on the pool and the task, never on the query instance, so the
/// example part of every prompt is fixed per task (prompt-cache friendly).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExamplePool {
    /// The examples, in pool order.
    pub examples: Vec<Example>,
}

impl ExamplePool {
    /// A pool from examples in pool order.
    pub fn new(examples: Vec<Example>) -> Self {
        Self { examples }
    }

    /// Examples for task estimation: round-robin over `task_order`, at most `n`.
    pub fn for_task_estimation(&self, task_order: &[&str], n: usize) -> Vec<&Example> {
        let per_task: Vec<Vec<&Example>> = task_order
            .iter()
            .map(|t| {
                self.examples
                    .iter()
                    .filter(|e| same_task(&e.task, t))
                    .collect()
            })
            .collect();
        let mut out = Vec::new();
        let deepest = per_task.iter().map(Vec::len).max().unwrap_or(0);
        for round in 0..deepest {
            for list in &per_task {
                if out.len() >= n {
                    return out;
                }
                if let Some(e) = list.get(round) {
                    out.push(*e);
                }
            }
        }
        out
    }

    /// The first `n` examples of `task`.
    pub fn for_task(&self, task: &str, n: usize) -> Vec<&Example> {
        self.examples
            .iter()
            .filter(|e| same_task(&e.task, task))
            .take(n)
            .collect()
    }

    /// The first `n` examples that have a current state (for state generation).
    pub fn for_state(&self, n: usize) -> Vec<&Example> {
        self.examples
            .iter()
            .filter(|e| e.current_state().is_some())
            .take(n)
            .collect()
    }
}

fn same_task(a: &str, b: &str) -> bool {
    let norm = |s: &str| {
        s.split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
            .to_lowercase()
    };
    norm(a) == norm(b)
}
