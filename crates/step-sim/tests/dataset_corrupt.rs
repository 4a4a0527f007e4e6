//! Corrupt datasets: the loader names file, line and field; the check names instance, step
//! and field, and fails on each kind of corruption while passing on a fresh generation.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // tests

use std::path::Path;

use step_sim::dataset::{Dataset, DatasetError, GenerateConfig, check, generate};

/// A fresh small dataset with images.
fn fresh() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    let config = GenerateConfig {
        seed: 5,
        instances: 6,
        width: 160,
        height: 120,
        ..GenerateConfig::default()
    };
    generate(&config, tmp.path(), false).unwrap();
    tmp
}

fn lines(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("instances.jsonl"))
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect()
}

fn write_lines(dir: &Path, lines: &[String]) {
    std::fs::write(dir.join("instances.jsonl"), lines.join("\n") + "\n").unwrap();
}

/// Edit line `n` (one-based) as JSON.
fn edit_line(dir: &Path, n: usize, f: impl FnOnce(&mut serde_json::Value)) {
    let mut ls = lines(dir);
    let mut v: serde_json::Value = serde_json::from_str(&ls[n - 1]).unwrap();
    f(&mut v);
    ls[n - 1] = v.to_string();
    write_lines(dir, &ls);
}

fn load_error(dir: &Path) -> (String, usize, String, String) {
    match Dataset::load(dir).unwrap_err() {
        e @ DatasetError::Field { .. } => {
            let text = e.to_string();
            let DatasetError::Field {
                file, line, field, ..
            } = e
            else {
                unreachable!()
            };
            // The error names the file by its path in the dataset: which dataset is wrong.
            let prefix = format!("{}/", dir.display());
            assert!(
                file.starts_with(&prefix) && text.starts_with(&prefix),
                "{text}"
            );
            let file = file[prefix.len()..].to_string();
            let text = text[prefix.len()..].to_string();
            (file, line, field, text)
        }
        other => panic!("expected a field error, got {other}"),
    }
}

#[test]
fn a_fresh_generation_loads_and_checks() {
    let d = fresh();
    assert_eq!(Dataset::load(d.path()).unwrap().instances.len(), 6);
    let r = check(d.path()).unwrap();
    assert!(r.ok(), "{:?}", r.problems);
    assert!(r.images > 0 && r.steps > 0);
}

#[test]
fn truncated_line() {
    let d = fresh();
    let mut ls = lines(d.path());
    let half = ls[2].len() / 2;
    ls[2].truncate(half);
    write_lines(d.path(), &ls);
    let (file, line, field, text) = load_error(d.path());
    assert_eq!(
        (file.as_str(), line, field.as_str()),
        ("instances.jsonl", 3, "-")
    );
    assert!(
        text.starts_with("instances.jsonl:3: field -: not a JSON object"),
        "{text}"
    );
    let r = check(d.path()).unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    assert_eq!(r.problems[0].instance, "instances.jsonl:3");
    assert!(r.problems[0].message.contains("instances.jsonl:3"));
}

#[test]
fn unknown_task() {
    let d = fresh();
    edit_line(d.path(), 2, |v| v["task"] = "Pyramid".into());
    let (_, line, field, text) = load_error(d.path());
    assert_eq!((line, field.as_str()), (2, "task"));
    assert!(
        text.contains("Pyramid") && text.contains("Stacking"),
        "{text}"
    );
    let r = check(d.path()).unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    assert_eq!(
        (
            r.problems[0].instance.as_str(),
            r.problems[0].field.as_str()
        ),
        ("0001", "task")
    );
}

#[test]
fn block_7_in_an_action() {
    let d = fresh();
    edit_line(d.path(), 4, |v| {
        v["actions"][1] = "Left: Pick block 7 | Right: Idle".into()
    });
    let (_, line, field, text) = load_error(d.path());
    assert_eq!((line, field.as_str()), (4, "actions[1]"));
    assert!(
        text.starts_with("instances.jsonl:4: field actions[1]: "),
        "{text}"
    );
    assert!(
        text.contains("Pick block 7") && text.contains("not an arm action"),
        "{text}"
    );
    let r = check(d.path()).unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    assert_eq!(r.problems[0].instance, "0003");
    assert_eq!(r.problems[0].field, "actions[1]");
    assert_eq!(r.problems[0].step, Some(2));
    assert!(
        r.problems[0].message.starts_with("instances.jsonl:4: "),
        "{}",
        r.problems[0]
    );
}

