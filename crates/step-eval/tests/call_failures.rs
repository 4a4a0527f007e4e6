#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! Call failures are not results. Against the scripted OpenAI-compatible server: a run of
//! 500s, of 429s or an exhausted quota leaves its units pending (not scored), the report
//! says the run is incomplete at the top of every table, and a rerun against the healed
//! server finishes them with the same `results.jsonl` as a run that never failed;
//! `--retry-failed` re-asks the stages whose answers were invalid (and only those);
//! `--max-cost` stops starting units at the cap, and a later run continues.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use step_eval::report::write_report;
use step_eval::run::{EvalConfig, RESULTS_DB, RESULTS_JSONL, Stop, run_eval};
use step_llm::fake_server::{FakeReply, FakeServer, Fault, last_user_text};
use step_sim::dataset::{GenerateConfig, generate};

const TASK_PROMPT: &str = "estimate which structure the operator is building";
const ACTION_PROMPT: &str = "list the future actions needed";

fn dataset(dir: &Path) {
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
        dir,
        false,
    )
    .unwrap();
}

/// A profile `fake` at the server, quick retries, priced at `input` / `output` USD per
/// million tokens.
fn step_toml(dir: &Path, server: &FakeServer, input: f64, output: f64) -> PathBuf {
    let path = dir.join("step.toml");
    std::fs::write(
        &path,
        format!(
            "[profiles.fake]\nmodel = \"fake-model\"\nbase_url = \"{}\"\nrequires_key = false\n\n\
             [profiles.fake.client]\ntimeout_ms = 5000\nmax_attempts = 2\nmax_total_ms = 10000\n\
             initial_backoff_ms = 1\nmax_backoff_ms = 5\nmax_concurrency = 8\n\n\
             [prices]\n\"fake-model\" = {{ input_per_mtok = {input}, output_per_mtok = {output} }}\n",
            server.base_url()
        ),
    )
    .unwrap();
    path
}

/// The baseline on two instances at 50 %: four units over two completions.
fn config(ds: &Path, run: &Path, toml: &Path) -> EvalConfig {
    EvalConfig {
        models: vec!["fake".into()],
        methods: vec!["baseline".into()],
        completions: vec![30, 70],
        draws: 1,
        model_config: Some(toml.to_path_buf()),
        ..EvalConfig::new(ds.to_path_buf(), run.to_path_buf())
    }
}

/// Task estimation answers a task; action prediction a valid step list while `healthy`,
/// nonsense otherwise; anything else (a re-ask) gets the default, a task name.
fn script(server: &FakeServer, healthy: Arc<AtomicBool>) {
    server.set_default(FakeReply::text("Arch"));
    server.reply_when(
        |b| last_user_text(b).contains(ACTION_PROMPT),
        move |_| {
            if healthy.load(Ordering::SeqCst) {
                FakeReply::text("Left: Idle | Right: Idle")
            } else {
                FakeReply::text("I would rather not say.")
            }
        },
    );
}

fn count(run: &Path, sql: &str) -> i64 {
    rusqlite::Connection::open(run.join(RESULTS_DB))
        .unwrap()
        .query_row(sql, [], |r| r.get(0))
        .unwrap()
}

