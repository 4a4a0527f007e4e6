//! The oracle: ground truth plus the symbolic planner reaches d_T = 0.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use common::*;
use step_planner::{HandOver, run_oracle};
use step_world::solver::SolveOptions;
use step_world::task::flat_start;
use step_world::{BlockId, BlockState, Orientation, State, TopFace, apply};

fn oracle_from(task: &str, state: State) -> step_planner::PlanResult {
    let ts = tasks();
    let h = HandOver {
        given_task: Some(task.into()),
        given_state: Some(state),
        ..HandOver::new(Vec::new(), png())
    };
    let r = run_oracle(
        &step_scenario::Blocks::new(ts.clone()),
        &h,
        &SolveOptions::default(),
    )
    .unwrap();
    assert_eq!(r.label, step_planner::ORACLE_LABEL);
    assert_eq!(*r.d_t.last().unwrap(), 0, "{task}");
    assert_eq!(r.states.len(), r.steps.len() + 1);
    // the plan replays with its own parameters
    let mut s = state;
    for (i, step) in r.steps.iter().enumerate() {
        s = apply(&s, step, &r.params[i].unwrap()).unwrap();
        assert_eq!(s.blocks, r.states[i + 1].blocks);
    }
    r
}

#[test]
fn from_the_flat_start_for_every_task() {
    for t in &tasks().tasks {
        let r = oracle_from(&t.name, flat_start());
        assert!(!r.steps.is_empty());
    }
}

/// The goal with the two blocks that nothing rests on (highest first) laid flat on the table.
fn goal_minus_two(goal: &State) -> State {
    let mut s = *goal;
    for _ in 0..2 {
        let top = BlockId::ALL
            .into_iter()
            .filter(|b| {
                s.resting_on(*b).next().is_none()
                    && s.block(*b).location != step_world::Location::Table
            })
            .max_by_key(|b| s.level(*b).unwrap_or(0));
        let b = top.unwrap_or(BlockId::ALL[4]);
        *s.block_mut(b) = BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel);
    }
    s.validate().unwrap();
    s
}

#[test]
fn from_the_goal_minus_two_blocks() {
    for t in &tasks().tasks {
        let start = goal_minus_two(&t.goal);
        let r = oracle_from(&t.name, start);
        assert!(r.d_t[0] > 0);
    }
}

#[test]
fn needs_the_given_task_and_state() {
    let (mut h, truth) = case(&tasks(), "Bridge", 3);
    assert!(
        run_oracle(
            &step_scenario::Blocks::new(tasks()),
            &h,
            &SolveOptions::default()
        )
        .is_err()
    );
    h.given_task = Some(truth.task.clone());
    assert!(
        run_oracle(
            &step_scenario::Blocks::new(tasks()),
            &h,
            &SolveOptions::default()
        )
        .is_err()
    );
    h.given_state = Some(truth.state);
    assert!(
        run_oracle(
            &step_scenario::Blocks::new(tasks()),
            &h,
            &SolveOptions::default()
        )
        .is_ok()
    );
}
