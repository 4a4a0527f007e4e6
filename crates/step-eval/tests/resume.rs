#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! An interrupted run resumed gives the same `results.jsonl` as an uninterrupted one.

use std::path::Path;

use step_eval::run::{EvalConfig, RESULTS_JSONL, run_eval};
use step_sim::dataset::{GenerateConfig, generate};

fn dataset(dir: &Path) {
    let cfg = GenerateConfig {
        seed: 5,
        instances: 24,
        operators: 4,
        example_operators: 1,
        images: true,
        width: 160,
        height: 120,
    };
    generate(&cfg, dir, false).unwrap();
}

fn config(ds: &Path, out: &Path) -> EvalConfig {
    EvalConfig {
        completions: vec![30, 70],
        sample: Some(8),
        seed: 11,
        draws: 2,
        concurrency: 2,
        ..EvalConfig::new(ds.to_path_buf(), out.to_path_buf())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resumed_run_matches_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);

    let whole = tmp.path().join("whole");
    let s = run_eval(&config(&ds, &whole)).await.unwrap();
    assert_eq!(s.units_total, 8 * 2 * 2);
    assert_eq!(s.units_run, s.units_total);
    assert!(!s.incomplete);

    let cut = tmp.path().join("cut");
    let first = run_eval(&EvalConfig {
        stop_after: Some(5),
        ..config(&ds, &cut)
    })
    .await
    .unwrap();
    assert!(first.incomplete);
    assert_eq!(first.units_run, 5);
    let second = run_eval(&config(&ds, &cut)).await.unwrap();
    assert_eq!(second.units_skipped, 5);
    assert_eq!(second.units_run, s.units_total - 5);
    assert!(!second.incomplete);

    let a = std::fs::read(whole.join(RESULTS_JSONL)).unwrap();
    let b = std::fs::read(cut.join(RESULTS_JSONL)).unwrap();
    assert_eq!(a.len(), b.len());
    assert!(a == b, "results.jsonl differ after resume");

    // A third run finds nothing to do.
    let third = run_eval(&config(&ds, &cut)).await.unwrap();
    assert_eq!(third.units_run, 0);

    // A changed configuration is refused, naming the difference.
    let err = run_eval(&EvalConfig {
        draws: 3,
        ..config(&ds, &cut)
    })
    .await
    .unwrap_err()
    .to_string();
    assert!(err.contains("draws: was 2, now 3"), "{err}");

    let err = run_eval(&EvalConfig {
        completions: vec![50, 50],
        ..config(&ds, &tmp.path().join("dup"))
    })
    .await
    .unwrap_err()
    .to_string();
    assert!(err.contains("50 is listed twice"), "{err}");
}
