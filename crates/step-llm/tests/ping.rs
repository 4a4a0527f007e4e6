//! `ping` reports endpoint, latency and the capabilities the server really has.

use step_llm::fake_server::{Behaviour, FakeServer};
use step_llm::{LlmError, Probe, StepConfig, ping};

#[allow(clippy::unwrap_used)] // test helper
fn config_for(server: &FakeServer, key_env: &str, requires_key: bool) -> StepConfig {
    StepConfig::parse(
        &format!(
            "default_profile = \"local\"\n[profiles.local]\nmodel = \"m\"\nbase_url = \"{}\"\napi_key_env = \"{key_env}\"\nrequires_key = {requires_key}\n",
            server.base_url()
        ),
        "test.toml",
    )
    .unwrap()
}

#[tokio::test]
async fn capable_server_reports_everything_yes() {
    let server = FakeServer::start().await.unwrap();
    let cfg = config_for(&server, "MY_KEY", true);
    let env = |k: &str| (k == "MY_KEY").then(|| "sk-ping-SECRET".to_owned());
    let report = ping(&cfg, None, &env).await.unwrap();
    assert_eq!(report.endpoint, server.base_url());
    assert_eq!(report.reply, "ok");
    assert!(report.all_supported(), "{report}");
    assert!(matches!(report.n_choices, Probe::Yes(_)));
    let text = report.to_string();
    assert!(text.contains(&server.base_url()));
    assert!(!text.contains("sk-ping-SECRET"));
    // The image probe sent a real PNG as a data URL.
    let reqs = server.requests();
    let img = reqs
        .iter()
        .find(|r| r.raw.contains("data:image/png;base64,"))
        .expect("an image probe");
    assert_eq!(img.headers["authorization"], "Bearer sk-ping-SECRET");
}

#[tokio::test]
async fn weak_server_reports_missing_n_and_logprobs() {
    let server = FakeServer::start().await.unwrap();
    server.set_behaviour(Behaviour {
        ignore_n: true,
        no_logprobs: true,
        ..Behaviour::default()
    });
    let cfg = config_for(&server, "UNUSED", false);
    let report = ping(&cfg, Some("local"), &|_| None).await.unwrap();
    assert!(matches!(report.n_choices, Probe::No(_)), "{report}");
    assert!(matches!(report.logprobs, Probe::No(_)), "{report}");
    assert!(matches!(report.image, Probe::Yes(_)), "{report}");
    // No top-up requests: exactly one request per probe.
    assert_eq!(server.request_count(), 4);
}

#[tokio::test]
async fn missing_key_is_a_clear_error_and_sends_nothing() {
    let server = FakeServer::start().await.unwrap();
    let cfg = config_for(&server, "STEP_PING_KEY", true);
    let err = ping(&cfg, None, &|_| None).await.unwrap_err();
    assert!(matches!(err, LlmError::NotConfigured { .. }));
    assert!(err.to_string().contains("STEP_PING_KEY"), "{err}");
    assert_eq!(server.request_count(), 0);
}

#[test]
fn tiny_png_is_a_valid_8x8_png() {
    let png = step_llm::tiny_png().unwrap();
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let reader = decoder.read_info().unwrap();
    assert_eq!((reader.info().width, reader.info().height), (8, 8));
}
