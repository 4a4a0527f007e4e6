//! Runs are portable: a run evaluated with relative paths reports its storyboards from
//! another folder, and again after the run and its dataset are moved together; a run
//! whose dataset is gone says so instead of silently dropping them.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Command, Output};

fn step(cwd: &Path, args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_step"))
        .current_dir(cwd)
        .args(args)
        .env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "step {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `step report RUN` from `cwd`: the storyboards in report.html, and stderr.
fn report(cwd: &Path, run: &str) -> (String, String) {
    let out = step(cwd, &["report", run, "--quiet"]);
    let html = std::fs::read_to_string(cwd.join(run).join("report.html")).unwrap();
    (html, String::from_utf8(out.stderr).unwrap())
}

fn assert_storyboards(html: &str, stderr: &str, run: &Path) {
    assert!(!stderr.contains("warning"), "{stderr}");
    assert!(html.contains("<h2>Storyboards</h2>"), "no storyboards");
    assert!(
        html.contains(
            "<a href=\"storyboards/0.png\"><img class=\"storyboard\" src=\"storyboards/0.png\""
        ),
        "the storyboard links its full-size image"
    );
    let png = std::fs::read(run.join("storyboards/0.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn report_finds_the_dataset_from_anywhere_and_after_a_move() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a");
    std::fs::create_dir(&a).unwrap();
    step(
        &a,
        &["dataset", "generate", "--out", "ds", "--instances", "16"],
    );
    step(
        &a,
        &[
            "eval",
            "--dataset",
            "ds",
            "--out",
            "run",
            "--methods",
            "step",
            "--completion",
            "50",
            "--rollouts",
            "1",
            "--quiet",
        ],
    );
    // From another folder.
    let (html, stderr) = report(tmp.path(), "a/run");
    assert_storyboards(&html, &stderr, &a.join("run"));

    // The run and its dataset moved together, reported from a third folder.
    let b = tmp.path().join("b");
    std::fs::rename(&a, &b).unwrap();
    let c = tmp.path().join("c");
    std::fs::create_dir(&c).unwrap();
    std::fs::remove_dir_all(b.join("run/storyboards")).unwrap();
    let (html, stderr) = report(&c, "../b/run");
    assert_storyboards(&html, &stderr, &b.join("run"));

    // The dataset gone: a warning on stderr and in the page, not silence.
    std::fs::rename(b.join("ds"), tmp.path().join("elsewhere")).unwrap();
    let (html, stderr) = report(&c, "../b/run");
    assert!(
        stderr.contains("warning: no storyboards: the run's dataset"),
        "{stderr}"
    );
    assert!(
        html.contains("no storyboards: the run&#x27;s dataset")
            || html.contains("no storyboards: the run's dataset"),
        "{html}"
    );
    assert!(!html.contains("<img class=\"storyboard\""));
}
