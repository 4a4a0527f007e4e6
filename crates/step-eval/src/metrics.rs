//! The executor and the metrics of one plan (SPEC §6, paper §IV).
//!
//! **Executor.** From the ground-truth `S_k`, the predicted steps are applied in order with
//! [`step_world::apply`]; execution stops at the first step that no assistance
//! parameters make executable. A step's parameters come from the plan when the plan
//! gives some (`PlanResult.params[i]`, derived from STEP's predicted next state) *and*
//! they are among [`step_world::outcomes`] from the *true* current state; otherwise —
//! and always for the baseline, which predicts no states — each of those outcomes is
//! taken with equal probability. The metrics that depend on that choice (executability,
//! final-state errors) are its exact expectation: [`expected_execution`] carries the
//! probability of every state execution can be in, step by step, so no figure has draw
//! noise. Where more than [`MAX_ENUMERATED_STATES`] states are possible after one step,
//! the expectation falls back to the mean over seeded uniform draws ([`execute`]), and
//! the unit says so (`UnitMetrics::exact` is false; reports count such units).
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
use step_scenario::Scenario;

/// One execution of a plan from the true current state.
#[derive(Debug, Clone, PartialEq)]
pub struct Execution<St> {
    /// Steps executed before the first failure (or all of them).
    pub executed: usize,
    /// Of those, steps whose parameters came from the plan (the rest were drawn).
    pub params_from_plan: usize,
    /// The final achievable state.
    pub final_state: St,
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
pub fn execute<S: Scenario>(
    scn: &S,
    start: &S::State,
    steps: &[S::Step],
    params: &[Option<S::Params>],
    rng: &mut impl Rng,
) -> Execution<S::State> {
    let mut state = start.clone();
    let mut executed = 0;
    let mut params_from_plan = 0;
    for (i, step) in steps.iter().enumerate() {
        let options = scn.outcomes(&state, step);
        if options.is_empty() {
            break;
        }
        let planned = params.get(i).and_then(Option::as_ref);
        let chosen = planned.and_then(|p| options.iter().find(|(q, _)| q == p));
        let next = match chosen {
            Some((_, s)) => {
                params_from_plan += 1;
                s.clone()
            }
            None => {
                let j = rng.random_range(0..options.len());
                match options.get(j) {
                    Some((_, s)) => s.clone(),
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

/// The most states the exact executor follows after one step before it falls back to
/// seeded draws. Plans seen on the default dataset stay far below it; it bounds the work
/// of a pathological plan (long, with many ambiguous placements).
pub const MAX_ENUMERATED_STATES: usize = 20_000;

/// The exact distribution of an execution: expected steps executed and taken with the
/// plan's parameters, and the probability of every state execution ends in.
#[derive(Debug, Clone, PartialEq)]
pub struct Expected<St> {
    /// Expected steps executed before the first failure.
    pub executed: f64,
    /// Expected steps executed with the plan's own parameters.
    pub params_from_plan: f64,
    /// Each final achievable state with its probability (the probabilities sum to 1).
    pub finals: Vec<(St, f64)>,
}

/// Runs `steps` from `start` over every outcome at once: a step with valid planned
/// parameters (see [`execute`]) goes one way, any other step splits its probability
/// evenly over its outcomes. None when more than `cap` states are possible after a step.
pub fn expected_execution<S: Scenario>(
    scn: &S,
    start: &S::State,
    steps: &[S::Step],
    params: &[Option<S::Params>],
    cap: usize,
) -> Option<Expected<S::State>> {
    use std::collections::BTreeMap;
    let mut layer: BTreeMap<S::State, f64> = BTreeMap::from([(start.clone(), 1.0)]);
    let mut finals: BTreeMap<S::State, f64> = BTreeMap::new();
    let (mut executed, mut params_from_plan) = (0.0, 0.0);
    for (i, step) in steps.iter().enumerate() {
        let mut next: BTreeMap<S::State, f64> = BTreeMap::new();
        let planned = params.get(i).and_then(Option::as_ref);
        for (state, p) in layer {
            let options = scn.outcomes(&state, step);
            if options.is_empty() {
                *finals.entry(state).or_insert(0.0) += p;
                continue;
            }
            executed += p;
            match planned.and_then(|q| options.iter().find(|(o, _)| o == q)) {
                Some((_, s)) => {
                    params_from_plan += p;
                    *next.entry(s.clone()).or_insert(0.0) += p;
                }
                None => {
                    let share = p / options.len() as f64;
                    for (_, s) in options {
                        *next.entry(s).or_insert(0.0) += share;
                    }
                }
            }
        }
        if next.len() > cap {
            return None;
        }
        layer = next;
    }
    for (state, p) in layer {
        *finals.entry(state).or_insert(0.0) += p;
    }
    Some(Expected {
        executed,
        params_from_plan,
        finals: finals.into_iter().collect(),
    })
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
pub struct Truth<'a, S: Scenario> {
    /// `S_k`.
    pub current: &'a S::State,
    /// `S_n`.
    pub final_state: &'a S::State,
    /// `A_{k+1}..A_n`.
    pub remaining: &'a [S::Step],
    /// `Tp_k`.
    pub possible_tasks: &'a [String],
}

/// What a method predicted.
#[derive(Debug, Clone, Copy)]
pub struct Prediction<'a, S: Scenario> {
    /// The estimated task, if task estimation succeeded.
    pub task: Option<&'a str>,
    /// The estimated `S_k`, if the method estimates one and it succeeded.
    pub state: Option<&'a S::State>,
    /// The predicted steps.
    pub steps: &'a [S::Step],
    /// Their parameters from the plan (empty or all `None` for the baseline).
    pub params: &'a [Option<S::Params>],
}

/// The metrics of one unit; where they depend on the executor's choice of parameters,
/// their exact expectation (or, where that is too large, the mean over seeded draws).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitMetrics {
    /// Predicted steps.
    pub predicted: usize,
    /// Remaining recorded steps.
    pub remaining: usize,
    /// The plan was empty.
    pub empty_plan: bool,
    /// Expected executed steps.
    pub executed: f64,
    /// Expected steps whose parameters came from the plan.
    pub params_from_plan: f64,
    /// Executability %, expected.
    pub executability: f64,
    /// Relabeling-invariant final-state error, expected.
    pub final_error: f64,
    /// Exact-label final-state error, expected.
    pub final_error_exact: f64,
    /// LCS %.
    pub lcs: f64,
    /// Estimated task ∈ `Tp_k`; None when task estimation failed or gave nothing.
    pub task_correct: Option<bool>,
    /// `d(estimated S_k, S_k)`; None when there is no estimated state.
    pub current_state_error: Option<u32>,
    /// Whether the figures are the exact expectation (true) or, for a plan with too many
    /// possible executions, the mean over `draws` seeded draws.
    #[serde(default)]
    pub exact: bool,
    /// Seeded draws averaged (0 when exact).
    pub draws: u32,
}

/// Scores one prediction against the truth: the exact expectation over the executor's
/// choices, or, past [`MAX_ENUMERATED_STATES`], the mean over `draws` seeded draws (at
/// least one).
pub fn score<S: Scenario>(
    scn: &S,
    truth: &Truth<'_, S>,
    pred: &Prediction<'_, S>,
    seed: u64,
    unit_id: &str,
    draws: u32,
) -> UnitMetrics {
    score_with_cap(
        scn,
        truth,
        pred,
        seed,
        unit_id,
        draws,
        MAX_ENUMERATED_STATES,
    )
}

/// [`score`] with the enumeration bound `cap` (a test hook for the fallback).
#[allow(clippy::too_many_arguments)]
pub fn score_with_cap<S: Scenario>(
    scn: &S,
    truth: &Truth<'_, S>,
    pred: &Prediction<'_, S>,
    seed: u64,
    unit_id: &str,
    draws: u32,
    cap: usize,
) -> UnitMetrics {
    let target = scn.target(truth.final_state).ok();
    // A recorded `S_n` the scenario cannot take as a target (it cannot happen for a
    // checked dataset) scores by exact labels.
    let relabeled = |s: &S::State| match &target {
        Some(t) => scn.target_distance(t, s),
        None => scn.distance(s, truth.final_state),
    };
    let nothing_to_achieve = relabeled(truth.current) == 0;
    let predicted = pred.steps.len();
    let (executed, from_plan, exec_pct, fe, fe_exact, used_draws) =
        match expected_execution(scn, truth.current, pred.steps, pred.params, cap) {
            Some(ex) => {
                let mean = |f: &dyn Fn(&S::State) -> u32| -> f64 {
                    ex.finals.iter().map(|(s, p)| p * f64::from(f(s))).sum()
                };
                let exec_pct = if predicted == 0 {
                    executability(0, 0, nothing_to_achieve)
                } else {
                    100.0 * ex.executed / predicted as f64
                };
                (
                    ex.executed,
                    ex.params_from_plan,
                    exec_pct,
                    mean(&|s| relabeled(s)),
                    mean(&|s| scn.distance(s, truth.final_state)),
                    0,
                )
            }
            None => {
                let draws = draws.max(1);
                let (mut executed, mut from_plan, mut exec_pct, mut fe, mut fe_exact) =
                    (0.0, 0.0, 0.0, 0.0, 0.0);
                for d in 0..draws {
                    let mut rng = draw_rng(seed, unit_id, d);
                    let ex = execute(scn, truth.current, pred.steps, pred.params, &mut rng);
                    executed += ex.executed as f64;
                    from_plan += ex.params_from_plan as f64;
                    exec_pct += executability(ex.executed, predicted, nothing_to_achieve);
                    fe += f64::from(relabeled(&ex.final_state));
                    fe_exact += f64::from(scn.distance(&ex.final_state, truth.final_state));
                }
                let r = f64::from(draws);
                (
                    executed / r,
                    from_plan / r,
                    exec_pct / r,
                    fe / r,
                    fe_exact / r,
                    draws,
                )
            }
        };
    UnitMetrics {
        predicted,
        remaining: truth.remaining.len(),
        empty_plan: pred.steps.is_empty(),
        executed,
        params_from_plan: from_plan,
        executability: exec_pct,
        final_error: fe,
        final_error_exact: fe_exact,
        lcs: lcs_pct(pred.steps, truth.remaining),
        task_correct: pred
            .task
            .map(|t| truth.possible_tasks.iter().any(|p| p == t)),
        current_state_error: pred.state.map(|s| scn.distance(s, truth.current)),
        exact: used_draws == 0,
        draws: used_draws,
    }
}

/// Scores `plan` for recorded instance `inst` of scenario `scn` handed over after `k`
/// steps: the truth is the instance's `S_k`, `S_n`, remaining steps and `Tp_k`. None when
/// the instance lacks one of them (a `k` beyond its recording).
pub fn score_plan<S: Scenario>(
    scn: &S,
    inst: &crate::recorded::Recorded<S>,
    k: usize,
    plan: &step_planner::PlanResultOf<S>,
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
    Some(score(scn, &truth, &pred, seed, unit_id, draws))
}

#[cfg(test)]
mod tests {
    use super::*;
    use step_scenario::Blocks;
    use step_world::{ArmAction, AssistanceParams, Goal, State, StepAction, TaskSet};

    fn b() -> Blocks {
        Blocks::without_tasks()
    }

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

    fn truth<'a>(
        states: &'a [State],
        steps: &'a [StepAction],
        tp: &'a [String],
    ) -> Truth<'a, Blocks> {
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
        let m = score(&b(), &t, &p, 0, "u", 3);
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
        let m = score(&b(), &at_goal, &p, 0, "u", 1);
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
        let m = score(&b(), &t, &p, 7, "u", 5);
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
        let m = score(&b(), &t, &p, 0, "u", 2);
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
        let m = score(&b(), &t, &p, 0, "u", 1);
        let n = steps.len() as f64;
        // An idle step executes anywhere: everything runs, LCS is n / (n + 1).
        assert!((m.executability - 100.0).abs() < 1e-9);
        assert!((m.lcs - 100.0 * n / (n + 1.0)).abs() < 1e-9);
        assert!(m.final_error.abs() < 1e-9);
    }

    #[test]
    fn the_expectation_is_exact_and_many_draws_approach_it() {
        let (states, steps, _) = recording();
        let tp = vec![];
        let t = truth(&states, &steps, &tp);
        // No parameters: every ambiguous placement splits evenly over its outcomes.
        let p = Prediction {
            task: None,
            state: None,
            steps: &steps,
            params: &[],
        };
        let exact = score(&b(), &t, &p, 0, "u", 1);
        assert!(exact.exact);
        assert_eq!(exact.draws, 0);
        let ex = expected_execution(&b(), &states[0], &steps, &[], MAX_ENUMERATED_STATES).unwrap();
        let total: f64 = ex.finals.iter().map(|(_, p)| p).sum();
        assert!((total - 1.0).abs() < 1e-9, "probabilities sum to {total}");
        // Some placement of the recording is ambiguous, so uniform parameters lose
        // something in expectation, but not everything.
        assert!(exact.final_error > 0.0, "{exact:?}");
        assert!(exact.executability > 0.0);
        // The seeded fallback (cap 0) averages draws and converges to the expectation.
        let sampled = score_with_cap(&b(), &t, &p, 0, "u", 4000, 0);
        assert!(!sampled.exact);
        assert_eq!(sampled.draws, 4000);
        assert!(
            (sampled.final_error - exact.final_error).abs() < 0.25,
            "{} vs {}",
            sampled.final_error,
            exact.final_error
        );
        assert!((sampled.executability - exact.executability).abs() < 2.0);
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
        let a = score_with_cap(&b(), &t, &p, 3, "u", 4, 0);
        let b = score_with_cap(&b(), &t, &p, 3, "u", 4, 0);
        assert_eq!(a, b, "same seed, same draws");
        assert!(a.params_from_plan < steps.len() as f64);
    }
}
