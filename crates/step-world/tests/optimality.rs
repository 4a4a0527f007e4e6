//! The guided planner against exhaustive uniform-cost search over the unpruned rules, on
//! small cases: same number of steps, same number of non-idle actions.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use step_world::solver::{ArmUse, SolveOptions, solve, solve_exhaustive};
use step_world::{
    ArmParams, AssistanceParams, BlockId, BlockState, Orientation, State, StepAction, TaskSet,
    TopFace, apply,
};

fn b(n: u32) -> BlockId {
    BlockId::new(n).unwrap()
}

/// The goal of `task` with `blocks` taken off and laid on the table (arms free).
fn goal_without(task: &str, blocks: &[u32]) -> (State, step_world::Goal) {
    let set = TaskSet::builtin().unwrap();
    let t = set.get(task).unwrap();
    let mut s = t.goal;
    for &n in blocks {
        *s.block_mut(b(n)) = BlockState::on_table(Orientation::LieOnSide, TopFace::Perpendicular);
    }
    assert!(s.validate().is_ok(), "{task}");
    (s, t.relabeled.clone())
}

fn compare(start: &State, goal: &step_world::Goal, arms: ArmUse) -> (usize, u32) {
    let opts = SolveOptions {
        arms,
        max_expansions: 3_000_000,
    };
    let fast = solve(start, goal, &opts).unwrap();
    let full = solve_exhaustive(start, goal, &opts).unwrap();
    assert_eq!(
        (fast.steps.len(), fast.active_actions()),
        (full.steps.len(), full.active_actions()),
        "guided {:?}\nexhaustive {:?}",
        fast.steps
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>(),
        full.steps
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>(),
    );
    assert!(fast.expanded <= full.expanded);
    (fast.steps.len(), fast.active_actions())
}

#[test]
fn two_independent_placements_take_two_steps_with_two_arms() {
    let (s, g) = goal_without("Bridge", &[4, 5]);
    assert_eq!(compare(&s, &g, ArmUse::Two), (2, 4));
}

#[test]
fn the_top_of_a_column() {
    let (s, g) = goal_without("Stacking", &[5]);
    assert_eq!(compare(&s, &g, ArmUse::Two), (2, 2));
}

#[test]
fn a_misplaced_block_is_picked_and_placed_again() {
    let set = TaskSet::builtin().unwrap();
    let t = set.get("Horse").unwrap();
    let mut s = t.goal;
    // The tail crosses the wrong way: it lies along the body at its right end... which the
    // rules forbid, so put it standing there instead.
    s.block_mut(b(5)).orientation = Orientation::Stand;
    s.block_mut(b(5)).top_face = TopFace::Parallel;
    assert!(s.validate().is_ok());
    assert_eq!(compare(&s, &t.relabeled, ArmUse::Two), (2, 2));
}

#[test]
fn a_held_block_and_a_released_arm() {
    let (s, g) = goal_without("Stacking", &[4, 5]);
    // The left arm holds block 4; the right arm has just released block 1 (it stays put).
    let s = apply(
        &s,
        &"Left: Pick block 4 | Right: Idle"
            .parse::<StepAction>()
            .unwrap(),
        &AssistanceParams::NONE,
    )
    .unwrap();
    let mut s = s;
    s.arms.right = step_world::ArmMode::Released(b(1));
    let (steps, _) = compare(&s, &g, ArmUse::Two);
    // 4 onto 3 (1), right withdraws meanwhile, picks 5 (2), places it (3).
    assert_eq!(steps, 3);
}

#[test]
fn one_arm_builds_two_levels_in_five_steps() {
    let (s, g) = goal_without("Stacking", &[4, 5]);
    assert_eq!(compare(&s, &g, ArmUse::One), (5, 5));
}

#[test]
fn one_arm_frame_head_and_cap() {
    let (s, g) = goal_without("Frame", &[4, 5]);
    assert_eq!(compare(&s, &g, ArmUse::One), (5, 5));
}

#[test]
fn parameters_of_a_plan_are_the_ones_that_reach_its_states() {
    let (s, g) = goal_without("Arch", &[3, 4, 5]);
    let plan = solve(&s, &g, &SolveOptions::default()).unwrap();
    let placements: Vec<_> = plan
        .params
        .iter()
        .flat_map(|p| [p.left, p.right])
        .filter(|p| matches!(p, ArmParams::OnBlock { .. }))
        .collect();
    assert_eq!(placements.len(), 3);
    for (i, (step, p)) in plan.steps.iter().zip(&plan.params).enumerate() {
        assert_eq!(apply(&plan.states[i], step, p).unwrap(), plan.states[i + 1]);
    }
}

#[test]
fn a_two_level_chain_with_two_arms() {
    let (s, g) = goal_without("Arch", &[4, 5]);
    assert_eq!(compare(&s, &g, ArmUse::Two), (3, 4));
}

#[test]
fn a_deck_then_two_towers_with_two_arms() {
    let (s, g) = goal_without("Bridge", &[3, 4, 5]);
    // Pick deck and tower; lay the deck; withdraw while the tower goes on; pick the other
    // tower; place it.
    let (steps, _) = compare(&s, &g, ArmUse::Two);
    assert_eq!(steps, 5);
}
