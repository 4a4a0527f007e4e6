#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! `step-verified` and `hybrid` **[ext]** in an evaluation, beside the paper's methods:
//! their units (hybrid has no rollouts), their rows in the main, split, model and
//! runtime tables, the corrective re-asks counted as calls and in the verification
//! table, and `--state-estimation one-call` named in results and report and fixed per
//! run.

use std::collections::BTreeMap;

use step_eval::report::{Report, build_report};
use step_eval::run::{EvalConfig, run_eval};
use step_planner::StateEstimation;
use step_sim::dataset::{GenerateConfig, generate};

fn table<'a>(r: &'a Report, name: &str) -> &'a step_eval::report::Table {
    r.tables
        .iter()
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("no table {name}"))
}

fn col(t: &step_eval::report::Table, name: &str) -> usize {
    t.columns
        .iter()
        .position(|c| c == name)
        .unwrap_or_else(|| panic!("no column {name} in {:?}", t.columns))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn step_verified_and_hybrid_run_score_and_report_beside_step() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let g = GenerateConfig {
        seed: 6,
        instances: 16,
        width: 160,
        height: 120,
        ..GenerateConfig::default()
    };
    generate(&g, &ds, false).unwrap();
    let out = tmp.path().join("run");
    let cfg = EvalConfig {
        completions: vec![30, 70],
        methods: ["baseline", "step", "step-verified", "hybrid"]
            .map(String::from)
            .to_vec(),
        models: vec!["sim".into(), "oracle".into()],
        rollouts: vec![1, 3],
        ..EvalConfig::new(ds.clone(), out.clone())
    };
    run_eval(&cfg).await.unwrap();
    let results = std::fs::read_to_string(out.join("results.jsonl")).unwrap();
    let mut units: BTreeMap<(String, u32), usize> = BTreeMap::new();
    let mut reasks_in_plans = 0;
    for line in results.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        if v["model"] != "sim" {
            continue;
        }
        let method = v["method"].as_str().unwrap().to_string();
        let rollouts = u32::try_from(v["rollouts"].as_u64().unwrap()).unwrap();
        *units.entry((method.clone(), rollouts)).or_default() += 1;
        let plan = &v["plan"];
        assert_eq!(plan["method"], method.as_str(), "{line}");
        if method == "hybrid" {
            assert!(plan["rollouts"].as_array().unwrap().is_empty());
            // Either a plan from the estimate or a recorded reason why there is none.
            let steps = plan["steps"].as_array().unwrap();
            let failures = plan["failures"].as_array().unwrap();
            assert!(
                !steps.is_empty() || !failures.is_empty() || plan["d_t"][0] == 0,
                "a silent empty plan: {line}"
            );
        }
        if method == "step-verified" {
            for t in plan["rollouts"].as_array().unwrap() {
                for v in t["verification"].as_array().into_iter().flatten() {
                    if v["reasked"] == true {
                        reasks_in_plans += 1;
                    }
                }
            }
        }
    }
    let per = units[&("baseline".to_string(), 1)];
    assert_eq!(units[&("hybrid".to_string(), 0)], per, "{units:?}");
    assert_eq!(units[&("step-verified".to_string(), 1)], per);
    assert_eq!(units[&("step-verified".to_string(), 3)], per);
    assert!(!units.contains_key(&("hybrid".to_string(), 1)));

    // The corrective re-asks are calls of their own stage: one per recorded re-ask,
    // and one more where its answer was malformed and asked again (reask = 1).
    let conn = rusqlite::Connection::open(out.join("results.sqlite")).unwrap();
    let calls: i64 = conn
        .query_row(
            "SELECT COUNT(*) FROM calls WHERE stage = 'action_correction'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert!(reasks_in_plans > 0, "no step was ever rejected");
    assert!(
        (reasks_in_plans..=2 * reasks_in_plans).contains(&calls),
        "{calls} calls for {reasks_in_plans} re-asks"
    );

    let report = build_report(&out).unwrap();
    let main = table(&report, "main/sim");
    let methods: Vec<&str> = main.rows.iter().map(|r| r[0].as_str().unwrap()).collect();
    for m in ["baseline", "step", "step-verified", "hybrid"] {
        assert_eq!(
            methods.iter().filter(|x| **x == m).count(),
            2,
            "{m}: {methods:?}"
        );
    }
    let models = table(&report, "models");
    for c in [
        "Exec. % step-verified",
        "Final err. step-verified",
        "Exec. % hybrid",
        "Final err. hybrid",
    ] {
        col(models, c);
    }
    let split = table(&report, "task_split/sim");
    assert!(split.rows.iter().any(|r| r[0] == "hybrid"));
    assert!(split.rows.iter().any(|r| r[0] == "step-verified"));
    let runtime = table(&report, "runtime");
    assert!(runtime.rows.iter().any(|r| r[1] == "hybrid"));
    let v = table(&report, "verification");
    let reasks: i64 = v
        .rows
        .iter()
        .map(|r| r[col(v, "Corrective re-asks")].as_i64().unwrap())
        .sum();
    assert_eq!(reasks, reasks_in_plans);
    // Hybrid makes no call after perception: fewer calls than STEP per unit.
    let calls_of = |m: &str| {
        runtime
            .rows
            .iter()
            .find(|r| r[0] == "sim" && r[1] == m)
            .map(|r| r[col(runtime, "Calls")].as_f64().unwrap())
            .unwrap()
    };
    assert!(calls_of("hybrid") < calls_of("step"));
    assert!(
        calls_of("hybrid") <= 8.0 * 2.0,
        "perception only (with re-asks)"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_call_state_estimation_is_named_noted_and_fixed_per_run() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let g = GenerateConfig {
        seed: 7,
        instances: 12,
        width: 160,
        height: 120,
        ..GenerateConfig::default()
    };
    generate(&g, &ds, false).unwrap();
    let out = tmp.path().join("run");
    let cfg = EvalConfig {
        completions: vec![50],
        methods: vec!["hybrid".into()],
        state_estimation: StateEstimation::OneCall,
        ..EvalConfig::new(ds.clone(), out.clone())
    };
    run_eval(&cfg).await.unwrap();
    let results = std::fs::read_to_string(out.join("results.jsonl")).unwrap();
    assert!(!results.is_empty());
    for line in results.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(
            v["plan"]["options"]["state_estimation"], "one-call",
            "{line}"
        );
    }
    let conn = rusqlite::Connection::open(out.join("results.sqlite")).unwrap();
    let chain: i64 = conn
        .query_row(
            "SELECT COUNT(*) FROM calls WHERE stage IN ('block_regions', 'block_question', 'state_format')",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(chain, 0);
    let report = build_report(&out).unwrap();
    assert!(
        report.notes.iter().any(|n| n.contains("one-call")),
        "{:?}",
        report.notes
    );
    let changed = EvalConfig {
        state_estimation: StateEstimation::Chain,
        ..cfg
    };
    let e = run_eval(&changed).await.unwrap_err().to_string();
    assert!(e.contains("state_estimation"), "{e}");
}
