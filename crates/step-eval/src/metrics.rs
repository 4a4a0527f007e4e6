//! The executor and the metrics of one plan (SPEC §6, paper §IV).
//!
//! **Executor.** From the ground-truth `S_k`, the predicted steps are applied in order with
//! [`step_world::apply`]; execution stops at the first step that no assistance
//! parameters make executable. A step's parameters come from the plan when the plan
//! gives some (`PlanResult.params[i]`, derived from STEP's predicted next state) *and*
//! they are among [`step_world::outcomes`] from the *true* current state; otherwise —
//! and always for the baseline, which predicts no states — they are drawn uniformly from
//! those outcomes with a seeded ChaCha8 generator. Metrics that depend on the draws
//! (executability, final-state errors) are averaged over `R` draws.
//!
//! **Metrics.**
//! * Executability %: executed / predicted steps. An *empty plan* scores 100 % if nothing
//!   remained to be achieved — the true `S_k` already is the recorded `S_n` up to a
//!   relabeling (the recorded remaining steps then only move the arms away, which the
//!   oracle and STEP rightly leave out) — and 0 % otherwise; empty plans are also
//!   counted separately in reports.
//! * Final-state error: distance of the final achievable state from the recorded `S_n`,
//!   relabeling-invariant (`min` over the 120 relabelings, [`step_world::Goal`]) — the
//!   primary figure — and with exact labels ([`step_world::distance()`]).
//! * LCS %: longest common subsequence (gaps allowed) of the predicted and the remaining
//!   recorded steps over the longer length; both empty scores 100.
//! * Task correctness: the estimated task is in `Tp_k`; missing when task estimation
//!   failed (the failure is counted, not scored 0).
//! * Current-state error: `d(estimated S_k, S_k)` with exact labels; missing when the
//!   method gives no state (the baseline) or state estimation failed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use step_world::{AssistanceParams, Goal, State, StepAction, distance, outcomes};

/// One execution of a plan from the true current state.
#[derive(Debug, Clone, PartialEq)]
pub struct Execution {
    /// Steps executed before the first failure (or all of them).
    pub executed: usize,
    /// Of those, steps whose parameters came from the plan (the rest were drawn).
    pub params_from_plan: usize,
    /// The final achievable state.
    pub final_state: State,
}

/// The seeded generator of draw `draw` of unit `unit_id`.
pub fn draw_rng(seed: u64, unit_id: &str, draw: u32) -> ChaCha8Rng {
    let mut h = Sha256::new();
    h.update(seed.to_le_bytes());
    h.update(unit_id.as_bytes());
    h.update(draw.to_le_bytes());
    let digest = h.finalize();
    let mut bytes = [0u8; 32];
    bytes.copy_from_slice(&digest);
    ChaCha8Rng::from_seed(bytes)
}

/// Runs `steps` from `start`. `params[i]` (if present and `Some`) is the plan's choice for
/// step `i`; it is used only when it is one of the step's outcomes from the true state.
pub fn execute(
    start: &State,
    steps: &[StepAction],
    params: &[Option<AssistanceParams>],
    rng: &mut impl Rng,
) -> Execution {
    let mut state = *start;
    let mut executed = 0;
    let mut params_from_plan = 0;
    for (i, step) in steps.iter().enumerate() {
        let options = outcomes(&state, step);
        if options.is_empty() {
            break;
        }
        let planned = params.get(i).copied().flatten();
        let chosen = planned.and_then(|p| options.iter().find(|(q, _)| *q == p));
        let next = match chosen {
            Some((_, s)) => {
                params_from_plan += 1;
                *s
            }
            None => {
                let j = rng.random_range(0..options.len());
                match options.get(j) {
                    Some((_, s)) => *s,
                    None => break,
                }
            }
        };
        state = next;
        executed += 1;
    }
    Execution {
        executed,
        params_from_plan,
        final_state: state,
    }
}

