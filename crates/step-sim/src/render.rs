//! Renderer (in progress).
