#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
//! Where STEP's lead over the baseline comes from on the simulated model, measured (a
//! documented bench, not a test of behaviour; run it with
//! `cargo test --release -p step-eval --test sources_of_advantage -- --ignored --nocapture`,
//! see BENCHMARKS.md "The method on the truth-blind `sim`").
//!
//! On the demo's dataset and settings it evaluates the baseline and STEP, then scores
//! STEP's own plans again in two ablations made by the scorer, not the model: without
//! STEP's assistance parameters (each step's parameters taken uniformly among the
//! outcomes, as the baseline's are), and the first rollout's prediction untruncated (what
//! STEP's rollouts and truncation remove from the baseline's plan).

use step_eval::demo::{demo_dataset_config, demo_eval_config};
use step_eval::metrics::score_plan;
use step_eval::recorded::Recordings;
use step_eval::run::run_eval;
use step_eval::{UnitMetrics, cut};
use step_planner::PlanResult;
use step_scenario::Blocks;
use step_sim::dataset::{Dataset, generate};

#[derive(Default)]
struct Mean {
    n: f64,
    exec: f64,
    fe: f64,
}

impl Mean {
    fn add(&mut self, m: &UnitMetrics) {
        self.n += 1.0;
        self.exec += m.executability;
        self.fe += m.final_error;
    }
    fn show(&self, what: &str) {
        println!(
            "{what:<58} n {:>3}  exec {:>6.2} %  final error {:>5.2}",
            self.n,
            self.exec / self.n,
            self.fe / self.n
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement: run with --ignored --nocapture"]
async fn where_steps_lead_comes_from() {
    let tmp = tempfile::tempdir().unwrap();
    let ds_dir = tmp.path().join("dataset");
    generate(&demo_dataset_config(48), &ds_dir, false).unwrap();
    let mut config = demo_eval_config(ds_dir.clone(), tmp.path().join("run"), 4);
    config.models = vec!["sim".into()];
    config.rollouts = vec![3];
    run_eval(&config).await.unwrap();
    let ds = Recordings::from_blocks(Dataset::load(&ds_dir).unwrap());
    let b = Blocks::without_tasks();
    let text = std::fs::read_to_string(tmp.path().join("run/results.jsonl")).unwrap();
    let mut base = Mean::default();
    let mut step = Mean::default();
    let mut uniform = Mean::default();
    let mut untruncated = Mean::default();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let Ok(plan) = serde_json::from_value::<PlanResult>(v["plan"].clone()) else {
            continue;
        };
        let inst = ds.get(v["instance"].as_str().unwrap()).unwrap();
        let k = cut(
            inst.len(),
            u32::try_from(v["completion"].as_u64().unwrap()).unwrap(),
        );
        let id = v["id"].as_str().unwrap();
        let scored = score_plan(&b, inst, k, &plan, 0, id, 5).unwrap();
        if plan.method == "baseline" {
            base.add(&scored);
            continue;
        }
        step.add(&scored);
        let without = PlanResult {
            params: vec![None; plan.steps.len()],
            ..plan.clone()
        };
        uniform.add(&score_plan(&b, inst, k, &without, 0, id, 5).unwrap());
        if let Some(first) = plan.rollouts.first() {
            let whole = PlanResult {
                steps: first.predicted.clone(),
                params: vec![None; first.predicted.len()],
                ..plan.clone()
            };
            untruncated.add(&score_plan(&b, inst, k, &whole, 0, id, 5).unwrap());
        }
    }
    println!("simulated model, demo dataset (48 instances), 30/50/70/90 %, all units:");
    base.show("baseline");
    step.show("STEP (3 rollouts)");
    uniform.show("STEP's plans, parameters drawn as the baseline's");
    untruncated.show("STEP's first prediction untruncated, parameters drawn");
    assert!(step.n > 0.0 && base.n > 0.0);
}
