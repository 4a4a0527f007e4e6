//! Property tests of the world rules, distances and the planner.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use step_world::solver::{SolveOptions, solve};
use step_world::{
    ArmAction, ArmMode, Arms, BlockId, BlockState, Location, Orientation, Relabeling,
    SpecificLocation, State, StepAction, TaskSet, TopFace, apply, distance, outcomes,
};

fn any_location() -> impl Strategy<Value = Location> {
    prop::sample::select(Location::all())
}

fn any_block_state() -> impl Strategy<Value = BlockState> {
    (
        any_location(),
        prop::sample::select(Orientation::ALL.to_vec()),
        prop::sample::select(TopFace::ALL.to_vec()),
        prop::sample::select(SpecificLocation::ALL.to_vec()),
    )
        .prop_map(
            |(location, orientation, top_face, specific_location)| BlockState {
                location,
                orientation,
                top_face,
                specific_location,
            },
        )
}

fn any_arm_mode() -> impl Strategy<Value = ArmMode> {
    (0u32..11).prop_map(|c| match c {
        0 => ArmMode::Free,
        1..=5 => ArmMode::Holding(BlockId::new(c).unwrap()),
        _ => ArmMode::Released(BlockId::new(c - 5).unwrap()),
    })
}

/// Any combination of attributes and arm modes, legal or not.
fn any_state() -> impl Strategy<Value = State> {
    (
        prop::array::uniform5(any_block_state()),
        any_arm_mode(),
        any_arm_mode(),
    )
        .prop_map(|(blocks, left, right)| State {
            blocks,
            arms: Arms { left, right },
        })
}

fn any_step() -> impl Strategy<Value = StepAction> {
    let a = prop::sample::select(ArmAction::all());
    (a.clone(), a).prop_map(|(l, r)| StepAction::new(l, r))
}

/// A random start layout: every block lying on the table.
fn start_layout() -> impl Strategy<Value = State> {
    prop::array::uniform5((any::<bool>(), any::<bool>())).prop_map(|v| {
        State::from_blocks(v.map(|(face, par)| {
            BlockState::on_table(
                if face {
                    Orientation::LieOnFace
                } else {
                    Orientation::LieOnSide
                },
                if par {
                    TopFace::Parallel
                } else {
                    TopFace::Perpendicular
                },
            )
        }))
    })
}

/// A legal state reached by random executable steps from a start layout.
fn reachable_state() -> impl Strategy<Value = State> {
    (start_layout(), prop::collection::vec(any::<u32>(), 0..25)).prop_map(|(mut s, picks)| {
        let steps: Vec<StepAction> = ArmAction::all()
            .iter()
            .flat_map(|&l| {
                ArmAction::all()
                    .into_iter()
                    .map(move |r| StepAction::new(l, r))
            })
            .collect();
        for p in picks {
            let mut all = Vec::new();
            for st in &steps {
                all.extend(outcomes(&s, st).into_iter().map(|(_, n)| n));
            }
            if let Some(n) = all.get(p as usize % all.len().max(1)) {
                s = *n;
            }
        }
        s
    })
}

fn any_relabeling() -> impl Strategy<Value = Relabeling> {
    (0usize..120).prop_map(|i| Relabeling::all()[i])
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn apply_and_outcomes_never_panic(s in any_state(), step in any_step()) {
        for (p, next) in outcomes(&s, &step) {
            prop_assert_eq!(apply(&s, &step, &p), Ok(next));
        }
        let _ = step_world::rules::explain(&s, &step);
        let _ = s.validate();
    }

    #[test]
    fn every_listed_outcome_applies_and_stays_legal(s in reachable_state(), step in any_step()) {
        prop_assert!(s.validate().is_ok(), "{:?}", s.validate());
        for (p, next) in outcomes(&s, &step) {
            prop_assert_eq!(apply(&s, &step, &p), Ok(next));
            prop_assert!(next.validate().is_ok(), "{step}: {:?}", next.validate());
        }
    }

    #[test]
    fn a_step_with_no_outcome_is_explained(s in reachable_state(), step in any_step()) {
        if outcomes(&s, &step).is_empty() {
            prop_assert!(step_world::rules::explain(&s, &step).is_some());
        }
    }

    #[test]
    fn compact_and_json_forms_round_trip(s in any_state()) {
        let blocks = State::from_blocks(s.blocks);
        prop_assert_eq!(State::from_compact(&s.to_compact()).ok(), Some(blocks));
        prop_assert_eq!(State::from_json(&s.to_json_pretty()).ok(), Some(blocks));
        prop_assert!(s.to_compact().len() * 2 < s.to_json_pretty().len());
    }

    #[test]
    fn d_is_a_metric(a in any_state(), b in any_state(), c in any_state()) {
        prop_assert_eq!(distance(&a, &a), 0);
        prop_assert_eq!(distance(&a, &b), distance(&b, &a));
        prop_assert!(distance(&a, &c) <= distance(&a, &b) + distance(&b, &c));
        prop_assert!(distance(&a, &b) <= 20);
        prop_assert_eq!(distance(&a, &b) == 0, a.blocks == b.blocks);
    }

    #[test]
    fn d_t_is_invariant_under_relabeling(s in any_state(), r in any_relabeling()) {
        let set = TaskSet::builtin().unwrap();
        let relabeled = State::from_blocks(r.apply(&s.blocks));
        for t in &set.tasks {
            prop_assert_eq!(t.distance(&s), t.distance(&relabeled));
            prop_assert!(t.distance(&s) <= distance(&s, &t.goal));
            prop_assert_eq!(t.relabeled.consistent(&s), t.relabeled.consistent(&relabeled));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn plans_from_reachable_states_replay_to_the_goal(s in reachable_state(), task in 0usize..8) {
        let set = TaskSet::builtin().unwrap();
        let t = &set.tasks[task];
        let plan = solve(&s, &t.relabeled, &SolveOptions::default()).unwrap();
        let mut cur = s;
        for (step, p) in plan.steps.iter().zip(&plan.params) {
            cur = apply(&cur, step, p).unwrap();
        }
        prop_assert_eq!(t.distance(&cur), 0);
        prop_assert_eq!(plan.states.last().copied(), Some(cur));
    }
}

/// Every task is reachable from 200 random start layouts (a fixed seed).
#[test]
fn every_task_is_reachable_from_200_start_layouts() {
    let set = TaskSet::builtin().unwrap();
    let mut x: u64 = 0x5eed;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for i in 0..200 {
        let start = State::from_blocks([0; 5].map(|_| {
            let r = next();
            BlockState::on_table(
                if r & 1 == 0 {
                    Orientation::LieOnFace
                } else {
                    Orientation::LieOnSide
                },
                if r & 2 == 0 {
                    TopFace::Parallel
                } else {
                    TopFace::Perpendicular
                },
            )
        }));
        for t in &set.tasks {
            let plan = solve(&start, &t.relabeled, &SolveOptions::default())
                .unwrap_or_else(|e| panic!("{} from layout {i}: {e}", t.name));
            let mut cur = start;
            for (step, p) in plan.steps.iter().zip(&plan.params) {
                cur = apply(&cur, step, p).unwrap();
            }
            assert_eq!(t.distance(&cur), 0, "{} from layout {i}", t.name);
        }
    }
}
