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
    assert!(stdout.contains("# STEP evaluation report"), "{stdout}");
    assert!(stdout.contains("simulated model"), "{stdout}");
    let report = std::fs::read_to_string(tmp.path().join("run/report.md")).unwrap();
    for table in [
        "Comparison with the baseline",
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
