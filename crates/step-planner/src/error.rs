//! The one error type of the planner layer.

use step_llm::LlmError;

/// Why a model answer was rejected. Every variant keeps the raw model output.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParseError {
    /// The answer names no known task.
    #[error("{message}")]
    UnknownTask {
        /// What is wrong (names the known tasks).
        message: String,
        /// The raw model output.
        raw: String,
    },
    /// No JSON object could be found in the answer.
    #[error(
        "no JSON object found in the answer (expected the state as a JSON object, plain or in a ```json code fence)"
    )]
    NoJson {
        /// The raw model output.
        raw: String,
    },
    /// The JSON is not a valid state.
    #[error("{message}")]
    BadState {
        /// What is wrong (names the block and field).
        message: String,
        /// The raw model output.
        raw: String,
    },
    /// A line of the action list is not a step.
    #[error("{message}")]
    BadActions {
        /// What is wrong (names the line).
        message: String,
        /// The raw model output.
        raw: String,
    },
    /// The answer does not have the structure the query asked for (a fused or batched
    /// propagation answer, an option number).
    #[error("{message}")]
    BadFormat {
        /// What is wrong (names the step, the line or the expected range).
        message: String,
        /// The raw model output.
        raw: String,
    },
    /// The answer is empty where text was required.
    #[error("the answer is empty")]
    Empty {
        /// The raw model output.
        raw: String,
    },
}

impl ParseError {
    /// The raw model output the error is about.
    pub fn raw(&self) -> &str {
        match self {
            Self::UnknownTask { raw, .. }
            | Self::NoJson { raw }
            | Self::BadState { raw, .. }
            | Self::BadActions { raw, .. }
            | Self::BadFormat { raw, .. }
            | Self::Empty { raw } => raw,
        }
    }
}

/// Errors of the planner layer.
#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    /// A model answer was rejected (after all re-asks).
    #[error("stage {stage}: {source}")]
    Parse {
        /// The stage.
        stage: String,
        /// The validation error (keeps the raw output).
        #[source]
        source: ParseError,
    },
    /// The model call failed.
    #[error("stage {stage}: {source}")]
    Model {
        /// The stage.
        stage: String,
        /// The model-layer error.
        #[source]
        source: LlmError,
    },
    /// A prompt template could not be loaded or rendered.
    #[error("prompt template {name}: {message}")]
    Template {
        /// The template's file name.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// The hand-over image is not one complete PNG within the image caps.
    #[error("the hand-over image is refused: {reason} ({len} bytes, starting {head})")]
    BadImage {
        /// Why (from `step_io::decode_png`: not a PNG, truncated, corrupt, too large).
        reason: String,
        /// Its length.
        len: usize,
        /// Its first bytes, hex.
        head: String,
    },
    /// The method needs ground truth that the hand-over does not carry.
    #[error("{method} needs the ground truth of a dataset instance; this hand-over has none")]
    NoGroundTruth {
        /// The method asking.
        method: String,
    },
    /// The ground truth is unusable (unknown task, unsolvable state).
    #[error("ground truth: {message}")]
    BadGroundTruth {
        /// What is wrong.
        message: String,
    },
}
