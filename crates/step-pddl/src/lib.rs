//! # step-pddl: a generic engine from PDDL
//!
//! The world layer's second implementation of the world (beside `step-world`, the block
//! world in Rust): a scenario written as data. It reads a STRIPS domain and problem
//! ([`domain`]: `:typing`, `:negative-preconditions`, `:equality`), grounds them
//! ([`world`]: static atoms prune the grounding, states are bitsets of fluent atoms),
//! applies *steps* of one ground action per arm at once (non-interfering actions, the
//! parallel-plan semantics: [`World::apply_together`]), shows states as per-object
//! attributes through a declarative **state view** ([`view`]) and back, computes `d` and
//! the symmetry-invariant `d_T` through that view, and plans optimally over steps
//! ([`search`]: A* with `h_max`).
//!
//! **Scenario directories** ([`scenario`]): a folder with a manifest (`scenario.json`),
//! the domain, the problem (objects, static atoms, the default start), the state view,
//! the task file ([`tasks`]: named goals, validated, with `d_T` and `Tp`), prompts and a
//! renderer choice; found by name (every directory under `scenarios/` is embedded at
//! build time) or by path. [`schema`] gives a view's strict JSON Schema.
//!
//! Pure but for reading the files it is given (through `step-io`) and listing a prompts
//! folder; no async; depends on `serde`, `serde_json` (the view, task and manifest files
//! are JSON), `thiserror` and `step-io`.
//!
//! ## What is generic now, and what the scenario work still needs
//!
//! Generic and data-driven now: parsing and checking a domain and a problem; grounding;
//! `apply`, `outcomes` (the distinct next states of a step over all assistance
//! parameters, i.e. all bindings of the free parameters), `explain` (the arm and the
//! failing literals, or the interfering pair and the atom); the state's per-object
//! attributes and their reading back (with derived atoms); step texts and their parsing;
//! the values each attribute can take ([`StateView::attribute_values`]) and the strict
//! JSON Schema built from them ([`schema::state_schema`]); `d`, `d_T` over declared
//! interchangeable objects; an optimal planner for the oracle; a scenario folder and its
//! manifest ([`ScenarioDir`], [`PddlScenario`]); task files with their checks (legal,
//! reachable, distinct under the permutations, far enough from the start) and `Tp` from
//! declared neutral values ([`tasks`]). The block world's own export (`step domain pddl`)
//! with `scenarios/blocks/state_view.json` agrees with the native rules on every step of
//! the default dataset (`tests/blocks_crosscheck.rs`); `scenarios/blocksworld/` is the
//! second scenario, written only as data.
//!
//! Not yet (the scenario boundary's work, issue #15 items 1 and 4–6):
//! * a `Scenario` trait over both implementations (the planner, `sim` and evaluation
//!   still use the block types);
//! * hidden attributes recovered from the action history (the block world's
//!   `Arms::after`): here a state's hidden slots (the arms' modes) must be given, or are
//!   taken from the default start ([`PddlScenario::state_from_json`]);
//! * renderers other than the block world's, and prompt templates for a PDDL scenario
//!   (the manifest names them; their consumers come with the scenario boundary);
//! * error texts in the scenario's words ([`StateView::describe`] names atoms and ground
//!   actions, not `docs/RULES.md`'s preconditions).

pub mod domain;
mod error;
mod pattern;
pub mod scenario;
pub mod schema;
pub mod search;
pub mod sexpr;
pub mod tasks;
pub mod view;
pub mod world;

pub use domain::{Domain, Problem};
pub use error::PddlError;
pub use pattern::tokens;
pub use scenario::{
    Engine, Manifest, PddlScenario, Renderer, ScenarioDir, ScenarioError, Source, Starts,
};
pub use tasks::{PddlTask, PddlTaskSet};
pub use view::{ArmStep, Outcome, StateView, Step, StepRefusal, ViewGoal, ViewState};
pub use world::{ActionId, AtomId, Fact, ObjectId, Refusal, State, World};
