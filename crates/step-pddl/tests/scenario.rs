//! Scenario directories: the manifest, finding a scenario by name or folder, the embedded
//! table, the task file's checks, `Tp`, the strict schema, and Blocksworld's tasks planned
//! optimally.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use step_pddl::scenario::{BUILTIN, MANIFEST_FILE};
use step_pddl::search::{Heuristic, SearchOptions, plan};
use step_pddl::{Engine, PddlScenario, ScenarioDir, ScenarioError, Source};

fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios")
}

fn walk(base: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_str().unwrap().to_string();
        if name.starts_with('.') {
            continue;
        }
        if p.is_dir() {
            walk(base, &p, out);
        } else {
            let rel = p.strip_prefix(base).unwrap().to_str().unwrap().to_string();
            out.insert(rel, std::fs::read(&p).unwrap());
        }
    }
}

#[test]
fn the_embedded_table_is_the_scenarios_folder() {
    let mut disk: BTreeMap<String, BTreeMap<String, Vec<u8>>> = BTreeMap::new();
    for e in std::fs::read_dir(scenarios_dir()).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            let mut files = BTreeMap::new();
            walk(&p, &p, &mut files);
            disk.insert(p.file_name().unwrap().to_str().unwrap().into(), files);
        }
    }
    let embedded: BTreeMap<String, BTreeMap<String, Vec<u8>>> = BUILTIN
        .iter()
        .map(|(n, files)| {
            (
                n.to_string(),
                files
                    .iter()
                    .map(|(p, b)| (p.to_string(), b.to_vec()))
                    .collect(),
            )
        })
        .collect();
    assert!(disk.contains_key("blocks") && disk.contains_key("blocksworld"));
    assert_eq!(
        embedded.keys().collect::<Vec<_>>(),
        disk.keys().collect::<Vec<_>>()
    );
    for (name, files) in &disk {
        assert_eq!(
            embedded[name].keys().collect::<Vec<_>>(),
            files.keys().collect::<Vec<_>>(),
            "{name}"
        );
        assert!(embedded[name] == *files, "{name}: the bytes differ");
    }
}

#[test]
fn every_built_in_scenario_loads() {
    let names = Source::builtin_names();
    assert!(names.len() >= 2, "{names:?}");
    for name in names {
        let dir = ScenarioDir::find(name).unwrap();
        assert_eq!(dir.manifest.name, name, "a built-in is named as its folder");
        assert_eq!(
            dir.manifest.file,
            format!("scenarios/{name}/{MANIFEST_FILE}")
        );
        match dir.manifest.engine {
            Engine::Pddl => {
                let s = PddlScenario::load(dir).unwrap();
                assert!(!s.tasks.tasks.is_empty());
                assert_eq!(s.tasks.scenario, name);
            }
            Engine::Blocks => {
                let (text, file) = dir.tasks_text().unwrap();
                let set = step_world::TaskSet::from_json(&text, &file).unwrap();
                assert_eq!(set.tasks.len(), 8);
                let prompts = dir.prompts().unwrap();
                assert!(prompts.contains_key("state_direct.j2"), "{prompts:?}");
                assert_eq!(dir.manifest.renderer.name, "blocks");
            }
        }
    }
}

/// A copy of a built-in scenario in a fresh folder.
fn copy_of(name: &str) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join(name);
    let (_, files) = BUILTIN.iter().find(|(n, _)| *n == name).unwrap();
    for (rel, bytes) in files.iter() {
        let p = root.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
    (tmp, root)
}

fn load_dir(root: &Path) -> Result<PddlScenario, ScenarioError> {
    PddlScenario::find(root.to_str().unwrap())
}

#[test]
fn a_folder_on_disk_loads_like_the_built_in() {
    let (_tmp, root) = copy_of("blocksworld");
    let disk = load_dir(&root).unwrap();
    // The manifest's own path names its folder too.
    let by_manifest = PddlScenario::find(root.join("scenario.json").to_str().unwrap()).unwrap();
    assert_eq!(by_manifest.dir.source, Source::Dir(root.clone()));
    let builtin = PddlScenario::find("blocksworld").unwrap();
    assert!(matches!(disk.dir.source, Source::Dir(_)));
    assert_eq!(disk.tasks.names(), builtin.tasks.names());
    assert_eq!(disk.start, builtin.start);
    assert_eq!(disk.renderer(), builtin.renderer());
    assert_eq!(
        disk.manifest().file,
        root.join("scenario.json").display().to_string()
    );
    // A team's own folder may carry prompts.
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("scenario.json")).unwrap())
            .unwrap();
    m["prompts"] = "prompts".into();
    std::fs::write(root.join("scenario.json"), m.to_string()).unwrap();
    let e = load_dir(&root).unwrap_err().to_string();
    assert!(
        e.contains("scenario.json: prompts: `prompts`: no such folder"),
        "{e}"
    );
    std::fs::create_dir_all(root.join("prompts")).unwrap();
    std::fs::write(root.join("prompts/state.j2"), "State: {{ state }}").unwrap();
    std::fs::write(root.join("prompts/.hidden"), "x").unwrap();
    let s = load_dir(&root).unwrap();
    assert_eq!(
        s.prompts.iter().collect::<Vec<_>>(),
        [(&"state.j2".to_string(), &"State: {{ state }}".to_string())]
    );
}

