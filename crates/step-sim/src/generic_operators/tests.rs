use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use step_pddl::search::{GoalAtoms, SearchOptions, plan};
use step_pddl::{StateView, ViewGoal, World};

use super::*;
use crate::operators::{OperatorStyle, operators};

/// The planning competitions' 4-operator Blocksworld (step-pddl's test data), with an
/// `Idle` step text added so hesitation can be recorded.
fn blocksworld() -> (World, StateView) {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../step-pddl/tests/data");
    let world = World::load(&data.join("bw-domain.pddl"), &data.join("bw-problem.pddl")).unwrap();
    let text = std::fs::read_to_string(data.join("bw-view.json")).unwrap();
    let text = text.replace(
        r#""actions": ["#,
        r#""actions": [{"text": "Idle", "noop": true},"#,
    );
    let view = StateView::parse(&text, "bw-view.json", &world).unwrap();
    (world, view)
}

fn goal(world: &World, view: &StateView, json: serde_json::Value) -> ViewGoal {
    let v = view.read_json(world, &json, false).unwrap();
    view.goal(world, &v).unwrap()
}

fn tower(world: &World, view: &StateView) -> ViewGoal {
    goal(
        world,
        view,
        serde_json::json!({
            "block a": {"location": "block b"}, "block b": {"location": "block c"},
            "block c": {"location": "block d"}, "block d": {"location": "table"}}),
    )
}

fn pairs(world: &World, view: &StateView) -> ViewGoal {
    goal(
        world,
        view,
        serde_json::json!({
            "block a": {"location": "block b"}, "block b": {"location": "table"},
            "block c": {"location": "block d"}, "block d": {"location": "table"}}),
    )
}

/// Replay an episode with the engine: every step applies to the recorded state with the
/// recorded ground actions and gives the next recorded state; the last meets the goal.
fn replays(world: &World, view: &StateView, goal: &ViewGoal, ep: &PddlEpisode) {
    let mut s = ep.start.clone();
    for (i, st) in ep.steps.iter().enumerate() {
        let next = view
            .apply(world, &s, &st.step, &st.actions)
            .unwrap_or_else(|r| panic!("step {i}: {}", view.describe(world, &st.step, &r)));
        assert_eq!(next, st.state, "step {i}");
        s = next;
    }
    let last = view.of_state(world, &s).unwrap();
    assert_eq!(view.distance(&last, &ep.goal), 0);
    assert_eq!(goal.distance(view, &last), 0);
}

#[test]
fn every_operator_builds_every_goal_with_legal_steps() {
    let (world, view) = blocksworld();
    let goals = [tower(&world, &view), pairs(&world, &view)];
    let mut errors = 0;
    let mut idle = 0;
    for op in operators(19) {
        for (g, goal) in goals.iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(op.index as u64 * 7 + g as u64);
            let start = scrambled_start(&world, &view, &mut rng);
            let ep = op
                .perform_pddl(&world, &view, goal, &start, &mut rng)
                .unwrap();
            replays(&world, &view, goal, &ep);
            errors += ep.operator_errors;
            idle += ep
                .steps
                .iter()
                .filter(|s| s.actions.iter().all(Option::is_none))
                .count();
        }
    }
    assert!(errors > 0, "some operator erred");
    assert!(idle > 0, "some operator hesitated");
}

#[test]
fn episodes_are_seeded() {
    let (world, view) = blocksworld();
    let goal = tower(&world, &view);
    let op = Operator::new(5);
    let run = |seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let start = scrambled_start(&world, &view, &mut rng);
        op.perform_pddl(&world, &view, &goal, &start, &mut rng)
            .unwrap()
    };
    assert_eq!(run(3), run(3));
    let distinct: std::collections::BTreeSet<Vec<State>> = (0..8)
        .map(|s| run(s).steps.into_iter().map(|x| x.state).collect())
        .collect();
    assert!(
        distinct.len() > 4,
        "{} distinct episodes of 8",
        distinct.len()
    );
}

fn optimal_len(world: &World, view: &StateView, goal: &ViewState, start: &State) -> usize {
    let g = view.goal(world, goal).unwrap();
    let atoms = GoalAtoms {
        alternatives: vec![g.core_states()[0].atoms().collect()],
    };
    plan(world, view, start, &atoms, &SearchOptions::default())
        .unwrap()
        .steps
        .len()
}

