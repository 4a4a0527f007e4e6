#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! A small end-to-end evaluation with the simulated model: its numbers are fixed by the
//! seeds (snapshot of the main table), and another seed gives other numbers.

use std::path::Path;

use step_eval::report::build_report;
use step_eval::run::{EvalConfig, RESULTS_JSONL, run_eval};
use step_sim::dataset::{GenerateConfig, generate};

fn config(ds: &Path, out: &Path, seed: u64) -> EvalConfig {
    EvalConfig {
        completions: vec![30, 70],
        sample: Some(8),
        seed,
        draws: 2,
        concurrency: 2,
        ..EvalConfig::new(ds.to_path_buf(), out.to_path_buf())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_numbers_are_deterministic_per_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let g = GenerateConfig {
        seed: 21,
        instances: 24,
        width: 160,
        height: 120,
        ..GenerateConfig::default()
    };
    generate(&g, &ds, false).unwrap();

    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    run_eval(&config(&ds, &a, 3)).await.unwrap();
    run_eval(&config(&ds, &b, 3)).await.unwrap();
    run_eval(&config(&ds, &c, 4)).await.unwrap();
    let read = |d: &Path| std::fs::read_to_string(d.join(RESULTS_JSONL)).unwrap();
    assert_eq!(read(&a), read(&b), "same seeds, same results");
    assert_ne!(read(&a), read(&c), "another sim seed, other answers");

    let report = build_report(&a).unwrap();
    let main = report
        .tables
        .iter()
        .find(|t| t.title.starts_with("Comparison with the baseline"))
        .unwrap();
    insta::assert_json_snapshot!("sim_main_table", (&main.caption, &main.columns, &main.rows));
}
