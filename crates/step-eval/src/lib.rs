//! # step-eval: the evaluation of STEP (paper §IV)
//!
//! * [`handover`] — cut a recorded instance at `x` % completion into a hand-over with its
//!   ground truth, and the dataset's example pool as in-context examples.

pub mod demo;
mod error;
pub mod handover;
pub mod metrics;
pub mod plot;
pub mod report;
pub mod run;

pub use error::EvalError;
pub use handover::{EXAMPLE_COMPLETION_PCT, cut, example_pool, hand_over};
