//! Model profiles, client settings and the price table, as read from `step.toml`.
//!
//! A profile names a model on an endpoint plus the quirks of that endpoint's dialect.
//! Credentials are never in this structure's serialised form: a profile names the
//! environment variable that holds its key (`api_key_env`, default `OPENAI_API_KEY`);
//! an inline `api_key` is accepted but discouraged and never printed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::error::LlmError;
use crate::secret::ApiKey;

/// The example configuration shipped with the repository, used when no file is found.
pub const BUILTIN_CONFIG: &str = include_str!("../../../step.toml");

/// Default OpenAI endpoint.
pub const OPENAI_DEFAULT_BASE_URL: &str = "https://api.openai.com/v1";

/// Which request field carries the token limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TokenParam {
    /// `max_tokens` (older OpenAI models, most local servers).
    #[default]
    MaxTokens,
    /// `max_completion_tokens` (OpenAI reasoning models).
    MaxCompletionTokens,
}

/// Dialect differences between OpenAI-compatible endpoints, as flags on one client, and
/// what a model needs added to a request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Quirks {
    /// Field name of the token limit.
    pub token_param: TokenParam,
    /// Output tokens added to every request's token limit (0: none). A reasoning model
    /// counts its hidden reasoning against `max_completion_tokens`, so a stage limit
    /// sized for the answer alone (10–800 tokens) can be spent before the answer
    /// starts; this is the room for that reasoning (or any preamble a model writes).
    /// Only generated tokens are billed, so unused room costs nothing. An answer cut by
    /// the limit ([`crate::LlmError::Truncated`]) names this field.
    pub reasoning_budget: u32,
    /// Send `temperature` (reasoning models reject anything but the default).
    pub supports_temperature: bool,
    /// Ask for `logprobs` (otherwise selection falls back to majority vote).
    pub supports_logprobs: bool,
    /// Send `n`; when false, `n` concurrent requests with `n = 1` are merged.
    pub supports_n: bool,
    /// Image parts are accepted (otherwise a request with an image is refused locally).
    pub supports_images: bool,
    /// `response_format: json_schema` is accepted (otherwise the schema is not sent).
    pub supports_json_schema: bool,
    /// Streamed answers (`stream: true`, server-sent events) are available; otherwise a
    /// streamed call sends an ordinary request and reports each whole text at the end.
    pub supports_stream: bool,
    /// A streamed request may ask for a final usage chunk (`stream_options:
    /// {include_usage: true}`); otherwise `stream_options` is not sent and a stream
    /// without usage reports zero tokens.
    pub supports_stream_usage: bool,
}

impl Default for Quirks {
    fn default() -> Self {
        Self {
            token_param: TokenParam::MaxTokens,
            reasoning_budget: 0,
            supports_temperature: true,
            supports_logprobs: true,
            supports_n: true,
            supports_images: true,
            supports_json_schema: true,
            supports_stream: true,
            supports_stream_usage: true,
        }
    }
}

/// Retry, timeout and rate-limit settings of a client.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClientSettings {
    /// Per-request timeout, milliseconds.
    pub timeout_ms: u64,
    /// Maximum HTTP attempts per request (first try included).
    pub max_attempts: u32,
    /// Maximum total time per call, retries and backoff included, milliseconds.
    pub max_total_ms: u64,
    /// First backoff, milliseconds; doubles each retry, with jitter.
    pub initial_backoff_ms: u64,
    /// Backoff ceiling, milliseconds.
    pub max_backoff_ms: u64,
    /// Maximum HTTP requests in flight at once.
    pub max_concurrency: usize,
    /// Optional requests-per-minute limit.
    pub requests_per_minute: Option<u32>,
    /// Optional tokens-per-minute limit (estimated: prompt chars / 4 + max tokens × n).
    pub tokens_per_minute: Option<u64>,
}

impl Default for ClientSettings {
    fn default() -> Self {
        Self {
            timeout_ms: 120_000,
            max_attempts: 5,
            max_total_ms: 600_000,
            initial_backoff_ms: 1_000,
            max_backoff_ms: 30_000,
            max_concurrency: 8,
            requests_per_minute: None,
            tokens_per_minute: None,
        }
    }
}

impl ClientSettings {
    /// Per-request timeout.
    pub fn timeout(&self) -> Duration {
        Duration::from_millis(self.timeout_ms)
    }
    /// Total time budget.
    pub fn max_total(&self) -> Duration {
        Duration::from_millis(self.max_total_ms)
    }
}

