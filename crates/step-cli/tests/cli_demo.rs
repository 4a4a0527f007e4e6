//! The README's first command, `step demo`, at a reduced size: offline, no key, and it
//! writes and prints the report.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

#[test]
fn demo_runs_offline_and_writes_the_report() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_step"))
        .args([
            "demo",
            "--out",
            tmp.path().to_str().unwrap(),
            "--instances",
            "8",
            "--quiet",
        ])
        .env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // --quiet prints the report's path and nothing else.
    assert_eq!(
        stdout,
        format!("{}\n", tmp.path().join("run/report.md").display())
    );
    let report = std::fs::read_to_string(tmp.path().join("run/report.md")).unwrap();
    assert!(report.contains("# STEP evaluation report"), "{report}");
    assert!(report.contains("simulated model"), "{report}");
    for table in [
        "Comparison with the baseline",
        "Upper bound: the oracle",
        "Ablation of rollouts",
        "Runtime per instance",
    ] {
        assert!(report.contains(table), "{table}");
    }
    for method in ["| baseline | 30 |", "| step | 90 |", "| oracle | 50 |"] {
        assert!(report.contains(method), "{method}");
    }
    let html = std::fs::read_to_string(tmp.path().join("run/report.html")).unwrap();
    assert!(
        html.contains("<h2>Storyboards</h2>"),
        "storyboards of a few instances"
    );
    let board = std::fs::read(tmp.path().join("run/storyboards/0.png")).unwrap();
    assert_eq!(&board[1..4], b"PNG");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("run/report.json")).unwrap())
            .unwrap();
    assert!(json.is_object());
}

#[test]
fn demo_seed_seeds_the_dataset_and_the_run() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |dir: &std::path::Path, seed: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_step"))
            .args(["demo", "--out", dir.to_str().unwrap(), "--instances", "8"])
            .args(["--seed", seed, "--quiet"])
            .env_remove("OPENAI_API_KEY")
            .env_remove("OPENAI_BASE_URL")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let meta: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("dataset/dataset.json")).unwrap(),
        )
        .unwrap();
        (
            meta["generator"]["seed"].as_u64().unwrap(),
            std::fs::read(dir.join("dataset/instances.jsonl")).unwrap(),
            std::fs::read(dir.join("run/results.jsonl")).unwrap(),
        )
    };
    let (seed0, ds0, results0) = run(&tmp.path().join("s0"), "0");
    let (seed1, ds1, results1) = run(&tmp.path().join("s1"), "1");
    assert_eq!((seed0, seed1), (0, 1));
    assert_ne!(ds0, ds1, "another dataset");
    assert_ne!(results0, results1, "another run");
}
