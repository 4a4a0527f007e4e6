//! `hybrid` (STEP's perception + the symbolic planner) and `step-verified` (STEP with
//! every predicted step checked by the world rules, one corrective re-ask), and the
//! one-call state estimation option.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::sync::{Arc, Mutex};

use common::*;
use step_llm::{ChatModel, ChatRequest};
use step_planner::sim::read::{Asked, read};
use step_planner::{
    FailureKind, Method, PipelineConfig, SimModel, SimProfile, StateEstimation, stage,
};
use step_world::rules::explain;
use step_world::solver::{SolveOptions, solve};
use step_world::{StepAction, outcomes};

fn cfg() -> PipelineConfig {
    PipelineConfig {
        n: 1,
        ..PipelineConfig::default()
    }
}

/// The perception stages' requests, as sent (the stage label and the messages).
fn perception(requests: &[ChatRequest]) -> Vec<String> {
    let perceive = [
        stage::TASK_ESTIMATION,
        stage::BLOCK_REGIONS,
        stage::BLOCK_QUESTION,
        stage::STATE_FORMAT,
    ];
    let mut v: Vec<String> = requests
        .iter()
        .filter(|r| perceive.contains(&r.stage.as_str()))
        .map(|r| serde_json::to_string(r).unwrap())
        .collect();
    // Task and state estimation run concurrently: compare as a set.
    v.sort();
    v
}

#[tokio::test]
async fn hybrid_plans_optimally_from_the_estimated_state_with_step_s_perception() {
    let ts = tasks();
    let (h, truth) = case(&ts, "Bridge", 4);
    let (_, states) = sequence(&ts, "Bridge");
    let model = oracle_script(&truth, truth.remaining.clone(), states);
    let (p, rec) = pipeline(Arc::new(model), cfg());
    let r = p.run_hybrid(&h).await.unwrap();
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    assert_eq!(r.method, "hybrid");
    assert_eq!(r.task.as_deref(), Some("Bridge"));
    assert_eq!(r.state.unwrap().blocks, truth.state.blocks);
    let goal = &ts.get("Bridge").unwrap().relabeled;
    let plan = solve(&truth.state, goal, &SolveOptions::default()).unwrap();
    assert_eq!(r.steps, plan.steps);
    assert!(!r.steps.is_empty());
    assert_eq!(r.states.len(), r.steps.len() + 1);
    assert_eq!(*r.d_t.last().unwrap(), 0);
    assert_eq!(
        r.params,
        plan.params.iter().copied().map(Some).collect::<Vec<_>>()
    );
    assert!(r.rollouts.is_empty());
    let c = counts(&rec);
    assert_eq!(c[stage::TASK_ESTIMATION], 1);
    assert_eq!(c[stage::BLOCK_REGIONS], 1);
    assert_eq!(c[stage::BLOCK_QUESTION], 5);
    assert_eq!(c[stage::STATE_FORMAT], 1);
    assert_eq!(c.len(), 4, "no action prediction or propagation: {c:?}");
    assert!(r.options["planner"].contains("A*"), "{:?}", r.options);
    assert!(!r.options.contains_key("max_rollouts"));
}

#[tokio::test]
async fn hybrid_sends_exactly_step_s_perception_requests() {
    let ts = tasks();
    for (task, k) in [("Arch", 3), ("Horse", 5), ("Stacking", 2)] {
        let h = handover(&ts, task, k);
        let mut sent = Vec::new();
        for method in [Method::Step, Method::Hybrid] {
            let model = Arc::new(Recording::new(sim(9, SimProfile::default())));
            let (p, _) = pipeline(model.clone() as Arc<dyn ChatModel>, cfg());
            let planner = step_planner::Planner::Llm(p);
            planner.run(method, &h).await.unwrap();
            sent.push(perception(&model.take()));
        }
        assert_eq!(sent[0].len(), 8, "{task}");
        assert_eq!(
            sent[0], sent[1],
            "{task}: hybrid's perception differs from step's"
        );
    }
}

