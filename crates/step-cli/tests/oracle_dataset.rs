//! The oracle (ground truth + symbolic planner) reaches `d_T = 0` on every instance of a
//! generated dataset, at every completion, and its plan replays from the true `S_k`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;

use step_planner::{Method, Planner};
use step_sim::dataset::{Dataset, GenerateConfig, generate};
use step_world::{TaskSet, apply};

#[test]
fn oracle_reaches_the_goal_on_every_instance() {
    let tmp = tempfile::tempdir().unwrap();
    let config = GenerateConfig {
        seed: 11,
        instances: 24,
        width: 160,
        height: 120,
        ..GenerateConfig::default()
    };
    generate(&config, tmp.path(), false).unwrap();
    let ds = step_eval::recorded::Recordings::from_blocks(Dataset::load(tmp.path()).unwrap());
    let tasks = Arc::new(TaskSet::builtin().unwrap());
    let oracle = Planner::oracle(tasks.clone());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut plans = 0;
    for inst in &ds.instances {
        let task = tasks.get(&inst.task).unwrap();
        for pct in [30, 50, 70, 90] {
            let mut h = step_eval::hand_over(&ds, inst, pct).unwrap();
            let k = step_eval::cut(inst.len(), pct);
            step_eval::handover::give_truth(&mut h, inst, k, true, true);
            let r = rt.block_on(oracle.run(Method::Step, &h)).unwrap();
            assert!(
                r.failures.is_empty(),
                "{} {pct}%: {:?}",
                inst.id,
                r.failures
            );
            let mut s = *inst.state(k).unwrap();
            for (step, p) in r.steps.iter().zip(&r.params) {
                s = apply(&s, step, &p.unwrap())
                    .unwrap_or_else(|e| panic!("{} {pct}%: {step}: {e}", inst.id));
            }
            assert_eq!(task.distance(&s), 0, "{} at {pct}%", inst.id);
            assert_eq!(r.d_t.last().copied(), Some(0), "{} at {pct}%", inst.id);
            plans += 1;
        }
    }
    assert_eq!(plans, 24 * 4);
}
