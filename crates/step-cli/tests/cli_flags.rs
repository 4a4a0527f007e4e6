//! One validation of flags: `plan`, `eval`, `demo`, `bench` and `model ping` refuse the
//! same out-of-range numbers with the same one-line message and exit code 2, before
//! doing any work; nothing is clamped. A `--sample` too small to cover every task says
//! so.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::{Command, Output};

fn step(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_step"))
        .args(args)
        .env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .output()
        .unwrap()
}

/// Exit code 2 and one line on stderr; returns the line.
fn refused(args: &[&str]) -> String {
    let out = step(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "step {args:?}: {err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    err.trim_end().to_string()
}

fn dataset(dir: &std::path::Path) {
    let out = step(&[
        "dataset",
        "generate",
        "--out",
        dir.to_str().unwrap(),
        "--instances",
        "24",
        "--no-images",
    ]);
    assert!(out.status.success());
}

#[test]
fn plan_and_eval_refuse_the_same_values_with_the_same_message() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let d = ds.to_str().unwrap();
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    for (flag, value) in [
        ("--completion", "0"),
        ("--completion", "100"),
        ("--completion", "150"),
        ("--rollouts", "0"),
        ("--rollouts", "1000"),
    ] {
        let plan = refused(&["plan", "--dataset", d, "--instance", "0005", flag, value]);
        let eval = refused(&["eval", "--dataset", d, "--out", r, flag, value]);
        assert_eq!(plan, eval, "plan and eval say the same");
        assert!(
            plan.starts_with(&format!("error: {flag} {value}: ")),
            "{plan}"
        );
    }
    let e = refused(&["eval", "--dataset", d, "--out", r, "--draws", "1000000"]);
    assert!(e.starts_with("error: --draws 1000000: "), "{e}");
    let e = refused(&["eval", "--dataset", d, "--out", r, "--concurrency", "0"]);
    assert!(e.starts_with("error: --concurrency 0: "), "{e}");
    // The help promises a sample covering every task: 5 cannot cover 8.
    let e = refused(&["eval", "--dataset", d, "--out", r, "--sample", "5"]);
    assert!(
        e.contains("--sample 5: a sample covers every task") && e.contains("--sample 8"),
        "{e}"
    );
    assert!(!run.join("results.sqlite").exists(), "nothing was run");
}

#[test]
fn demo_bench_and_ping_share_the_checks() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let e = refused(&["demo", "--out", out.to_str().unwrap(), "--instances", "0"]);
    assert!(e.starts_with("error: --instances 0: "), "{e}");
    assert!(!out.join("run").exists());
    for (flag, value) in [
        ("--completion", "100"),
        ("--rollouts", "0"),
        ("--parallel", "0"),
        ("--instances", "0"),
    ] {
        let e = refused(&["bench", "latency", flag, value]);
        assert!(e.starts_with(&format!("error: {flag} {value}: ")), "{e}");
    }
    let e = refused(&["model", "ping", "--n", "0"]);
    assert!(e.starts_with("error: --n 0: "), "{e}");
}
