//! The model's API key never leaves the server: not in a plan, a stream, an error or
//! the metrics, even when the upstream endpoint echoes it back. A fake OpenAI endpoint
//! on 127.0.0.1 receives the key (checked), answers, then refuses with the key in its
//! error text.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::sync::Arc;

use axum::http::StatusCode;
use common::*;
use serde_json::json;
use step_llm::fake_server::{FakeReply, FakeServer, Fault};

const SECRET: &str = "sk-cell7-SECRET-0123456789abcdef";

fn fake_config(server: &FakeServer) -> step_llm::StepConfig {
    let text = format!(
        "[profiles.fake]\nmodel = \"fake-model\"\nbase_url = \"{}\"\napi_key_env = \"CELL_KEY\"\n\n\
         [profiles.fake.client]\ntimeout_ms = 5000\nmax_attempts = 1\nmax_total_ms = 10000\n\
         initial_backoff_ms = 1\nmax_backoff_ms = 5\nmax_concurrency = 8\n\n\
         [prices]\n\"fake-model\" = {{ input_per_mtok = 1.0, output_per_mtok = 2.0 }}\n",
        server.base_url()
    );
    step_llm::StepConfig::parse(&text, "test.toml").unwrap()
}

#[tokio::test]
async fn the_api_key_appears_in_no_body_error_or_metric() {
    let server = FakeServer::start().await.unwrap();
    // Every answer is a refusal that echoes the key, as a careless proxy might.
    server.set_default(FakeReply::text("Bridge"));
    server.push_faults(
        Fault::openai_error(
            401,
            "invalid_api_key",
            &format!("Incorrect API key provided: {SECRET}"),
        ),
        10_000,
    );
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(dir.path());
    c.step_config = fake_config(&server);
    c.env = Arc::new(|k| (k == "CELL_KEY").then(|| SECRET.to_string()));
    c.default_model = "fake".into();
    let (app, _) = app_of(c);
    let id = first_instance(&app).await;
    let body = hand_over_body(&app, &id).await;

    let mut seen = Vec::new();
    for m in ["step", "baseline"] {
        let mut b = body.clone();
        b["method"] = json!(m);
        let a = post_json(&app, "/v1/plan", &b).await;
        assert_eq!(a.status, StatusCode::OK, "{}", a.text());
        seen.push(a.text());
        let s = post_json(&app, "/v1/plan?stream=true", &b).await;
        seen.push(s.text());
    }
    // A request for an unknown profile and one the server refuses: errors too.
    let mut b = body.clone();
    b["model"] = json!("nope");
    seen.push(post_json(&app, "/v1/plan", &b).await.text());
    for path in ["/metrics", "/v1/options", "/openapi.json", "/healthz"] {
        seen.push(get(&app, path).await.text());
    }

    // The key did go upstream, and the upstream echoed it in a refusal the plan records.
    let sent = server.requests();
    assert!(!sent.is_empty());
    assert!(
        sent.iter()
            .all(|r| r.headers.get("authorization").map(String::as_str)
                == Some(&format!("Bearer {SECRET}"))),
        "the key is sent upstream"
    );
    let all = seen.join("\n");
    assert!(
        all.contains("invalid_api_key") || all.contains("Incorrect API key"),
        "the refusal is reported: {all}"
    );
    assert!(!all.contains(SECRET), "the key leaked: {all}");
    assert!(!all.contains("cell7-SECRET"), "part of the key leaked");
}
