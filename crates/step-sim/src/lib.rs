//! # step-sim: the simulated workstation and the synthetic dataset
//!
//! The paper's teleoperation dataset is not public; this layer makes one of the same
//! shape (SPEC §3) on top of the world rules:
//!
//! * [`geometry`] — block poses under the abstract state: geometric → abstract (exact) and
//!   canonical layouts for any abstract state;
//! * [`render`] — a software rasterizer drawing the camera's view as PNG;
//! * [`stacks`] — a generic renderer of labelled stacks on a table for PDDL stacking
//!   scenarios, and the choice of a scenario's renderer by name;
//! * [`operators`] — 19 simulated teleoperators with documented styles and real errors;
//! * [`generic_operators`] — the same operators for any PDDL scenario, planning with the
//!   generic engine, with the error styles that are generic;
//! * [`dataset`] — generate, load, check and summarise datasets (`docs/DATASET.md`), of the
//!   block world and ([`dataset::pddl`]) of any PDDL scenario;
//! * [`outdir`] — output directories and files built aside and renamed into place, so an
//!   interrupted command leaves nothing in the way of the next.
pub mod dataset;
pub mod generic_operators;
pub mod geometry;
pub mod operators;
pub mod outdir;
pub mod render;
pub mod stacks;