/// Executability % of `executed` out of `predicted` steps, with the empty-plan rule:
/// an empty plan is 100 % when `nothing_to_achieve` (the current state already is the
/// final one up to relabeling), else 0 %.
pub fn executability(executed: usize, predicted: usize, nothing_to_achieve: bool) -> f64 {
    if predicted == 0 {
        if nothing_to_achieve { 100.0 } else { 0.0 }
    } else {
        100.0 * executed as f64 / predicted as f64
    }
}

/// Length of the longest common subsequence (gaps allowed).
pub fn lcs_len<T: PartialEq>(a: &[T], b: &[T]) -> usize {
    let mut prev = vec![0usize; b.len() + 1];
    let mut cur = vec![0usize; b.len() + 1];
    for x in a {
        for (j, y) in b.iter().enumerate() {
            cur[j + 1] = if x == y {
                prev[j] + 1
            } else {
                cur[j].max(prev[j + 1])
            };
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

/// LCS % over the longer length; both empty is 100.
pub fn lcs_pct<T: PartialEq>(predicted: &[T], truth: &[T]) -> f64 {
    let longer = predicted.len().max(truth.len());
    if longer == 0 {
        100.0
    } else {
        100.0 * lcs_len(predicted, truth) as f64 / longer as f64
    }
}

/// What the evaluation knows of one hand-over.
#[derive(Debug, Clone, Copy)]
pub struct Truth<'a> {
    /// `S_k`.
    pub current: &'a State,
    /// `S_n`.
    pub final_state: &'a State,
    /// `A_{k+1}..A_n`.
    pub remaining: &'a [StepAction],
    /// `Tp_k`.
    pub possible_tasks: &'a [String],
}

/// What a method predicted.
#[derive(Debug, Clone, Copy)]
pub struct Prediction<'a> {
    /// The estimated task, if task estimation succeeded.
    pub task: Option<&'a str>,
    /// The estimated `S_k`, if the method estimates one and it succeeded.
    pub state: Option<&'a State>,
    /// The predicted steps.
    pub steps: &'a [StepAction],
    /// Their parameters from the plan (empty or all `None` for the baseline).
    pub params: &'a [Option<AssistanceParams>],
}

/// The metrics of one unit, averaged over its draws where they depend on them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitMetrics {
    /// Predicted steps.
    pub predicted: usize,
    /// Remaining recorded steps.
    pub remaining: usize,
    /// The plan was empty.
    pub empty_plan: bool,
    /// Mean executed steps over the draws.
    pub executed: f64,
    /// Mean steps whose parameters came from the plan, over the draws.
    pub params_from_plan: f64,
    /// Executability %, mean over the draws.
    pub executability: f64,
    /// Relabeling-invariant final-state error, mean over the draws.
    pub final_error: f64,
    /// Exact-label final-state error, mean over the draws.
    pub final_error_exact: f64,
    /// LCS %.
    pub lcs: f64,
    /// Estimated task ∈ `Tp_k`; None when task estimation failed or gave nothing.
    pub task_correct: Option<bool>,
    /// `d(estimated S_k, S_k)`; None when there is no estimated state.
    pub current_state_error: Option<u32>,
    /// Draws averaged.
    pub draws: u32,
}

/// Scores one prediction against the truth over `draws` seeded draws (at least one).
pub fn score(
    truth: &Truth<'_>,
    pred: &Prediction<'_>,
    seed: u64,
    unit_id: &str,
    draws: u32,
) -> UnitMetrics {
    let draws = draws.max(1);
    let goal = Goal::new(truth.final_state);
    let nothing_to_achieve = goal.distance(truth.current) == 0;
    let (mut executed, mut from_plan, mut exec_pct, mut fe, mut fe_exact) =
        (0.0, 0.0, 0.0, 0.0, 0.0);
    for d in 0..draws {
        let mut rng = draw_rng(seed, unit_id, d);
        let ex = execute(truth.current, pred.steps, pred.params, &mut rng);
        executed += ex.executed as f64;
        from_plan += ex.params_from_plan as f64;
        exec_pct += executability(ex.executed, pred.steps.len(), nothing_to_achieve);
        fe += f64::from(goal.distance(&ex.final_state));
        fe_exact += f64::from(distance(&ex.final_state, truth.final_state));
    }
    let r = f64::from(draws);
    UnitMetrics {
        predicted: pred.steps.len(),
        remaining: truth.remaining.len(),
        empty_plan: pred.steps.is_empty(),
        executed: executed / r,
        params_from_plan: from_plan / r,
        executability: exec_pct / r,
        final_error: fe / r,
        final_error_exact: fe_exact / r,
        lcs: lcs_pct(pred.steps, truth.remaining),
        task_correct: pred
            .task
            .map(|t| truth.possible_tasks.iter().any(|p| p == t)),
        current_state_error: pred.state.map(|s| distance(s, truth.current)),
        draws,
    }
}

