//! A latency model: a decorator that makes any [`ChatModel`] answer as slowly as a remote
//! endpoint would, so offline runs (the `sim` model, replays from the cache) measure the
//! *schedule* of a pipeline — how many calls sit on its critical path — rather than the
//! speed of a local function.
//!
//! After the inner model answers, [`LatencyModel`] sleeps
//!
//! ```text
//! scale × (base + per_output_token × output tokens per sample)
//! ```
//!
//! with `output tokens per sample = completion_tokens / samples returned` when
//! [`LatencyProfile::samples_in_parallel`] is set (the default: an endpoint decodes the
//! `n` samples of one request side by side, so a request with `n = 5` takes about as long
//! as one sample, not five), else the whole `completion_tokens`. A cache hit
//! (`cache_hit = true`) is not delayed: nothing would have been sent.
//!
//! The defaults ([`LatencyProfile::gpt_4o`]) approximate GPT-4o through the OpenAI API as
//! commonly measured by public latency trackers and users in 2024–2025: a time to first
//! token of roughly 0.5–0.8 s for short prompts (more with images) and an output rate of
//! roughly 80–100 tokens/s. We take `base = 650 ms` and `per_output_token = 11 ms`
//! (≈ 90 tokens/s). They are an approximation, not a measurement of any particular
//! account, region or day; to use your own, time a few real calls (`step model ping`
//! reports latency), fit `latency ≈ base + per_token × output tokens`, and build a
//! [`LatencyProfile`] with those two numbers. The input length is ignored: for the prompt
//! sizes of STEP prefill is a small part of the time to first token.
//!
//! The decorator does not change outputs: [`ChatModel::id`] and
//! [`ChatModel::request_body`] delegate to the inner model, so request hashes and cache
//! keys are those of the inner model, and the response is returned untouched. Place it
//! *inside* the [`crate::ModelRunner`] (the runner times the call it makes, so its
//! [`crate::CallRecord::latency_ms`] includes the delay) and *outside* a
//! [`crate::CachedModel`] (so hits stay instant).
//!
//! Under `tokio::time::pause()` the sleeps advance virtual time only, which makes the
//! durations exact and lets tests compare schedules without waiting.

use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;

use crate::error::LlmError;
use crate::model::ChatModel;
use crate::record::CallRecord;
use crate::types::{Capabilities, ChatRequest, ChatResponse, ModelId};

/// The numbers of a [`LatencyModel`]: fixed time per request plus time per output token.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyProfile {
    /// Fixed time per request (network, queueing, prefill: the time to first token).
    pub base: Duration,
    /// Decoding time per output token.
    pub per_output_token: Duration,
    /// Multiplies the whole delay (1.0: as configured; 0.01 for fast tests; 0.0: none).
    pub scale: f64,
    /// Samples of one request are decoded side by side (delay per sample, not per total).
    pub samples_in_parallel: bool,
}

impl LatencyProfile {
    /// GPT-4o through the OpenAI API, approximately: 650 ms to the first token, then
    /// 11 ms per output token (≈ 90 tokens/s), samples decoded in parallel. See the
    /// module documentation for the source of these numbers and how to set your own.
    pub const fn gpt_4o() -> Self {
        Self {
            base: Duration::from_millis(650),
            per_output_token: Duration::from_millis(11),
            scale: 1.0,
            samples_in_parallel: true,
        }
    }

    /// No delay at all (to measure local overhead through the same code path).
    pub const fn zero() -> Self {
        Self {
            base: Duration::ZERO,
            per_output_token: Duration::ZERO,
            scale: 0.0,
            samples_in_parallel: true,
        }
    }

    /// The same profile with the delay multiplied by `scale` (negative or NaN: 0).
    pub fn with_scale(mut self, scale: f64) -> Self {
        self.scale = if scale.is_finite() && scale > 0.0 {
            scale
        } else {
            0.0
        };
        self
    }

