//! # step-eval: the evaluation of STEP (paper §IV–V)
//!
//! The layer above the planner: it turns recorded instances into hand-overs, runs the
//! planners on them, executes their plans against the rules from the *true* state and
//! scores them, and writes the paper's tables.
//!
//! * [`recorded`] — the recorded instances of any scenario's dataset ([`recorded::Recordings`]),
//!   read with the scenario `--scenario` or the dataset's `dataset.json` names; the
//!   evaluation below is generic over the scenario, dispatched once by [`with_recordings!`].
//! * [`handover`] — cut an instance at `x` % completion (`k = round(x·n/100)`, clamped to
//!   `1..n−1`) into a [`step_planner::HandOver`]: `A_1..A_k` and `I_k`, nothing else (the
//!   truth stays here, for the scorer; the oracle and the ablations are handed the true
//!   task or state explicitly); the dataset's example pool as in-context examples; the
//!   scene index through which the simulated model sees the dataset's images.
//! * [`metrics`] — the executor (plan parameters when valid from the true state, else
//!   every reachable outcome with equal probability; the exact expectation, or seeded
//!   draws past a bound) and the
//!   metrics: executability, final-state error (relabeling-invariant and exact), LCS,
//!   task correctness, current-state error.
//! * [`run`] — `step eval`: units (instance × model × method × completion × rollouts) with
//!   bounded concurrency, each committed to `RUN/results.sqlite` as it finishes;
//!   resumable; `RUN/results.jsonl` rewritten in unit order. A unit whose model call
//!   failed is stored as pending and retried by the next run, never scored; `--max-cost`
//!   caps the recorded spend; Ctrl-C saves and stops.
//! * [`estimate`] — `step eval --dry-run`: calls, tokens and USD per model before a run,
//!   with the simulated model standing in for the answers.
//! * [`lock`] — one `step eval` per run directory (an advisory lock the OS releases when
//!   the holder dies).
//! * [`options`] — the one check of the numeric options every command shares
//!   (completion 1–99, rollouts, draws, instances, in flight, samples, `--sample`), with
//!   one message each.
//! * [`plan`] — the result JSON of one planned hand-over (`step plan --json`, `step serve`)
//!   and the options that shape it.
//! * [`report`] — `step report`: `report.md`, `report.json`, `report.html` and the
//!   [`plot`]s; every table names its model, and `sim` figures say "simulated model".
//! * [`storyboard`] — the ground-truth hand-over state beside the predicted states, as one
//!   PNG (`step plan --storyboard`, and a few units in `report.html`).
//! * [`demo`] — `step demo`: a small dataset, sim and oracle, the whole report offline.
//! * [`mod@bench`] — `step bench latency`: every schedule and mode behind the latency model,
//!   with each mode's plan quality.

pub mod bench;
pub mod demo;
mod error;
pub mod estimate;
pub mod handover;
pub mod lock;
pub mod metrics;
pub mod options;
pub mod plan;
pub mod plot;
pub mod recorded;
pub mod report;
pub mod run;
pub mod storyboard;

pub use error::EvalError;
pub use handover::{EXAMPLE_COMPLETION_PCT, cut, example_pool, hand_over};
pub use metrics::{UnitMetrics, execute, score};
pub use report::{Report, ReportFiles, write_report};
pub use run::{EvalConfig, RunSummary, Stop, Unit, run_eval, run_eval_until};
