//! Sample selection over real HTTP responses, including weak servers.

mod common;

use std::sync::Arc;

use step_llm::fake_server::{Behaviour, FakeReply, FakeServer};
use step_llm::{
    ChatModel, ChatRequest, Message, ModelRunner, Quirks, Recorder, Selection, SelectionReason,
};

fn req(n: u32) -> ChatRequest {
    ChatRequest::new("task_estimation", vec![Message::user("which task?")])
        .with_n(n)
        .with_logprobs(true)
}

#[tokio::test]
async fn max_logprob_picks_the_best_scored_choice() {
    let server = FakeServer::start().await.unwrap();
    server.reply_when_contains(
        "which task",
        FakeReply::scored(&[("tower", -3.0), ("bridge", -0.2), ("wall", -1.5)]),
    );
    let runner = ModelRunner::new(
        Arc::new(common::client(&server)),
        Recorder::new(),
        Selection::MaxLogprob,
    );
    let out = runner.run(&req(3)).await.unwrap();
    assert_eq!(out.text, "bridge");
    assert_eq!(out.index, 1);
    assert!(
        matches!(out.reason, SelectionReason::MaxLogprob { total } if (total + 0.2).abs() < 1e-9)
    );
    assert_eq!(server.request_count(), 1);
    assert_eq!(out.record.chosen_index, Some(1));
}

#[tokio::test]
async fn no_logprobs_server_falls_back_to_majority_vote_and_says_so() {
    let server = FakeServer::start().await.unwrap();
    server.set_behaviour(Behaviour {
        no_logprobs: true,
        ..Behaviour::default()
    });
    server.reply_when_contains(
        "which task",
        FakeReply::scored(&[("tower", -0.1), ("bridge", -5.0), ("bridge ", -5.0)]),
    );
    let runner = ModelRunner::new(
        Arc::new(common::client(&server)),
        Recorder::new(),
        Selection::MaxLogprob,
    );
    let out = runner.run(&req(3)).await.unwrap();
    assert!(out.response.choices.iter().all(|c| c.logprobs.is_none()));
    assert_eq!(out.text, "bridge");
    assert!(out.reason.is_fallback());
    assert_eq!(
        out.record.selection,
        Some(SelectionReason::MajorityVote {
            votes: 2,
            valid: 3,
            of: 3,
            fallback_from: Some(Selection::MaxLogprob)
        })
    );
}

#[tokio::test]
async fn server_ignoring_n_is_topped_up_to_n_choices() {
    let server = FakeServer::start().await.unwrap();
    server.set_behaviour(Behaviour {
        ignore_n: true,
        ..Behaviour::default()
    });
    let client = common::client(&server);
    let resp = client.chat(&req(4)).await.unwrap();
    assert_eq!(resp.choices.len(), 4);
    // one request with n = 4 (answered with 1 choice) + 3 single-choice top-ups
    assert_eq!(server.request_count(), 4);
    let reqs = server.requests();
    assert_eq!(reqs[0].body["n"], 4);
    assert!(reqs[1..].iter().all(|r| r.body.get("n").is_none()));
    assert_eq!(resp.attempts, 4);
}

#[tokio::test]
async fn supports_n_false_issues_n_single_requests_concurrently() {
    let server = FakeServer::start().await.unwrap();
    server.set_behaviour(Behaviour {
        latency: std::time::Duration::from_millis(100),
        ..Behaviour::default()
    });
    server.set_default(FakeReply::scored(&[("a", -1.0)]));
    let quirks = Quirks {
        supports_n: false,
        ..Quirks::default()
    };
    let client = common::client_with(&server, quirks, common::fast_settings());
    assert!(!client.capabilities().n);
    let resp = client.chat(&req(5)).await.unwrap();
    assert_eq!(resp.choices.len(), 5);
    assert_eq!(server.request_count(), 5);
    assert!(server.requests().iter().all(|r| r.body.get("n").is_none()));
    assert!(server.max_in_flight() > 1, "requests were not concurrent");
    assert!(resp.usage.prompt_tokens > 0);
}

#[tokio::test]
async fn minimal_local_server_fields_parse() {
    let server = FakeServer::start().await.unwrap();
    server.set_behaviour(Behaviour {
        minimal_fields: true,
        ..Behaviour::default()
    });
    server.set_default(FakeReply::text("hello there"));
    let resp = common::client(&server).chat(&req(2)).await.unwrap();
    assert_eq!(resp.choices.len(), 2);
    assert_eq!(resp.choices[0].text, "hello there");
    assert_eq!(resp.choices[0].finish_reason.as_deref(), Some("eos_token"));
    assert_eq!(resp.usage.prompt_tokens, 0);
}
