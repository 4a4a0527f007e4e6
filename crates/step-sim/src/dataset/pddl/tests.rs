use std::collections::BTreeMap;

use serde_json::json;

use super::*;
use crate::stacks::Renderer;

/// Blocksworld (step-pddl's test data, an `Idle` text added) with two towers as tasks.
pub(crate) fn scenario() -> PddlScenario {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../step-pddl/tests/data");
    let world = World::load(&data.join("bw-domain.pddl"), &data.join("bw-problem.pddl")).unwrap();
    let text = std::fs::read_to_string(data.join("bw-view.json"))
        .unwrap()
        .replace(
            r#""actions": ["#,
            r#""actions": [{"text": "Idle", "noop": true},"#,
        );
    let view = StateView::parse(&text, "bw-view.json", &world).unwrap();
    let task = |name: &str, goal: Value| {
        let v = view.read_json(&world, &goal, false).unwrap();
        PddlTask {
            name: name.into(),
            goal: view.goal(&world, &v).unwrap(),
        }
    };
    let tasks = vec![
        task(
            "Tower",
            json!({"block a": {"location": "block b"}, "block b": {"location": "block c"},
                "block c": {"location": "block d"}, "block d": {"location": "table"}}),
        ),
        task(
            "Two pairs",
            json!({"block a": {"location": "block b"}, "block b": {"location": "table"},
                "block c": {"location": "block d"}, "block d": {"location": "table"}}),
        ),
    ];
    let renderer = Renderer::from_manifest(
        &json!({"name": "stacks", "class": "block", "attribute": "location", "table": "table",
            "on": "block {}", "held": "gripper"}),
        "scenario.json",
    )
    .unwrap();
    PddlScenario {
        name: "bw-test".into(),
        world,
        view,
        tasks,
        renderer,
    }
}

