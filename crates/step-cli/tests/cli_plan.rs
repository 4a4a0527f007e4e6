//! `step plan` and `step dataset` end to end, through the binary, on a small generated
//! dataset.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Command, Output};

fn step(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_step"))
        .args(args)
        .env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn dataset(dir: &Path) {
    let out = step(&[
        "dataset",
        "generate",
        "--out",
        dir.to_str().unwrap(),
        "--instances",
        "8",
        "--seed",
        "3",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let check = step(&["dataset", "check", dir.to_str().unwrap()]);
    assert!(check.status.success(), "{}", text(&check.stdout));
}

#[test]
fn plan_on_a_dataset_instance_with_sim_oracle_and_the_baseline() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let d = ds.to_str().unwrap();
    // sim is the default without an endpoint, and says so.
    let board = tmp.path().join("board.png");
    let out = step(&[
        "plan",
        "--dataset",
        d,
        "--instance",
        "0005",
        "--completion",
        "50",
        "--json",
        "--storyboard",
        board.to_str().unwrap(),
    ]);
    assert!(
        out.status.code() == Some(0) || out.status.code() == Some(1),
        "{}",
        text(&out.stderr)
    );
    assert!(text(&out.stderr).contains("using the simulated model"));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["result"]["label"], "simulated model");
    assert_eq!(v["result"]["method"], "step");
    assert!(
        v["calls"]["calls"].as_u64().unwrap() >= 8,
        "task, regions, 5 blocks, format, ..."
    );
    let png = std::fs::read(&board).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // Same seed, same plan.
    let again = step(&[
        "plan",
        "--dataset",
        d,
        "--instance",
        "0005",
        "--completion",
        "50",
        "--json",
    ]);
    let w: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(v["result"], w["result"]);
    // The schedule changes no plan; an output-changing mode is named in the options.
    let plan_with = |extra: &[&str]| {
        let mut args = vec![
            "plan",
            "--dataset",
            d,
            "--instance",
            "0005",
            "--completion",
            "50",
            "--json",
        ];
        args.extend_from_slice(extra);
        let out = step(&args);
        assert!(
            out.status.code() == Some(0) || out.status.code() == Some(1),
            "{}",
            text(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let seq = plan_with(&["--schedule", "sequential"]);
    assert_eq!(v["result"], seq["result"]);
    let fast = plan_with(&["--propagation", "rule-guided", "--state-text", "compact"]);
    assert_eq!(fast["result"]["options"]["propagation"], "rule-guided");
    assert_eq!(fast["result"]["options"]["state_text"], "compact");
    assert!(v["result"]["options"].get("propagation").is_none());
    let bad = step(&[
        "plan",
        "--dataset",
        d,
        "--instance",
        "0005",
        "--propagation",
        "psychic",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        text(&bad.stderr).contains("two-step, fused, batched or rule-guided"),
        "{}",
        text(&bad.stderr)
    );

    let out = step(&[
        "plan",
        "--dataset",
        d,
        "--instance",
        "0005",
        "--model",
        "oracle",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["result"]["d_t"].as_array().unwrap().last().unwrap(), 0);

    let out = step(&[
        "plan",
        "--dataset",
        d,
        "--instance",
        "0005",
        "--method",
        "baseline",
        "--model",
        "sim",
    ]);
    let o = text(&out.stdout);
    assert!(
        o.contains("method: baseline") && o.contains("simulated model"),
        "{o}"
    );
}

/// The simulated model answers from what it is shown: a hand-over given as files — the
/// visible part of a dataset instance, its steps so far and its current image — gets
/// exactly the plan the same instance gets when named in the dataset, as long as the
/// model sees the same scenes and the prompts hold the same examples.
#[test]
fn own_files_and_the_dataset_instance_get_the_same_plan() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let d = ds.to_str().unwrap();
    let loaded = step_sim::dataset::Dataset::load(&ds).unwrap();
    for (id, pct) in [("0005", 50), ("0006", 30), ("0007", 70)] {
        let inst = loaded.get(id).unwrap();
        let k = step_eval::cut(inst.len(), pct);
        let actions = tmp.path().join(format!("{id}.txt"));
        let lines: Vec<String> = inst.history(k).iter().map(ToString::to_string).collect();
        std::fs::write(&actions, lines.join("\n") + "\n").unwrap();
        let image = tmp.path().join(format!("{id}.png"));
        std::fs::copy(loaded.image_path(inst, k).unwrap(), &image).unwrap();
        for method in ["step", "baseline"] {
            let pct_text = pct.to_string();
            let named = step(&[
                "plan",
                "--dataset",
                d,
                "--instance",
                id,
                "--completion",
                &pct_text,
                "--model",
                "sim",
                "--method",
                method,
                "--json",
            ]);
            let files = step(&[
                "plan",
                "--actions",
                actions.to_str().unwrap(),
                "--image",
                image.to_str().unwrap(),
                "--scenes",
                d,
                "--examples",
                d,
                "--model",
                "sim",
                "--method",
                method,
                "--json",
            ]);
            assert_eq!(
                named.status.code(),
                files.status.code(),
                "{}",
                text(&files.stderr)
            );
            let a: serde_json::Value = serde_json::from_slice(&named.stdout).unwrap();
            let b: serde_json::Value = serde_json::from_slice(&files.stdout).unwrap();
            assert_eq!(
                serde_json::to_string(&a["result"]).unwrap(),
                serde_json::to_string(&b["result"]).unwrap(),
                "{id} {method}"
            );
            for key in ["calls", "tokens_in", "tokens_out"] {
                assert_eq!(a["calls"][key], b["calls"][key], "{id} {method} {key}");
            }
        }
    }
}

#[test]
fn plan_on_own_files_refuses_sim_and_names_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a.txt");
    std::fs::write(&a, "Left: Pick block 1 | Right: Idle\n").unwrap();
    let img = tmp.path().join("i.png");
    std::fs::write(&img, step_llm::tiny_png().unwrap()).unwrap();
    let out = step(&[
        "plan",
        "--actions",
        a.to_str().unwrap(),
        "--image",
        img.to_str().unwrap(),
        "--model",
        "sim",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("pass --scenes DIR"),
        "{}",
        text(&out.stderr)
    );
    // The oracle plans from the truth, which own files do not have.
    let out = step(&[
        "plan",
        "--actions",
        a.to_str().unwrap(),
        "--image",
        img.to_str().unwrap(),
        "--model",
        "oracle",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("ground truth of a dataset instance"),
        "{}",
        text(&out.stderr)
    );

    std::fs::write(&a, "Left: Pick block 9 | Right: Idle\n").unwrap();
    let out = step(&[
        "plan",
        "--actions",
        a.to_str().unwrap(),
        "--image",
        img.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(
        e.contains("a.txt") && e.contains("line 1") && e.contains("Pick block 9"),
        "{e}"
    );

    let out = step(&[
        "plan",
        "--dataset",
        tmp.path().join("none").to_str().unwrap(),
        "--instance",
        "0001",
    ]);
    assert_eq!(out.status.code(), Some(2));
}

/// `--method hybrid` and `--method step-verified` **[ext]**, and one-call state
/// estimation, through the binary; an unknown method is bad input naming the methods.
#[test]
fn plan_with_the_extension_methods() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let d = ds.to_str().unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "plan",
            "--dataset",
            d,
            "--instance",
            "0005",
            "--completion",
            "50",
            "--model",
            "sim",
            "--json",
        ];
        args.extend_from_slice(extra);
        let out = step(&args);
        assert!(
            out.status.code() == Some(0) || out.status.code() == Some(1),
            "{}",
            text(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let hybrid = run(&["--method", "hybrid"]);
    assert_eq!(hybrid["result"]["method"], "hybrid");
    assert_eq!(
        hybrid["calls"]["calls"].as_u64().unwrap(),
        8,
        "perception only"
    );
    assert!(hybrid["result"]["options"]["planner"].is_string());
    let one = run(&["--method", "hybrid", "--state-estimation", "one-call"]);
    assert_eq!(one["calls"]["calls"].as_u64().unwrap(), 2);
    assert_eq!(one["result"]["options"]["state_estimation"], "one-call");
    let verified = run(&["--method", "step-verified"]);
    assert_eq!(verified["result"]["method"], "step-verified");
    assert!(verified["result"]["options"]["verification"].is_string());
    let human = step(&[
        "plan",
        "--dataset",
        d,
        "--instance",
        "0005",
        "--model",
        "sim",
        "--method",
        "hybrid",
    ]);
    assert!(
        text(&human.stdout).contains("method: hybrid"),
        "{}",
        text(&human.stdout)
    );
    let bad = step(&[
        "plan",
        "--dataset",
        d,
        "--instance",
        "0005",
        "--method",
        "planner",
    ]);
    assert_eq!(bad.status.code(), Some(2), "{}", text(&bad.stderr));
    let e = text(&bad.stderr);
    assert!(e.contains("step-verified") && e.contains("hybrid"), "{e}");
}
