#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! Hand-overs and instance selection on a generated dataset.

use std::collections::BTreeSet;

use step_eval::handover::{give_truth, scene_index};
use step_eval::recorded::Recordings;
use step_eval::run::{EvalConfig, plan_units, select_instances};
use step_eval::{cut, example_pool, hand_over};
use step_scenario::Blocks;
use step_sim::dataset::{Dataset, GenerateConfig, generate};

fn make(dir: &std::path::Path, images: bool) -> Recordings<Blocks> {
    generate(
        &GenerateConfig {
            seed: 3,
            instances: 40,
            operators: 5,
            example_operators: 1,
            images,
            width: 64,
            height: 48,
        },
        dir,
        false,
    )
    .unwrap();
    Recordings::from_blocks(Dataset::load(dir).unwrap())
}

#[test]
fn hand_over_cuts_at_k_with_image_and_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = make(tmp.path(), true);
    let inst = ds.evaluated().next().unwrap();
    let n = inst.len();
    let k = cut(n, 50);
    let h = hand_over(&ds, inst, 50).unwrap();
    assert_eq!(h.actions, inst.history(k));
    assert_eq!(&h.image_png[..4], b"\x89PNG");
    assert_eq!(
        h.image_png,
        std::fs::read(ds.image_path(inst, k).unwrap()).unwrap()
    );
    // Nothing else of the instance is handed over unless asked for.
    assert_eq!(h.given_task, None);
    assert_eq!(h.given_state, None);
    let mut given = h.clone();
    give_truth(&mut given, inst, k, true, true);
    assert_eq!(given.given_task.as_deref(), Some(inst.task.as_str()));
    assert_eq!(given.given_state.as_ref(), inst.state(k));
    assert!(k < n);

    let pool = example_pool(&ds).unwrap();
    assert_eq!(pool.examples.len(), ds.example_pool().count());
    assert!(pool.examples.iter().all(|e| !e.image_png.is_empty()));

    // The scene index holds every image of the dataset with the state it shows.
    let scenes = scene_index(&ds).unwrap();
    let images: usize = ds.instances.iter().map(|i| i.states.len()).sum();
    assert!(scenes.len() <= images && scenes.len() > ds.instances.len());
    assert_eq!(scenes.get(&h.image_png), inst.state(k));

    // A missing image is an error naming the file.
    let path = ds.image_path(inst, k).unwrap();
    std::fs::remove_file(&path).unwrap();
    let err = hand_over(&ds, inst, 50).unwrap_err().to_string();
    assert!(err.contains(&path.display().to_string()), "{err}");
}

#[test]
fn a_dataset_without_images_is_refused_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = make(tmp.path(), false);
    let inst = ds.evaluated().next().unwrap();
    let err = hand_over(&ds, inst, 50).unwrap_err().to_string();
    assert!(err.contains("no images"), "{err}");
}

#[test]
fn a_seeded_sample_covers_every_task_in_file_order() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = make(tmp.path(), false);
    let a = select_instances(&ds, Some(10), 4);
    let b = select_instances(&ds, Some(10), 4);
    assert_eq!(a.len(), 10);
    assert_eq!(
        a.iter().map(|i| &i.id).collect::<Vec<_>>(),
        b.iter().map(|i| &i.id).collect::<Vec<_>>()
    );
    let tasks: BTreeSet<&str> = a.iter().map(|i| i.task.as_str()).collect();
    let all: BTreeSet<&str> = ds.evaluated().map(|i| i.task.as_str()).collect();
    assert_eq!(tasks, all, "every evaluated task is sampled");
    assert!(a.windows(2).all(|w| w[0].line < w[1].line));
    assert!(a.iter().all(|i| !ds.is_example(i)));

    // Units: baseline once, STEP per rollouts value, the oracle once.
    let config = EvalConfig {
        models: vec!["sim".into(), "oracle".into()],
        completions: vec![30, 70],
        rollouts: vec![1, 3],
        ..EvalConfig::new(tmp.path().into(), tmp.path().join("run"))
    };
    let units = plan_units(&config, &a[..2]);
    assert_eq!(units.len(), 2 * 2 * 3 + 2 * 2);
    assert_eq!(units[0].id, format!("sim/{}/30/baseline/r1", a[0].id));
    assert_eq!(units[2].id, format!("sim/{}/30/step/r3", a[0].id));
    assert!(units.iter().enumerate().all(|(i, u)| u.idx == i));
    let ids: BTreeSet<&str> = units.iter().map(|u| u.id.as_str()).collect();
    assert_eq!(ids.len(), units.len());
}
