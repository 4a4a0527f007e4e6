//! placeholder
pub mod operators;
pub mod geometry;
pub mod render;
pub mod dataset;