#[tokio::test]
async fn an_unsolvable_estimated_state_is_a_recorded_failure_that_keeps_the_state() {
    let ts = tasks();
    let (h, truth) = case(&ts, "Stacking", 3);
    let (_, states) = sequence(&ts, "Stacking");
    // Two blocks in the left gripper at once.
    let mut bad: serde_json::Value = serde_json::from_str(&truth.state.to_json_pretty()).unwrap();
    for b in ["block 1", "block 2"] {
        bad[b] = serde_json::json!({
            "location": "left gripper",
            "orientation": "NA",
            "top_face": "NA",
            "specific_location": "NA",
        });
    }
    let text = bad.to_string();
    let model = Override::new(oracle_script(&truth, truth.remaining.clone(), states))
        .on(stage::STATE_FORMAT, &text);
    let (p, _) = pipeline(Arc::new(model), cfg());
    let r = p.run_hybrid(&h).await.unwrap();
    assert!(r.steps.is_empty());
    let f = r
        .failures
        .iter()
        .find(|f| f.stage == stage::SYMBOLIC_PLANNING)
        .unwrap_or_else(|| panic!("no planning failure: {:?}", r.failures));
    assert_eq!(f.kind, FailureKind::Unsolvable);
    assert!(f.error.contains("illegal"), "{}", f.error);
    assert!(f.error.contains("Stacking"), "{}", f.error);
    let raw = f.raw_output.as_deref().unwrap();
    assert!(raw.contains("left gripper"), "{raw}");
    assert!(r.state.is_some(), "the estimated state is kept");
}

/// A step the rules reject from `truth.state`: placing with a free arm.
fn illegal_first_step() -> StepAction {
    "Left: Stand block 1 | Right: Idle".parse().unwrap()
}

fn lines(steps: &[StepAction]) -> String {
    steps
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("\n")
}

#[tokio::test]
async fn a_rejected_step_is_reasked_once_with_the_violation_and_the_answer_is_used() {
    let ts = tasks();
    let (h, truth) = case(&ts, "Bridge", 4);
    let (_, states) = sequence(&ts, "Bridge");
    let bad = illegal_first_step();
    assert!(outcomes(&truth.state, &bad).is_empty());
    let why = explain(&truth.state, &bad).unwrap().to_string();
    let mut predicted = vec![bad];
    predicted.extend(truth.remaining.iter().copied());
    let seen: Arc<Mutex<Vec<String>>> = Arc::new(Mutex::new(Vec::new()));
    let seen2 = Arc::clone(&seen);
    let good = lines(&truth.remaining);
    let base = oracle_script(&truth, truth.remaining.clone(), states);
    let model = Override::new(base)
        .on(stage::ACTION_PREDICTION, &lines(&predicted))
        .when(stage::ACTION_CORRECTION, move |r| {
            seen2.lock().unwrap().push(r.last_user_text());
            good.clone()
        });
    let (p, rec) = pipeline(Arc::new(model), cfg());
    let r = p.run_step_verified(&h).await.unwrap();
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    assert_eq!(r.method, "step-verified");
    let prompts = seen.lock().unwrap().clone();
    assert_eq!(prompts.len(), 1, "one corrective re-ask");
    assert!(
        prompts[0].contains(&format!("Rejected step: {bad}")),
        "{}",
        prompts[0]
    );
    assert!(
        prompts[0].contains(&format!("Why: {why}")),
        "{}",
        prompts[0]
    );
    // The remaining steps are asked for from the state before the rejected step.
    assert!(prompts[0].contains(&truth.state.to_json_pretty()));
    assert_eq!(counts(&rec)[stage::ACTION_CORRECTION], 1);
    // The corrected steps were propagated and reach the goal.
    assert_eq!(r.steps, to_goal(&ts, "Bridge", &truth));
    assert_eq!(*r.d_t.last().unwrap(), 0);
    let v = &r.rollouts[0].verification;
    assert_eq!(v.len(), 1);
    assert_eq!((v[0].step, v[0].action, v[0].reasked), (0, bad, true));
    assert_eq!(v[0].violation, why);
    assert_eq!(v[0].dropped, predicted);
    assert!(r.options.contains_key("verification"));
}

#[tokio::test]
async fn a_step_rejected_after_the_reask_ends_the_plan_before_it() {
    let ts = tasks();
    let (h, truth) = case(&ts, "Bridge", 4);
    let (_, states) = sequence(&ts, "Bridge");
    let bad = illegal_first_step();
    // The correction's second step places with the left arm free again.
    let first = truth.remaining[0];
    let again: StepAction = "Left: Idle | Right: Lie block 5".parse().unwrap();
    let base = oracle_script(&truth, truth.remaining.clone(), states);
    let model = Override::new(base)
        .on(
            stage::ACTION_PREDICTION,
            &lines(&[bad, truth.remaining[0], truth.remaining[1]]),
        )
        .on(stage::ACTION_CORRECTION, &lines(&[first, again]));
    let config = PipelineConfig {
        max_rollouts: 1,
        ..cfg()
    };
    let (p, rec) = pipeline(Arc::new(model), config);
    let r = p.run_step_verified(&h).await.unwrap();
    let trace = &r.rollouts[0];
    let after_first = trace.states[1];
    assert!(
        outcomes(&after_first, &again).is_empty(),
        "the fixture's second step must be illegal"
    );
    assert_eq!(
        counts(&rec)[stage::ACTION_CORRECTION],
        1,
        "at most one re-ask"
    );
    assert_eq!(trace.verification.len(), 2);
    assert!(trace.verification[0].reasked);
    let second = &trace.verification[1];
    assert_eq!(
        (second.step, second.action, second.reasked),
        (1, again, false)
    );
    assert_eq!(trace.predicted, vec![first]);
    assert!(r.steps.len() <= 1);
    assert!(!r.steps.contains(&again) && !r.steps.contains(&bad));
}