fn config(images: bool) -> GenerateConfig {
    GenerateConfig {
        seed: 3,
        instances: 12,
        images,
        width: 320,
        height: 240,
        ..GenerateConfig::default()
    }
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn the_same_seed_gives_the_same_bytes_and_the_dataset_checks() {
    let scn = scenario();
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let summary = generate(&scn, &config(true), &a, false).unwrap();
    generate(&scn, &config(true), &b, false).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    assert!(fa == fb, "two generations with one seed differ");
    assert_eq!(summary.instances, 12);
    assert_eq!(summary.images, summary.steps + 12);
    assert_eq!(
        summary.per_task,
        vec![("Tower".into(), 6), ("Two pairs".into(), 6)]
    );
    let other = tmp.path().join("c");
    generate(
        &scn,
        &GenerateConfig {
            seed: 4,
            ..config(false)
        },
        &other,
        false,
    )
    .unwrap();
    assert_ne!(
        fa.get("instances.jsonl"),
        files(&other).get("instances.jsonl")
    );

    let report = check(&a, &scn).unwrap();
    assert!(report.ok(), "{:?}", report.problems);
    assert_eq!(report.instances, 12);
    assert_eq!(report.steps, summary.steps);
    assert_eq!(report.images, summary.images);

    // dataset.json names the scenario; the block world's loader refuses it by name.
    let meta: Value = serde_json::from_slice(&fa["dataset.json"]).unwrap();
    assert_eq!(meta["scenario"], "bw-test");
    assert_eq!(crate::dataset::scenario_of(&a).unwrap(), "bw-test");
    let e = crate::dataset::Dataset::load(&a).unwrap_err().to_string();
    assert!(e.contains("scenario") && e.contains("bw-test"), "{e}");

    // A line: step texts, ground actions, view states with every key.
    let text = String::from_utf8(fa["instances.jsonl"].clone()).unwrap();
    let first: Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let action = first["actions"][0].as_str().unwrap();
    assert!(
        ["Pick up", "Put down", "Stack", "Unstack", "Idle"]
            .iter()
            .any(|p| action.starts_with(p)),
        "{action}"
    );
    assert!(first["states"][0]["block a"]["location"].is_string());
    assert!(first.get("possible_tasks").is_none());

    let ds = PddlDataset::load(&a, &scn).unwrap();
    let stats = ds.stats(&scn);
    assert_eq!(stats.instances, 12);
    assert_eq!(stats.example_pool + stats.evaluated, 12);
    assert_eq!(stats.both_arms_pct, 0.0);
    assert!(stats.length.unwrap().min > 0);
}

fn rewrite(dir: &Path, line: usize, f: impl Fn(&mut Value)) {
    let path = dir.join(INSTANCES_FILE);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut out = String::new();
    for (i, l) in text.lines().enumerate() {
        if i == line {
            let mut v: Value = serde_json::from_str(l).unwrap();
            f(&mut v);
            out.push_str(&serde_json::to_string(&v).unwrap());
        } else {
            out.push_str(l);
        }
        out.push('\n');
    }
    std::fs::write(&path, out).unwrap();
}

#[test]
fn check_names_the_instance_and_field_of_a_wrong_action_or_state() {
    let scn = scenario();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    generate(&scn, &config(false), &dir, false).unwrap();
    // A wrong state: S_1 of instance 0002 moved elsewhere.
    rewrite(&dir, 2, |v| {
        let s = &mut v["states"][1];
        let cur = s["block a"]["location"].as_str().unwrap().to_string();
        s["block a"]["location"] = json!(if cur == "gripper" { "table" } else { "gripper" });
    });
    let report = check(&dir, &scn).unwrap();
    assert!(
        report
            .problems
            .iter()
            .any(|p| p.instance == "0002" && p.field.starts_with("states[")),
        "{:?}",
        report.problems
    );
    // A wrong action: the first step of instance 0005 replaced by one that does not apply.
    rewrite(&dir, 5, |v| {
        v["actions"][0] = json!("Put down block a");
        v["params"][0] = json!(["(put-down a)"]);
    });
    let report = check(&dir, &scn).unwrap();
    let p = report
        .problems
        .iter()
        .find(|p| p.instance == "0005")
        .unwrap_or_else(|| panic!("{:?}", report.problems));
    assert_eq!(p.field, "actions[0]");
    assert_eq!(p.step, Some(1));
    assert!(p.message.contains("does not apply"), "{}", p.message);
    // An unknown task and a miscount are named too.
    rewrite(&dir, 7, |v| v["task"] = json!("Pyramid"));
    let report = check(&dir, &scn).unwrap();
    assert!(
        report
            .problems
            .iter()
            .any(|p| p.instance == "0007" && p.field == "task" && p.message.contains("Pyramid")),
        "{:?}",
        report.problems
    );
    let e = PddlDataset::load(&dir, &scn).unwrap_err().to_string();
    // Loading stops at the first malformed line (a wrong state still parses).
    assert!(
        e.contains("instances.jsonl:8") && e.contains("field task"),
        "{e}"
    );
}

#[test]
fn a_final_state_off_the_goal_is_caught() {
    let scn = scenario();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    generate(&scn, &config(false), &dir, false).unwrap();
    // Drop the last step: the last state then misses the goal (unless the step was idle).
    let text = std::fs::read_to_string(dir.join(INSTANCES_FILE)).unwrap();
    let line: Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert_ne!(line["actions"].as_array().unwrap().last().unwrap(), "Idle");
    rewrite(&dir, 0, |v| {
        v["actions"].as_array_mut().unwrap().pop();
        v["params"].as_array_mut().unwrap().pop();
        v["states"].as_array_mut().unwrap().pop();
    });
    let report = check(&dir, &scn).unwrap();
    assert!(
        report.problems.iter().any(|p| p.instance == "0000"
            && p.message.contains("d_T")
            && p.field.starts_with("states[")),
        "{:?}",
        report.problems
    );
    assert!(
        report.problems.iter().any(|p| p.field == "counts.steps"),
        "{:?}",
        report.problems
    );
}
