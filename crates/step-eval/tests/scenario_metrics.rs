//! The scorer in a scenario written as data: the executor and the paper's metrics
//! through the scenario boundary, on Blocksworld.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;

use step_eval::metrics::{Prediction, Truth, score};
use step_pddl::PddlScenario;
use step_pddl::search::SearchOptions;
use step_scenario::{PddlWorld, Scenario};

fn world() -> PddlWorld {
    PddlWorld::new(Arc::new(PddlScenario::find("blocksworld").unwrap())).unwrap()
}

#[test]
fn the_recorded_plan_scores_perfectly_and_a_broken_one_does_not() {
    let w = world();
    let tower = w.find_task("Tower").unwrap();
    let plan = w
        .solve(&w.start(), tower, &SearchOptions::default())
        .unwrap();
    let tp = vec!["Tower".to_string()];
    let truth = Truth::<PddlWorld> {
        current: &plan.states[0],
        final_state: plan.states.last().unwrap(),
        remaining: &plan.steps,
        possible_tasks: &tp,
    };
    let params: Vec<_> = plan.params.iter().cloned().map(Some).collect();
    let exact = Prediction::<PddlWorld> {
        task: Some("Tower"),
        state: Some(&plan.states[0]),
        steps: &plan.steps,
        params: &params,
    };
    let m = score(&w, &truth, &exact, 0, "u", 1);
    assert_eq!(m.executability, 100.0);
    assert_eq!(m.final_error, 0.0);
    assert_eq!(m.final_error_exact, 0.0);
    assert_eq!(m.lcs, 100.0);
    assert_eq!(m.task_correct, Some(true));
    assert_eq!(m.current_state_error, Some(0));
    assert!(m.exact);
    assert_eq!(m.params_from_plan, plan.steps.len() as f64);

    // The same tower built with other letters: every step executes, the final state is
    // the goal up to relabeling, but not with the recorded letters.
    let text = plan
        .steps
        .iter()
        .map(|s| w.step_text(s))
        .collect::<Vec<_>>()
        .join("\n")
        .replace("block a", "block X")
        .replace("block e", "block a")
        .replace("block X", "block e");
    let relabeled: Vec<_> = text.lines().map(|l| w.parse_step(l).unwrap()).collect();
    let other = Prediction::<PddlWorld> {
        task: Some("Two towers"),
        state: None,
        steps: &relabeled,
        params: &[],
    };
    let m = score(&w, &truth, &other, 0, "u", 1);
    assert_eq!(m.executability, 100.0);
    assert_eq!(m.final_error, 0.0);
    assert!(m.final_error_exact > 0.0);
    assert!(m.lcs < 100.0);
    assert_eq!(m.task_correct, Some(false));
    assert_eq!(m.current_state_error, None);

    // A plan whose second step cannot be done stops there.
    let mut broken = plan.steps.clone();
    broken[1] = w.parse_step("Put down block e").unwrap();
    let m = score(
        &w,
        &truth,
        &Prediction::<PddlWorld> {
            task: None,
            state: None,
            steps: &broken,
            params: &[],
        },
        0,
        "u",
        1,
    );
    assert_eq!(m.executed, 1.0);
    assert!(m.executability < 100.0);
    assert!(m.final_error > 0.0);
    assert_eq!(m.task_correct, None);
}
