//! The load test's machinery over real HTTP on 127.0.0.1: every plan of a small bounded
//! run is answered, none fails, and the figures are consistent.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bounded_load_test_gets_every_plan_answered() {
    let dir = tempfile::tempdir().unwrap();
    let r = step_serve::bench::load(common::config(dir.path()), 3, 2, "baseline")
        .await
        .unwrap();
    assert_eq!((r.ok, r.errors), (6, 0), "{:?}", r.first_error);
    assert!(r.p50_ms > 0.0 && r.p50_ms <= r.p99_ms && r.p99_ms <= r.max_ms);
    assert!(r.plans_per_s > 0.0);
    assert!(r.rss_after_kib.is_some());
}
