#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! `--propagation` / `--state-text` **[ext]** in an evaluation: the units run in the
//! chosen mode, the report says the method was not the paper's, and a run directory
//! refuses to resume with the mode changed. `--schedule` changes no result.

use step_eval::report::build_report;
use step_eval::run::{EvalConfig, run_eval};
use step_planner::{Propagation, Schedule, StateText};
use step_sim::dataset::{GenerateConfig, generate};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn propagation_modes_are_recorded_noted_and_fixed_per_run() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let g = GenerateConfig {
        seed: 4,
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
        propagation: Propagation::RuleGuided,
        state_text: StateText::Compact,
        ..EvalConfig::new(ds.clone(), out.clone())
    };
    run_eval(&cfg).await.unwrap();
    let results = std::fs::read_to_string(out.join("results.jsonl")).unwrap();
    let mut units = 0;
    for line in results.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let options = &v["plan"]["options"];
        assert_eq!(options["propagation"], "rule-guided", "{line}");
        assert_eq!(options["state_text"], "compact", "{line}");
        units += 1;
    }
    assert!(units > 0);
    let report = build_report(&out).unwrap();
    assert_eq!(report.notes.len(), 2, "{:?}", report.notes);
    assert!(
        report.notes.iter().any(|n| n.contains("rule-guided")),
        "{:?}",
        report.notes
    );

    let changed = EvalConfig {
        propagation: Propagation::Fused,
        ..cfg.clone()
    };
    let e = run_eval(&changed).await.unwrap_err().to_string();
    assert!(e.contains("propagation"), "{e}");

    // The schedule is time only: a sequential rerun in a fresh directory gives the same
    // results file.
    let seq_out = tmp.path().join("run-seq");
    let seq = EvalConfig {
        schedule: Schedule::Sequential,
        out: seq_out.clone(),
        ..cfg
    };
    run_eval(&seq).await.unwrap();
    let again = std::fs::read_to_string(seq_out.join("results.jsonl")).unwrap();
    assert_eq!(results, again);
}