#[test]
fn an_error_free_operator_keeps_to_an_optimal_plan_and_errors_are_counted() {
    let (world, view) = blocksworld();
    let goal = tower(&world, &view);
    let with = |error_pct: u8, idle_pct: u8| Operator {
        index: 0,
        id: "op00".into(),
        style: OperatorStyle {
            left_share_pct: 50,
            parallel_pct: 50,
            idle_pct,
            error_pct,
        },
    };
    for seed in 0..6 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let start = scrambled_start(&world, &view, &mut rng);
        let ep = with(0, 0)
            .perform_pddl(&world, &view, &goal, &start, &mut rng)
            .unwrap();
        assert_eq!(ep.operator_errors, 0);
        assert_eq!(
            ep.steps.len(),
            optimal_len(&world, &view, &ep.goal, &start),
            "seed {seed}"
        );
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let start = scrambled_start(&world, &view, &mut rng);
        let ep = with(100, 0)
            .perform_pddl(&world, &view, &goal, &start, &mut rng)
            .unwrap();
        replays(&world, &view, &goal, &ep);
        let optimal = optimal_len(&world, &view, &ep.goal, &start);
        assert!(ep.operator_errors > 0, "seed {seed}");
        assert!(ep.steps.len() > optimal, "seed {seed}");
    }
}

#[test]
fn starts_are_scrambled_with_the_arm_as_at_init() {
    let (world, view) = blocksworld();
    let init = world.initial_state().clone();
    let mut starts = std::collections::BTreeSet::new();
    for seed in 0..10 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let s = scrambled_start(&world, &view, &mut rng);
        let handempty = world
            .atom_of(world.domain().predicate("handempty").unwrap(), &[])
            .unwrap();
        assert!(s.contains(handempty), "seed {seed}");
        assert!(super::arms_as_in(&world, &view, &init, &s));
        starts.insert(s);
    }
    assert!(starts.len() > 3, "{} distinct starts of 10", starts.len());
}

/// Blocksworld with two hands (`tests/data/hands-*`).
pub(crate) fn two_hands() -> (World, StateView) {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let world = World::load(
        &data.join("hands-domain.pddl"),
        &data.join("hands-problem.pddl"),
    )
    .unwrap();
    let view = StateView::load(&data.join("hands-view.json"), &world).unwrap();
    (world, view)
}

#[test]
fn two_arms_act_at_once_as_often_as_the_style_says() {
    let (world, view) = two_hands();
    let goal = goal(
        &world,
        &view,
        serde_json::json!({
            "block a": {"location": "block b"}, "block b": {"location": "table"},
            "block c": {"location": "block d"}, "block d": {"location": "table"}}),
    );
    let with = |parallel_pct: u8, left_share_pct: u8| Operator {
        index: 0,
        id: "op00".into(),
        style: OperatorStyle {
            left_share_pct,
            parallel_pct,
            idle_pct: 0,
            error_pct: 0,
        },
    };
    let both = |ep: &PddlEpisode| {
        ep.steps
            .iter()
            .filter(|s| arm_actions(&s.actions) == 2)
            .count()
    };
    let (mut together, mut apart, mut left, mut right) = (0, 0, 0, 0);
    for seed in 0..6 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let start = world.initial_state().clone();
        let ep = with(100, 50)
            .perform_pddl(&world, &view, &goal, &start, &mut rng)
            .unwrap();
        replays(&world, &view, &goal, &ep);
        together += both(&ep);
        let ep = with(0, 100)
            .perform_pddl(&world, &view, &goal, &start, &mut rng)
            .unwrap();
        replays(&world, &view, &goal, &ep);
        apart += both(&ep);
        for s in &ep.steps {
            left += usize::from(s.actions[0].is_some());
            right += usize::from(s.actions[1].is_some());
        }
    }
    assert!(together > 0, "both arms acted at once");
    assert_eq!(
        apart, 0,
        "a one-arm-at-a-time operator never uses both arms in a step"
    );
    assert!(
        left > right,
        "a left-handed operator: left {left}, right {right}"
    );
}
