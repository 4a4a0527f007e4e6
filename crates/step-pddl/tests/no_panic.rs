//! No input makes the engine panic: arbitrary text, token soup and mutations of real
//! files go through the domain, problem and view readers, step texts and JSON states, and
//! each either reads or fails with an error naming its place.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;

use proptest::prelude::*;
use step_pddl::{
    Domain, Manifest, PddlError, PddlScenario, PddlTaskSet, Problem, StateView, World,
};

fn data(name: &str) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name);
    std::fs::read_to_string(p).unwrap()
}

/// Token soup from PDDL's alphabet, so the readers get past the first character.
fn soup() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("(".to_string()),
        Just(")".to_string()),
        Just(" ".to_string()),
        Just("\n".to_string()),
        Just(";c\n".to_string()),
        Just("-".to_string()),
        Just("=".to_string()),
        Just("define".to_string()),
        Just("domain".to_string()),
        Just("problem".to_string()),
        Just(":requirements".to_string()),
        Just(":strips".to_string()),
        Just(":typing".to_string()),
        Just(":types".to_string()),
        Just(":predicates".to_string()),
        Just(":action".to_string()),
        Just(":parameters".to_string()),
        Just(":precondition".to_string()),
        Just(":effect".to_string()),
        Just(":objects".to_string()),
        Just(":init".to_string()),
        Just(":goal".to_string()),
        Just(":domain".to_string()),
        Just("and".to_string()),
        Just("not".to_string()),
        Just("or".to_string()),
        "[a-c?]{1,3}",
    ];
    prop::collection::vec(token, 0..80).prop_map(|v| v.concat())
}

/// A well-formed file with a range of characters cut or replaced.
fn mutate(text: String) -> impl Strategy<Value = String> {
    let n = text.len();
    (0..n, 0..40usize, "[()a-z ?:;\n\"{}\\[\\],-]{0,4}").prop_map(move |(at, len, with)| {
        let mut s = text.clone();
        let start = (0..=at).rev().find(|i| s.is_char_boundary(*i)).unwrap_or(0);
        let mut end = (start + len).min(s.len());
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        s.replace_range(start..end, &with);
        s
    })
}

/// A file of the built-in Blocksworld scenario.
fn blocksworld(rel: &str) -> String {
    let (_, files) = step_pddl::scenario::BUILTIN
        .iter()
        .find(|(n, _)| *n == "blocksworld")
        .unwrap();
    let (_, bytes) = files.iter().find(|(p, _)| *p == rel).unwrap();
    String::from_utf8(bytes.to_vec()).unwrap()
}

fn placed(e: &PddlError) -> bool {
    !e.to_string().is_empty()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_text_never_panics(t in "\\PC{0,300}") {
        if let Err(e) = Domain::parse(&t, "d.pddl") {
            prop_assert!(placed(&e));
        }
    }

    #[test]
    fn token_soup_never_panics(t in soup(), u in soup()) {
        match Domain::parse(&t, "d.pddl") {
            Ok(d) => {
                if let Ok(p) = Problem::parse(&u, "p.pddl", &d) {
                    let _ = World::new(d, p);
                }
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.starts_with("d.pddl:"), "{m}");
            }
        }
    }

    #[test]
    fn mutated_domains_and_problems_never_panic(
        d in mutate(data("bw-domain.pddl")),
        p in mutate(data("bw-problem.pddl")),
    ) {
        let clean = Domain::parse(&data("bw-domain.pddl"), "d.pddl").unwrap();
        if let Ok(p) = Problem::parse(&p, "p.pddl", &clean) {
            let _ = World::new(clean.clone(), p);
        }
        match Domain::parse(&d, "d.pddl") {
            Ok(dom) => {
                if let Ok(p) = Problem::parse(&data("bw-problem.pddl"), "p.pddl", &dom) {
                    let _ = World::new(dom, p);
                }
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.starts_with("d.pddl:"), "{m}");
            }
        }
    }

    #[test]
    fn mutated_views_steps_and_states_never_panic(
        v in mutate(data("bw-view.json")),
        step in "\\PC{0,60}",
        value in "[a-z ]{0,12}",
    ) {
        let world = World::parse(&data("bw-domain.pddl"), "d", &data("bw-problem.pddl"), "p").unwrap();
        if let Ok(view) = StateView::parse(&v, "v.json", &world) {
            let _ = view.parse_step(&world, &step);
            let json = serde_json::json!({"block a": {"location": value}, "block b": {"location": "table"},
                                          "block c": {"location": "table"}, "block d": {"location": "table"}});
            if let Ok(vs) = view.read_json(&world, &json, true) {
                let _ = view.to_state(&world, &vs);
                let _ = view.goal(&world, &vs);
            }
            let s = world.initial_state();
            if let Ok(st) = view.parse_step(&world, &step) {
                let _ = view.outcomes(&world, s, &st);
                let _ = view.explain(&world, s, &st);
            }
        }
    }

    #[test]
    fn mutated_manifests_and_task_files_never_panic(
        m in mutate(blocksworld("scenario.json")),
        t in mutate(blocksworld("tasks.json")),
    ) {
        if let Err(e) = Manifest::parse(&m, "m.json") {
            let msg = e.to_string();
            prop_assert!(msg.starts_with("m.json:"), "{msg}");
        }
        let s = PddlScenario::find("blocksworld").unwrap();
        if let Err(e) = PddlTaskSet::parse(&t, "t.json", &s.world, &s.view, &s.start_view) {
            let msg = e.to_string();
            prop_assert!(msg.starts_with("t.json:"), "{msg}");
        }
    }
}
