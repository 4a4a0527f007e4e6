//! `step domain … --scenario NAME|DIR` through the binary: the built-in Blocksworld, a
//! copy of it in a team's own folder, and the default block world unchanged.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{step, text};

use step_pddl::PddlScenario;
use step_pddl::search::{Heuristic, SearchOptions, plan};

fn step_in(dir: Option<&Path>, args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_step"));
    c.args(args);
    if let Some(d) = dir {
        c.current_dir(d);
    }
    c.output().unwrap()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", text(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// The repository's Blocksworld folder copied into a fresh folder (a team's own).
fn own_folder() -> (tempfile::TempDir, PathBuf) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/blocksworld");
    let tmp = tempfile::tempdir().unwrap();
    let dst = tmp.path().join("my-cell");
    std::fs::create_dir_all(&dst).unwrap();
    common::copy_tree(&src, &dst);
    (tmp, dst)
}

const TASKS: [&str; 5] = [
    "Tower",
    "Tower and a block",
    "Two towers",
    "Tower of three",
    "Two pairs",
];

#[test]
fn tasks_lists_the_blocksworld_tasks_from_any_folder_and_from_a_copy() {
    let elsewhere = tempfile::tempdir().unwrap();
    let (_tmp, own) = own_folder();
    for (cwd, scenario) in [
        (None, "blocksworld".to_string()),
        (Some(elsewhere.path()), "blocksworld".to_string()),
        (None, own.display().to_string()),
    ] {
        let v = json(&step_in(
            cwd,
            &["domain", "tasks", "--json", "--scenario", &scenario],
        ));
        let names: Vec<&str> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["name"].as_str().unwrap())
            .collect();
        assert_eq!(names, TASKS, "{scenario}");
        assert_eq!(v[0]["goal"]["block e"]["location"], "block d");
        let out = step_in(cwd, &["domain", "tasks", "--scenario", &scenario]);
        let o = text(&out.stdout);
        assert!(
            o.contains("Two pairs") && o.contains("    block d: block c"),
            "{o}"
        );
    }
}

#[test]
fn the_default_scenario_is_the_block_world_unchanged() {
    let plain = step(&["domain", "tasks", "--json"]);
    let named = step(&["domain", "tasks", "--json", "--scenario", "blocks"]);
    assert!(plain.status.success() && named.status.success());
    assert_eq!(plain.stdout, named.stdout);
    let plain = step(&["domain", "schema"]);
    let named = step(&["domain", "schema", "--scenario", "blocks"]);
    assert_eq!(plain.stdout, named.stdout);
    // A `blocks` folder in the working directory does not hide the default.
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(tmp.path().join("blocks")).unwrap();
    let out = step_in(Some(tmp.path()), &["domain", "tasks", "--json"]);
    assert_eq!(out.stdout, plain_tasks());
}

