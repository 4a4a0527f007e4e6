//! A scenario written as data behind the scenario boundary: Blocksworld (a published
//! PDDL domain, no Rust of its own) keeps the trait's contract.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;

use rand::SeedableRng;
use step_pddl::PddlScenario;
use step_pddl::search::SearchOptions;
use step_scenario::conformance::check;
use step_scenario::{PddlWorld, Scenario};

fn blocksworld() -> PddlWorld {
    PddlWorld::new(Arc::new(PddlScenario::find("blocksworld").unwrap())).unwrap()
}

#[test]
fn blocksworld_keeps_the_contract_on_every_task() {
    let w = blocksworld();
    let checked = check(&w, &w.start(), &SearchOptions::default()).unwrap();
    assert_eq!(checked.plans, w.tasks().len());
    assert!(checked.steps >= 2 * w.tasks().len(), "{checked:?}");
}

#[test]
fn blocksworld_states_meet_its_strict_schema_and_wrong_ones_do_not() {
    let w = blocksworld();
    let validator = jsonschema::validator_for(&w.state_schema()).unwrap();
    for task in w.tasks() {
        let plan = w
            .solve(&w.start(), task, &SearchOptions::default())
            .unwrap();
        for s in &plan.states {
            let v: serde_json::Value = serde_json::from_str(&w.state_json(s)).unwrap();
            assert!(validator.is_valid(&v), "{v}");
        }
    }
    let mut v: serde_json::Value = serde_json::from_str(&w.state_json(&w.start())).unwrap();
    v["block a"]["location"] = "block z".into();
    assert!(!validator.is_valid(&v));
}

#[test]
fn texts_rules_and_parameters_are_blocksworlds() {
    let w = blocksworld();
    let s = w.start();
    assert_eq!(w.objects(), ["a", "b", "c", "d", "e"]);
    let pick = w.parse_step("Pick up block a").unwrap();
    assert_eq!(w.step_text(&pick), "Pick up block a");
    let outs = w.outcomes(&s, &pick);
    assert_eq!(outs.len(), 1);
    let (params, held) = &outs[0];
    assert_eq!(params, &vec![Some("(pick-up a)".to_string())]);
    assert!(
        w.state_json(held).contains("gripper"),
        "{}",
        w.state_json(held)
    );
    assert_eq!(
        w.describe_change(&s, held),
        "Block a goes from table to gripper."
    );
    assert_eq!(w.describe_change(&s, &s), "No object changes.");
    // a second pick with the hand full: no outcome, and the rules say why
    let pick_b = w.parse_step("Pick up block b").unwrap();
    assert!(w.outcomes(held, &pick_b).is_empty());
    let why = w.explain(held, &pick_b).unwrap();
    assert!(why.contains("handempty"), "{why}");
    // stacking: the free parameter is bound by the outcome
    let stack = w.parse_step("Stack block a on block b").unwrap();
    let (p, on_b) = w.outcomes(held, &stack).remove(0);
    assert_eq!(p, vec![Some("(stack a b)".to_string())]);
    // the parameters as `step plan` prints them: the arm, its ground action
    let arm = w.scenario().view.arms[0].name.clone();
    assert_eq!(w.params_lines(&p), vec![format!("{arm}: (stack a b)")]);
    assert!(w.params_lines(&vec![None]).is_empty());
    assert_eq!(
        w.state_compact(&on_b).lines().next(),
        Some("block a: block b")
    );
    // a step that is not Blocksworld's is refused with the known actions
    let e = w.parse_step("Lie block 1").unwrap_err().to_string();
    assert!(e.contains("Pick up block"), "{e}");
    // the compact form reads back, a lead-in line is not one of its lines
    let back = w.read_state_compact(&w.state_compact(&on_b), &[]).unwrap();
    assert_eq!(back, on_b);
    assert!(!w.is_compact_line("Here is the state:"));
    // a value no case of the view gives, or a missing object, is refused, naming it
    // (STRIPS states no invariants: two blocks on one reads as a state; see SCENARIOS.md)
    let mut v: serde_json::Value = serde_json::from_str(&w.state_json(&on_b)).unwrap();
    v["block c"]["location"] = "floor".into();
    let e = w
        .read_state_json(&v.to_string(), &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("block c"), "{e}");
    v.as_object_mut().unwrap().remove("block c");
    let e = w
        .read_state_json(&v.to_string(), &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("block c") && e.contains("missing"), "{e}");
}

#[test]
fn d_t_is_blind_to_which_block_is_which() {
    let w = blocksworld();
    let tower = w.find_task("tower").unwrap();
    let plan = w
        .solve(&w.start(), tower, &SearchOptions::default())
        .unwrap();
    let end = plan.states.last().unwrap();
    assert_eq!(w.goal_distance(tower, end), 0);
    // the same tower with the letters in another order is the same goal
    let json = w.state_json(end);
    let swapped = json
        .replace("block a", "block X")
        .replace("block e", "block a")
        .replace("block X", "block e");
    let relabeled = w.read_state_json(&swapped, &[]).unwrap();
    assert_ne!(&relabeled, end);
    assert_eq!(w.goal_distance(tower, &relabeled), 0);
    assert!(w.goal_distance(tower, &w.start()) >= 2);
}

#[test]
fn what_a_simulated_model_knows_of_blocksworld() {
    let w = blocksworld();
    let s = w.start();
    assert_eq!(w.object_attributes(0), ["location"]);
    assert_eq!(w.object_values(&s, 0), ["table"]);
    assert_eq!(
        (w.object_key(0), w.compact_key(0)),
        ("block a".into(), "block a".into())
    );
    let values = w.attribute_values(0, "location");
    for v in ["table", "gripper", "block b"] {
        assert!(values.iter().any(|x| x == v), "{values:?}");
    }
    // a value the attribute cannot show is refused; one it can is set, nothing checked
    assert_eq!(w.with_value(&s, 0, "location", "floor"), None);
    let on_b = w.with_value(&s, 0, "location", "block b").unwrap();
    assert_eq!(w.object_values(&on_b, 0), ["block b"]);
    assert_eq!(w.object_values(&on_b, 1), ["table"]);
    // the change in words reads back, a text of another form does not
    let pick = w.parse_step("Pick up block a").unwrap();
    let held = w.outcomes(&s, &pick).remove(0).1;
    assert_eq!(w.read_change(&s, &w.describe_change(&s, &held)), Some(held));
    assert_eq!(w.read_change(&s, "The blocks rearrange themselves."), None);
    assert_eq!(w.read_change(&s, "No object changes."), Some(s.clone()));
    // the start is consistent with every task; one arm, no step that does nothing
    assert!(w.tasks().iter().all(|t| w.task_consistent(t, &s)));
    assert_eq!(w.described_start(), s);
    assert_eq!(w.idle_step(), None);
    // random steps are Blocksworld's own, and several different ones come up
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let texts: std::collections::BTreeSet<String> = (0..50)
        .map(|_| w.step_text(&w.random_step(&mut rng)))
        .collect();
    assert!(texts.len() > 10, "{texts:?}");
    for t in &texts {
        assert_eq!(w.step_text(&w.parse_step(t).unwrap()), *t);
    }
}