#[tokio::test]
async fn plain_step_propagates_the_rejected_step_and_never_reasks() {
    let ts = tasks();
    let (h, truth) = case(&ts, "Bridge", 4);
    let (_, states) = sequence(&ts, "Bridge");
    let bad = illegal_first_step();
    let mut predicted = vec![bad];
    predicted.extend(truth.remaining.iter().copied());
    let model = Override::new(oracle_script(&truth, truth.remaining.clone(), states))
        .on(stage::ACTION_PREDICTION, &lines(&predicted));
    let (p, rec) = pipeline(Arc::new(model), cfg());
    let r = p.run_step(&h).await.unwrap();
    assert!(!counts(&rec).contains_key(stage::ACTION_CORRECTION));
    assert_eq!(r.rollouts[0].predicted, predicted);
    assert!(r.rollouts[0].verification.is_empty());
}

#[tokio::test]
async fn the_simulated_model_answers_the_reask_from_the_state_the_prompt_shows() {
    let ts = tasks();
    let (h, truth) = case(&ts, "Arch", 3);
    let bad = illegal_first_step();
    let sim: Arc<dyn ChatModel> = Arc::new(SimModel::new(
        3,
        SimProfile::perfect(),
        tasks(),
        Arc::new(scenes()),
    ));
    // The first prediction is wrong; everything else, the re-ask included, is `sim`'s.
    let model = Arc::new(Recording::new(Arc::new(
        Override::with_inner(Arc::new(NamesTask {
            task: "Arch".into(),
            inner: sim,
        }))
        .on(stage::ACTION_PREDICTION, &lines(&[bad])),
    )));
    let config = PipelineConfig {
        max_rollouts: 1,
        ..cfg()
    };
    let (p, _) = pipeline(model.clone() as Arc<dyn ChatModel>, config);
    let r = p.run_step_verified(&h).await.unwrap();
    let reask = model
        .take()
        .into_iter()
        .find(|r| r.stage == stage::ACTION_CORRECTION)
        .expect("a corrective re-ask");
    match read(&reask) {
        Asked::Correct {
            task,
            state,
            rejected,
            violation,
            ..
        } => {
            assert_eq!(task, "Arch");
            assert_eq!(state.blocks, truth.state.blocks);
            assert_eq!(rejected, bad);
            assert_eq!(violation, explain(&truth.state, &bad).unwrap().to_string());
        }
        other => panic!("read as {other:?}"),
    }
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    assert_eq!(
        *r.d_t.last().unwrap(),
        0,
        "the corrected plan reaches the goal"
    );
}

#[tokio::test]
async fn one_call_state_estimation_asks_once_and_is_named() {
    let ts = tasks();
    let (h, truth) = case(&ts, "Horse", 5);
    let config = PipelineConfig {
        state_estimation: StateEstimation::OneCall,
        ..cfg()
    };
    let (p, rec) = pipeline(sim(1, SimProfile::perfect()), config);
    let r = p.run_hybrid(&h).await.unwrap();
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    assert_eq!(r.state.unwrap().blocks, truth.state.blocks);
    let c = counts(&rec);
    assert_eq!(c[stage::STATE_DIRECT], 1);
    assert!(!c.contains_key(stage::BLOCK_REGIONS), "{c:?}");
    assert!(!c.contains_key(stage::STATE_FORMAT), "{c:?}");
    assert_eq!(r.options["state_estimation"], "one-call");
    // The default is the paper's chain, and is not named.
    let (p, rec) = pipeline(sim(1, SimProfile::perfect()), cfg());
    let r = p.run_hybrid(&h).await.unwrap();
    assert!(!r.options.contains_key("state_estimation"));
    assert_eq!(counts(&rec)[stage::BLOCK_QUESTION], 5);
}