    /// The delay for a response with `completion_tokens` output tokens over `samples`
    /// returned samples.
    pub fn delay(&self, completion_tokens: u64, samples: usize) -> Duration {
        let per_sample = if self.samples_in_parallel && samples > 1 {
            // Rounded up: a request is as slow as its longest sample, at least.
            let s = u64::try_from(samples).unwrap_or(u64::MAX);
            completion_tokens.div_ceil(s)
        } else {
            completion_tokens
        };
        let tokens = u32::try_from(per_sample).unwrap_or(u32::MAX);
        let raw = self
            .base
            .saturating_add(self.per_output_token.saturating_mul(tokens));
        if self.scale <= 0.0 {
            return Duration::ZERO;
        }
        // In whole nanoseconds, rounded, so scaled delays are exact where they can be
        // (and Duration::mul_f64, which panics on overflow, is not needed).
        let nanos = (raw.as_nanos() as f64 * self.scale).round();
        if nanos.is_finite() && nanos < 1.0e18 {
            Duration::from_nanos(nanos as u64)
        } else {
            Duration::from_secs(1_000_000_000)
        }
    }
}

impl Default for LatencyProfile {
    fn default() -> Self {
        Self::gpt_4o()
    }
}

/// Any model, answering as slowly as a remote endpoint would (see the module docs).
pub struct LatencyModel {
    inner: Arc<dyn ChatModel>,
    profile: LatencyProfile,
}

impl LatencyModel {
    /// `inner` behind `profile`.
    pub fn new(inner: Arc<dyn ChatModel>, profile: LatencyProfile) -> Self {
        Self { inner, profile }
    }

    /// The profile.
    pub fn profile(&self) -> LatencyProfile {
        self.profile
    }

    /// The inner model.
    pub fn inner(&self) -> &Arc<dyn ChatModel> {
        &self.inner
    }
}

#[async_trait]
impl ChatModel for LatencyModel {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        let resp = self.inner.chat(req).await?;
        if !resp.cache_hit {
            let d = self
                .profile
                .delay(resp.usage.completion_tokens, resp.choices.len());
            if !d.is_zero() {
                tokio::time::sleep(d).await;
            }
        }
        Ok(resp)
    }

    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }

    fn id(&self) -> ModelId {
        self.inner.id()
    }

    fn request_body(&self, req: &ChatRequest) -> Result<serde_json::Value, LlmError> {
        self.inner.request_body(req)
    }
}

/// The number of calls on the longest chain of calls that ran one after another: the
/// most records whose `[start, start + latency]` intervals are pairwise disjoint
/// (touching ends allowed), found greedily by earliest end. For a pipeline whose
/// concurrent calls overlap, this approximates the calls on its critical path — the
/// round trips a faster model or network cannot hide. (Calls that merely happened one
/// after another without depending on each other count too; the records do not say.)
pub fn critical_path_calls(records: &[CallRecord]) -> usize {
    let mut spans: Vec<(u64, u64)> = records
        .iter()
        .map(|r| {
            (
                r.start_unix_ms,
                r.start_unix_ms.saturating_add(r.latency_ms),
            )
        })
        .collect();
    spans.sort_by_key(|&(start, end)| (end, start));
    let mut count = 0;
    let mut free_from = 0u64;
    for (start, end) in spans {
        if count == 0 || start >= free_from {
            count += 1;
            free_from = end;
        }
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delay_is_base_plus_tokens_per_sample_scaled() {
        let p = LatencyProfile::gpt_4o();
        assert_eq!(p.delay(0, 1), Duration::from_millis(650));
        assert_eq!(p.delay(100, 1), Duration::from_millis(650 + 1100));
        // five samples of 20 tokens decode side by side
        assert_eq!(p.delay(100, 5), Duration::from_millis(650 + 220));
        let serial = LatencyProfile {
            samples_in_parallel: false,
            ..p
        };
        assert_eq!(serial.delay(100, 5), Duration::from_millis(650 + 1100));
        assert_eq!(p.with_scale(0.5).delay(0, 1), Duration::from_millis(325));
        assert_eq!(p.with_scale(-1.0).delay(100, 1), Duration::ZERO);
        assert_eq!(p.with_scale(f64::NAN).delay(100, 1), Duration::ZERO);
        assert_eq!(LatencyProfile::zero().delay(1000, 1), Duration::ZERO);
    }
}