fn requests_containing(server: &FakeServer, needle: &str) -> usize {
    server
        .requests()
        .iter()
        .filter(|r| last_user_text(&r.body).contains(needle))
        .count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn failed_calls_leave_units_pending_and_a_healed_rerun_finishes_them() {
    let server = FakeServer::start().await.unwrap();
    script(&server, Arc::new(AtomicBool::new(true)));
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let toml = step_toml(tmp.path(), &server, 1.0, 2.0);

    // What a run that never met a fault writes.
    let clean = tmp.path().join("clean");
    let s = run_eval(&config(&ds, &clean, &toml)).await.unwrap();
    assert_eq!((s.units_total, s.units_pending), (4, 0), "{s:?}");
    assert!(!s.incomplete);
    let expected = std::fs::read(clean.join(RESULTS_JSONL)).unwrap();

    let faults = [
        ("http-500", Fault::ServerError),
        (
            "http-429",
            Fault::RateLimited {
                retry_after_secs: Some(0),
            },
        ),
        ("quota", Fault::insufficient_quota()),
    ];
    for (name, fault) in faults {
        let run = tmp.path().join(name);
        server.push_faults(fault, 10_000);
        let s = run_eval(&config(&ds, &run, &toml)).await.unwrap();
        assert_eq!(s.units_run, 4, "{name}: {s:?}");
        assert_eq!(s.units_pending, 4, "{name}: every unit is pending: {s:?}");
        assert_eq!(
            s.units_failed, 0,
            "{name}: a failed call is not a failed unit"
        );
        assert!(s.incomplete, "{name}");
        assert!(
            s.first_pending_error
                .as_deref()
                .is_some_and(|e| !e.is_empty()),
            "{name}: {s:?}"
        );
        assert_eq!(
            count(
                &run,
                "SELECT COUNT(*) FROM units WHERE status = 'pending' AND metrics IS NULL AND error IS NOT NULL"
            ),
            4,
            "{name}: pending units are stored with their error and not scored"
        );
        if name == "quota" {
            // Not retried: one request per call, and the message names the fix.
            let e = s.first_pending_error.clone().unwrap();
            assert!(e.contains("quota"), "{e}");
        }

        // The report says so at the top of every table, per model and method.
        let report = write_report(&run).unwrap();
        assert!(
            report.report.tables.iter().all(|t| t
                .caption
                .starts_with("incomplete: 0 of 4 units (baseline 0 of 4)")
                || t.caption
                    .starts_with("incomplete: 0 of 4 units (fake baseline 0 of 4)")),
            "{name}: {:#?}",
            report
                .report
                .tables
                .iter()
                .map(|t| &t.caption)
                .collect::<Vec<_>>()
        );
        assert!(
            report
                .text
                .contains("Incomplete run: 0 of 4 units are scored; 4 pending")
        );
        assert_eq!(
            report.report.units, 0,
            "pending units are not in the figures"
        );

        // The server heals: the next run retries the pending units and finishes them.
        server.clear_faults();
        let again = run_eval(&config(&ds, &run, &toml)).await.unwrap();
        assert_eq!(
            (again.units_run, again.units_skipped, again.units_pending),
            (4, 0, 0),
            "{name}: {again:?}"
        );
        assert!(!again.incomplete);
        assert_eq!(
            count(&run, "SELECT COUNT(*) FROM units WHERE metrics IS NOT NULL"),
            4
        );
        let report = write_report(&run).unwrap();
        assert!(!report.text.contains("incomplete"), "{}", report.text);
        let got = std::fs::read(run.join(RESULTS_JSONL)).unwrap();
        assert!(
            got == expected,
            "{name}: results.jsonl after failures and a rerun differ from a clean run's"
        );
        // Every attempt's call records are kept: the failed ones too.
        assert!(count(&run, "SELECT COUNT(*) FROM calls WHERE error IS NOT NULL") > 0);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn retry_failed_asks_again_only_for_the_stages_that_failed() {
    let server = FakeServer::start().await.unwrap();
    let healthy = Arc::new(AtomicBool::new(false));
    script(&server, Arc::clone(&healthy));
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let toml = step_toml(tmp.path(), &server, 1.0, 2.0);
    let run = tmp.path().join("run");
    let cfg = config(&ds, &run, &toml);

    // Invalid action lists: model failures, scored and done.
    let s = run_eval(&cfg).await.unwrap();
    assert_eq!(
        (s.units_pending, s.units_with_stage_failures),
        (0, 4),
        "{s:?}"
    );
    assert!(!s.incomplete);
    assert_eq!(
        count(&run, "SELECT COUNT(*) FROM units WHERE metrics IS NOT NULL"),
        4
    );

    // A plain rerun leaves them alone and sends nothing.
    let sent = server.request_count();
    let s = run_eval(&cfg).await.unwrap();
    assert_eq!(s.units_run, 0);
    assert_eq!(server.request_count(), sent);

    // With --retry-failed they run again: the failed stage is asked afresh (its cached
    // answers are not replayed), the task estimation that succeeded comes from the cache.
    healthy.store(true, Ordering::SeqCst);
    let tasks_before = requests_containing(&server, TASK_PROMPT);
    let actions_before = requests_containing(&server, ACTION_PROMPT);
    let s = run_eval(&EvalConfig {
        retry_failed: true,
        ..cfg.clone()
    })
    .await
    .unwrap();
    assert_eq!(
        (s.units_run, s.units_skipped, s.units_with_stage_failures),
        (4, 0, 0),
        "{s:?}"
    );
    assert_eq!(requests_containing(&server, TASK_PROMPT), tasks_before);
    assert!(requests_containing(&server, ACTION_PROMPT) > actions_before);
    // The latest attempt is what the database keeps; the calls of both are recorded.
    assert_eq!(count(&run, "SELECT COUNT(*) FROM units"), 4);
    assert_eq!(
        count(&run, "SELECT COUNT(*) FROM units WHERE stage_failures > 0"),
        0
    );
    assert!(
        count(
            &run,
            "SELECT COUNT(*) FROM calls WHERE stage = 'task_estimation'"
        ) >= 8,
        "both attempts' records are kept"
    );
    // Nothing left to retry.
    let s = run_eval(&EvalConfig {
        retry_failed: true,
        ..cfg
    })
    .await
    .unwrap();
    assert_eq!(s.units_run, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn max_cost_stops_starting_units_and_a_later_run_continues() {
    let server = FakeServer::start().await.unwrap();
    script(&server, Arc::new(AtomicBool::new(true)));
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    // A dollar per input token: the first unit passes any small cap.
    let toml = step_toml(tmp.path(), &server, 1_000_000.0, 1_000_000.0);
    let whole = tmp.path().join("whole");
    let s = run_eval(&config(&ds, &whole, &toml)).await.unwrap();
    assert!(!s.incomplete);
    assert!(s.spent_usd > 4.0, "{s:?}");

    let run = tmp.path().join("capped");
    let capped = EvalConfig {
        concurrency: 1,
        max_cost: Some(1.0),
        ..config(&ds, &run, &toml)
    };
    let s = run_eval(&capped).await.unwrap();
    assert_eq!(s.units_run, 1, "{s:?}");
    assert!(s.incomplete);
    match s.stop {
        Some(Stop::MaxCost { cap_usd, spent_usd }) => {
            assert_eq!(cap_usd, 1.0);
            assert!(spent_usd >= 1.0);
        }
        other => panic!("expected a max-cost stop, got {other:?}"),
    }
    // The same cap again: the run's recorded spend is past it already, nothing starts.
    let sent = server.request_count();
    let s = run_eval(&capped).await.unwrap();
    assert_eq!(s.units_run, 0);
    assert!(matches!(s.stop, Some(Stop::MaxCost { .. })));
    assert_eq!(server.request_count(), sent);
    // Without the cap the run continues where it stopped, to the same results.
    let s = run_eval(&EvalConfig {
        max_cost: None,
        ..capped
    })
    .await
    .unwrap();
    assert_eq!((s.units_run, s.units_skipped), (3, 1), "{s:?}");
    assert!(!s.incomplete && s.stop.is_none());
    assert_eq!(
        std::fs::read(run.join(RESULTS_JSONL)).unwrap(),
        std::fs::read(whole.join(RESULTS_JSONL)).unwrap()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn units_not_yet_run_make_the_report_incomplete_per_model_and_method() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let run = tmp.path().join("run");
    let cfg = EvalConfig {
        models: vec!["sim".into(), "oracle".into()],
        completions: vec![50],
        draws: 1,
        concurrency: 1,
        ..EvalConfig::new(ds.clone(), run.clone())
    };
    // Units in order: sim baseline, sim step (× 2 instances), then 2 oracle units.
    let s = run_eval(&EvalConfig {
        stop_after: Some(3),
        ..cfg.clone()
    })
    .await
    .unwrap();
    assert!(s.incomplete && s.units_total == 6, "{s:?}");
    let report = write_report(&run).unwrap().report;
    let caption = |name: &str| {
        report
            .tables
            .iter()
            .find(|t| t.name == name)
            .map(|t| t.caption.clone())
            .unwrap()
    };
    assert!(
        caption("main/sim").starts_with("incomplete: 3 of 4 units (baseline 2 of 2, step 1 of 2)"),
        "{}",
        caption("main/sim")
    );
    assert!(
        caption("runtime").starts_with(
            "incomplete: 3 of 6 units (oracle oracle 0 of 2, sim baseline 2 of 2, sim step 1 of 2)"
        ),
        "{}",
        caption("runtime")
    );
    assert!(
        report.notes[0].starts_with("Incomplete run: 3 of 6 units are scored; 0 pending"),
        "{:?}",
        report.notes
    );
    // Finished, the report says nothing of the kind.
    let s = run_eval(&cfg).await.unwrap();
    assert!(!s.incomplete);
    let report = write_report(&run).unwrap();
    assert!(!report.text.contains("ncomplete"), "{}", report.text);
}