#[test]
fn a_block_7_in_a_state_and_a_bad_param_name_their_fields() {
    let d = fresh();
    edit_line(d.path(), 1, |v| {
        v["states"][2]["blocks"]["block 7"] = v["states"][2]["blocks"]["block 1"].clone()
    });
    let (_, line, field, text) = load_error(d.path());
    assert_eq!((line, field.as_str()), (1, "states[2].blocks"));
    assert!(text.contains("block 7"), "{text}");

    let d = fresh();
    edit_line(d.path(), 1, |v| {
        v["params"][0]["left"] = serde_json::json!({"kind": "teleport"})
    });
    let (_, _, field, _) = load_error(d.path());
    assert_eq!(field, "params[0]");

    let d = fresh();
    edit_line(d.path(), 1, |v| {
        let s = v["states"].as_array_mut().unwrap();
        s.pop();
    });
    let (_, _, field, text) = load_error(d.path());
    assert_eq!(field, "states");
    assert!(text.contains("states for"), "{text}");
}

#[test]
fn missing_image() {
    let d = fresh();
    std::fs::remove_file(d.path().join("images/0001/2.png")).unwrap();
    // The loader does not read images; the check does.
    Dataset::load(d.path()).unwrap();
    let r = check(d.path()).unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    let p = &r.problems[0];
    assert_eq!(
        (p.instance.as_str(), p.step, p.field.as_str()),
        ("0001", Some(2), "images[2]")
    );
    assert!(
        p.to_string()
            .starts_with("instance 0001, step 2, field images[2]: images/0001/2.png"),
        "{p}"
    );
}

#[test]
fn non_png_image() {
    let d = fresh();
    std::fs::write(d.path().join("images/0002/1.png"), b"GIF89a not a png").unwrap();
    let r = check(d.path()).unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    let p = &r.problems[0];
    assert_eq!(
        (p.instance.as_str(), p.step, p.field.as_str()),
        ("0002", Some(1), "images[1]")
    );
    assert!(p.message.contains("not a PNG"), "{p}");
}

#[test]
fn a_png_of_the_wrong_size() {
    let d = fresh();
    let other = tempfile::tempdir().unwrap();
    let small = GenerateConfig {
        seed: 5,
        instances: 1,
        width: 64,
        height: 48,
        ..GenerateConfig::default()
    };
    generate(&small, other.path(), false).unwrap();
    std::fs::copy(
        other.path().join("images/0000/0.png"),
        d.path().join("images/0000/0.png"),
    )
    .unwrap();
    let r = check(d.path()).unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    assert!(r.problems[0].message.contains("64×48"), "{}", r.problems[0]);
}

#[test]
fn replay_pose_and_tp_mismatches_are_found_by_the_check() {
    // A recorded state that the action does not produce.
    let d = fresh();
    edit_line(d.path(), 1, |v| {
        let first_place = v["params"]
            .as_array()
            .unwrap()
            .iter()
            .position(|p| p["left"]["kind"] == "table" || p["right"]["kind"] == "table")
            .unwrap();
        let k = first_place + 1;
        let blocks = v["states"][k]["blocks"].as_object_mut().unwrap();
        for b in blocks.values_mut() {
            if b["location"] == "table" && b["top_face"] == "parallel" {
                b["top_face"] = "perpendicular".into();
            } else if b["location"] == "table" {
                b["top_face"] = "parallel".into();
            }
        }
    });
    Dataset::load(d.path()).unwrap();
    let r = check(d.path()).unwrap();
    assert!(!r.ok());
    assert!(r.problems.iter().all(|p| p.instance == "0000"));
    assert!(
        r.problems
            .iter()
            .any(|p| p.field.ends_with(".blocks") && p.message.contains("replay gives")),
        "{:?}",
        r.problems
    );
    assert!(
        r.problems.iter().any(|p| p.field.ends_with(".poses")),
        "{:?}",
        r.problems
    );

    // A wrong Tp.
    let d = fresh();
    edit_line(d.path(), 3, |v| {
        v["possible_tasks"][0] = serde_json::json!(["Bridge"])
    });
    let r = check(d.path()).unwrap();
    assert_eq!(r.problems.len(), 1, "{:?}", r.problems);
    let p = &r.problems[0];
    assert_eq!(
        (p.instance.as_str(), p.step, p.field.as_str()),
        ("0002", Some(0), "possible_tasks[0]")
    );

    // An unexecutable action (a pick by an arm that holds a block).
    let d = fresh();
    edit_line(d.path(), 2, |v| {
        let acts = v["actions"].as_array_mut().unwrap();
        let i = acts
            .iter()
            .position(|a| a.as_str().unwrap().starts_with("Left: Pick"))
            .unwrap();
        acts[i + 1] = "Left: Pick block 1 | Right: Idle".into();
    });
    let r = check(d.path()).unwrap();
    assert!(
        r.problems
            .iter()
            .any(|p| p.instance == "0001" && p.message.contains("not executable")),
        "{:?}",
        r.problems
    );

    // Counts in dataset.json that do not match.
    let d = fresh();
    let mut ls = lines(d.path());
    ls.pop();
    write_lines(d.path(), &ls);
    let r = check(d.path()).unwrap();
    assert!(
        r.problems.iter().any(|p| p.field == "counts.instances"),
        "{:?}",
        r.problems
    );
}

