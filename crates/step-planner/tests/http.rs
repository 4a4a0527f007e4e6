//! STEP end to end over HTTP: the real OpenAI-compatible client against the fake server.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::BTreeMap;
use std::sync::Arc;

use common::*;
use step_llm::fake_server::{FakeReply, FakeServer};
use step_llm::{ClientSettings, OpenAiClient, Quirks, ResolvedProfile};
use step_planner::PipelineConfig;
use step_planner::describe::block_lines;

#[tokio::test]
async fn step_over_the_fake_server() {
    let ts = tasks();
    let (steps, states) = sequence(&ts, "Stacking");
    let n = steps.len();
    // Hand over one step before the end: one action left, reaching the goal.
    let h = handover(&ts, "Stacking", n - 1);
    let truth = h.ground_truth.clone().unwrap();
    let server = FakeServer::start().await.unwrap();
    // Rules are tried in order: match on text only the intended prompt contains.
    server.reply_when_contains(
        "-> Task:",
        FakeReply::scored(&[("stacking", -0.1), ("Tower", -0.5)]),
    );
    server.reply_when_contains(
        "say where each of the five blocks",
        FakeReply::text("block 1: center"),
    );
    let st = truth.state;
    server.reply_when(
        |b| step_llm::fake_server::last_user_text(b).contains("Describe block"),
        move |b| {
            let text = step_llm::fake_server::last_user_text(b);
            let k: u32 = text
                .trim_end()
                .trim_end_matches('.')
                .rsplit(' ')
                .next()
                .unwrap()
                .parse()
                .unwrap();
            FakeReply::text(block_lines(st.block(step_world::BlockId::new(k).unwrap())))
        },
    );
    server.reply_when_contains(
        "Format the description",
        FakeReply::text(truth.state.to_json_pretty()),
    );
    server.reply_when_contains(
        "-> Future actions:",
        FakeReply::text(format!("1. {}", steps[n - 1])),
    );
    server.reply_when_contains("-> Change:", FakeReply::text("The last block is placed."));
    server.reply_when_contains(
        "-> Next state:",
        FakeReply::text(format!("```json\n{}\n```", states[n].to_json_pretty())),
    );
    let profile = ResolvedProfile {
        name: "test".into(),
        model: "fake-model".into(),
        base_url: server.base_url(),
        api_key: None,
        quirks: Quirks::default(),
        reasoning_effort: None,
        extra_body: BTreeMap::new(),
        client: ClientSettings {
            timeout_ms: 5_000,
            max_total_ms: 10_000,
            initial_backoff_ms: 10,
            max_backoff_ms: 50,
            ..ClientSettings::default()
        },
    };
    let client = OpenAiClient::new(profile).unwrap();
    let (p, rec) = pipeline(
        Arc::new(client),
        PipelineConfig {
            n: 2,
            ..Default::default()
        },
    );
    let r = p.run_step(&h).await.unwrap();
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    // max-logprob picks "stacking" (-0.1) over "Tower" (-0.5), mapped to the task name
    assert_eq!(r.task.as_deref(), Some("Stacking"));
    assert_eq!(r.steps, vec![steps[n - 1]]);
    assert_eq!(r.d_t.last(), Some(&0));
    assert!(r.flags.is_empty());
    let c = counts(&rec);
    assert_eq!(c["block_question"], 5);
    let bodies = server.requests();
    assert!(
        bodies
            .iter()
            .any(|b| b.raw.contains("data:image/png;base64,"))
    );
    let format = bodies
        .iter()
        .find(|b| b.raw.contains("Format the description"))
        .unwrap();
    assert_eq!(format.body["response_format"]["type"], "json_schema");
    assert_eq!(format.body["n"], 2);
}
