//! The paper's evaluation on a PDDL scenario (Blocksworld) through the binary: `step demo
//! --scenario`, `step eval` taking the scenario from `dataset.json` (and refusing another),
//! `step report`, `step plan` on a dataset hand-over and on an actions file, and
//! `step bench latency --scenario`. Nothing here is specific to Blocksworld but its name
//! and its step words.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;

use common::{step, text};
use serde_json::Value;

fn generate(dir: &Path) {
    let out = step(&[
        "dataset",
        "generate",
        "--scenario",
        "blocksworld",
        "--instances",
        "12",
        "--seed",
        "4",
        "--width",
        "160",
        "--height",
        "120",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn demo_of_blocksworld_runs_offline_and_the_report_names_it() {
    let tmp = tempfile::tempdir().unwrap();
    let out = step(&[
        "demo",
        "--scenario",
        "blocksworld",
        "--instances",
        "12",
        "--quiet",
        "--out",
        tmp.path().to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let run = tmp.path().join("run");
    let meta: Value = serde_json::from_str(
        &std::fs::read_to_string(tmp.path().join("dataset/dataset.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["scenario"], "blocksworld");
    let md = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(md.contains("on scenario `blocksworld`"), "{md}");
    assert!(md.contains("## Comparison with the baseline"), "{md}");
    assert!(md.contains("## Upper bound: the oracle"), "{md}");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["scenario"], "blocksworld");
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(html.contains("on scenario <code>blocksworld</code>"));
    // Storyboards drawn by Blocksworld's renderer: real PNGs, one panel per state.
    assert!(
        !text(&out.stderr).contains("no storyboards"),
        "{}",
        text(&out.stderr)
    );
    assert!(
        html.contains("class=\"storyboard\""),
        "no storyboard in report.html"
    );
    let board = std::fs::read(run.join("storyboards/0.png")).unwrap();
    let img = image_size(&board);
    assert!(
        img.0 > 2 * img.1,
        "a storyboard is panels side by side: {img:?}"
    );
    // Every unit ran and was scored; the oracle, planning from the true state with the
    // generic search, executes every plan and reaches the goal.
    let results = lines(&run.join("results.jsonl"));
    assert!(!results.is_empty());
    let (mut oracle, mut sim_steps) = (0, 0);
    for r in &results {
        assert_eq!(r["status"], "ok", "{r}");
        assert!(r["metrics"].is_object(), "{r}");
        if r["model"] == "oracle" {
            oracle += 1;
            assert_eq!(r["metrics"]["executability"], 100.0, "{r}");
            assert_eq!(r["metrics"]["final_error"], 0.0, "{r}");
        } else {
            // The plan in Blocksworld's words: its step texts and its view's JSON.
            let texts = r["plan"]["steps"].as_array().unwrap();
            sim_steps += texts.len();
            for s in r["plan"]["states"].as_array().unwrap() {
                assert!(s["block e"]["location"].is_string(), "{s}");
            }
            for t in texts {
                assert!(t.as_str().unwrap().contains("block "), "{t}");
            }
        }
    }
    assert!(
        oracle > 0 && sim_steps > 0,
        "oracle {oracle}, sim steps {sim_steps}"
    );
    // `step report` on the run again: the same scenario.
    let again = step(&["report", run.to_str().unwrap()]);
    assert!(again.status.success(), "{}", text(&again.stderr));
    assert!(text(&again.stdout).contains("on scenario `blocksworld`"));
}

#[test]
fn eval_takes_the_scenario_from_the_dataset_and_refuses_another() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    generate(&ds);
    let run = tmp.path().join("run");
    let out = step(&[
        "eval",
        "--dataset",
        ds.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--model",
        "sim,oracle",
        "--methods",
        "step,step-verified,hybrid",
        "--completion",
        "50",
        "--rollouts",
        "2",
        "--quiet",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let results = lines(&run.join("results.jsonl"));
    assert!(results.iter().all(|r| r["status"] == "ok"), "{results:?}");
    // The plans are Blocksworld's: their steps are its step texts.
    let plan_text = results
        .iter()
        .map(|r| r["plan"]["steps"].to_string())
        .collect::<String>();
    assert!(
        [
            "Pick up block",
            "Stack block",
            "Put down block",
            "Unstack block"
        ]
        .iter()
        .any(|w| plan_text.contains(w)),
        "{plan_text}"
    );
    // step-verified's rejections (the rules checking Blocksworld's steps) are counted in
    // the report as in the results.
    let rejected: usize = results
        .iter()
        .filter(|r| r["method"] == "step-verified")
        .flat_map(|r| r["plan"]["rollouts"].as_array().unwrap().clone())
        .map(|t| t["verification"].as_array().map_or(0, Vec::len))
        .sum();
    assert!(
        rejected > 0,
        "no step was rejected: the check below would prove nothing"
    );
    let out = step(&["report", run.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    let table = report["tables"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "verification")
        .unwrap();
    let col = table["columns"]
        .as_array()
        .unwrap()
        .iter()
        .position(|c| c == "Rejected steps")
        .unwrap();
    let in_report: u64 = table["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| row[col].as_u64().unwrap())
        .sum();
    assert_eq!(in_report, rejected as u64);
    // The block world's scenario given for a Blocksworld dataset: refused, naming the
    // dataset's file and both scenarios.
    let out = step(&[
        "eval",
        "--dataset",
        ds.to_str().unwrap(),
        "--scenario",
        "blocks",
        "--out",
        tmp.path().join("run2").to_str().unwrap(),
        "--model",
        "oracle",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(
        err.contains("dataset.json") && err.contains("`blocksworld`") && err.contains("`blocks`"),
        "{err}"
    );
    assert!(!tmp.path().join("run2/results.sqlite").exists());
}

#[test]
fn plan_takes_a_blocksworld_hand_over_from_a_dataset_or_an_actions_file() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    generate(&ds);
    let inst = lines(&ds.join("instances.jsonl"))
        .into_iter()
        .find(|i| i["actions"].as_array().unwrap().len() >= 4)
        .unwrap();
    let id = inst["id"].as_str().unwrap();
    let ds_s = ds.to_str().unwrap();
    // The oracle on a dataset instance: a plan that reaches the goal.
    let out = step(&[
        "plan",
        "--dataset",
        ds_s,
        "--instance",
        id,
        "--model",
        "oracle",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["result"]["task"], inst["task"]);
    assert_eq!(v["result"]["d_t"].as_array().unwrap().last().unwrap(), 0);
    // In Blocksworld's words: steps as its step texts, states as its view's JSON.
    let texts = v["result"]["steps"].as_array().unwrap();
    assert!(
        texts.iter().all(|t| t.as_str().unwrap().contains("block ")),
        "{v}"
    );
    assert!(
        v["result"]["state"]["block a"]["location"].is_string(),
        "{v}"
    );
    // In words, with the parameters named by arm and ground action.
    let out = step(&[
        "plan",
        "--dataset",
        ds_s,
        "--instance",
        id,
        "--model",
        "oracle",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let o = text(&out.stdout);
    assert!(o.contains("d_T now:") && o.contains(": ("), "{o}");
    // An actions file in Blocksworld's step texts and the image after them, with `sim`
    // seeing the dataset's images.
    let k = 2;
    let actions: Vec<&str> = inst["actions"].as_array().unwrap()[..k]
        .iter()
        .map(|a| a.as_str().unwrap())
        .collect();
    let file = tmp.path().join("actions.txt");
    std::fs::write(&file, actions.join("\n") + "\n").unwrap();
    let image = ds.join(inst["images"][k].as_str().unwrap());
    let plan_file = || {
        step(&[
            "plan",
            "--scenario",
            "blocksworld",
            "--actions",
            file.to_str().unwrap(),
            "--image",
            image.to_str().unwrap(),
            "--scenes",
            ds_s,
            "--model",
            "sim",
            "--json",
        ])
    };
    let out = plan_file();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["result"]["task"].is_string(), "{v}");
    // A line that is not a Blocksworld step names the file and the line.
    std::fs::write(
        &file,
        format!("{}\nLeft: grasp block 1 | Right: idle\n", actions[0]),
    )
    .unwrap();
    let out = plan_file();
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(
        err.contains("actions.txt") && err.contains("line 2"),
        "{err}"
    );
    // The storyboard: the true state and the plan's, drawn by Blocksworld's renderer.
    let sb = tmp.path().join("sb.png");
    let out = step(&[
        "plan",
        "--dataset",
        ds_s,
        "--instance",
        id,
        "--model",
        "oracle",
        "--storyboard",
        sb.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let (w, h) = image_size(&std::fs::read(&sb).unwrap());
    assert!(w > 2 * h, "{w}×{h}");
}

/// Width and height of a PNG, from its header.
fn image_size(png: &[u8]) -> (u32, u32) {
    assert_eq!(&png[1..4], b"PNG");
    let be = |i: usize| u32::from_be_bytes(png[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

#[test]
fn bench_latency_runs_on_blocksworld() {
    let out = step(&[
        "bench",
        "latency",
        "--scenario",
        "blocksworld",
        "--instances",
        "1",
        "--quality-instances",
        "2",
        "--latency-scale",
        "0.001",
        "--quiet",
    ]);
    let o = text(&out.stdout);
    assert!(out.status.success(), "{o}\n{}", text(&out.stderr));
    for mode in ["baseline", "step-sequential", "step-concurrent"] {
        assert!(
            o.lines().any(|l| l.starts_with(mode)),
            "{mode} row missing:\n{o}"
        );
    }
}

#[test]
fn a_teams_own_scenario_folder_runs_the_evaluation_without_rust() {
    let tmp = tempfile::tempdir().unwrap();
    // A cell of one's own: Blocksworld's files under another name, in a folder.
    let cell = tmp.path().join("my-cell");
    common::copy_tree(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/blocksworld"),
        &cell,
    );
    let manifest = cell.join("scenario.json");
    let mut m: Value = serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
    m["name"] = "my-cell".into();
    std::fs::write(&manifest, m.to_string()).unwrap();
    let tasks = cell.join("tasks.json");
    let mut t: Value = serde_json::from_str(&std::fs::read_to_string(&tasks).unwrap()).unwrap();
    t["scenario"] = "my-cell".into();
    std::fs::write(&tasks, t.to_string()).unwrap();
    let cell_s = cell.to_str().unwrap();
    let ds = tmp.path().join("ds");
    let out = step(&[
        "dataset",
        "generate",
        "--scenario",
        cell_s,
        "--instances",
        "8",
        "--width",
        "160",
        "--height",
        "120",
        "--out",
        ds.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let ds_s = ds.to_str().unwrap();
    // Without its folder the dataset's scenario cannot be found by name: said, with the way.
    let run = tmp.path().join("run");
    let run_s = run.to_str().unwrap();
    let out = step(&[
        "eval",
        "--dataset",
        ds_s,
        "--out",
        run_s,
        "--model",
        "oracle",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(
        err.contains("dataset.json") && err.contains("`my-cell`") && err.contains("--scenario DIR"),
        "{err}"
    );
    // With it, the evaluation runs and the report names the cell.
    let out = step(&[
        "eval",
        "--dataset",
        ds_s,
        "--scenario",
        cell_s,
        "--out",
        run_s,
        "--model",
        "sim,oracle",
        "--completion",
        "50",
        "--quiet",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let out = step(&["report", run_s]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("on scenario `my-cell`"),
        "{}",
        text(&out.stdout)
    );
}
