//! Truth-blindness, proved rather than promised: change everything about a hand-over
//! that no request shows — the instance's true task, the steps after the cut (and so
//! the completion fraction), the later states and their images — and every simulated
//! answer, every request and stage of the trace, and every plan stays byte-identical,
//! for each stage of STEP in each propagation mode, for `step-verified` (its corrective
//! re-asks too), `hybrid` and the baseline.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::{Arc, Mutex};

use serde_json::Value;
use step_eval::handover::{example_pool, scene_index};
use step_eval::recorded::Recordings;
use step_eval::{cut, hand_over};
use step_llm::{
    Capabilities, ChatModel, ChatRequest, ChatResponse, LlmError, ModelId, Recorder, async_trait,
};
use step_planner::{
    Method, PipelineConfig, Planner, Propagation, SimModel, SimProfile, StateText, stage,
};
use step_scenario::{Blocks, Scenario};
use step_sim::dataset::{Dataset, GenerateConfig, generate};

/// Keeps every request it forwards and the answer it got.
struct Recording {
    inner: Arc<dyn ChatModel>,
    seen: Mutex<Vec<(String, String)>>,
}

#[async_trait]
impl ChatModel for Recording {
    async fn chat(&self, req: &ChatRequest) -> Result<ChatResponse, LlmError> {
        let resp = self.inner.chat(req).await?;
        let request = serde_json::to_string(req).unwrap();
        let answer = serde_json::to_string(&resp.choices).unwrap();
        self.seen.lock().unwrap().push((request, answer));
        Ok(resp)
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn id(&self) -> ModelId {
        self.inner.id()
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// The same dataset but for instance `id` after step `k`: another task name, a longer
/// and different future (idle steps, so every recorded state after `k` is `S_k`), and
/// other images of those states (`I_0`'s bytes). Returns the completion % that cuts the
/// changed instance at the same `k`.
fn rewrite_hidden_truth(dir: &Path, id: &str, k: usize, other_task: &str) -> u32 {
    let path = dir.join("instances.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut out = String::new();
    let mut pct = None;
    for line in text.lines() {
        let mut v: Value = serde_json::from_str(line).unwrap();
        if v["id"] != id {
            out.push_str(line);
            out.push('\n');
            continue;
        }
        let n = v["actions"].as_array().unwrap().len();
        // A future longer than the recorded one, still cut at k by some completion.
        let (n2, p2) = (n + 1..n + 12)
            .find_map(|n2| (1..100).find(|&p| cut(n2, p) == k).map(|p| (n2, p)))
            .unwrap();
        pct = Some(p2);
        v["task"] = Value::from(other_task);
        let idle = Value::from("Left: Idle | Right: Idle");
        let s_k = v["states"][k].clone();
        let tp_k = Value::from(vec![other_task]);
        let actions = v["actions"].as_array_mut().unwrap();
        actions.truncate(k);
        actions.resize(n2, idle);
        // The loader infers each step's parameters from the states.
        v.as_object_mut().unwrap().remove("params");
        let states = v["states"].as_array_mut().unwrap();
        states.truncate(k + 1);
        states.resize(n2 + 1, s_k);
        let tp = v["possible_tasks"].as_array_mut().unwrap();
        tp.truncate(k + 1);
        tp.resize(n2 + 1, tp_k);
        for t in tp.iter_mut() {
            *t = Value::from(vec![other_task]);
        }
        let images = v["images"].as_array_mut().unwrap();
        let first = images[0].as_str().unwrap().to_string();
        let image_dir = Path::new(&first).parent().unwrap().to_path_buf();
        images.truncate(k + 1);
        for j in k + 1..=n2 {
            let rel = image_dir.join(format!("later-{j}.png"));
            std::fs::copy(dir.join(&first), dir.join(&rel)).unwrap();
            images.push(Value::from(rel.to_str().unwrap()));
        }
        out.push_str(&serde_json::to_string(&v).unwrap());
        out.push('\n');
    }
    std::fs::write(&path, out).unwrap();
    pct.unwrap()
}

struct Trace {
    plan: String,
    calls: Vec<(String, String)>,
    stages: Vec<String>,
}

fn plan(
    ds: &Recordings<Blocks>,
    id: &str,
    pct: u32,
    method: Method,
    config: PipelineConfig,
) -> Trace {
    let inst = ds.get(id).unwrap();
    let h = hand_over(ds, inst, pct).unwrap();
    let sim = Arc::new(SimModel::new(
        5,
        SimProfile::default(),
        Arc::clone(ds.scenario.task_set()),
        Arc::new(scene_index(ds).unwrap()),
    ));
    let model = Arc::new(Recording {
        inner: sim,
        seen: Mutex::new(Vec::new()),
    });
    let recorder = Recorder::new();
    let planner = Planner::llm(
        model.clone(),
        recorder.clone(),
        step_llm::Selection::MaxLogprob,
        Arc::clone(ds.scenario.task_set()),
        Arc::new(example_pool(ds).unwrap()),
        config,
    )
    .unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let r = rt.block_on(planner.run(method, &h)).unwrap();
    Trace {
        plan: serde_json::to_string(&r).unwrap(),
        calls: model.seen.lock().unwrap().clone(),
        stages: recorder.take().into_iter().map(|c| c.stage).collect(),
    }
}

#[test]
fn hidden_truth_changes_nothing_a_model_answers() {
    let tmp = tempfile::tempdir().unwrap();
    let (a_dir, b_dir) = (tmp.path().join("a"), tmp.path().join("b"));
    generate(
        &GenerateConfig {
            seed: 21,
            instances: 24,
            operators: 5,
            example_operators: 1,
            images: true,
            width: 160,
            height: 120,
        },
        &a_dir,
        false,
    )
    .unwrap();
    copy_dir(&a_dir, &b_dir);
    let a = Recordings::from_blocks(Dataset::load(&a_dir).unwrap());
    let tasks: Vec<String> = a
        .scenario
        .task_names()
        .iter()
        .map(|s| s.to_string())
        .collect();
    // A few evaluated instances with something after the cut, each at 50 %.
    let chosen: Vec<(String, usize, String)> = a
        .evaluated()
        .filter(|i| i.len() >= 6)
        .take(3)
        .map(|i| {
            let other = tasks.iter().find(|t| **t != i.task).unwrap().clone();
            (i.id.clone(), cut(i.len(), 50), other)
        })
        .collect();
    assert_eq!(chosen.len(), 3);
    let pcts: Vec<u32> = chosen
        .iter()
        .map(|(id, k, other)| rewrite_hidden_truth(&b_dir, id, *k, other))
        .collect();
    let b = Recordings::from_blocks(Dataset::load(&b_dir).unwrap());
    let runs: Vec<(Method, Propagation)> = vec![
        (Method::Baseline, Propagation::TwoStep),
        (Method::Step, Propagation::TwoStep),
        (Method::Step, Propagation::Fused),
        (Method::Step, Propagation::Batched),
        (Method::Step, Propagation::RuleGuided),
        (Method::StepVerified, Propagation::TwoStep),
        (Method::StepVerified, Propagation::Batched),
        (Method::Hybrid, Propagation::TwoStep),
    ];
    let mut stages = BTreeSet::new();
    for ((id, k, other), pct_b) in chosen.iter().zip(&pcts) {
        let (ia, ib) = (a.get(id).unwrap(), b.get(id).unwrap());
        // The hidden truth did change …
        assert_ne!(ia.task, ib.task);
        assert_eq!(&ib.task, other);
        assert_ne!(ia.len(), ib.len());
        assert_ne!(ia.remaining(*k), ib.remaining(*k));
        assert_ne!(ia.final_state(), ib.final_state());
        assert_eq!(cut(ib.len(), *pct_b), *k);
        // … and what a model is shown did not.
        assert_eq!(ia.history(*k), ib.history(*k));
        for (method, propagation) in &runs {
            let config = PipelineConfig {
                propagation: *propagation,
                state_text: StateText::Json,
                ..PipelineConfig::default()
            };
            let ta = plan(&a, id, 50, *method, config.clone());
            let tb = plan(&b, id, *pct_b, *method, config);
            let what = format!("{id} {method:?} {propagation}");
            assert_eq!(ta.calls.len(), tb.calls.len(), "{what}");
            for (x, y) in ta.calls.iter().zip(&tb.calls) {
                assert_eq!(x.0, y.0, "{what}: a request differs");
                assert_eq!(x.1, y.1, "{what}: an answer differs");
            }
            assert_eq!(ta.stages, tb.stages, "{what}: the stage trace differs");
            assert_eq!(ta.plan, tb.plan, "{what}: the plan differs");
            stages.extend(ta.stages);
        }
    }
    // Every stage of every mode was among those compared.
    for s in [
        stage::TASK_ESTIMATION,
        stage::BLOCK_REGIONS,
        stage::BLOCK_QUESTION,
        stage::STATE_FORMAT,
        stage::ACTION_PREDICTION,
        stage::PROPAGATION_DESCRIBE,
        stage::PROPAGATION_STATE,
        stage::PROPAGATION_FUSED,
        stage::PROPAGATION_BATCHED,
        stage::PROPAGATION_CHOICE,
        stage::ACTION_CORRECTION,
    ] {
        assert!(stages.contains(s), "{s} was never asked: {stages:?}");
    }
}
