//! The API key is sent in the Authorization header and nowhere else.

mod common;

use std::sync::Arc;

use step_llm::fake_server::{FakeReply, FakeServer, Fault};
use step_llm::{
    CacheMode, CachedModel, ChatModel, ChatRequest, Message, ModelRunner, Recorder, ResponseCache,
    Selection, StepConfig,
};

use common::TEST_KEY;

#[tokio::test]
async fn key_is_sent_as_bearer_but_never_leaks() {
    let dir = tempfile::tempdir().unwrap();
    let server = FakeServer::start().await.unwrap();
    // A hostile server that echoes the key back in its error body.
    server.push_faults(
        Fault::Status {
            status: 401,
            body: format!("invalid key {TEST_KEY}"),
        },
        1,
    );
    let cache = ResponseCache::open(&dir.path().join("c.sqlite")).unwrap();
    let client = common::client(&server);
    assert!(!format!("{client:?}").contains(TEST_KEY));
    let model = CachedModel::new(Arc::new(client), cache.clone(), CacheMode::Normal);
    let recorder = Recorder::new();
    let runner = ModelRunner::new(Arc::new(model), recorder.clone(), Selection::MaxLogprob);
    let req = ChatRequest::new("s", vec![Message::user("hi")]);

    let err = runner.run(&req).await.unwrap_err();
    let shown = format!("{err} {err:?}");
    assert!(shown.contains("401"), "{shown}");
    assert!(shown.contains("[redacted]"), "{shown}");
    assert!(!shown.contains(TEST_KEY), "{shown}");

    server.set_default(FakeReply::text("fine"));
    runner.run(&req).await.unwrap();

    // The key did reach the server, as a bearer token...
    let auth = server.requests()[0].headers.get("authorization").cloned();
    assert_eq!(auth, Some(format!("Bearer {TEST_KEY}")));
    // ...and is in no body, record or cache file.
    assert!(server.requests().iter().all(|r| !r.raw.contains(TEST_KEY)));
    let records = serde_json::to_string(&recorder.snapshot()).unwrap();
    assert!(records.contains("401"));
    assert!(!records.contains(TEST_KEY));
    drop(cache);
    for entry in std::fs::read_dir(dir.path()).unwrap() {
        let bytes = std::fs::read(entry.unwrap().path()).unwrap();
        let needle = TEST_KEY.as_bytes();
        assert!(!bytes.windows(needle.len()).any(|w| w == needle));
    }
}

#[tokio::test]
async fn connection_error_text_has_no_key() {
    let server = FakeServer::start().await.unwrap();
    server.push_faults(Fault::CutConnection, 4);
    let err = common::client(&server)
        .chat(&ChatRequest::new("s", vec![Message::user("hi")]))
        .await
        .unwrap_err();
    assert!(!format!("{err} {err:?}").contains(TEST_KEY));
}

#[test]
fn inline_config_key_is_not_printed() {
    let cfg = StepConfig::parse(
        "[profiles.p]\nmodel = \"m\"\napi_key = \"sk-inline-SECRET\"\n",
        "test.toml",
    )
    .unwrap();
    let resolved = cfg.resolve(Some("p"), &|_| None).unwrap();
    assert!(!format!("{resolved:?}").contains("sk-inline-SECRET"));
    assert!(!toml::to_string(&cfg).unwrap().contains("sk-inline-SECRET"));
}