#[test]
fn a_block_world_folder_of_ones_own_and_the_default_start() {
    // The block world's folder copied: engine `blocks`, its tasks read from the copy.
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/blocks");
    let tmp = tempfile::tempdir().unwrap();
    let own = tmp.path().join("cell");
    std::fs::create_dir_all(own.join("prompts")).unwrap();
    for rel in ["scenario.json", "tasks.json", "state_view.json"] {
        std::fs::copy(src.join(rel), own.join(rel)).unwrap();
    }
    for e in std::fs::read_dir(src.join("prompts")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, own.join("prompts").join(p.file_name().unwrap())).unwrap();
    }
    let out = step(&[
        "domain",
        "tasks",
        "--json",
        "--scenario",
        own.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(out.stdout, plain_tasks());
    // Its task file is the one read: a broken copy is an error naming the copy.
    let t = std::fs::read_to_string(own.join("tasks.json"))
        .unwrap()
        .replace("\"Stacking\"", "\"Arch\"");
    std::fs::write(own.join("tasks.json"), t).unwrap();
    let out = step(&["domain", "tasks", "--scenario", own.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.contains("cell/tasks.json") && e.contains("twice"), "{e}");
    // Without --state, check starts from the flat start.
    let a = tmp.path().join("a.txt");
    std::fs::write(&a, "Left: Pick block 1 | Right: Idle\n").unwrap();
    let out = step(&["domain", "check", "--actions", a.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).starts_with("S_0: d_T: Tuning fork "));
}

fn plain_tasks() -> Vec<u8> {
    step(&["domain", "tasks", "--json"]).stdout
}

#[test]
fn schema_validates_the_states_of_solved_plans() {
    let (_tmp, own) = own_folder();
    let schema = json(&step(&["domain", "schema", "--scenario", "blocksworld"]));
    let copy = json(&step(&[
        "domain",
        "schema",
        "--scenario",
        own.to_str().unwrap(),
    ]));
    assert_eq!(schema, copy);
    let validator = jsonschema::validator_for(&schema).unwrap();
    let mut checked = 0;
    for t in TASKS {
        let v = json(&step(&[
            "domain",
            "solve",
            "--scenario",
            "blocksworld",
            "--task",
            t,
            "--json",
        ]));
        for s in v["states"].as_array().unwrap() {
            assert!(validator.is_valid(s), "{s}");
            checked += 1;
        }
    }
    assert_eq!(checked, 8 + 6 + 6 + 4 + 4 + 5);
    let mut bad = json(&step(&[
        "domain",
        "tasks",
        "--json",
        "--scenario",
        "blocksworld",
    ]))[0]["goal"]
        .clone();
    bad["block a"]["location"] = "shelf".into();
    assert!(!validator.is_valid(&bad));
}

#[test]
fn solve_plans_are_as_short_as_breadth_first_search() {
    let s = PddlScenario::find("blocksworld").unwrap();
    let (_tmp, own) = own_folder();
    for t in &s.tasks.tasks {
        let bfs = plan(
            &s.world,
            &s.view,
            &s.start,
            &t.view_goal.atoms(),
            &SearchOptions {
                heuristic: Heuristic::Zero,
                max_expansions: 1_000_000,
            },
        )
        .unwrap();
        for scenario in ["blocksworld", own.to_str().unwrap()] {
            let v = json(&step(&[
                "domain",
                "solve",
                "--scenario",
                scenario,
                "--task",
                &t.name,
                "--json",
            ]));
            let steps = v["steps"].as_array().unwrap();
            assert_eq!(steps.len(), bfs.steps.len(), "{}", t.name);
            let d = v["d_T"].as_array().unwrap();
            assert_eq!(d.last().unwrap(), 0);
            assert_eq!(v["scenario"], "blocksworld");
        }
    }
    let out = step(&[
        "domain",
        "solve",
        "--scenario",
        "blocksworld",
        "--task",
        "two towers",
    ]);
    let o = text(&out.stdout);
    assert!(
        o.starts_with("Two towers: 6 steps, 6 arm actions (d_T 3 -> 0)"),
        "{o}"
    );
    assert!(
        o.contains("  1. Pick up block ") && o.contains("Arm: (pick-up "),
        "{o}"
    );
}

#[test]
fn solve_and_check_read_a_state_in_the_views_form() {
    let tmp = tempfile::tempdir().unwrap();
    let st = tmp.path().join("s.json");
    // A tower of four, e on the table: one step from "Tower".
    std::fs::write(
        &st,
        r#"{"block a": {"location": "table"}, "block b": {"location": "block a"},
            "block c": {"location": "block b"}, "block d": {"location": "block c"},
            "block e": {"location": "table"}}"#,
    )
    .unwrap();
    let v = json(&step(&[
        "domain",
        "solve",
        "--scenario",
        "blocksworld",
        "--state",
        st.to_str().unwrap(),
        "--task",
        "tower",
        "--json",
    ]));
    assert_eq!(
        v["steps"],
        serde_json::json!(["Pick up block e", "Stack block e on block d"])
    );
    assert_eq!(v["d_T"], serde_json::json!([1, 1, 0]));
    let acts = tmp.path().join("a.txt");
    std::fs::write(
        &acts,
        "# finish the tower\nPick up block e\n\nStack block e on block d\nUnstack block a from block b\n",
    )
    .unwrap();
    let out = step(&[
        "domain",
        "check",
        "--scenario",
        "blocksworld",
        "--state",
        st.to_str().unwrap(),
        "--actions",
        acts.to_str().unwrap(),
    ]);
    let o = text(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{o}");
    assert!(
        o.starts_with(
            "S_0: d_T: Tower 1, Tower and a block 0, Two towers 1, Tower of three 1, Two pairs 1\n"
        ),
        "{o}"
    );
    assert!(
        o.contains(
            "step 2: Stack block e on block d\n    actions: Arm (stack e d)\n    d_T: Tower 0,"
        ),
        "{o}"
    );
    assert!(
        o.contains("step 3: Unstack block a from block b: NOT EXECUTABLE:")
            && o.contains("(unstack a b) needs (on a b)"),
        "{o}"
    );
    // From the default start, in a copied folder.
    let (_t, own) = own_folder();
    std::fs::write(&acts, "Pick up block a\nStack block a on block b\n").unwrap();
    let out = step(&[
        "domain",
        "check",
        "--scenario",
        own.to_str().unwrap(),
        "--actions",
        acts.to_str().unwrap(),
        "--task",
        "Two pairs",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stdout).contains("Two pairs 1"));
}

#[test]
fn pddl_writes_the_scenarios_domain_and_a_problem_per_task() {
    let (_t, own) = own_folder();
    for scenario in ["blocksworld", own.to_str().unwrap()] {
        let out_dir = tempfile::tempdir().unwrap();
        let out = step(&[
            "domain",
            "pddl",
            "--scenario",
            scenario,
            "--out",
            out_dir.path().to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", text(&out.stderr));
        assert_eq!(text(&out.stdout).lines().count(), 6);
        let domain = std::fs::read_to_string(out_dir.path().join("domain.pddl")).unwrap();
        assert_eq!(
            domain,
            std::fs::read_to_string(own.join("domain.pddl")).unwrap()
        );
        let s = PddlScenario::find("blocksworld").unwrap();
        for t in &s.tasks.tasks {
            let file = format!("problem-{}.pddl", step_pddl::scenario::slug(&t.name));
            let problem = std::fs::read_to_string(out_dir.path().join(&file)).unwrap();
            let w = step_pddl::World::parse(&domain, "domain.pddl", &problem, &file).unwrap();
            assert_eq!(
                w.state_text(w.initial_state()),
                s.world.state_text(&s.start)
            );
            // The written goal is the task's goal as the file writes it.
            let written: std::collections::BTreeSet<String> = w
                .goal()
                .0
                .iter()
                .map(|(a, positive)| {
                    assert!(positive);
                    w.atom_text(*a)
                })
                .collect();
            let want: std::collections::BTreeSet<String> = t.view_goal.core_states()[0]
                .atoms()
                .map(|a| s.world.atom_text(a))
                .collect();
            assert_eq!(written, want, "{file}");
            assert_eq!(written.len(), 5, "{file}");
        }
    }
}

#[test]
fn bad_scenarios_are_one_line_errors_with_exit_code_2() {
    let out = step(&["domain", "tasks", "--scenario", "no-such-scenario"]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(
        e.contains("no-such-scenario") && e.contains("blocksworld"),
        "{e}"
    );
    let (_t, own) = own_folder();
    let m = own.join("scenario.json");
    let t = std::fs::read_to_string(&m)
        .unwrap()
        .replace("\"engine\"", "\"colour\": \"red\", \"engine\"");
    std::fs::write(&m, t).unwrap();
    let out = step(&["domain", "tasks", "--scenario", own.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.contains("scenario.json: colour: unknown field"), "{e}");
    assert_eq!(e.trim().lines().count(), 1, "{e}");
    let out = step(&[
        "domain",
        "solve",
        "--scenario",
        "blocksworld",
        "--task",
        "Tower",
        "--arms",
        "one",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("--arms is for the block world"));
    let out = step(&[
        "domain",
        "solve",
        "--scenario",
        "blocksworld",
        "--task",
        "Pyramid",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.contains("Pyramid") && e.contains("Two pairs"), "{e}");
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a.txt");
    std::fs::write(&a, "Pick up block a\nFly block b\n").unwrap();
    let out = step(&[
        "domain",
        "check",
        "--scenario",
        "blocksworld",
        "--actions",
        a.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.contains("a.txt:2") && e.contains("Fly block b"), "{e}");
}