/// Edit a JSON file of a copied scenario.
fn edit_json(path: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn error_after(edit: impl FnOnce(&Path)) -> String {
    let (_tmp, root) = copy_of("blocksworld");
    edit(&root);
    load_dir(&root).unwrap_err().to_string()
}

#[test]
fn loader_errors_name_the_file_and_the_field() {
    // A missing file.
    let e = error_after(|r| std::fs::remove_file(r.join("domain.pddl")).unwrap());
    assert!(
        e.contains("domain.pddl") && e.contains("no such file"),
        "{e}"
    );
    let e = error_after(|r| std::fs::remove_file(r.join("tasks.json")).unwrap());
    assert!(e.contains("tasks.json"), "{e}");
    // An unknown field, in the manifest and in the task file.
    let e = error_after(|r| edit_json(&r.join("scenario.json"), |v| v["colour"] = "red".into()));
    assert!(e.contains("scenario.json: colour: unknown field"), "{e}");
    let e = error_after(|r| {
        edit_json(&r.join("tasks.json"), |v| {
            v["tasks"][1]["claims"] = "x".into()
        })
    });
    assert!(
        e.contains("tasks.json: tasks[1].claims: unknown field"),
        "{e}"
    );
    // A bad goal: no such block, an illegal state, a duplicate, too close to the start.
    let e = error_after(|r| {
        edit_json(&r.join("tasks.json"), |v| {
            v["tasks"][0]["goal"]["block c"]["location"] = "block z".into()
        })
    });
    assert!(
        e.contains("tasks.json: tasks[0] (Tower).goal: state: block c") && e.contains("block z"),
        "{e}"
    );
    let e = error_after(|r| {
        edit_json(&r.join("tasks.json"), |v| {
            v["tasks"][0]["goal"]["block c"]["location"] = "block c".into()
        })
    });
    assert!(
        e.contains("tasks[0] (Tower).goal: state: block c") && e.contains("(on c c)"),
        "{e}"
    );
    let e = error_after(|r| {
        edit_json(&r.join("tasks.json"), |v| {
            // b on a, a on b: a legal set of atoms, built by no plan.
            v["tasks"][1]["goal"]["block a"]["location"] = "block b".into()
        })
    });
    assert!(
        e.contains("tasks[1] (Tower and a block).goal: cannot be reached from the default start"),
        "{e}"
    );
    let e = error_after(|r| {
        edit_json(&r.join("tasks.json"), |v| {
            // Two pairs again, with other blocks: the same shape.
            v["tasks"][3]["goal"] = serde_json::json!({
                "block a": {"location": "block b"}, "block b": {"location": "table"},
                "block c": {"location": "table"}, "block d": {"location": "table"},
                "block e": {"location": "block d"}});
        })
    });
    assert!(
        e.contains("tasks[4] (Two pairs).goal: the same goal as `Tower of three`")
            || e.contains("tasks[3] (Tower of three).goal: the same goal as"),
        "{e}"
    );
    let e = error_after(|r| {
        edit_json(&r.join("tasks.json"), |v| {
            v["tasks"][4]["goal"]["block b"]["location"] = "table".into()
        })
    });
    assert!(
        e.contains("tasks[4] (Two pairs).goal: only 1 from the default start under d_T"),
        "{e}"
    );
    // A missing goal block and a bad neutral value.
    let e = error_after(|r| {
        edit_json(&r.join("tasks.json"), |v| {
            v["tasks"][2]["goal"]
                .as_object_mut()
                .unwrap()
                .remove("block e");
        })
    });
    assert!(
        e.contains("tasks[2] (Two towers).goal") && e.contains("block e"),
        "{e}"
    );
    let e = error_after(|r| {
        edit_json(&r.join("tasks.json"), |v| {
            v["neutral"][1]["values"]["location"] = "floor".into()
        })
    });
    assert!(
        e.contains("tasks.json: neutral[1].values.location: `floor`"),
        "{e}"
    );
    // A start the view cannot read back, and a domain error with its line.
    let e = error_after(|r| {
        let p = r.join("problem.pddl");
        let t = std::fs::read_to_string(&p)
            .unwrap()
            .replace("(clear e)", "");
        std::fs::write(p, t).unwrap();
    });
    assert!(
        e.contains("problem.pddl: :init") && e.contains("read back"),
        "{e}"
    );
    let e = error_after(|r| {
        let p = r.join("domain.pddl");
        let t = std::fs::read_to_string(&p)
            .unwrap()
            .replace(":precondition (holding ?x)", ":precondition (holdin ?x)");
        std::fs::write(p, t).unwrap();
    });
    assert!(e.contains("domain.pddl:16:20: predicate `holdin`"), "{e}");
    // The task file's scenario is the manifest's.
    let e = error_after(|r| edit_json(&r.join("tasks.json"), |v| v["scenario"] = "blocks".into()));
    assert!(
        e.contains(
            "tasks.json: scenario: `blocks`, but the manifest names the scenario `blocksworld`"
        ),
        "{e}"
    );
    // A view error names its field.
    let e = error_after(|r| {
        edit_json(&r.join("state_view.json"), |v| {
            v["arms"][0]["object"] = "z".into()
        })
    });
    assert!(e.contains("state_view.json: arms[0].object"), "{e}");
}

fn blocksworld() -> PddlScenario {
    PddlScenario::find("blocksworld").unwrap()
}

fn state(s: &PddlScenario, locations: [&str; 5]) -> step_pddl::ViewState {
    let mut j = serde_json::Map::new();
    for (b, l) in ["a", "b", "c", "d", "e"].iter().zip(locations) {
        j.insert(format!("block {b}"), serde_json::json!({ "location": l }));
    }
    s.state_from_json(&serde_json::Value::Object(j)).unwrap().1
}

#[test]
fn blocksworld_tasks_are_valid() {
    let s = blocksworld();
    assert_eq!(
        s.tasks.names(),
        [
            "Tower",
            "Tower and a block",
            "Two towers",
            "Tower of three",
            "Two pairs"
        ]
    );
    assert_eq!(s.arms().len(), 1);
    assert_eq!(s.renderer().name, "stacks");
    assert_eq!(s.renderer().fields["held"], "gripper");
    let from_start: Vec<u32> = s
        .tasks
        .tasks
        .iter()
        .map(|t| t.distance(&s.view, &s.start_view))
        .collect();
    assert_eq!(from_start, [4, 3, 3, 2, 2]);
    for (i, t) in s.tasks.tasks.iter().enumerate() {
        assert_eq!(t.distance(&s.view, &t.goal), 0);
        for (j, u) in s.tasks.tasks.iter().enumerate() {
            if i != j {
                assert!(u.distance(&s.view, &t.goal) >= 1, "{} {}", t.name, u.name);
            }
        }
        assert!(
            s.tasks
                .possible_tasks(&s.view, &t.goal)
                .contains(&t.name.as_str())
        );
    }
}

#[test]
fn tp_keeps_the_tasks_a_state_is_on_the_way_to() {
    let s = blocksworld();
    let tp = |l: [&str; 5]| -> Vec<String> {
        s.tasks
            .possible_tasks(&s.view, &state(&s, l))
            .into_iter()
            .map(String::from)
            .collect()
    };
    assert_eq!(
        tp(["table"; 5]).len(),
        5,
        "the start is on the way to every task"
    );
    // One block on another: every shape has such a pair.
    assert_eq!(tp(["table", "block a", "table", "table", "table"]).len(), 5);
    // A held block is neutral.
    assert_eq!(
        tp(["table", "block a", "gripper", "table", "table"]).len(),
        5
    );
    // Three in a tower: the shapes with a tower of three or more.
    assert_eq!(
        tp(["table", "block a", "block b", "table", "table"]),
        ["Tower", "Tower and a block", "Two towers", "Tower of three"]
    );
    // Two pairs: a five-tower can hold two pairs (a-b, c-d, with c on b not yet built),
    // as can 4+1 and 3+2, and the two pairs themselves; not a single tower of three.
    assert_eq!(
        tp(["table", "block a", "table", "block c", "table"]),
        ["Tower", "Tower and a block", "Two towers", "Two pairs"]
    );
    // A tower of four: only the tower and the tower of four.
    assert_eq!(
        tp(["table", "block a", "block b", "block c", "table"]),
        ["Tower", "Tower and a block"]
    );
    // Three and two: the tower (three, then the pair on top) and the two towers.
    assert_eq!(
        tp(["table", "block a", "block b", "table", "block d"]),
        ["Tower", "Two towers"]
    );
    // Every relabeling counts: the same tower of three with other blocks.
    assert_eq!(
        tp(["block e", "table", "table", "block a", "table"]),
        tp(["table", "block a", "block b", "table", "table"])
    );
}

#[test]
fn blocksworld_plans_are_optimal_and_replay() {
    let s = blocksworld();
    let mut lengths = Vec::new();
    for t in &s.tasks.tasks {
        let goal = t.view_goal.atoms();
        let a = plan(
            &s.world,
            &s.view,
            &s.start,
            &goal,
            &SearchOptions::default(),
        )
        .unwrap();
        let bfs = plan(
            &s.world,
            &s.view,
            &s.start,
            &goal,
            &SearchOptions {
                heuristic: Heuristic::Zero,
                max_expansions: 1_000_000,
            },
        )
        .unwrap();
        assert_eq!(a.steps.len(), bfs.steps.len(), "{}", t.name);
        // Replay through the view's step texts.
        let mut cur = s.start.clone();
        for (step, _) in &a.steps {
            let text = s.view.step_text(step);
            let parsed = s.view.parse_step(&s.world, &text).unwrap();
            let outs = s.view.outcomes(&s.world, &cur, &parsed);
            assert_eq!(outs.len(), 1, "{text}");
            cur = outs[0].next.clone();
        }
        let shown = s.view.of_state(&s.world, &cur).unwrap();
        assert_eq!(t.distance(&s.view, &shown), 0, "{}", t.name);
        lengths.push(a.steps.len());
    }
    // Each block put on another costs a pick-up and a stack.
    assert_eq!(lengths, [8, 6, 6, 4, 4]);
}

#[test]
fn the_strict_schema_validates_real_states_and_refuses_others() {
    let s = blocksworld();
    let schema = step_pddl::schema::state_schema(&s.world, &s.view).unwrap();
    assert_eq!(schema["additionalProperties"], false);
    assert_eq!(schema["required"].as_array().unwrap().len(), 5);
    let def = &schema["$defs"]["block"];
    assert_eq!(def["additionalProperties"], false);
    assert_eq!(def["required"], serde_json::json!(["location"]));
    let en: Vec<&str> = def["properties"]["location"]["enum"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(
        en,
        [
            "block a", "block b", "block c", "block d", "block e", "gripper", "table"
        ]
    );
    let validator = jsonschema::validator_for(&schema).unwrap();
    // Every state along every optimal plan, and every goal.
    let mut checked = 0;
    for t in &s.tasks.tasks {
        let p = plan(
            &s.world,
            &s.view,
            &s.start,
            &t.view_goal.atoms(),
            &SearchOptions::default(),
        )
        .unwrap();
        for st in &p.states {
            let j = s
                .view
                .to_json(&s.view.of_state(&s.world, st).unwrap(), false);
            assert!(validator.is_valid(&j), "{j}");
            checked += 1;
        }
        assert!(validator.is_valid(&s.view.to_json(&t.goal, false)));
    }
    assert!(checked > 20);
    let mut j = s.view.to_json(&s.start_view, false);
    j["block a"]["location"] = "floor".into();
    assert!(!validator.is_valid(&j));
    let mut j = s.view.to_json(&s.start_view, false);
    j["block a"]["colour"] = "red".into();
    assert!(!validator.is_valid(&j));
    let mut j = s.view.to_json(&s.start_view, false);
    j.as_object_mut().unwrap().remove("block e");
    assert!(!validator.is_valid(&j));
    let mut j = s.view.to_json(&s.start_view, false);
    j["block f"] = serde_json::json!({"location": "table"});
    assert!(!validator.is_valid(&j));
}

#[test]
fn a_folders_files_are_read_through_step_io() {
    // A FIFO as the manifest is refused at once, not waited on.
    let (_tmp, root) = copy_of("blocksworld");
    let m = root.join("scenario.json");
    std::fs::remove_file(&m).unwrap();
    let made = std::process::Command::new("mkfifo")
        .arg(&m)
        .status()
        .unwrap();
    assert!(made.success());
    let e = ScenarioDir::find(root.to_str().unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("scenario.json") && e.contains("FIFO"), "{e}");
    // A task file over the 4 MiB cap of a scenario file.
    let e = error_after(|r| {
        let big = format!("{{\"$comment\": \"{}\"}}", "x".repeat(5 << 20));
        std::fs::write(r.join("tasks.json"), big).unwrap();
    });
    assert!(e.contains("tasks.json") && e.contains("4 MiB"), "{e}");
    // Not UTF-8: the line is named.
    let e = error_after(|r| std::fs::write(r.join("state_view.json"), b"{\n\xff}").unwrap());
    assert!(e.contains("state_view.json") && e.contains("line 2"), "{e}");
}
