#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! `step eval --dry-run` estimates calls, tokens and USD per model without calling a
//! model, without a key and without writing anything; requests already in the run's
//! cache cost nothing.

use std::path::{Path, PathBuf};

use step_eval::estimate::dry_run;
use step_eval::run::{CACHE_DB, EvalConfig, run_eval};
use step_llm::fake_server::{FakeReply, FakeServer};
use step_sim::dataset::{GenerateConfig, generate};

fn dataset(dir: &Path) {
    generate(
        &GenerateConfig {
            seed: 3,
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

fn step_toml(dir: &Path, server: &FakeServer, key: &str) -> PathBuf {
    let path = dir.join("step.toml");
    std::fs::write(
        &path,
        format!(
            "[profiles.fake]\nmodel = \"fake-model\"\nbase_url = \"{}\"\n{key}\n\n\
             [prices]\n\"fake-model\" = {{ input_per_mtok = 2.5, output_per_mtok = 10.0 }}\n",
            server.base_url()
        ),
    )
    .unwrap();
    path
}

fn config(ds: &Path, run: &Path, toml: &Path, methods: &[&str]) -> EvalConfig {
    EvalConfig {
        models: vec!["fake".into(), "sim".into()],
        methods: methods.iter().map(|m| m.to_string()).collect(),
        completions: vec![50],
        draws: 1,
        model_config: Some(toml.to_path_buf()),
        ..EvalConfig::new(ds.to_path_buf(), run.to_path_buf())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dry_run_calls_nothing_needs_no_key_and_prices_what_it_would_send() {
    let server = FakeServer::start().await.unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    // The key's variable is not set: a real run would refuse to start.
    let toml = step_toml(
        tmp.path(),
        &server,
        "api_key_env = \"STEP_DRY_RUN_TEST_UNSET_KEY\"",
    );
    let run = tmp.path().join("run");
    let cfg = config(&ds, &run, &toml, &["baseline", "step"]);
    assert!(
        run_eval(&cfg).await.is_err(),
        "no key: the real run refuses"
    );
    std::fs::remove_dir_all(&run).ok();

    let est = dry_run(&cfg).await.unwrap();
    assert_eq!(server.request_count(), 0, "a dry run calls nothing");
    assert!(!run.exists(), "a dry run writes nothing");
    assert_eq!(est.units_total, 8);
    assert_eq!(est.units_done, 0);
    assert_eq!(est.local_units, 4, "the sim units are local and free");
    let [m] = est.models.as_slice() else {
        panic!("one real model: {:?}", est.models)
    };
    assert_eq!(
        (m.model.as_str(), m.model_id.as_str()),
        ("fake", "fake-model")
    );
    assert_eq!(m.units, 4);
    // The baseline makes at least 2 calls, STEP many more.
    assert!(m.calls >= 2 * 2 + 2 * 8, "{m:?}");
    assert_eq!(m.cache_hits, 0);
    assert_eq!(
        m.requests, m.calls,
        "the profile supports n: one request per call"
    );
    // Task and state estimation send the hand-over image and the example images:
    // 96 × 72 is one tile, 255 tokens, by GPT-4o's rule.
    assert!(m.image_tokens > 0 && m.image_tokens % 255 == 0, "{m:?}");
    assert!(m.input_tokens > m.image_tokens && m.output_tokens_est > 0);
    let usd = m.usd_est.unwrap();
    let expected = m.input_tokens as f64 * 2.5 / 1e6 + m.output_tokens_est as f64 * 10.0 / 1e6;
    assert!((usd - expected).abs() < 1e-12, "{usd} vs {expected}");
    let text = est.render();
    assert!(text.contains("no model was called"), "{text}");
    assert!(text.contains("output tokens (est.)"), "{text}");
    assert!(text.contains("fake (fake-model)"), "{text}");
    let words = text.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(
        words.contains("the truth-blind simulated model (seed 0) standing in"),
        "the method is stated: {text}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_in_the_runs_cache_cost_nothing() {
    let server = FakeServer::start().await.unwrap();
    server.set_default(FakeReply::text("Arch"));
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let toml = step_toml(tmp.path(), &server, "requires_key = false");

    // A real run fills its cache.
    let first = tmp.path().join("first");
    let s = run_eval(&config(&ds, &first, &toml, &["baseline"]))
        .await
        .unwrap();
    assert!(!s.incomplete, "{s:?}");
    let sent = server.request_count();
    // On the finished run there is nothing left to estimate.
    let est = dry_run(&config(&ds, &first, &toml, &["baseline"]))
        .await
        .unwrap();
    assert_eq!(est.units_done, est.units_total);
    assert_eq!(est.models[0].units, 0);

    // A new run over the same cache: every request the run would send is a hit (the
    // stored answers are replayed, so the later requests are the same as well).
    let second = tmp.path().join("second");
    std::fs::create_dir_all(&second).unwrap();
    std::fs::copy(first.join(CACHE_DB), second.join(CACHE_DB)).unwrap();
    let hits = dry_run(&config(&ds, &second, &toml, &["baseline"]))
        .await
        .unwrap();
    let m = &hits.models[0];
    assert!(m.calls > 0, "{m:?}");
    assert_eq!(m.cache_hits, m.calls, "{m:?}");
    assert_eq!((m.requests, m.input_tokens, m.output_tokens_est), (0, 0, 0));
    assert_eq!(m.usd_est, Some(0.0));

    // Without the cache the same units cost something.
    let cold = dry_run(&config(&ds, &tmp.path().join("cold"), &toml, &["baseline"]))
        .await
        .unwrap();
    assert_eq!(cold.models[0].cache_hits, 0);
    assert!(cold.models[0].usd_est.unwrap() > 0.0);
    assert_eq!(server.request_count(), sent, "no dry run called the server");
}
