#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! `step eval` with a model profile on a PDDL scenario (Blocksworld): a dry run prices
//! what it would send and calls nothing; the run sends Blocksworld's prompts (none of the
//! block world's) to the endpoint, reads its answers as Blocksworld's steps, scores them,
//! and records the scenario for the report.

use std::path::{Path, PathBuf};

use step_eval::estimate::dry_run;
use step_eval::recorded::{AnyScenario, generate};
use step_eval::run::{EvalConfig, run_eval};
use step_llm::fake_server::{FakeReply, FakeServer, last_user_text};
use step_sim::dataset::GenerateConfig;

fn dataset(dir: &Path) {
    let scn = AnyScenario::find(Some("blocksworld")).unwrap();
    let config = GenerateConfig {
        seed: 5,
        instances: 6,
        operators: 3,
        example_operators: 1,
        images: true,
        width: 96,
        height: 72,
    };
    generate(&scn, &config, dir, false).unwrap();
}

fn step_toml(dir: &Path, server: &FakeServer) -> PathBuf {
    let path = dir.join("step.toml");
    std::fs::write(
        &path,
        format!(
            "[profiles.fake]\nmodel = \"fake-model\"\nbase_url = \"{}\"\napi_key_env = \"STEP_SCENARIO_RUNS_KEY_UNSET\"\nrequires_key = false\n\n\
             [prices]\n\"fake-model\" = {{ input_per_mtok = 2.5, output_per_mtok = 10.0 }}\n",
            server.base_url()
        ),
    )
    .unwrap();
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_profile_evaluates_blocksworld_with_its_own_prompts() {
    let server = FakeServer::start().await.unwrap();
    // Task estimation names a Blocksworld task; every other question is answered with a
    // Blocksworld step list, which the state questions refuse (and re-ask) as the paper's
    // pipeline does with a bad answer.
    server.reply_when_contains(
        "The operator is building one of these structures",
        FakeReply::text("Two towers"),
    );
    server.set_default(FakeReply::text(
        "1. Pick up block a\n2. Stack block a on block b",
    ));
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let toml = step_toml(tmp.path(), &server);
    let run = tmp.path().join("run");
    let config = EvalConfig {
        models: vec!["fake".into()],
        methods: vec!["baseline".into()],
        completions: vec![50],
        draws: 1,
        concurrency: 2,
        model_config: Some(toml),
        ..EvalConfig::new(ds.clone(), run.clone())
    };
    let est = dry_run(&config).await.unwrap();
    assert_eq!(server.request_count(), 0, "a dry run calls nothing");
    assert!(
        est.models[0].calls > 0 && est.models[0].input_tokens > 0,
        "{est:?}"
    );

    let summary = run_eval(&config).await.unwrap();
    assert!(!summary.incomplete, "{summary:?}");
    let sent: Vec<String> = server
        .requests()
        .iter()
        .map(|r| last_user_text(&r.body))
        .collect();
    assert!(!sent.is_empty());
    for text in &sent {
        assert!(
            text.contains("block a") || text.contains("Pick up block"),
            "{text}"
        );
        assert!(!text.contains("Left:"), "a block-world prompt: {text}");
    }
    // The answers are read as Blocksworld's steps and scored.
    let lines = std::fs::read_to_string(run.join("results.jsonl")).unwrap();
    let mut scored = 0;
    for l in lines.lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        assert_eq!(v["status"], "ok", "{v}");
        assert_eq!(v["plan"]["task"], "Two towers", "{v}");
        assert_eq!(
            v["plan"]["steps"],
            serde_json::json!(["Pick up block a", "Stack block a on block b"]),
            "{v}"
        );
        assert!(v["metrics"]["executability"].is_number(), "{v}");
        scored += 1;
    }
    assert_eq!(scored, summary.units_total);
    let report = step_eval::write_report(&run).unwrap();
    assert_eq!(report.report.scenario, "blocksworld");
}
