//! Recorded response bodies of real servers (ids and keys redacted), replayed through the
//! fake server: the lenient parser must accept each dialect.

mod common;

use step_llm::fake_server::{FakeServer, Fault};
use step_llm::{ChatRequest, ChatResponse, Message, Selection, SelectionReason};

#[allow(clippy::unwrap_used)] // test helper
async fn replay(fixture: &str) -> ChatResponse {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(fixture);
    let body = std::fs::read_to_string(path).unwrap();
    let server = FakeServer::start().await.unwrap();
    server.push_fault(Fault::Status { status: 200, body });
    let req = ChatRequest::new("s", vec![Message::user("task?")]).with_logprobs(true);
    common::client(&server).send_raw(&req).await.unwrap()
}

#[tokio::test]
async fn openai_body_with_logprobs() {
    let r = replay("openai.json").await;
    assert_eq!(r.choices.len(), 2);
    assert_eq!(r.usage.prompt_tokens, 812);
    let s = Selection::MaxLogprob.select(&r.choices).unwrap();
    assert_eq!(r.choices[s.index].text, "stack");
}

#[tokio::test]
async fn vllm_body_sums_multi_token_logprobs() {
    let r = replay("vllm.json").await;
    let s = Selection::MaxLogprob.select(&r.choices).unwrap();
    assert_eq!(s.index, 1);
    assert!(
        matches!(s.reason, SelectionReason::MaxLogprob { total } if (total + 0.06).abs() < 1e-9)
    );
}

#[tokio::test]
async fn ollama_body_without_logprobs() {
    let r = replay("ollama.json").await;
    assert_eq!(r.choices[0].text, "wall");
    assert!(r.choices[0].logprobs.is_none());
    assert!(
        Selection::MaxLogprob
            .select(&r.choices)
            .unwrap()
            .reason
            .is_fallback()
    );
}

#[tokio::test]
async fn llamacpp_body_with_length_finish() {
    let r = replay("llamacpp.json").await;
    assert_eq!(r.choices[0].finish_reason.as_deref(), Some("length"));
    assert_eq!(r.usage.completion_tokens, 1);
}

#[tokio::test]
async fn reasoning_model_that_spent_its_budget_thinking() {
    let r = replay("reasoning_empty.json").await;
    assert_eq!(r.choices[0].text, "");
    assert_eq!(r.choices[0].finish_reason.as_deref(), Some("length"));
    assert_eq!(r.usage.completion_tokens, 512);
}
