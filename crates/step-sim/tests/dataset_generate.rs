//! Generated datasets: every instance replays, ends at the goal, records the right `Tp`;
//! tasks are balanced; the example pool is split by operator; same seed, same bytes.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // tests

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use step_sim::dataset::{Dataset, GenerateConfig, check, generate, recorded_possible_tasks};
use step_sim::geometry::to_abstract;
use step_world::{ArmMode, apply};

fn config(seed: u64, instances: usize, images: bool) -> GenerateConfig {
    GenerateConfig {
        seed,
        instances,
        images,
        ..GenerateConfig::default()
    }
}

fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn every_generated_instance_replays_to_the_goal_with_the_recorded_tp() {
    for seed in [0u64, 1, 7, 12345] {
        let tmp = tempfile::tempdir().unwrap();
        let summary = generate(&config(seed, 60, false), tmp.path(), false).unwrap();
        assert_eq!(summary.instances, 60);
        let ds = Dataset::load(tmp.path()).unwrap();
        assert_eq!(ds.instances.len(), 60);
        let mut errors = 0;
        for inst in &ds.instances {
            let task = ds.tasks.get(&inst.task).unwrap();
            assert!(inst.len() >= 3, "{}: {} steps", inst.id, inst.len());
            assert_eq!(inst.states.len(), inst.len() + 1);
            let s0 = inst.state(0).unwrap();
            assert!(
                s0.iter().all(|(_, b)| b.is_neutral()),
                "{}: S_0 is a start layout",
                inst.id
            );
            assert_eq!(s0.arms.left, ArmMode::Free);
            let mut s = *s0;
            for k in 1..=inst.len() {
                s = apply(&s, inst.action(k).unwrap(), &inst.params[k - 1])
                    .unwrap_or_else(|e| panic!("{} step {k}: {e}", inst.id));
                assert_eq!(&s, inst.state(k).unwrap(), "{} step {k}", inst.id);
            }
            assert_eq!(task.distance(&s), 0, "{} ends at its goal", inst.id);
            for (k, st) in inst.states.iter().enumerate() {
                let tp = inst.possible_tasks_at(k).unwrap();
                assert_eq!(
                    tp,
                    recorded_possible_tasks(&ds.tasks, st, &inst.task).as_slice()
                );
                // The strict rule's tasks, plus the instance's own.
                let strict = ds.tasks.possible_tasks(st);
                assert!(tp.contains(&inst.task), "{} step {k}", inst.id);
                assert!(strict.iter().all(|t| tp.iter().any(|x| x == t)));
                assert!(tp.len() <= strict.len() + 1);
                let layout = inst.poses[k].as_ref().unwrap();
                assert_eq!(to_abstract(layout, st.arms).unwrap().blocks, st.blocks);
            }
            assert!(inst.images.is_empty());
            errors += inst.operator_errors.unwrap();
        }
        assert!(errors > 0, "operators make errors");
        let report = check(tmp.path()).unwrap();
        assert!(report.ok(), "{:?}", report.problems);
        assert_eq!(report.instances, 60);
    }
}

#[test]
fn tasks_are_balanced_and_the_example_pool_is_split_by_operator() {
    let tmp = tempfile::tempdir().unwrap();
    generate(&config(3, 61, false), tmp.path(), false).unwrap();
    let ds = Dataset::load(tmp.path()).unwrap();
    let counts: Vec<usize> = ds
        .tasks
        .tasks
        .iter()
        .map(|t| ds.instances.iter().filter(|i| i.task == t.name).count())
        .collect();
    assert_eq!(counts.iter().sum::<usize>(), 61);
    let (lo, hi) = (counts.iter().min().unwrap(), counts.iter().max().unwrap());
    assert!(hi - lo <= 1, "{counts:?}");
    assert_eq!(
        ds.meta
            .tasks
            .iter()
            .map(|t| t.instances)
            .collect::<Vec<_>>(),
        counts
    );

    assert_eq!(
        ds.meta.example_pool.operators,
        ["op00", "op01", "op02", "op03"]
    );
    let pool: Vec<_> = ds.example_pool().collect();
    let eval: Vec<_> = ds.evaluated().collect();
    assert_eq!(pool.len() + eval.len(), 61);
    assert!(!pool.is_empty() && !eval.is_empty());
    assert!(
        pool.iter()
            .all(|i| ["op00", "op01", "op02", "op03"].contains(&i.operator.as_str()))
    );
    assert!(
        eval.iter()
            .all(|i| !ds.meta.example_pool.operators.contains(&i.operator))
    );
    assert_eq!(ds.meta.operators.len(), 19);
    assert!(ds.meta.operators.iter().all(|o| o.style.is_some()));
    assert_eq!(
        ds.meta.generator.as_ref().unwrap().version,
        env!("CARGO_PKG_VERSION")
    );
}

#[test]
fn same_seed_same_bytes_with_images_and_another_seed_differs() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let c = tempfile::tempdir().unwrap();
    let s = generate(&config(42, 16, true), a.path(), false).unwrap();
    generate(&config(42, 16, true), b.path(), false).unwrap();
    generate(&config(43, 16, true), c.path(), false).unwrap();
    let fa = files(a.path());
    let fb = files(b.path());
    assert_eq!(fa.len(), 2 + s.images);
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (path, bytes) in &fa {
        assert!(fb[path] == *bytes, "{} differs", path.display());
    }
    let fc = files(c.path());
    assert_ne!(
        fa[Path::new("instances.jsonl")],
        fc[Path::new("instances.jsonl")]
    );

    // The images are the recorded size and named as documented.
    let ds = Dataset::load(a.path()).unwrap();
    let inst = &ds.instances[5];
    assert_eq!(inst.id, "0005");
    assert_eq!(inst.images.len(), inst.states.len());
    assert_eq!(inst.image(2), Some("images/0005/2.png"));
    assert!(ds.image_path(inst, 2).unwrap().is_file());
    let report = check(a.path()).unwrap();
    assert!(report.ok(), "{:?}", report.problems);
    assert_eq!(report.images, s.images);

    // Generating again into a dataset directory replaces it; into a foreign one refuses.
    generate(&config(42, 4, false), a.path(), false).unwrap();
    assert!(!a.path().join("images").exists());
    let foreign = tempfile::tempdir().unwrap();
    std::fs::write(foreign.path().join("notes.txt"), "mine").unwrap();
    let e = generate(&config(42, 4, false), foreign.path(), false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a dataset"), "{e}");
}

#[test]
fn bad_configs_are_errors_naming_the_setting() {
    let tmp = tempfile::tempdir().unwrap();
    let e = generate(
        &GenerateConfig {
            instances: 0,
            ..config(0, 1, false)
        },
        tmp.path(),
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("instances"), "{e}");
    let e = generate(
        &GenerateConfig {
            operators: 4,
            example_operators: 4,
            ..config(0, 4, false)
        },
        tmp.path(),
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("example_operators"), "{e}");
}
