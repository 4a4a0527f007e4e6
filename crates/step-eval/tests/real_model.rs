#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! A real-model profile end to end against the scripted OpenAI-compatible server: the
//! profile resolves from a `step.toml`, responses land in `RUN/cache.sqlite`, bad answers
//! are counted as failed stages (never scored as defaults), and the report names the model.

use step_eval::report::write_report;
use step_eval::run::{CACHE_DB, EvalConfig, RESULTS_DB, run_eval};
use step_llm::fake_server::{FakeReply, FakeServer};
use step_sim::dataset::{GenerateConfig, generate};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_profile_runs_through_the_cache_and_counts_bad_answers() {
    let server = FakeServer::start().await.unwrap();
    // A valid task name for task estimation; not a state, not an action list elsewhere.
    server.set_default(FakeReply::text("Arch"));
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    generate(
        &GenerateConfig {
            seed: 1,
            // Two evaluated instances (operator op01), two in the example pool: a
            // `--sample` must cover every task, so the dataset is kept this small.
            instances: 4,
            operators: 2,
            example_operators: 1,
            images: true,
            width: 96,
            height: 72,
        },
        &ds,
        false,
    )
    .unwrap();
    let toml = tmp.path().join("step.toml");
    std::fs::write(
        &toml,
        format!(
            "[profiles.fake]\nmodel = \"fake-model\"\nbase_url = \"{}\"\nrequires_key = false\n\n[prices]\n\"fake-model\" = {{ input_per_mtok = 1.0, output_per_mtok = 2.0 }}\n",
            server.base_url()
        ),
    )
    .unwrap();
    let run = tmp.path().join("run");
    let config = EvalConfig {
        models: vec!["fake".into()],
        completions: vec![50],
        draws: 1,
        model_config: Some(toml),
        ..EvalConfig::new(ds, run.clone())
    };
    let s = run_eval(&config).await.unwrap();
    assert_eq!(s.units_total, 4);
    assert_eq!(
        s.units_failed + s.units_with_stage_failures,
        4,
        "every unit met a bad answer: {s:?}"
    );
    assert!(server.request_count() > 0);
    assert!(run.join(CACHE_DB).is_file());

    let conn = rusqlite::Connection::open(run.join(RESULTS_DB)).unwrap();
    let (calls, models): (i64, String) = conn
        .query_row(
            "SELECT COUNT(*), GROUP_CONCAT(DISTINCT model) FROM calls",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert!(calls > 0);
    assert_eq!(models, "fake-model");

    let report = write_report(&run).unwrap();
    assert!(report.text.contains("fake-model"), "{}", report.text);
    assert!(!report.text.contains("simulated model"));
    assert!(report.text.contains("Failed stages"));
}