/// One model profile (a `[profiles.NAME]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    /// Model name sent to the endpoint.
    pub model: String,
    /// Endpoint base URL (ending in `/v1`); default `OPENAI_BASE_URL`, then OpenAI's.
    #[serde(default)]
    pub base_url: Option<String>,
    /// Environment variable holding the key; default `OPENAI_API_KEY`.
    #[serde(default)]
    pub api_key_env: Option<String>,
    /// Inline key (discouraged; never printed or serialised back).
    #[serde(default, skip_serializing)]
    pub api_key: Option<String>,
    /// Whether the endpoint needs a key (local servers usually do not).
    #[serde(default = "yes")]
    pub requires_key: bool,
    /// Dialect flags.
    #[serde(flatten)]
    pub quirks: Quirks,
    /// `reasoning_effort` for reasoning models.
    #[serde(default)]
    pub reasoning_effort: Option<String>,
    /// Extra top-level fields merged into every request body.
    #[serde(default)]
    pub extra_body: BTreeMap<String, serde_json::Value>,
    /// Overrides of the global client settings.
    #[serde(default)]
    pub client: Option<ClientSettings>,
    /// The endpoint serves a simulated model (`step sim serve`), not an LLM: its results
    /// are labelled as simulated, as the in-process `sim`'s are.
    #[serde(default)]
    pub simulated: bool,
}

fn yes() -> bool {
    true
}

/// Price of one model, USD per million tokens.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Price {
    /// USD per 1M input tokens.
    pub input_per_mtok: f64,
    /// USD per 1M output tokens.
    pub output_per_mtok: f64,
}

/// Prices by model name. Lookup is exact, then the longest key that prefixes the name
/// (so `gpt-4o` prices `gpt-4o-2024-08-06`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PriceTable(pub BTreeMap<String, Price>);

impl PriceTable {
    /// The price for `model`, if known.
    pub fn price(&self, model: &str) -> Option<Price> {
        if let Some(p) = self.0.get(model) {
            return Some(*p);
        }
        self.0
            .iter()
            .filter(|(k, _)| model.starts_with(k.as_str()))
            .max_by_key(|(k, _)| k.len())
            .map(|(_, p)| *p)
    }
}

/// The model part of `step.toml`. Unknown top-level tables (other layers') are ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepConfig {
    /// Profile used when none is named.
    #[serde(default)]
    pub default_profile: Option<String>,
    /// Client settings shared by all profiles.
    #[serde(default)]
    pub client: ClientSettings,
    /// Profiles by name.
    #[serde(default)]
    pub profiles: BTreeMap<String, Profile>,
    /// Prices by model name.
    #[serde(default)]
    pub prices: PriceTable,
    /// Where this was read from (`<built-in>` for the embedded copy).
    #[serde(skip)]
    pub source: String,
}

/// A profile with its endpoint and key resolved.
#[derive(Debug, Clone)]
pub struct ResolvedProfile {
    /// Profile name.
    pub name: String,
    /// Model name.
    pub model: String,
    /// Endpoint base URL without a trailing slash.
    pub base_url: String,
    /// The key, if any.
    pub api_key: Option<ApiKey>,
    /// Dialect flags.
    pub quirks: Quirks,
    /// `reasoning_effort`, if any.
    pub reasoning_effort: Option<String>,
    /// Extra body fields.
    pub extra_body: BTreeMap<String, serde_json::Value>,
    /// Effective client settings.
    pub client: ClientSettings,
    /// The endpoint serves a simulated model.
    pub simulated: bool,
}

impl StepConfig {
    /// Parses TOML text; `source` names it in errors. A leading byte-order mark is
    /// ignored. TOML's own error is a multi-line snippet; the message is its gist with
    /// the line and column, so the error stays one line.
    pub fn parse(text: &str, source: &str) -> Result<Self, LlmError> {
        let text = step_io::strip_bom(text);
        let mut cfg: StepConfig = toml::from_str(text).map_err(|e| {
            let what = e.message().trim().replace('\n', "; ");
            let message = match e.span() {
                Some(span) => {
                    let (line, column) = step_io::position(text.as_bytes(), span.start);
                    format!("line {line}, column {column}: {what}")
                }
                None => what,
            };
            LlmError::Config {
                path: source.to_owned(),
                message,
            }
        })?;
        cfg.source = source.to_owned();
        Ok(cfg)
    }

