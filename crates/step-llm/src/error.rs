//! The one error type of the model layer.
//!
//! Every variant carries what a user needs to act on it (the endpoint, the HTTP status,
//! how many attempts were made, the raw body when it could not be parsed) and never the
//! API key: texts that come from outside (response bodies, transport messages) pass
//! through [`crate::secret::redact`] before they are stored in an error.

/// Errors of the model layer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LlmError {
    /// Something needed to reach a model is missing (profile, endpoint, API key).
    #[error("model not configured: {what}")]
    NotConfigured {
        /// What is missing and how to provide it.
        what: String,
    },
    /// The configuration file could not be read or is invalid.
    #[error("invalid model configuration {path}: {message}")]
    Config {
        /// The file (or `<built-in>`).
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The endpoint answered with a non-success HTTP status (after retries if retryable).
    #[error("HTTP {status} from {endpoint} after {attempts} attempt(s): {body}")]
    Http {
        /// The endpoint URL (no credentials).
        endpoint: String,
        /// HTTP status code.
        status: u16,
        /// HTTP attempts made.
        attempts: u32,
        /// Response body (truncated, redacted).
        body: String,
    },
    /// No answer within the per-request timeout, on every attempt.
    #[error("timeout from {endpoint} after {attempts} attempt(s) ({elapsed_ms} ms in total)")]
    Timeout {
        /// The endpoint URL.
        endpoint: String,
        /// HTTP attempts made.
        attempts: u32,
        /// Total time spent, including backoff.
        elapsed_ms: u64,
    },
    /// The connection failed or was cut before a full response arrived.
    #[error("connection to {endpoint} failed after {attempts} attempt(s): {message}")]
    Connection {
        /// The endpoint URL.
        endpoint: String,
        /// HTTP attempts made.
        attempts: u32,
        /// Transport error text (redacted).
        message: String,
    },
    /// The retry budget (total time) ran out before another attempt could be made.
    #[error("gave up on {endpoint} after {attempts} attempt(s) and {elapsed_ms} ms: {last_error}")]
    RetryBudgetExhausted {
        /// The endpoint URL.
        endpoint: String,
        /// HTTP attempts made.
        attempts: u32,
        /// Total time spent.
        elapsed_ms: u64,
        /// The last error seen.
        last_error: String,
    },
    /// A 2xx response whose body is not the expected JSON. Not retried: the raw body is kept.
    #[error("unparseable response from {endpoint} ({message}); raw body: {raw}")]
    Parse {
        /// The endpoint URL.
        endpoint: String,
        /// HTTP attempts made.
        attempts: u32,
        /// The deserialisation error.
        message: String,
        /// The raw body (truncated, redacted).
        raw: String,
    },
    /// The model cannot do what the request asks (e.g. an image for a text-only model).
    #[error("model {model} does not support {what}")]
    Unsupported {
        /// The model name.
        model: String,
        /// The missing capability.
        what: String,
    },
    /// A response had no choices to select from.
    #[error("no choices in the response of {model}")]
    NoChoices {
        /// The model name.
        model: String,
    },
    /// The response cache or the call-record database failed.
    #[error("database error ({context}): {message}")]
    Database {
        /// What was being done.
        context: String,
        /// The SQLite error text.
        message: String,
    },
    /// A request could not be serialised.
    #[error("could not serialise the request: {message}")]
    Serialize {
        /// The error text.
        message: String,
    },
    /// A [`crate::ScriptedModel`] had no reply for a request (test fakes only).
    #[error("scripted model has no reply for stage {stage:?}")]
    Script {
        /// The request's stage label.
        stage: String,
    },
}

impl LlmError {
    /// HTTP attempts made before this error, when that is known.
    pub fn attempts(&self) -> Option<u32> {
        match self {
            Self::Http { attempts, .. }
            | Self::Timeout { attempts, .. }
            | Self::Connection { attempts, .. }
            | Self::RetryBudgetExhausted { attempts, .. }
            | Self::Parse { attempts, .. } => Some(*attempts),
            _ => None,
        }
    }

    pub(crate) fn db(context: &str, err: impl std::fmt::Display) -> Self {
        Self::Database {
            context: context.to_owned(),
            message: err.to_string(),
        }
    }
}
