use std::collections::BTreeMap;

use serde_json::json;

use super::*;

/// The built-in Blocksworld scenario (`scenarios/blocksworld`).
pub(crate) fn scenario() -> PddlScenario {
    PddlScenario::find("blocksworld").unwrap()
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
    let n = scn.tasks.tasks.len();
    assert_eq!(summary.per_task.len(), n);
    for (i, (name, count)) in summary.per_task.iter().enumerate() {
        assert_eq!(*name, scn.tasks.tasks[i].name);
        assert_eq!(*count, 12 / n + usize::from(i < 12 % n), "{name}");
    }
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
    assert_eq!(meta["scenario"], "blocksworld");
    assert_eq!(crate::dataset::scenario_of(&a).unwrap(), "blocksworld");
    let e = crate::dataset::Dataset::load(&a).unwrap_err().to_string();
    assert!(e.contains("scenario") && e.contains("blocksworld"), "{e}");

    // A line: step texts, ground actions, view states with every key.
    let text = String::from_utf8(fa["instances.jsonl"].clone()).unwrap();
    let first: Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    let action = first["actions"][0].as_str().unwrap();
    assert!(
        ["Pick up", "Put down", "Stack", "Unstack"]
            .iter()
            .any(|p| action.starts_with(p)),
        "{action}"
    );
    assert!(first["states"][0]["block a"]["location"].is_string());
    // Tp_0 holds the instance's own task; Tp of the last state is exactly it, or more
    // tasks the built structure is on the way to.
    let tp = first["possible_tasks"].as_array().unwrap();
    assert_eq!(tp.len(), first["states"].as_array().unwrap().len());
    for t in tp {
        assert!(t.as_array().unwrap().contains(&first["task"]), "{t}");
    }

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
    // Drop the last step (Blocksworld has no idle step): the last state misses the goal.
    rewrite(&dir, 0, |v| {
        v["actions"].as_array_mut().unwrap().pop();
        v["params"].as_array_mut().unwrap().pop();
        v["states"].as_array_mut().unwrap().pop();
        v["possible_tasks"].as_array_mut().unwrap().pop();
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

#[test]
fn a_wrong_tp_is_caught() {
    let scn = scenario();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    generate(&scn, &config(false), &dir, false).unwrap();
    rewrite(&dir, 3, |v| v["possible_tasks"][1] = json!([]));
    let report = check(&dir, &scn).unwrap();
    assert!(
        report
            .problems
            .iter()
            .any(|p| p.instance == "0003" && p.field == "possible_tasks[1]" && p.step == Some(1)),
        "{:?}",
        report.problems
    );
}
