//! What the planner is given: the hand-over and the in-context example pool.

use serde::{Deserialize, Serialize};
use step_world::{State, StepAction};

use step_scenario::Scenario;

/// The hand-over: the operator's actions `A_1 .. A_k` and one image `I_k` — everything a
/// model may see of it.
///
/// `given_task` and `given_state` are not observations: the caller fills them only to
/// skip an estimate, for the ground-truth ablations (`step eval --gt-task` / `--gt-state`)
/// and for the `oracle`. A model sees them only as far as a prompt shows them (the given
/// task names the action-prediction examples, a given state is propagated), exactly as
/// it would see the estimated ones. Nothing else about the instance — its true task,
/// its later steps or states — reaches the planner.
#[derive(Debug, Clone, PartialEq)]
pub struct HandOver<St = State, Sp = StepAction> {
    /// `A_1 .. A_k`.
    pub actions: Vec<Sp>,
    /// `I_k`, PNG bytes.
    pub image_png: Vec<u8>,
    /// The task to use instead of estimating it (ablation, oracle).
    pub given_task: Option<String>,
    /// The current state to use instead of estimating it (ablation, oracle), with the
    /// arms' modes.
    pub given_state: Option<St>,
}

/// The hand-over of scenario `S`.
pub type HandOverOf<S> = HandOver<<S as Scenario>::State, <S as Scenario>::Step>;

impl<St, Sp> Default for HandOver<St, Sp> {
    fn default() -> Self {
        Self::new(Vec::new(), Vec::new())
    }
}

impl<St, Sp> HandOver<St, Sp> {
    /// A hand-over of `actions` and the image `image_png`, nothing given.
    pub fn new(actions: Vec<Sp>, image_png: Vec<u8>) -> Self {
        Self {
            actions,
            image_png,
            given_task: None,
            given_state: None,
        }
    }
}

/// One in-context example from the example pool: a recorded instance cut at `k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Example<St = State, Sp = StepAction> {
    /// An identifier (for records).
    pub id: String,
    /// The task.
    pub task: String,
    /// The performed actions `A_1 .. A_k`.
    pub actions: Vec<Sp>,
    /// `I_k`, PNG bytes.
    #[serde(skip)]
    pub image_png: Vec<u8>,
    /// `S_0 .. S_n`.
    pub states: Vec<St>,
    /// The future actions `A_{k+1} .. A_n`.
    pub remaining: Vec<Sp>,
}

impl<St: Clone, Sp: Clone> Example<St, Sp> {
    /// `S_k`, the state shown in the image.
    pub fn current_state(&self) -> Option<&St> {
        self.states.get(self.actions.len())
    }

    /// The transition `(A_1..A_{j-1}, S_{j-1}, A_j, S_j)` for the first future action
    /// `j = k + 1`, used as the state-propagation example.
    pub fn first_transition(&self) -> Option<(Vec<Sp>, St, Sp, St)> {
        let k = self.actions.len();
        let step = self.remaining.first()?.clone();
        let before = self.states.get(k)?.clone();
        let after = self.states.get(k + 1)?.clone();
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
#[derive(Debug, Clone, PartialEq)]
pub struct ExamplePool<St = State, Sp = StepAction> {
    /// The examples, in pool order.
    pub examples: Vec<Example<St, Sp>>,
}

/// The example pool of scenario `S`.
pub type ExamplePoolOf<S> = ExamplePool<<S as Scenario>::State, <S as Scenario>::Step>;
/// An example of scenario `S`.
pub type ExampleOf<S> = Example<<S as Scenario>::State, <S as Scenario>::Step>;

impl<St, Sp> Default for ExamplePool<St, Sp> {
    fn default() -> Self {
        Self {
            examples: Vec::new(),
        }
    }
}

impl<St: Clone, Sp: Clone> ExamplePool<St, Sp> {
    /// A pool from examples in pool order.
    pub fn new(examples: Vec<Example<St, Sp>>) -> Self {
        Self { examples }
    }

    /// Examples for task estimation: round-robin over `task_order`, at most `n`.
    pub fn for_task_estimation(&self, task_order: &[&str], n: usize) -> Vec<&Example<St, Sp>> {
        let per_task: Vec<Vec<&Example<St, Sp>>> = task_order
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
    pub fn for_task(&self, task: &str, n: usize) -> Vec<&Example<St, Sp>> {
        self.examples
            .iter()
            .filter(|e| same_task(&e.task, task))
            .take(n)
            .collect()
    }

    /// The first `n` examples that have a current state (for state generation).
    pub fn for_state(&self, n: usize) -> Vec<&Example<St, Sp>> {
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
