#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! The demo at a reduced size: every table is there and says "simulated model".

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_small_demo_writes_the_report() {
    let tmp = tempfile::tempdir().unwrap();
    let s = step_eval::demo::run_demo(tmp.path(), 12, 0, false, None)
        .await
        .unwrap();
    assert!(!s.run.incomplete);
    assert_eq!(s.run.units_failed, 0, "{:?}", s.run);
    let md = &s.report.text;
    for title in [
        "Comparison with the baseline",
        "Ablation of rollouts",
        "Ablating the model",
        "Ablation of task correctness",
        "Ablation of current state error",
        "Runtime per instance",
    ] {
        assert!(md.contains(title), "missing {title}:\n{md}");
    }
    assert!(md.contains("simulated model"));
    assert!(md.contains("oracle"));
    // The oracle's table is the upper bound, not a comparison with a baseline it lacks.
    assert_eq!(
        md.matches("## Comparison with the baseline").count(),
        1,
        "only the simulated model's table compares with the baseline:\n{md}"
    );
    assert!(md.contains("## Upper bound: the oracle"), "{md}");
    // The captions of simulated figures link the page on the simulated model, which is
    // written beside the report.
    let run = tmp.path().join("run");
    assert!(md.contains("[SIM.md](SIM.md)"), "{md}");
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(html.contains("<a href=\"SIM.md\">SIM.md</a>"));
    let doc = std::fs::read_to_string(run.join("SIM.md")).unwrap();
    assert!(doc.starts_with("# `sim`: the simulated model"));
    println!("{md}");
}