/// Scores `plan` for dataset instance `inst` handed over after `k` steps: the truth is the
/// instance's `S_k`, `S_n`, remaining steps and `Tp_k`. None when the instance lacks one of
/// them (a `k` beyond its recording).
pub fn score_plan(
    inst: &step_sim::dataset::Instance,
    k: usize,
    plan: &step_planner::PlanResult,
    seed: u64,
    unit_id: &str,
    draws: u32,
) -> Option<UnitMetrics> {
    let truth = Truth {
        current: inst.state(k)?,
        final_state: inst.final_state()?,
        remaining: inst.remaining(k),
        possible_tasks: inst.possible_tasks_at(k)?,
    };
    let pred = Prediction {
        task: plan.task.as_deref(),
        state: plan.state.as_ref(),
        steps: &plan.steps,
        params: &plan.params,
    };
    Some(score(&truth, &pred, seed, unit_id, draws))
}

#[cfg(test)]
mod tests {
    use super::*;
    use step_world::{ArmAction, TaskSet};

    /// A recorded build of the Arch: states and steps from the task's own build order.
    fn recording() -> (Vec<State>, Vec<StepAction>, Vec<AssistanceParams>) {
        let tasks = TaskSet::builtin().unwrap();
        let goal = tasks.tasks[0].goal;
        let order = step_world::task::build_order(&goal).unwrap();
        let mut states = vec![step_world::task::flat_start()];
        let mut steps = Vec::new();
        let mut params = Vec::new();
        for (s, p) in order {
            let next = step_world::apply(states.last().unwrap(), &s, &p).unwrap();
            states.push(next);
            steps.push(s);
            params.push(p);
        }
        (states, steps, params)
    }

