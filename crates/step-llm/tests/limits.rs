//! Concurrency and rate limits of one client.

mod common;

use std::sync::Arc;
use std::time::Duration;

use step_llm::fake_server::{Behaviour, FakeServer};
use step_llm::{ChatModel, ChatRequest, ClientSettings, Message, OpenAiClient, Quirks};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrency_limit_caps_requests_in_flight() {
    let server = FakeServer::start().await.unwrap();
    server.set_behaviour(Behaviour {
        latency: Duration::from_millis(50),
        ..Behaviour::default()
    });
    let settings = ClientSettings {
        max_concurrency: 2,
        timeout_ms: 5_000,
        ..common::fast_settings()
    };
    let client: Arc<OpenAiClient> =
        Arc::new(common::client_with(&server, Quirks::default(), settings));
    let mut tasks = tokio::task::JoinSet::new();
    for i in 0..8 {
        let c = client.clone();
        tasks.spawn(async move {
            c.chat(&ChatRequest::new("s", vec![Message::user(format!("q{i}"))]))
                .await
                .map(|_| ())
        });
    }
    for r in tasks.join_all().await {
        r.unwrap();
    }
    assert_eq!(server.request_count(), 8);
    assert!(server.max_in_flight() <= 2, "{}", server.max_in_flight());
    assert!(server.max_in_flight() >= 1);
}

#[tokio::test]
async fn unlimited_client_runs_calls_in_parallel() {
    let server = FakeServer::start().await.unwrap();
    server.set_behaviour(Behaviour {
        latency: Duration::from_millis(100),
        ..Behaviour::default()
    });
    let client = common::client(&server);
    let reqs: Vec<ChatRequest> = (0..4)
        .map(|i| ChatRequest::new("s", vec![Message::user(format!("q{i}"))]))
        .collect();
    let futs = reqs.iter().map(|r| client.chat(r));
    for r in futures_util::future::join_all(futs).await {
        r.unwrap();
    }
    assert!(server.max_in_flight() > 1);
}
