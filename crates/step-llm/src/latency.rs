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
//!
//! # Streaming
//!
//! [`ChatModel::chat_stream`] emulates an endpoint that streams: it asks the inner model
//! ([`ChatModel::chat`]; simulated models answer at once), then releases each sample's
//! text over the same delay, token by token. Each sample is given a number of output
//! tokens consistent with the delay above — `T = ⌈completion_tokens / samples⌉` for the
//! longest sample when samples decode in parallel, shorter samples proportionally
//! fewer (`round(T × chars / longest chars)`, at least one), or, decoding one after
//! another, `completion_tokens` shared in proportion to length (largest remainders) —
//! and the text of a sample with `T_i` tokens is cut at characters (never inside one):
//! character `c` of `L_i` is out with token `⌈c × T_i / L_i⌉`. Token `k` of sample `i`
//! is available at
//!
//! ```text
//! scale × (base + per_output_token × (offset_i + k))
//! ```
//!
//! after the inner model answered, where `offset_i` is 0 in parallel and the tokens of
//! samples `0..i` otherwise; characters that share an instant go out as one delta. The
//! sleeps go to deadlines measured from that one instant (`sleep_until`), so no rounding
//! accumulates, and the response is returned at exactly the instant [`ChatModel::chat`]
//! would have returned it (the last token of the longest sample, or of the last sample).
//! A response with no `completion_tokens` has all its text at `scale × base`. A cache
//! hit streams each whole text at once, without delay.

use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;

