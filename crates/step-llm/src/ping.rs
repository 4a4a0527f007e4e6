//! `step model ping`: one tiny call to an endpoint, and what it turned out to support.
//!
//! The probes bypass the client's emulation (no top-up of missing choices, flags forced
//! on) so the report shows what the *server* does, which is what the profile's quirk
//! flags should then say.

use std::fmt;
use std::path::Path;
use std::time::Instant;

use crate::config::{StepConfig, TokenParam, process_env};
use crate::error::LlmError;
use crate::openai::OpenAiClient;
use crate::types::{ChatRequest, Message};

/// The outcome of one capability probe.
#[derive(Debug, Clone, PartialEq)]
pub enum Probe {
    /// Supported; with detail.
    Yes(String),
    /// The request worked but the feature is absent; with detail.
    No(String),
    /// The request failed; with the error text.
    Failed(String),
}

impl fmt::Display for Probe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Probe::Yes(d) => write!(f, "yes ({d})"),
            Probe::No(d) => write!(f, "no ({d})"),
            Probe::Failed(e) => write!(f, "failed: {e}"),
        }
    }
}

/// What `ping` found.
#[derive(Debug, Clone, PartialEq)]
pub struct PingReport {
    /// Profile name.
    pub profile: String,
    /// Model name.
    pub model: String,
    /// Endpoint (no credentials).
    pub endpoint: String,
    /// Latency of the first, plain call.
    pub latency_ms: u64,
    /// The plain call's answer.
    pub reply: String,
    /// Does one request return `n = 2` choices?
    pub n_choices: Probe,
    /// Are token logprobs returned?
    pub logprobs: Probe,
    /// Is an image part accepted?
    pub image: Probe,
}

impl PingReport {
    /// Whether every probe found its feature.
    pub fn all_supported(&self) -> bool {
        [&self.n_choices, &self.logprobs, &self.image]
            .iter()
            .all(|p| matches!(p, Probe::Yes(_)))
    }
}

impl fmt::Display for PingReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "profile:   {}", self.profile)?;
        writeln!(f, "model:     {}", self.model)?;
        writeln!(f, "endpoint:  {}", self.endpoint)?;
        writeln!(f, "latency:   {} ms", self.latency_ms)?;
        writeln!(f, "reply:     {:?}", self.reply)?;
        writeln!(f, "n choices: {}", self.n_choices)?;
        writeln!(f, "logprobs:  {}", self.logprobs)?;
        write!(f, "image:     {}", self.image)
    }
}

/// An 8×8 RGB PNG (a red square with a blue diagonal), made in memory.
pub fn tiny_png() -> Result<Vec<u8>, LlmError> {
    let mut data = Vec::with_capacity(8 * 8 * 3);
    for y in 0..8u8 {
        for x in 0..8u8 {
            if x == y {
                data.extend_from_slice(&[0, 0, 255]);
            } else {
                data.extend_from_slice(&[255, 0, 0]);
            }
        }
    }
    let mut out = Vec::new();
    let err = |e: png::EncodingError| LlmError::Serialize {
        message: format!("PNG encoding: {e}"),
    };
    {
        let mut enc = png::Encoder::new(&mut out, 8, 8);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(err)?;
        w.write_image_data(&data).map_err(err)?;
        w.finish().map_err(err)?;
    }
    Ok(out)
}

/// Pings profile `profile` (or the default) of `config`, reading variables via `env`.
pub async fn ping(
    config: &StepConfig,
    profile: Option<&str>,
    env: &(dyn Fn(&str) -> Option<String> + Sync),
) -> Result<PingReport, LlmError> {
    let mut resolved = config.resolve(profile, env)?;
    // A ping should answer quickly: few retries, short budget.
    resolved.client.max_attempts = resolved.client.max_attempts.min(2);
    resolved.client.max_total_ms = resolved.client.max_total_ms.min(120_000);
    let max_tokens = match resolved.quirks.token_param {
        // Reasoning models spend tokens thinking before they answer.
        TokenParam::MaxCompletionTokens => 512,
        TokenParam::MaxTokens => 16,
    };
    let name = resolved.name.clone();
    let model = resolved.model.clone();
    let client = OpenAiClient::new(resolved)?;
    let base = ChatRequest::new(
        "ping",
        vec![Message::user("Reply with the single word: pong")],
    )
    .with_max_tokens(max_tokens);

    let t0 = Instant::now();
    let first = client.send_raw(&base).await?;
    let latency_ms = u64::try_from(t0.elapsed().as_millis()).unwrap_or(u64::MAX);
    let reply = first
        .choices
        .first()
        .map(|c| c.text.trim().to_owned())
        .unwrap_or_default();

    let mut forced = client.quirks().clone();
    forced.supports_n = true;
    forced.supports_logprobs = true;
    forced.supports_images = true;
    let raw = client.with_quirks(forced);

    let n_choices = match raw.send_raw(&base.clone().with_n(2)).await {
        Ok(r) if r.choices.len() >= 2 => Probe::Yes(format!("{} choices", r.choices.len())),
        Ok(r) => Probe::No(format!(
            "asked for 2, got {}: set supports_n = false",
            r.choices.len()
        )),
        Err(e) => Probe::Failed(e.to_string()),
    };
    let logprobs = match raw.send_raw(&base.clone().with_logprobs(true)).await {
        Ok(r) => match r.choices.first().and_then(|c| c.logprobs.as_ref()) {
            Some(l) if !l.is_empty() => Probe::Yes(format!("{} token(s)", l.len())),
            _ => Probe::No("none returned: selection will fall back to majority vote".into()),
        },
        Err(e) => Probe::Failed(e.to_string()),
    };
    let img_req = ChatRequest::new(
        "ping",
        vec![
            Message::user("What is the main colour of this image? One word.")
                .with_image(tiny_png()?),
        ],
    )
    .with_max_tokens(max_tokens);
    let image = match raw.send_raw(&img_req).await {
        Ok(r) => Probe::Yes(format!(
            "answered {:?}",
            r.choices
                .first()
                .map(|c| c.text.trim().to_owned())
                .unwrap_or_default()
        )),
        Err(e) => Probe::Failed(e.to_string()),
    };

    Ok(PingReport {
        profile: name,
        model,
        endpoint: client.endpoint().to_owned(),
        latency_ms,
        reply,
        n_choices,
        logprobs,
        image,
    })
}

/// [`ping`] from a binary: discovers the configuration (see [`StepConfig::discover`]),
/// reads the process environment and runs on its own runtime.
pub fn ping_blocking(
    config_path: Option<&Path>,
    profile: Option<&str>,
) -> Result<PingReport, LlmError> {
    let config = StepConfig::discover(config_path)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| LlmError::NotConfigured {
            what: format!("cannot start the async runtime: {e}"),
        })?;
    rt.block_on(ping(&config, profile, &process_env))
}
