//! Regenerates the pictures of `docs/DATASET.md`: each task's goal and one start layout.
//! Run with `cargo test -p step-sim --test dataset_docs_images -- --ignored`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // tests

use std::path::PathBuf;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use step_sim::dataset::instance_seed;
use step_sim::geometry::random_start;
use step_sim::render::{RenderOptions, render_png, render_state_png};
use step_world::{Arms, TaskSet};

fn slug(name: &str) -> String {
    name.to_ascii_lowercase().replace(' ', "-")
}

#[test]
#[ignore = "writes docs/images; run on purpose"]
fn regenerate_docs_images() {
    let docs = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/images");
    std::fs::create_dir_all(&docs).unwrap();
    let opts = RenderOptions::default();
    for t in &TaskSet::builtin().unwrap().tasks {
        let png = render_state_png(&t.goal, &opts).unwrap();
        std::fs::write(docs.join(format!("goal-{}.png", slug(&t.name))), png).unwrap();
    }
    // The start layout of instance 0000 of the default dataset (seed 0, first attempt).
    let mut geo = ChaCha8Rng::seed_from_u64(instance_seed(0, 0, 0));
    geo.set_stream(1);
    let start = random_start(&mut geo).quantized();
    let png = render_png(&start, Arms::default(), &opts).unwrap();
    std::fs::write(docs.join("start-0000.png"), png).unwrap();
}

/// The Blocksworld scenario's goals as the `stacks` renderer draws them
/// (`docs/images/bw-goal-*.png`), for `docs/DATASET.md`'s "A PDDL scenario's dataset".
#[test]
#[ignore = "writes docs/images; run on purpose"]
fn regenerate_blocksworld_images() {
    let docs = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/images");
    std::fs::create_dir_all(&docs).unwrap();
    let scn = step_pddl::PddlScenario::find("blocksworld").unwrap();
    let renderer = step_sim::dataset::pddl::renderer(&scn).unwrap();
    let boxes = step_sim::dataset::pddl::boxes(&scn, &renderer).unwrap();
    let opts = RenderOptions::default();
    for t in &scn.tasks.tasks {
        let png = renderer
            .render_png(&scn.view.to_json(&t.goal, false), &boxes, &opts)
            .unwrap();
        std::fs::write(docs.join(format!("bw-goal-{}.png", slug(&t.name))), png).unwrap();
    }
}