use crate::error::LlmError;
use crate::model::{ChatModel, Delta, DeltaSink, emit_whole};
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
        self.token_instant(per_sample)
    }

    /// How long after the request the output token number `tokens` of a sample is out:
    /// `scale × (base + per_output_token × tokens)` (0 tokens: the time to first token).
    /// [`Self::delay`] is this at the last token; streamed deltas are scheduled by it.
    pub fn token_instant(&self, tokens: u64) -> Duration {
        let tokens = u32::try_from(tokens).unwrap_or(u32::MAX);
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

    async fn chat_stream(
        &self,
        req: &ChatRequest,
        sink: DeltaSink<'_>,
    ) -> Result<ChatResponse, LlmError> {
        let resp = self.inner.chat(req).await?;
        if resp.cache_hit {
            emit_whole(&resp, sink);
            return Ok(resp);
        }
        // Deadlines are measured from the instant `chat` starts its one sleep, so the
        // response comes back at the same instant `chat` would return it.
        let start = tokio::time::Instant::now();
        let total = self
            .profile
            .delay(resp.usage.completion_tokens, resp.choices.len());
        let mut now = Duration::ZERO;
        for chunk in schedule(&self.profile, &resp) {
            if chunk.at > now {
                tokio::time::sleep_until(deadline(start, chunk.at)).await;
                now = chunk.at;
            }
            let text = resp
                .choices
                .get(chunk.sample)
                .and_then(|c| c.text.get(chunk.start..chunk.end))
                .unwrap_or_default();
            sink(Delta::Text {
                sample: chunk.sample,
                text,
            });
        }
        if total > now {
            tokio::time::sleep_until(deadline(start, total)).await;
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

/// `start + at`, or as far in the future as tokio's timer goes when that overflows.
fn deadline(start: tokio::time::Instant, at: Duration) -> tokio::time::Instant {
    start
        .checked_add(at)
        .or_else(|| start.checked_add(Duration::from_secs(86_400 * 365 * 30)))
        .unwrap_or(start)
}

/// One streamed piece of a sample: bytes `start..end` of its text, out at `at` after the
/// inner model answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Chunk {
    at: Duration,
    sample: usize,
    start: usize,
    end: usize,
}

/// The output tokens each sample is taken to have, given its length in characters, so
/// that the last token falls exactly at [`LatencyProfile::delay`] (see the module docs).
fn sample_tokens(profile: &LatencyProfile, completion_tokens: u64, chars: &[u64]) -> Vec<u64> {
    let samples = chars.len();
    if profile.samples_in_parallel && samples > 1 {
        // The longest sample takes the delay's ⌈tokens / samples⌉; the others decode at
        // the same rate and finish earlier.
        let per_sample = completion_tokens.div_ceil(u64::try_from(samples).unwrap_or(u64::MAX));
        let longest = chars.iter().copied().max().unwrap_or(0);
        chars
            .iter()
            .map(|&len| {
                if len == 0 || longest == 0 || per_sample == 0 {
                    return 0;
                }
                let scaled = (u128::from(per_sample) * u128::from(len) * 2 + u128::from(longest))
                    / (u128::from(longest) * 2);
                u64::try_from(scaled)
                    .unwrap_or(per_sample)
                    .clamp(1, per_sample)
            })
            .collect()
    } else {
        // One after another: the delay's `completion_tokens` shared in proportion to
        // length, by largest remainders (ties to the earlier sample), summing exactly.
        let total_chars: u128 = chars.iter().map(|&c| u128::from(c)).sum();
        if total_chars == 0 {
            return vec![0; samples];
        }
        let c = u128::from(completion_tokens);
        let mut tokens: Vec<u64> = Vec::with_capacity(samples);
        let mut remainders: Vec<(u128, usize)> = Vec::with_capacity(samples);
        for (i, &len) in chars.iter().enumerate() {
            let share = c * u128::from(len);
            tokens.push(u64::try_from(share / total_chars).unwrap_or(u64::MAX));
            remainders.push((share % total_chars, i));
        }
        let assigned: u128 = tokens.iter().map(|&t| u128::from(t)).sum();
        let mut left = c.saturating_sub(assigned);
        remainders.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        for (_, i) in remainders {
            if left == 0 {
                break;
            }
            if let Some(t) = tokens.get_mut(i) {
                *t = t.saturating_add(1);
                left -= 1;
            }
        }
        tokens
    }
}

/// When each piece of each sample's text is out, in time order (ties by sample), with
/// pieces of one sample that share an instant merged.
fn schedule(profile: &LatencyProfile, resp: &ChatResponse) -> Vec<Chunk> {
    let chars: Vec<u64> = resp
        .choices
        .iter()
        .map(|c| u64::try_from(c.text.chars().count()).unwrap_or(u64::MAX))
        .collect();
    let tokens = sample_tokens(profile, resp.usage.completion_tokens, &chars);
    let serial = !(profile.samples_in_parallel && resp.choices.len() > 1);
    let mut chunks: Vec<Chunk> = Vec::new();
    let mut offset = 0u64;
    for (sample, choice) in resp.choices.iter().enumerate() {
        let t = tokens.get(sample).copied().unwrap_or(0);
        let len = u128::from(chars.get(sample).copied().unwrap_or(0));
        // Byte offsets where characters 1..=len end.
        let ends = choice
            .text
            .char_indices()
            .skip(1)
            .map(|(b, _)| b)
            .chain(std::iter::once(choice.text.len()));
        let mut start = 0usize;
        for (c, end) in (1u128..).zip(ends).filter(|_| len > 0) {
            // Character c is out with token ⌈c × t / len⌉ (with no tokens: at once).
            let k = u64::try_from((c * u128::from(t)).div_ceil(len)).unwrap_or(u64::MAX);
            let at = profile.token_instant(offset.saturating_add(k));
            match chunks.last_mut() {
                Some(last) if last.sample == sample && last.at == at && last.end == start => {
                    last.end = end;
                }
                _ => chunks.push(Chunk {
                    at,
                    sample,
                    start,
                    end,
                }),
            }
            start = end;
        }
        if serial {
            offset = offset.saturating_add(t);
        }
    }
    // Stable: within an instant, samples in order, each sample's pieces in order.
    chunks.sort_by_key(|c| (c.at, c.sample));
    chunks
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

    fn response(texts: &[&str], completion_tokens: u64) -> ChatResponse {
        let mut r = ChatResponse::from_choices(
            texts
                .iter()
                .map(|t| crate::types::Choice::text(*t))
                .collect(),
        );
        r.usage.completion_tokens = completion_tokens;
        r
    }

    #[test]
    fn sample_tokens_end_at_the_delay() {
        let p = LatencyProfile::gpt_4o();
        // In parallel the longest sample has ⌈C / samples⌉, the others proportionally
        // fewer but at least one; empty samples none.
        assert_eq!(sample_tokens(&p, 100, &[10, 40, 20, 0]), vec![6, 25, 13, 0]);
        assert_eq!(sample_tokens(&p, 3, &[1, 1000, 0]), vec![1, 1, 0]);
        assert_eq!(sample_tokens(&p, 0, &[5, 5]), vec![0, 0]);
        // One sample, or one after another: all of C, shared by largest remainders.
        assert_eq!(sample_tokens(&p, 17, &[3]), vec![17]);
        let serial = LatencyProfile {
            samples_in_parallel: false,
            ..p
        };
        let t = sample_tokens(&serial, 10, &[1, 1, 1]);
        assert_eq!(t, vec![4, 3, 3]);
        assert_eq!(sample_tokens(&serial, 7, &[0, 0]), vec![0, 0]);
        let t = sample_tokens(&serial, 1001, &[7, 13, 0, 29]);
        assert_eq!(t.iter().sum::<u64>(), 1001);
        assert_eq!(t[2], 0);
    }

    #[test]
    fn schedule_covers_every_byte_once_in_time_order_up_to_the_delay() {
        for (profile, texts, tokens) in [
            (LatencyProfile::gpt_4o(), vec!["a→b→c\nd", "", "xyz"], 9),
            (
                LatencyProfile::gpt_4o().with_scale(0.37),
                vec!["hello world"],
                3,
            ),
            (
                LatencyProfile {
                    samples_in_parallel: false,
                    ..LatencyProfile::gpt_4o()
                },
                vec!["one\ntwo", "three", "🧱🧱"],
                11,
            ),
            (
                LatencyProfile::gpt_4o(),
                vec!["many tokens, few chars"],
                10_000,
            ),
        ] {
            let resp = response(&texts, tokens);
            let chunks = schedule(&profile, &resp);
            let delay = profile.delay(tokens, texts.len());
            assert!(
                chunks
                    .windows(2)
                    .all(|w| (w[0].at, w[0].sample) < (w[1].at, w[1].sample))
            );
            assert!(chunks.iter().all(|c| c.at <= delay && c.start < c.end));
            assert_eq!(chunks.last().map(|c| c.at), Some(delay), "{texts:?}");
            for (i, t) in texts.iter().enumerate() {
                let mut rebuilt = String::new();
                for c in chunks.iter().filter(|c| c.sample == i) {
                    rebuilt.push_str(&t[c.start..c.end]);
                }
                assert_eq!(rebuilt, *t);
            }
        }
    }
}