    /// Reads a file.
    pub fn load(path: &Path) -> Result<Self, LlmError> {
        let text =
            step_io::read_text(path, step_io::Kind::Config).map_err(|e| LlmError::Config {
                path: e.file,
                message: e.reason.to_string(),
            })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The embedded example configuration.
    pub fn builtin() -> Result<Self, LlmError> {
        Self::parse(BUILTIN_CONFIG, "<built-in>")
    }

    /// `explicit` if given; else `$STEP_CONFIG`; else `./step.toml` if present; else the
    /// built-in example.
    pub fn discover(explicit: Option<&Path>) -> Result<Self, LlmError> {
        if let Some(p) = explicit {
            return Self::load(p);
        }
        if let Some(p) = std::env::var_os("STEP_CONFIG") {
            return Self::load(&PathBuf::from(p));
        }
        let local = Path::new("step.toml");
        if local.is_file() {
            return Self::load(local);
        }
        Self::builtin()
    }

    /// Resolves a profile (`None` = the default profile) using `env` to read variables
    /// (pass [`process_env`] in binaries; tests pass a map so they never mutate the
    /// process environment).
    pub fn resolve(
        &self,
        name: Option<&str>,
        env: &dyn Fn(&str) -> Option<String>,
    ) -> Result<ResolvedProfile, LlmError> {
        let name = match name.or(self.default_profile.as_deref()) {
            Some(n) => n,
            None => {
                return Err(LlmError::NotConfigured {
                    what: format!("no profile named and no default_profile in {}", self.source),
                });
            }
        };
        let profile = self
            .profiles
            .get(name)
            .ok_or_else(|| LlmError::NotConfigured {
                what: format!(
                    "no profile {name:?} in {} (known: {})",
                    self.source,
                    self.profiles.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            })?;
        let base_url = profile
            .base_url
            .clone()
            .or_else(|| env("OPENAI_BASE_URL"))
            .unwrap_or_else(|| OPENAI_DEFAULT_BASE_URL.to_owned());
        let base_url = base_url.trim().trim_end_matches('/').to_owned();
        refuse_credentials_in_url(&base_url, name)?;
        if base_url.is_empty() {
            return Err(LlmError::NotConfigured {
                what: format!(
                    "profile {name:?} has an empty endpoint (base_url / OPENAI_BASE_URL)"
                ),
            });
        }
        let key_var = profile
            .api_key_env
            .clone()
            .unwrap_or_else(|| "OPENAI_API_KEY".to_owned());
        let api_key = profile
            .api_key
            .clone()
            .and_then(ApiKey::new)
            .or_else(|| env(&key_var).and_then(ApiKey::new));
        if api_key.is_none() && profile.requires_key {
            return Err(LlmError::NotConfigured {
                what: format!(
                    "no API key for profile {name:?}: set the environment variable {key_var} \
                     (or use a profile with requires_key = false for a local server)"
                ),
            });
        }
        Ok(ResolvedProfile {
            name: name.to_owned(),
            model: profile.model.clone(),
            base_url,
            api_key,
            quirks: profile.quirks.clone(),
            reasoning_effort: profile.reasoning_effort.clone(),
            extra_body: profile.extra_body.clone(),
            client: profile
                .client
                .clone()
                .unwrap_or_else(|| self.client.clone()),
            simulated: profile.simulated,
        })
    }
}

/// Refuses an endpoint URL with a user name or password in it (`https://user:key@host`).
/// The HTTP client would send them as a second, Basic `Authorization` header next to
/// the key's Bearer one, and the URL would carry the secret into every place an
/// endpoint is shown; keys belong in the profile's key variable.
pub(crate) fn refuse_credentials_in_url(base_url: &str, profile: &str) -> Result<(), LlmError> {
    let Ok(url) = reqwest::Url::parse(base_url) else {
        return Ok(());
    };
    if url.username().is_empty() && url.password().is_none() {
        return Ok(());
    }
    let mut shown = url.clone();
    let _ = shown.set_username("");
    let _ = shown.set_password(None);
    Err(LlmError::NotConfigured {
        what: format!(
            "the endpoint of profile {profile:?} has credentials in its URL ({}, user name \
             and password hidden here): remove them from base_url / OPENAI_BASE_URL and put \
             the key in the variable named by api_key_env (default OPENAI_API_KEY)",
            shown.as_str().trim_end_matches('/')
        ),
    })
}

/// Reads a variable from the process environment (empty counts as unset).
pub fn process_env(name: &str) -> Option<String> {
    std::env::var(name).ok().filter(|v| !v.trim().is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env_of(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let map: BTreeMap<String, String> = pairs
            .iter()
            .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
            .collect();
        move |k| map.get(k).cloned()
    }

    #[test]
    fn builtin_config_parses_with_all_profiles() {
        let cfg = StepConfig::builtin().unwrap();
        for name in [
            "gpt-4o",
            "gpt-4.1",
            "gpt-4o-mini",
            "gpt-5.1",
            "gpt-5.2",
            "vllm-local",
            "llama-cpp",
            "ollama-local",
        ] {
            assert!(cfg.profiles.contains_key(name), "missing {name}");
        }
        // Every model of the paper's table has a price.
        for name in ["gpt-4o", "gpt-4o-mini", "gpt-4.1", "gpt-5.1", "gpt-5.2"] {
            let model = &cfg.profiles[name].model;
            let price = cfg.prices.price(model);
            assert!(
                price.is_some_and(|p| p.input_per_mtok > 0.0),
                "{name}: {model}"
            );
        }
        assert_ne!(
            cfg.prices.price("gpt-5.2"),
            cfg.prices.price("gpt-5.1"),
            "gpt-5.2 must not fall back to another model's price"
        );
        for name in ["gpt-5.1", "gpt-5.2"] {
            let g5 = &cfg.profiles[name];
            assert_eq!(g5.quirks.token_param, TokenParam::MaxCompletionTokens);
            // "none": no reasoning, and the only effort with logprobs (the paper's
            // max-logprob selection); room for reasoning all the same.
            assert_eq!(g5.reasoning_effort.as_deref(), Some("none"));
            assert!(g5.quirks.supports_logprobs && g5.quirks.supports_temperature);
            assert!(g5.quirks.reasoning_budget >= 1000, "{name}");
            // Profiles that say nothing about streaming stream, with usage.
            assert!(g5.quirks.supports_stream && g5.quirks.supports_stream_usage);
        }
        // Models that do not reason get no budget.
        assert_eq!(cfg.profiles["gpt-4o"].quirks.reasoning_budget, 0);
        let llama = &cfg.profiles["llama-cpp"];
        assert!(!llama.requires_key);
        assert_eq!(llama.client.as_ref().map(|c| c.max_concurrency), Some(1));
        assert!(cfg.prices.price(&llama.model).is_some());
        assert!(cfg.prices.price("gpt-4o-2024-08-06").is_some());
    }

    #[test]
    fn credentials_in_the_endpoint_are_refused_without_echoing_them() {
        let cfg = StepConfig::builtin().unwrap();
        let env = env_of(&[
            ("OPENAI_API_KEY", "sk-x"),
            ("OPENAI_BASE_URL", "https://me:s3cret@proxy.example/v1"),
        ]);
        let err = cfg.resolve(Some("gpt-4o"), &env).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("https://proxy.example/v1"), "{text}");
        assert!(!text.contains("s3cret") && !text.contains("me:"), "{text}");
        let token_only = env_of(&[
            ("OPENAI_API_KEY", "sk-x"),
            ("OPENAI_BASE_URL", "https://sk-abc@proxy.example/v1"),
        ]);
        assert!(cfg.resolve(Some("gpt-4o"), &token_only).is_err());
    }

    #[test]
    fn stream_quirks_parse_from_a_profile() {
        let cfg = StepConfig::parse(
            "[profiles.old]\nmodel = \"m\"\nsupports_stream = false\n\
             [profiles.no_usage]\nmodel = \"m\"\nsupports_stream_usage = false\n",
            "test",
        )
        .unwrap();
        let old = &cfg.profiles["old"].quirks;
        assert!(!old.supports_stream && old.supports_stream_usage);
        let no_usage = &cfg.profiles["no_usage"].quirks;
        assert!(no_usage.supports_stream && !no_usage.supports_stream_usage);
    }

    #[test]
    fn resolve_reads_env_and_reports_missing_key() {
        let cfg = StepConfig::builtin().unwrap();
        let err = cfg.resolve(Some("gpt-4o"), &env_of(&[])).unwrap_err();
        assert!(err.to_string().contains("OPENAI_API_KEY"), "{err}");
        let r = cfg
            .resolve(
                Some("gpt-4o"),
                &env_of(&[
                    ("OPENAI_API_KEY", "sk-x"),
                    ("OPENAI_BASE_URL", "http://h/v1/"),
                ]),
            )
            .unwrap();
        assert_eq!(r.base_url, "http://h/v1");
        assert!(!format!("{r:?}").contains("sk-x"));
        let local = cfg.resolve(Some("ollama-local"), &env_of(&[])).unwrap();
        assert!(local.api_key.is_none());
        assert!(!local.quirks.supports_n);
        assert_eq!(local.client.max_concurrency, 2, "per-profile client table");
        assert_eq!(r.client, cfg.client, "global client table");
        assert!(cfg.resolve(Some("nope"), &env_of(&[])).is_err());
    }

    #[test]
    fn price_prefix_lookup_prefers_longest() {
        let cfg = StepConfig::builtin().unwrap();
        let mini = cfg.prices.price("gpt-4o-mini-2024-07-18").unwrap();
        let full = cfg.prices.price("gpt-4o-2024-08-06").unwrap();
        assert!(mini.input_per_mtok < full.input_per_mtok);
        assert!(cfg.prices.price("unknown-model").is_none());
    }
}
