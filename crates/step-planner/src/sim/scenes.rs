//! How the simulated model sees: a scene index from the SHA-256 of an image's bytes to
//! the state it was rendered from.
//!
//! A real multi-modal model turns pixels into beliefs; the simulated one recognises an
//! image it has seen rendered and recalls the state behind it, then misperceives it with
//! its error profile. The index is built from a dataset (every image `I_i` of every
//! instance, mapped to `S_i`) by the layer that reads datasets; it knows nothing of which
//! hand-over is being planned, what task an instance was recorded for or what happens
//! after an image. An image it does not hold is one the model cannot see. It holds the
//! states of one scenario (the block world unless said otherwise).

use std::collections::HashMap;
use std::fmt;

use sha2::{Digest, Sha256};
use step_scenario::{Blocks, Scenario};

/// The key of an image: SHA-256 of its bytes, exactly as sent.
pub fn scene_key(png: &[u8]) -> [u8; 32] {
    Sha256::digest(png).into()
}

/// Image hash → the state it shows.
pub struct SceneIndex<S: Scenario = Blocks> {
    scenes: HashMap<[u8; 32], S::State>,
    /// Images inserted twice with different states (the first state is kept).
    conflicts: usize,
}

impl<S: Scenario> fmt::Debug for SceneIndex<S> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SceneIndex")
            .field("scenes", &self.scenes)
            .field("conflicts", &self.conflicts)
            .finish()
    }
}

impl<S: Scenario> Clone for SceneIndex<S> {
    fn clone(&self) -> Self {
        Self {
            scenes: self.scenes.clone(),
            conflicts: self.conflicts,
        }
    }
}

impl<S: Scenario> Default for SceneIndex<S> {
    fn default() -> Self {
        Self {
            scenes: HashMap::new(),
            conflicts: 0,
        }
    }
}

impl<S: Scenario> PartialEq for SceneIndex<S> {
    fn eq(&self, other: &Self) -> bool {
        self.scenes == other.scenes && self.conflicts == other.conflicts
    }
}

impl SceneIndex {
    /// An empty index of block-world images: a model that sees nothing
    /// ([`SceneIndex::default`] for another scenario).
    pub fn new() -> Self {
        Self::default()
    }

    /// The key of an image ([`scene_key`]).
    pub fn key(png: &[u8]) -> [u8; 32] {
        scene_key(png)
    }
}

impl<S: Scenario> SceneIndex<S> {
    /// Remembers that `png` shows `state`. An image already known with another state
    /// keeps its first state and is counted in [`Self::conflicts`].
    pub fn insert(&mut self, png: &[u8], state: S::State) {
        self.insert_key(scene_key(png), state);
    }

    /// [`Self::insert`] by key.
    pub fn insert_key(&mut self, key: [u8; 32], state: S::State) {
        match self.scenes.get(&key) {
            Some(known) if *known != state => self.conflicts += 1,
            Some(_) => {}
            None => {
                self.scenes.insert(key, state);
            }
        }
    }

    /// The state `png` shows, if the index holds the image.
    pub fn get(&self, png: &[u8]) -> Option<&S::State> {
        self.scenes.get(&scene_key(png))
    }

    /// Images held.
    pub fn len(&self) -> usize {
        self.scenes.len()
    }

    /// Whether the index holds no image.
    pub fn is_empty(&self) -> bool {
        self.scenes.is_empty()
    }

    /// Images that were inserted with two different states.
    pub fn conflicts(&self) -> usize {
        self.conflicts
    }
}