    fn truth<'a>(states: &'a [State], steps: &'a [StepAction], tp: &'a [String]) -> Truth<'a> {
        Truth {
            current: &states[0],
            final_state: states.last().unwrap(),
            remaining: steps,
            possible_tasks: tp,
        }
    }

    #[test]
    fn lcs_counts_gaps_and_divides_by_the_longer() {
        assert_eq!(lcs_len(&[1, 2, 3, 4], &[1, 3, 4]), 3);
        assert_eq!(lcs_len(&[1, 2], &[3]), 0);
        assert!((lcs_pct(&[1, 2, 3, 4], &[1, 3, 4]) - 75.0).abs() < 1e-9);
        assert!((lcs_pct::<u8>(&[], &[]) - 100.0).abs() < 1e-9);
        assert!(lcs_pct(&[], &[1]).abs() < 1e-9);
    }

    #[test]
    fn empty_plan_scores_zero_unless_nothing_remained() {
        assert!(executability(0, 0, false).abs() < 1e-9);
        assert!((executability(0, 0, true) - 100.0).abs() < 1e-9);
        assert!((executability(2, 4, true) - 50.0).abs() < 1e-9);
        let (states, steps, _) = recording();
        let tp = vec!["Arch".to_string()];
        let t = truth(&states, &steps, &tp);
        let p = Prediction {
            task: Some("Arch"),
            state: Some(&states[0]),
            steps: &[],
            params: &[],
        };
        let m = score(&t, &p, 0, "u", 3);
        assert!(m.empty_plan);
        assert!(m.executability.abs() < 1e-9);
        assert!(m.lcs.abs() < 1e-9);
        let d = f64::from(Goal::new(t.final_state).distance(&states[0]));
        assert!((m.final_error - d).abs() < 1e-9);
        assert_eq!(m.task_correct, Some(true));
        assert_eq!(m.current_state_error, Some(0));
        // At the goal with only a Withdraw left, the empty plan is the right answer.
        let at_goal = Truth {
            current: states.last().unwrap(),
            final_state: states.last().unwrap(),
            remaining: &[StepAction::IDLE],
            possible_tasks: &tp,
        };
        let m = score(&at_goal, &p, 0, "u", 1);
        assert!(m.empty_plan);
        assert!((m.executability - 100.0).abs() < 1e-9);
        assert!(m.final_error.abs() < 1e-9);
        assert!(m.lcs.abs() < 1e-9);
    }

    #[test]
    fn the_recorded_plan_with_its_params_is_perfect() {
        let (states, steps, params) = recording();
        let tp = vec!["Bridge".to_string()];
        let t = truth(&states, &steps, &tp);
        let planned: Vec<_> = params.iter().copied().map(Some).collect();
        let p = Prediction {
            task: Some("Arch"),
            state: None,
            steps: &steps,
            params: &planned,
        };
        let m = score(&t, &p, 7, "u", 5);
        assert!((m.executability - 100.0).abs() < 1e-9);
        assert!((m.lcs - 100.0).abs() < 1e-9);
        assert!(m.final_error.abs() < 1e-9);
        assert!(m.final_error_exact.abs() < 1e-9);
        assert!((m.params_from_plan - steps.len() as f64).abs() < 1e-9);
        assert_eq!(m.task_correct, Some(false), "Arch is not in Tp here");
        assert_eq!(m.current_state_error, None);
    }

    #[test]
    fn the_first_step_failing_executes_nothing() {
        let (states, steps, _) = recording();
        let tp = vec![];
        let t = truth(&states, &steps, &tp);
        // Placing a block that no arm holds cannot execute from the flat start.
        let bad = StepAction::new(
            ArmAction::Stand(step_world::BlockId::ALL[0]),
            ArmAction::Idle,
        );
        let plan = vec![bad, steps[0]];
        let p = Prediction {
            task: None,
            state: None,
            steps: &plan,
            params: &[],
        };
        let m = score(&t, &p, 0, "u", 2);
        assert!(m.executed.abs() < 1e-9);
        assert!(m.executability.abs() < 1e-9);
        assert_eq!(m.task_correct, None);
        assert!((m.lcs - 100.0 / steps.len() as f64).abs() < 1e-9);
    }

    #[test]
    fn a_plan_longer_than_the_truth_is_scored_over_its_length() {
        let (states, steps, params) = recording();
        let tp = vec![];
        let t = truth(&states, &steps, &tp);
        let mut plan = steps.clone();
        plan.push(StepAction::IDLE);
        let planned: Vec<_> = params.iter().copied().map(Some).collect();
        let p = Prediction {
            task: None,
            state: None,
            steps: &plan,
            params: &planned,
        };
        let m = score(&t, &p, 0, "u", 1);
        let n = steps.len() as f64;
        // An idle step executes anywhere: everything runs, LCS is n / (n + 1).
        assert!((m.executability - 100.0).abs() < 1e-9);
        assert!((m.lcs - 100.0 * n / (n + 1.0)).abs() < 1e-9);
        assert!(m.final_error.abs() < 1e-9);
    }

    #[test]
    fn invalid_planned_params_fall_back_to_a_seeded_draw() {
        let (states, steps, _) = recording();
        let tp = vec![];
        let t = truth(&states, &steps, &tp);
        let wrong: Vec<_> = steps.iter().map(|_| Some(AssistanceParams::NONE)).collect();
        let p = Prediction {
            task: None,
            state: None,
            steps: &steps,
            params: &wrong,
        };
        let a = score(&t, &p, 3, "u", 4);
        let b = score(&t, &p, 3, "u", 4);
        assert_eq!(a, b, "same seed, same draws");
        assert!(a.params_from_plan < steps.len() as f64);
    }
}
