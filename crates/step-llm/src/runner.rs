//! The one entry point the pipeline calls: send, select, record.
//!
//! [`ModelRunner::run_streaming`] does the same while passing the model's text deltas on
//! to a sink as they are generated; the record and the selection are those of
//! [`ModelRunner::run_with`], made from the complete response.

use std::sync::Arc;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use crate::error::LlmError;
use crate::model::{ChatModel, DeltaSink, request_hash};
use crate::record::{CallRecord, Recorder};
use crate::select::{Selected, Selection, SelectionReason, trimmed};
use crate::types::{ChatRequest, ChatResponse};

/// The outcome of one recorded call.
#[derive(Debug, Clone)]
pub struct Completion {
    /// The chosen sample's text.
    pub text: String,
    /// Its index in `response.choices`.
    pub index: usize,
    /// Why it was chosen.
    pub reason: SelectionReason,
    /// The whole response (all samples).
    pub response: ChatResponse,
    /// The record that was pushed to the recorder.
    pub record: CallRecord,
}

/// A model plus a recorder plus a selection rule. Cheap to clone.
#[derive(Clone)]
pub struct ModelRunner {
    model: Arc<dyn ChatModel>,
    recorder: Recorder,
    selection: Selection,
}

impl ModelRunner {
    /// Builds a runner.
    pub fn new(model: Arc<dyn ChatModel>, recorder: Recorder, selection: Selection) -> Self {
        Self {
            model,
            recorder,
            selection,
        }
    }

    /// The model.
    pub fn model(&self) -> &Arc<dyn ChatModel> {
        &self.model
    }

    /// The recorder.
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }

    /// The selection rule.
    pub fn selection(&self) -> Selection {
        self.selection
    }

    /// Calls the model, selects a sample (majority vote on trimmed text), records.
    pub async fn run(&self, req: &ChatRequest) -> Result<Completion, LlmError> {
        self.run_with(req, &trimmed).await
    }

    /// Like [`Self::run`], with a caller-supplied normaliser for majority vote. A record
    /// is pushed for failures too (with the error text and zero tokens).
    pub async fn run_with(
        &self,
        req: &ChatRequest,
        normalise: &(dyn Fn(&str) -> Option<String> + Sync),
    ) -> Result<Completion, LlmError> {
        self.run_inner(req, normalise, None).await
    }

    /// Like [`Self::run_with`], but the model streams ([`ChatModel::chat_stream`]): each
    /// sample's text reaches `sink` as it is generated, while selection, timing and the
    /// pushed record are exactly those of [`Self::run_with`] (latency runs until the
    /// complete response is back).
    pub async fn run_streaming(
        &self,
        req: &ChatRequest,
        normalise: &(dyn Fn(&str) -> Option<String> + Sync),
        sink: DeltaSink<'_>,
    ) -> Result<Completion, LlmError> {
        self.run_inner(req, normalise, Some(sink)).await
    }

    /// The one implementation of a recorded call; `sink` says whether to stream.
    async fn run_inner(
        &self,
        req: &ChatRequest,
        normalise: &(dyn Fn(&str) -> Option<String> + Sync),
        sink: Option<DeltaSink<'_>>,
    ) -> Result<Completion, LlmError> {
        let id = self.model.id();
        let hash = request_hash(self.model.as_ref(), req)?;
        let start_unix_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
            .unwrap_or(0);
        let t0 = Instant::now();
        let result = match sink {
            Some(sink) => self.model.chat_stream(req, sink).await,
            None => self.model.chat(req).await,
        };
        let latency_ms = u64::try_from(t0.elapsed().as_millis()).unwrap_or(u64::MAX);
        let mut record = CallRecord {
            stage: req.stage.clone(),
            request_hash: hash,
            model: id.model.clone(),
            endpoint: id.endpoint.clone(),
            start_unix_ms,
            latency_ms,
            attempts: 0,
            retries: 0,
            tokens_in: 0,
            tokens_out: 0,
            cache_hit: false,
            n_requested: req.n,
            n_returned: 0,
            chosen_index: None,
            selection: None,
            error: None,
        };
        let outcome = result.and_then(|resp| {
            record.attempts = resp.attempts;
            record.retries = resp.attempts.saturating_sub(1);
            record.tokens_in = resp.usage.prompt_tokens;
            record.tokens_out = resp.usage.completion_tokens;
            record.cache_hit = resp.cache_hit;
            record.n_returned = u32::try_from(resp.choices.len()).unwrap_or(u32::MAX);
            let Selected { index, reason } = self
                .selection
                .select_with(&resp.choices, normalise)
                .map_err(|_| LlmError::NoChoices {
                model: id.model.clone(),
            })?;
            Ok((resp, index, reason))
        });
        match outcome {
            Ok((response, index, reason)) => {
                record.chosen_index = Some(index);
                record.selection = Some(reason.clone());
                self.recorder.push(record.clone());
                let text = response
                    .choices
                    .get(index)
                    .map(|c| c.text.clone())
                    .unwrap_or_default();
                Ok(Completion {
                    text,
                    index,
                    reason,
                    response,
                    record,
                })
            }
            Err(e) => {
                if let Some(a) = e.attempts() {
                    record.attempts = a;
                    record.retries = a.saturating_sub(1);
                }
                record.error = Some(e.to_string());
                self.recorder.push(record);
                Err(e)
            }
        }
    }
}
