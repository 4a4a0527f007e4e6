#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! A run killed mid-way (SIGKILL of a child process, possibly inside a transaction) and
//! resumed gives the same `results.jsonl` as an uninterrupted run.
//!
//! The child is this test binary re-run with `STEP_EVAL_CHILD` set, so no `step` binary is
//! needed.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use step_eval::run::{EvalConfig, RESULTS_DB, RESULTS_JSONL, run_eval};
use step_sim::dataset::{GenerateConfig, generate};

const CHILD_ENV: &str = "STEP_EVAL_CHILD";

fn config(ds: &Path, out: &Path) -> EvalConfig {
    EvalConfig {
        completions: vec![30, 50, 70, 90],
        rollouts: vec![1, 2, 3],
        sample: Some(8),
        seed: 2,
        draws: 2,
        concurrency: 1,
        ..EvalConfig::new(ds.to_path_buf(), out.to_path_buf())
    }
}

/// In the child: run the whole evaluation (the parent kills it first).
#[test]
fn child_entry() {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return;
    };
    let (ds, out) = spec.split_once('|').unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(run_eval(&config(Path::new(ds), Path::new(out))))
        .unwrap();
}

fn finished_units(db: &Path) -> usize {
    let Ok(conn) = rusqlite::Connection::open(db) else {
        return 0;
    };
    let _ = conn.busy_timeout(Duration::from_millis(50));
    conn.query_row("SELECT COUNT(*) FROM units", [], |r| r.get::<_, i64>(0))
        .map(|n| n as usize)
        .unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_child_resumes_to_the_same_results() {
    if std::env::var(CHILD_ENV).is_ok() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let ds: PathBuf = tmp.path().join("ds");
    generate(
        &GenerateConfig {
            seed: 9,
            instances: 16,
            operators: 4,
            example_operators: 1,
            images: true,
            width: 160,
            height: 120,
        },
        &ds,
        false,
    )
    .unwrap();
    let killed = tmp.path().join("killed");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_entry",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env(CHILD_ENV, format!("{}|{}", ds.display(), killed.display()))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let db = killed.join(RESULTS_DB);
    let started = Instant::now();
    while finished_units(&db) < 3 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the child never got going"
        );
        if child.try_wait().unwrap().is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    child.kill().unwrap();
    let status = child.wait().unwrap();
    let at_kill = finished_units(&db);
    let total = 8 * 4 * 4;
    assert!(
        !status.success() && at_kill < total,
        "the child finished ({at_kill} units) before it was killed: make the run longer"
    );

    let resumed = run_eval(&config(&ds, &killed)).await.unwrap();
    assert!(!resumed.incomplete);
    assert_eq!(resumed.units_total, total);
    assert!(resumed.units_skipped >= at_kill);

    let whole = tmp.path().join("whole");
    let s = run_eval(&EvalConfig {
        concurrency: 2,
        ..config(&ds, &whole)
    })
    .await
    .unwrap();
    assert_eq!(s.units_run, total);
    let a = std::fs::read(whole.join(RESULTS_JSONL)).unwrap();
    let b = std::fs::read(killed.join(RESULTS_JSONL)).unwrap();
    assert!(a == b, "results.jsonl differ after a kill and a resume");
    // No duplicate call records from the unit that was in flight at the kill.
    let conn = rusqlite::Connection::open(killed.join(RESULTS_DB)).unwrap();
    let runs: i64 = conn
        .query_row(
            "SELECT COUNT(*) FROM calls WHERE run NOT IN (SELECT unit_id FROM units)",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(runs, 0);
    let calls = |dir: &Path| -> i64 {
        rusqlite::Connection::open(dir.join(RESULTS_DB))
            .unwrap()
            .query_row("SELECT COUNT(*) FROM calls", [], |r| r.get(0))
            .unwrap()
    };
    assert_eq!(
        calls(&killed),
        calls(&whole),
        "each unit's calls recorded once"
    );
}
