//! Interrupted work leaves nothing in the way: `step dataset generate` and `step demo`
//! killed (SIGKILL, no chance to clean up) while they write, then run again, succeed;
//! a killed regeneration leaves the previous dataset as it was; the hidden partial
//! output of the killed run is gone after the next.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn step() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_step"));
    c.env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// Names in `dir` that start with `prefix`.
fn entries(dir: &Path, prefix: &str) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// Waits until `ready()` (the child is mid-write), then kills the child with SIGKILL.
/// Fails if the child ends first. The deadline only bounds a hung test.
fn kill_when(mut child: Child, what: &str, ready: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(300);
    while !ready() {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the child ended ({status}) before {what}");
        }
        assert!(Instant::now() < deadline, "never saw {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert!(!status.success(), "killed, not finished");
}

/// Some image of the staged dataset is written: the generator is well into its work.
fn staging_has_images(parent: &Path, name: &str) -> bool {
    entries(parent, &format!(".{name}.partial-"))
        .iter()
        .any(|p| !entries(&parent.join(p).join("images"), "").is_empty())
}

fn run_ok(cmd: &mut Command) {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_killed_dataset_generate_is_replaced_by_the_next_run() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let child = step()
        .args(["dataset", "generate", "--out", ds.to_str().unwrap()])
        .args(["--instances", "400"])
        .spawn()
        .unwrap();
    kill_when(child, "images in the partial dataset", || {
        staging_has_images(tmp.path(), "ds")
    });
    assert!(
        !ds.exists(),
        "nothing is at --out until the dataset is complete"
    );
    assert_eq!(entries(tmp.path(), ".ds.partial-").len(), 1);

    run_ok(step().args([
        "dataset",
        "generate",
        "--out",
        ds.to_str().unwrap(),
        "--instances",
        "16",
    ]));
    run_ok(step().args(["dataset", "check", ds.to_str().unwrap()]));
    assert_eq!(
        entries(tmp.path(), ""),
        ["ds"],
        "the killed run's partial dataset is gone"
    );

    // Killed while replacing a complete dataset: the old one stays as it was.
    let before = std::fs::read(ds.join("instances.jsonl")).unwrap();
    let child = step()
        .args(["dataset", "generate", "--out", ds.to_str().unwrap()])
        .args(["--instances", "400", "--seed", "7"])
        .spawn()
        .unwrap();
    kill_when(child, "images in the partial dataset", || {
        staging_has_images(tmp.path(), "ds")
    });
    assert_eq!(std::fs::read(ds.join("instances.jsonl")).unwrap(), before);
    run_ok(step().args(["dataset", "check", ds.to_str().unwrap()]));
    run_ok(step().args([
        "dataset",
        "generate",
        "--out",
        ds.to_str().unwrap(),
        "--instances",
        "16",
        "--seed",
        "7",
    ]));
    assert_ne!(std::fs::read(ds.join("instances.jsonl")).unwrap(), before);
    assert_eq!(entries(tmp.path(), ""), ["ds"]);
}

#[test]
fn a_foreign_folder_is_still_refused_and_left_alone() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("notes.txt"), "mine").unwrap();
    let out = step()
        .args([
            "dataset",
            "generate",
            "--out",
            tmp.path().to_str().unwrap(),
            "--instances",
            "8",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not a dataset"), "{err}");
    assert_eq!(entries(tmp.path(), ""), ["notes.txt"]);
}

#[test]
fn a_demo_killed_while_generating_or_evaluating_runs_again() {
    let tmp = tempfile::tempdir().unwrap();
    let demo = tmp.path().join("demo");
    let args = [
        "demo",
        "--out",
        demo.to_str().unwrap(),
        "--instances",
        "16",
        "--quiet",
    ];
    kill_when(
        step().args(args).spawn().unwrap(),
        "the demo's partial dataset",
        || staging_has_images(&demo, "dataset"),
    );
    assert!(!demo.join("dataset").exists());
    // Killed again while it evaluates (the dataset is in place, the run has begun).
    kill_when(step().args(args).spawn().unwrap(), "the demo's run", || {
        demo.join("run/results.sqlite").exists() && demo.join("dataset/dataset.json").exists()
    });
    let out = step().args(args).stdout(Stdio::piped()).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // --quiet prints the report's path and nothing else.
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        stdout,
        format!("{}\n", demo.join("run/report.md").display())
    );
    assert!(demo.join("run/report.html").is_file());
    assert_eq!(
        entries(&demo, "."),
        Vec::<String>::new(),
        "no partial output is left"
    );
}