#[test]
fn dataset_json_errors_name_the_field() {
    let d = fresh();
    let path = d.path().join("dataset.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["example_pool"]["operators"][0] = "op99".into();
    std::fs::write(&path, v.to_string()).unwrap();
    let (file, _, field, text) = load_error(d.path());
    assert_eq!(
        (file.as_str(), field.as_str()),
        ("dataset.json", "example_pool.operators[0]")
    );
    assert!(text.contains("op99"), "{text}");
    let r = check(d.path()).unwrap();
    assert!(
        r.problems.iter().any(|p| p.instance == "dataset.json"),
        "{:?}",
        r.problems
    );

    v["format"] = "step-dataset/9".into();
    std::fs::write(&path, v.to_string()).unwrap();
    let (_, _, field, _) = load_error(d.path());
    assert_eq!(field, "format");
}

#[test]
fn a_minimal_user_recording_loads_with_params_inferred() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(
        d.path().join("dataset.json"),
        r#"{"format": "step-dataset/1",
            "tasks": [{"name": "stacking", "instances": 1}],
            "operators": [{"id": "alice"}, {"id": "bob"}],
            "example_pool": {"rule": "alice's recordings are examples", "operators": ["alice"]}}"#,
    )
    .unwrap();
    let lie = |loc: &str, spot: &str| serde_json::json!({"location": loc, "orientation": "lie on face", "top_face": "parallel", "specific_location": spot});
    let held = serde_json::json!({"location": "left gripper", "orientation": "NA", "top_face": "NA", "specific_location": "NA"});
    let mut states = Vec::new();
    let mut blocks = serde_json::Map::new();
    for b in 1..=5 {
        blocks.insert(format!("block {b}"), lie("table", "NA"));
    }
    states.push(serde_json::json!({"blocks": blocks.clone()}));
    let mut actions = Vec::new();
    for b in 2..=5 {
        actions.push(format!("Left: Pick block {b} | Right: Idle"));
        blocks.insert(format!("block {b}"), held.clone());
        states.push(serde_json::json!({"blocks": blocks.clone()}));
        actions.push(format!("Left: Lie-on-block block {b} | Right: Idle"));
        blocks.insert(
            format!("block {b}"),
            lie(&format!("block {}", b - 1), "center"),
        );
        states.push(serde_json::json!({"blocks": blocks.clone()}));
        actions.push("Left: Withdraw | Right: Idle".to_string());
        states.push(serde_json::json!({"blocks": blocks.clone()}));
    }
    let line = serde_json::json!({"id": "rec-1", "operator": "bob", "task": "stacking", "actions": actions, "states": states});
    std::fs::write(d.path().join("instances.jsonl"), format!("{line}\n")).unwrap();
    let ds = Dataset::load(d.path()).unwrap();
    let inst = &ds.instances[0];
    assert_eq!(inst.task, "Stacking");
    assert_eq!(
        ds.meta.tasks[0].name, "Stacking",
        "task names are stored as the task set spells them"
    );
    assert_eq!(inst.len(), 12);
    assert_eq!(inst.params.len(), 12);
    assert_eq!(ds.evaluated().count(), 1);
    assert_eq!(ds.example_pool().count(), 0);
    assert_eq!(
        inst.possible_tasks_at(12),
        Some(&["Stacking".to_string()][..])
    );
    let r = check(d.path()).unwrap();
    assert!(r.ok(), "{:?}", r.problems);
}
