//! The simulated model: deterministic per seed, refuses without ground truth, labelled,
//! and its error profile reaches the re-ask and failure paths.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::sync::Arc;

use common::*;
use step_llm::{ChatModel, ChatRequest, Message};
use step_planner::{PipelineConfig, SimModel, SimPayload, SimProfile};

fn sim(seed: u64, profile: SimProfile) -> Arc<dyn ChatModel> {
    Arc::new(SimModel::new(seed, profile, tasks()))
}

async fn run(seed: u64, task: &str, k: usize) -> String {
    let ts = tasks();
    let h = handover(&ts, task, k);
    let (p, _) = pipeline(sim(seed, SimProfile::default()), PipelineConfig::default());
    let r = p.run_step(&h).await.unwrap();
    assert_eq!(r.label, "simulated model");
    serde_json::to_string(&r).unwrap()
}

#[tokio::test]
async fn same_seed_same_result_different_seed_differs_somewhere() {
    let cases = [("Bridge", 3), ("Snake", 5), ("Frame", 2), ("Horse", 6)];
    let mut differs = false;
    for (task, k) in cases {
        let a = run(7, task, k).await;
        let b = run(7, task, k).await;
        assert_eq!(a, b, "{task}");
        if run(8, task, k).await != a {
            differs = true;
        }
    }
    assert!(
        differs,
        "seeds 7 and 8 gave identical results on every instance"
    );
}

#[tokio::test]
async fn a_perfect_profile_reaches_the_goal() {
    let ts = tasks();
    for task in ["Tuning fork", "Stacking", "Arch"] {
        let h = handover(&ts, task, 3);
        let (p, _) = pipeline(sim(1, SimProfile::perfect()), PipelineConfig::default());
        let r = p.run_step(&h).await.unwrap();
        assert!(r.failures.is_empty(), "{:?}", r.failures);
        assert_eq!(r.task.as_deref(), Some(task));
        assert_eq!(
            r.state.unwrap().blocks,
            h.ground_truth.as_ref().unwrap().state.blocks
        );
        assert_eq!(*r.d_t.last().unwrap(), 0, "{task}: {:?}", r.d_t);
        assert!(r.flags.is_empty());
        assert!(r.params.iter().all(Option::is_some));
    }
}

#[tokio::test]
async fn malformed_answers_are_reasked_then_recorded_as_failures() {
    let ts = tasks();
    let h = handover(&ts, "Bridge", 3);
    let profile = SimProfile {
        malformed: 1.0,
        ..SimProfile::perfect()
    };
    let (p, rec) = pipeline(sim(3, profile), PipelineConfig::default());
    let r = p.run_step(&h).await.unwrap();
    assert_eq!(r.task, None);
    assert_eq!(r.state, None);
    assert!(r.steps.is_empty());
    let stages: Vec<&str> = r.failures.iter().map(|f| f.stage.as_str()).collect();
    assert_eq!(stages, ["task_estimation", "block_regions"]);
    assert!(
        r.failures[0]
            .raw_output
            .as_deref()
            .unwrap()
            .contains("tower")
    );
    assert_eq!(counts(&rec)["task_estimation"], 2);
}

#[tokio::test]
async fn refuses_without_ground_truth() {
    let mut h = handover(&tasks(), "Bridge", 3);
    h.ground_truth = None;
    let (p, _) = pipeline(sim(1, SimProfile::default()), PipelineConfig::default());
    let r = p.run_step(&h).await.unwrap();
    assert!(r.task.is_none() && r.state.is_none());
    assert!(
        r.failures[0].error.contains("needs a dataset instance"),
        "{}",
        r.failures[0].error
    );
    // and a request with no payload at all
    let m = SimModel::new(1, SimProfile::default(), tasks());
    let e = m
        .chat(&ChatRequest::new(
            "task_estimation",
            vec![Message::user("hi")],
        ))
        .await
        .unwrap_err();
    assert!(e.to_string().contains("use a real model"), "{e}");
}

#[tokio::test]
async fn id_names_seed_and_profile_and_samples_carry_logprobs() {
    let ts = tasks();
    let a = SimModel::new(7, SimProfile::default(), Arc::clone(&ts));
    assert_eq!(a.id().model, "sim-seed7");
    let b = SimModel::new(7, SimProfile::perfect(), Arc::clone(&ts));
    assert!(b.id().model.starts_with("sim-seed7-p"), "{}", b.id().model);
    let h = handover(&ts, "Snake", 4);
    let req = ChatRequest::new("task_estimation", vec![Message::user("x")])
        .with_n(5)
        .with_payload(Arc::new(SimPayload::TaskEstimation {
            actions: h.actions.clone(),
            truth: h.ground_truth.clone(),
        }));
    let resp = a.chat(&req).await.unwrap();
    assert_eq!(resp.choices.len(), 5);
    assert!(resp.choices.iter().all(|c| c.total_logprob().is_some()));
    assert_eq!(resp, a.chat(&req).await.unwrap());
}

#[tokio::test]
async fn plan_snapshot_seed_7() {
    let ts = tasks();
    let h = handover(&ts, "Bridge", 3);
    let (p, rec) = pipeline(sim(7, SimProfile::default()), PipelineConfig::default());
    let r = p.run_step(&h).await.unwrap();
    insta::assert_json_snapshot!("sim_seed7_bridge_k3", r);
    let stages: Vec<String> = rec.snapshot().into_iter().map(|c| c.stage).collect();
    insta::assert_json_snapshot!("sim_seed7_bridge_k3_calls", counts_in_order(&stages));
}

fn counts_in_order(stages: &[String]) -> Vec<(String, usize)> {
    let mut out: Vec<(String, usize)> = Vec::new();
    for s in stages {
        match out.last_mut() {
            Some((last, n)) if last == s => *n += 1,
            _ => out.push((s.clone(), 1)),
        }
    }
    out
}

#[tokio::test]
async fn an_image_that_is_not_a_png_is_refused_before_any_call() {
    let mut h = handover(&tasks(), "Bridge", 3);
    h.image_png = b"GIF89a....".to_vec();
    let (p, rec) = pipeline(sim(1, SimProfile::default()), PipelineConfig::default());
    let e = p.run_step(&h).await.unwrap_err();
    assert!(e.to_string().contains("not a PNG"), "{e}");
    assert!(rec.is_empty());
}

#[tokio::test]
async fn behind_the_response_cache_a_rerun_is_identical_and_pays_nothing() {
    use step_llm::{CacheMode, CachedModel, ResponseCache};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cache.sqlite");
    let ts = tasks();
    let h = handover(&ts, "Frame", 4);
    let mut results = Vec::new();
    for _ in 0..2 {
        let cache = ResponseCache::open(&path).unwrap();
        let model = CachedModel::new(sim(5, SimProfile::default()), cache, CacheMode::Normal);
        let (p, rec) = pipeline(Arc::new(model), PipelineConfig::default());
        let r = p.run_step(&h).await.unwrap();
        assert_eq!(r.label, "simulated model");
        results.push((serde_json::to_string(&r).unwrap(), rec.snapshot()));
    }
    assert_eq!(results[0].0, results[1].0);
    assert!(results[0].1.iter().all(|c| !c.cache_hit));
    assert!(results[1].1.iter().all(|c| c.cache_hit));
    assert_eq!(results[0].1.len(), results[1].1.len());
}
