#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! `--gt-task` / `--gt-state`: STEP given the ground truth has perfect task correctness
//! and no current-state error, the report says the ablation was on, and a run directory
//! refuses to resume with the flags changed.

use step_eval::report::build_report;
use step_eval::run::{EvalConfig, run_eval};
use step_sim::dataset::{GenerateConfig, generate};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ground_truth_ablations() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let g = GenerateConfig {
        seed: 8,
        instances: 16,
        width: 160,
        height: 120,
        ..GenerateConfig::default()
    };
    generate(&g, &ds, false).unwrap();
    let out = tmp.path().join("run");
    let cfg = EvalConfig {
        completions: vec![50],
        methods: vec!["step".into()],
        gt_task: true,
        gt_state: true,
        ..EvalConfig::new(ds.clone(), out.clone())
    };
    run_eval(&cfg).await.unwrap();
    let report = build_report(&out).unwrap();
    assert_eq!(report.notes.len(), 2, "{:?}", report.notes);
    let main = &report.tables[0];
    let col = |name: &str| main.columns.iter().position(|c| c == name).unwrap();
    for row in &main.rows {
        assert_eq!(row[col("Task corr. % ↑")].as_f64(), Some(100.0), "{row:?}");
        assert_eq!(row[col("Curr. st. err. ↓")].as_f64(), Some(0.0), "{row:?}");
    }
    let changed = EvalConfig {
        gt_state: false,
        ..cfg
    };
    let e = run_eval(&changed).await.unwrap_err().to_string();
    assert!(e.contains("gt_state"), "{e}");
}
