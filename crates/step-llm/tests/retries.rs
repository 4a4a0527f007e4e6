//! Faults: which are retried, which are reported, and that retries are bounded.

mod common;

use std::time::{Duration, Instant};

use step_llm::fake_server::{FakeReply, FakeServer, Fault};
use step_llm::{ChatModel, ChatRequest, ClientSettings, LlmError, Message, Quirks};

fn req() -> ChatRequest {
    ChatRequest::new("s", vec![Message::user("hi")])
}

#[allow(clippy::unwrap_used)] // test helper
async fn server_with_answer() -> FakeServer {
    let server = FakeServer::start().await.unwrap();
    server.set_default(FakeReply::text("fine"));
    server
}

#[tokio::test]
async fn rate_limit_is_retried_after_retry_after() {
    let server = server_with_answer().await;
    server.push_fault(Fault::RateLimited {
        retry_after_secs: Some(1),
    });
    let t0 = Instant::now();
    let resp = common::client(&server).chat(&req()).await.unwrap();
    assert_eq!(resp.choices[0].text, "fine");
    assert_eq!(resp.attempts, 2);
    assert_eq!(server.request_count(), 2);
    // Retry-After is a lower bound on the wait (a sleep cannot be shorter).
    assert!(
        t0.elapsed() >= Duration::from_millis(950),
        "{:?}",
        t0.elapsed()
    );
}

#[tokio::test]
async fn server_errors_are_retried_until_success() {
    let server = server_with_answer().await;
    server.push_faults(Fault::ServerError, 2);
    let resp = common::client(&server).chat(&req()).await.unwrap();
    assert_eq!(resp.attempts, 3);
    assert_eq!(server.request_count(), 3);
}

#[tokio::test]
async fn persistent_server_error_stops_at_max_attempts() {
    let server = server_with_answer().await;
    server.push_faults(Fault::ServerError, 10);
    let t0 = Instant::now();
    let err = common::client(&server).chat(&req()).await.unwrap_err();
    match &err {
        LlmError::Http {
            status, attempts, ..
        } => {
            assert_eq!(*status, 500);
            assert_eq!(*attempts, 4);
        }
        other => panic!("unexpected {other:?}"),
    }
    assert_eq!(server.request_count(), 4);
    assert!(t0.elapsed() < Duration::from_secs(5));
    assert!(err.to_string().contains("500"));
}

#[tokio::test]
async fn stall_past_timeout_is_retried() {
    let server = server_with_answer().await;
    server.push_fault(Fault::Stall(Duration::from_secs(3)));
    let t0 = Instant::now();
    let resp = common::client(&server).chat(&req()).await.unwrap();
    assert_eq!(resp.attempts, 2);
    assert!(t0.elapsed() < Duration::from_secs(3));
}

#[tokio::test]
async fn only_stalls_give_a_timeout_error() {
    let server = server_with_answer().await;
    server.push_faults(Fault::Stall(Duration::from_secs(3)), 4);
    let t0 = Instant::now();
    let err = common::client(&server).chat(&req()).await.unwrap_err();
    assert!(
        matches!(err, LlmError::Timeout { attempts: 4, .. }),
        "{err:?}"
    );
    assert!(t0.elapsed() < Duration::from_secs(4));
}

#[tokio::test]
async fn cut_connection_is_retried() {
    let server = server_with_answer().await;
    server.push_fault(Fault::CutConnection);
    let resp = common::client(&server).chat(&req()).await.unwrap();
    assert_eq!(resp.attempts, 2);
    assert_eq!(resp.choices[0].text, "fine");
}

#[tokio::test]
async fn cut_connections_only_give_a_connection_error() {
    let server = server_with_answer().await;
    server.push_faults(Fault::CutConnection, 4);
    let err = common::client(&server).chat(&req()).await.unwrap_err();
    assert!(
        matches!(err, LlmError::Connection { attempts: 4, .. }),
        "{err:?}"
    );
}

#[tokio::test]
async fn non_json_body_is_reported_with_raw_text_not_retried() {
    let server = server_with_answer().await;
    server.push_fault(Fault::NonJson);
    let err = common::client(&server).chat(&req()).await.unwrap_err();
    match &err {
        LlmError::Parse { raw, attempts, .. } => {
            assert!(raw.contains("502 Bad Gateway"));
            assert_eq!(*attempts, 1);
        }
        other => panic!("unexpected {other:?}"),
    }
    assert_eq!(server.request_count(), 1);
}

#[tokio::test]
async fn client_errors_are_not_retried() {
    let server = server_with_answer().await;
    server.push_fault(Fault::Status {
        status: 400,
        body: "{\"error\":{\"message\":\"bad param n\"}}".into(),
    });
    let err = common::client(&server).chat(&req()).await.unwrap_err();
    assert!(
        matches!(&err, LlmError::Http { status: 400, attempts: 1, body, .. } if body.contains("bad param")),
        "{err:?}"
    );
    assert_eq!(server.request_count(), 1);
}

#[tokio::test]
async fn retry_after_beyond_the_budget_gives_up_at_once() {
    let server = server_with_answer().await;
    server.push_fault(Fault::RateLimited {
        retry_after_secs: Some(60),
    });
    let settings = ClientSettings {
        max_total_ms: 1_500,
        ..common::fast_settings()
    };
    let client = common::client_with(&server, Quirks::default(), settings);
    let t0 = Instant::now();
    let err = client.chat(&req()).await.unwrap_err();
    assert!(
        matches!(&err, LlmError::RetryBudgetExhausted { attempts: 1, last_error, .. } if last_error.contains("429")),
        "{err:?}"
    );
    assert!(t0.elapsed() < Duration::from_secs(5));
    assert_eq!(server.request_count(), 1);
}

#[tokio::test]
async fn total_time_bounds_many_stalls() {
    let server = server_with_answer().await;
    server.push_faults(Fault::Stall(Duration::from_secs(5)), 20);
    let settings = ClientSettings {
        max_attempts: 20,
        max_total_ms: 1_000,
        ..common::fast_settings()
    };
    let client = common::client_with(&server, Quirks::default(), settings);
    let t0 = Instant::now();
    let err = client.chat(&req()).await.unwrap_err();
    assert!(t0.elapsed() < Duration::from_secs(4), "{:?}", t0.elapsed());
    assert!(err.attempts().unwrap() < 20, "{err:?}");
}

#[tokio::test]
async fn unreachable_endpoint_is_a_connection_error() {
    // Bind then drop a listener to get a port nobody serves.
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let server = server_with_answer().await;
    let mut profile = common::profile(&server, Quirks::default(), common::fast_settings());
    profile.base_url = format!("http://127.0.0.1:{port}/v1");
    let err = step_llm::OpenAiClient::new(profile)
        .unwrap()
        .chat(&req())
        .await
        .unwrap_err();
    assert!(
        matches!(
            err,
            LlmError::Connection { attempts: 4, .. } | LlmError::RetryBudgetExhausted { .. }
        ),
        "{err:?}"
    );
}
