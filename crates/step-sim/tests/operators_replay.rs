//! Simulated operators on physical layouts: for any seed, every recorded step is executable
//! under the rules from the recorded state with the recorded parameters, the layouts read
//! back as the states, and the episode ends at the goal with both arms free.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // tests

use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use step_sim::geometry::{Layout, after_step, random_start, to_abstract};
use step_sim::operators::{Operator, operators};
use step_world::{ArmMode, Arms, AssistanceParams, State, StepAction, TaskSet, apply};

/// `S_0`, the steps, the layouts and the error count of one episode.
type Recorded = (
    State,
    Vec<(StepAction, AssistanceParams, State)>,
    Vec<Layout>,
    u32,
);

/// One episode with the geometry's veto, as the dataset generator runs it.
fn episode(op: &Operator, task: usize, seed: u64) -> Option<Recorded> {
    let set = TaskSet::builtin().unwrap();
    let goal = set.tasks[task].goal;
    let mut op_rng = ChaCha8Rng::seed_from_u64(seed);
    let mut geo_rng = ChaCha8Rng::seed_from_u64(seed);
    geo_rng.set_stream(1);
    let start_layout = random_start(&mut geo_rng).quantized();
    let start = to_abstract(&start_layout, Arms::default()).unwrap();
    let mut layouts = vec![start_layout];
    let mut accept = |prev: &State, next: &State| match after_step(
        layouts.last().unwrap(),
        prev,
        next,
        &mut geo_rng,
    ) {
        Ok(l) => {
            layouts.push(l.quantized());
            true
        }
        Err(_) => false,
    };
    // A start the operator cannot finish physically is allowed (the generator retries);
    // it must then be an error value, never a panic.
    let ep = op
        .perform_with(&goal, &start, &mut op_rng, &mut accept)
        .ok()?;
    let steps = ep
        .steps
        .iter()
        .map(|s| (s.action, s.params, s.state))
        .collect();
    Some((ep.start, steps, layouts, ep.operator_errors))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn every_recorded_step_replays_and_the_episode_ends_at_the_goal(
        seed in any::<u64>(),
        op in 0usize..19,
        task in 0usize..8,
    ) {
        let set = TaskSet::builtin().unwrap();
        let operator = Operator::new(op);
        if let Some((start, steps, layouts, _)) = episode(&operator, task, seed) {
            prop_assert_eq!(layouts.len(), steps.len() + 1);
            let mut s = start;
            for (k, (a, p, recorded)) in steps.iter().enumerate() {
                let next = apply(&s, a, p);
                prop_assert!(next.is_ok(), "step {}: {:?}", k + 1, next);
                s = next.unwrap();
                prop_assert_eq!(&s, recorded);
                let read = to_abstract(&layouts[k + 1], s.arms).unwrap();
                prop_assert_eq!(read.blocks, s.blocks);
            }
            prop_assert_eq!(set.tasks[task].distance(&s), 0);
            prop_assert_eq!(s.arms.left, ArmMode::Free);
            prop_assert_eq!(s.arms.right, ArmMode::Free);
        }
    }
}

#[test]
fn most_starts_succeed_and_styles_show_in_the_recordings() {
    let ops = operators(19);
    let mut ok = 0;
    let mut both = [0usize; 19];
    let mut steps = [0usize; 19];
    let mut errors = [0u32; 19];
    let mut idle = [0usize; 19];
    for seed in 0..400u64 {
        let op = &ops[(seed % 19) as usize];
        if let Some((_, st, _, e)) = episode(op, (seed % 8) as usize, seed) {
            ok += 1;
            both[op.index] += st.iter().filter(|(a, _, _)| a.active_arms() == 2).count();
            steps[op.index] += st.len();
            errors[op.index] += e;
            idle[op.index] += st.iter().filter(|(a, _, _)| a.active_arms() == 0).count();
        }
    }
    assert!(ok >= 360, "{ok} of 400 starts built");
    // op03 (parallel 90%) works both arms together far more often than op00 (10%).
    let rate = |i: usize| both[i] as f64 / steps[i] as f64;
    assert!(rate(3) > 2.0 * rate(0), "{} vs {}", rate(3), rate(0));
    // op03 (error 25%) errs more than op00 (3%).
    assert!(errors[3] > errors[0], "{} vs {}", errors[3], errors[0]);
    // op00 never hesitates (idle 0%): no all-idle step; op02 (idle 20%) has some.
    assert_eq!(idle[0], 0);
    assert!(idle[2] > 0);
}

#[test]
fn an_operator_that_is_always_vetoed_fails_cleanly() {
    let set = TaskSet::builtin().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let start = to_abstract(&random_start(&mut rng), Arms::default()).unwrap();
    let e = Operator::new(2)
        .perform_with(&set.tasks[0].goal, &start, &mut rng, &mut |_, _| false)
        .unwrap_err();
    assert!(e.to_string().contains("op02"), "{e}");
}
