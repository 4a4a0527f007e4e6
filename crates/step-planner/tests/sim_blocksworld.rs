//! The truth-blind simulated model in a scenario written as data: Blocksworld (a
//! published PDDL domain, its own prompts, no Rust of its own), planned by STEP, the
//! baseline, `hybrid` and `step-verified` through the real pipeline. The model reads
//! each question from Blocksworld's prompts and sees the current image through a scene
//! index of images rendered from the plans' states; the hidden truth (the task, the
//! steps after the cut, the later states) stays with the test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::{Arc, Mutex};

use sha2::Digest;
use step_llm::{
    Capabilities, ChatModel, ChatRequest, ChatResponse, LlmError, ModelId, Recorder, async_trait,
};
use step_pddl::search::SearchOptions;
use step_pddl::{PddlScenario, Step, ViewState};
use step_planner::sim::{NOT_UNDERSTOOD, NOTHING_TO_DO, SceneIndex, SimModel, SimProfile};
use step_planner::{
    Example, ExamplePool, HandOver, Method, PipelineConfig, Planner, Propagation, SIM_LABEL,
    StateEstimation, StateText,
};
use step_scenario::{PddlWorld, Scenario};

const METHODS: [Method; 4] = [
    Method::Step,
    Method::Baseline,
    Method::Hybrid,
    Method::StepVerified,
];

fn world() -> Arc<PddlWorld> {
    Arc::new(PddlWorld::new(Arc::new(PddlScenario::find("blocksworld").unwrap())).unwrap())
}

/// A small PNG of its own per state (its pixels the SHA-256 of the state's JSON view),
/// standing in for a rendering: two states never share an image.
fn scene_png(w: &PddlWorld, state: &ViewState) -> Vec<u8> {
    let digest = sha2::Sha256::digest(w.state_json(state).as_bytes());
    let pixels: Vec<u8> = (0..48).map(|i| digest[i % 32] ^ (i as u8)).collect();
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 4, 4);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(&pixels).unwrap();
        wr.finish().unwrap();
    }
    out
}

/// Each task's optimal plan from the start: its steps and states.
fn plans(w: &PddlWorld) -> Vec<(String, Vec<Step>, Vec<ViewState>)> {
    w.tasks()
        .iter()
        .map(|t| {
            let p = w.solve(&w.start(), t, &SearchOptions::default()).unwrap();
            (w.task_name(t).to_string(), p.steps, p.states)
        })
        .collect()
}

/// Every state of the given plans, by its image (what a dataset's index holds: the
/// later images too).
fn index_of(w: &PddlWorld, plans: &[(String, Vec<Step>, Vec<ViewState>)]) -> SceneIndex<PddlWorld> {
    let mut index = SceneIndex::default();
    for (_, _, states) in plans {
        for s in states {
            index.insert(&scene_png(w, s), s.clone());
        }
    }
    index
}

/// One example per task (its plan cut at half), with its own images.
fn pool(w: &PddlWorld) -> ExamplePool<ViewState, Step> {
    let examples = plans(w)
        .into_iter()
        .map(|(task, steps, states)| {
            let k = steps.len() / 2;
            Example {
                id: format!("pool-{task}"),
                image_png: scene_png(w, &states[k]),
                task,
                actions: steps[..k].to_vec(),
                states,
                remaining: steps[k..].to_vec(),
            }
        })
        .collect();
    ExamplePool::new(examples)
}

/// A hand-over and what the test knows beyond it: the true task and state.
struct Case {
    hand_over: HandOver<ViewState, Step>,
    task: String,
    state: ViewState,
}

/// Every task's plan cut after 1 step and after half its steps.
fn cases(w: &PddlWorld) -> Vec<Case> {
    let mut out = Vec::new();
    for (task, steps, states) in plans(w) {
        let mut cuts = vec![1, steps.len() / 2];
        cuts.dedup();
        for k in cuts.into_iter().filter(|k| *k < steps.len()) {
            out.push(Case {
                hand_over: HandOver::new(steps[..k].to_vec(), scene_png(w, &states[k])),
                task: task.clone(),
                state: states[k].clone(),
            });
        }
    }
    out
}

fn planner(
    w: &Arc<PddlWorld>,
    seed: u64,
    profile: SimProfile,
    scenes: SceneIndex<PddlWorld>,
) -> Planner<PddlWorld> {
    Planner::sim_in(
        seed,
        profile,
        Arc::new(scenes),
        Recorder::new(),
        Arc::clone(w),
        Arc::new(pool(w)),
        PipelineConfig::default(),
    )
    .unwrap()
}

/// `d_T` to the true task after executing `steps` from the true state (each step to
/// its outcome nearest the true goal), stopping at the first the rules reject.
fn executed_distance(w: &PddlWorld, c: &Case, steps: &[Step]) -> u32 {
    let task = w.find_task(&c.task).unwrap();
    let mut s = c.state.clone();
    for step in steps {
        match w.best_outcome(task, &s, step) {
            Some(next) => s = next,
            None => break,
        }
    }
    w.goal_distance(task, &s)
}

#[tokio::test]
async fn with_the_perfect_profile_every_method_brings_blocksworld_closer_to_the_goal() {
    let w = world();
    let all = plans(&w);
    let p = planner(&w, 7, SimProfile::perfect(), index_of(&w, &all));
    let cases = cases(&w);
    assert!(cases.len() >= 8);
    for method in METHODS {
        let (mut closer, mut right_task) = (0, 0);
        for c in &cases {
            let r = p.run(method, &c.hand_over).await.unwrap();
            assert_eq!(r.label, SIM_LABEL);
            // The one failure a perfect model has: asked for the remaining steps of a
            // structure the state already completes (the baseline asks regardless), it
            // finds none, and Blocksworld has no step that does nothing.
            for f in &r.failures {
                let named = w.find_task(r.task.as_deref().unwrap()).unwrap();
                assert_eq!(
                    f.raw_output.as_deref(),
                    Some(NOTHING_TO_DO),
                    "{method:?}: {f:?}"
                );
                assert_eq!(w.goal_distance(named, &c.state), 0, "{method:?}: {f:?}");
            }
            if method.estimates_state() {
                assert_eq!(r.state.as_ref(), Some(&c.state), "exact perception");
            }
            right_task += usize::from(r.task.as_deref() == Some(c.task.as_str()));
            let before = w.goal_distance(w.find_task(&c.task).unwrap(), &c.state);
            if executed_distance(&w, c, &r.steps) < before {
                closer += 1;
            }
            if method.has_rollouts() {
                // the predicted states' d_T (under the estimated task) falls
                assert!(r.d_t.last() <= r.d_t.first(), "{method:?}: {:?}", r.d_t);
            }
        }
        assert!(
            2 * closer > cases.len(),
            "{method:?}: closer to the true goal on {closer} of {} hand-overs",
            cases.len()
        );
        assert!(right_task > 0, "{method:?}: never the true task");
    }
}

#[tokio::test]
async fn the_default_profile_errs_and_the_same_seed_gives_the_same_plans() {
    let w = world();
    let all = plans(&w);
    let cases = cases(&w);
    let run = |seed: u64, profile: SimProfile| {
        let p = planner(&w, seed, profile, index_of(&w, &all));
        let cases = &cases;
        async move {
            let mut out = Vec::new();
            for method in METHODS {
                for c in cases {
                    let r = p.run(method, &c.hand_over).await.unwrap();
                    out.push(serde_json::to_string(&r).unwrap());
                }
            }
            out
        }
    };
    let a = run(7, SimProfile::default()).await;
    let b = run(7, SimProfile::default()).await;
    assert_eq!(a, b, "the same seed, the same plans");
    let other = run(8, SimProfile::default()).await;
    assert_ne!(
        a, other,
        "seeds 7 and 8 gave identical results on every hand-over"
    );
    let perfect = run(7, SimProfile::perfect()).await;
    let differ = a.iter().zip(&perfect).filter(|(x, y)| x != y).count();
    assert!(differ > 0, "the default profile made no error");
    // the default profile errs, it does not ruin every plan
    let p = planner(&w, 7, SimProfile::default(), index_of(&w, &all));
    let mut closer = 0;
    for c in &cases {
        let r = p.run(Method::Step, &c.hand_over).await.unwrap();
        let before = w.goal_distance(w.find_task(&c.task).unwrap(), &c.state);
        closer += usize::from(executed_distance(&w, c, &r.steps) < before);
    }
    assert!(closer > 0);
}

/// Keeps every request and the answer it got.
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

/// Two plans of different tasks with a common prefix of at least one step: the two
/// tasks and the prefix's length.
fn shared_prefix(all: &[(String, Vec<Step>, Vec<ViewState>)]) -> (usize, usize, usize) {
    for (i, (_, a, _)) in all.iter().enumerate() {
        for (j, (_, b, _)) in all.iter().enumerate().skip(i + 1) {
            let k = a.iter().zip(b).take_while(|(x, y)| x == y).count();
            let k = k.min(a.len() - 1).min(b.len() - 1);
            if k >= 1 {
                return (i, j, k);
            }
        }
    }
    panic!("no two Blocksworld plans share a first step");
}

#[tokio::test]
async fn blocksworld_answers_do_not_depend_on_the_hidden_truth() {
    let w = world();
    let all = plans(&w);
    let (i, j, k) = shared_prefix(&all);
    assert_ne!(all[i].0, all[j].0);
    // Two hand-overs that show the same (the first k steps, the image of the state they
    // lead to) but whose truths differ: another task, other later steps and states,
    // and a scene index holding only that instance's images, later ones included.
    let mut transcripts = Vec::new();
    for t in [i, j] {
        let (_, steps, states) = &all[t];
        let index = index_of(&w, std::slice::from_ref(&all[t]));
        let sim: Arc<dyn ChatModel> = Arc::new(SimModel::in_scenario(
            7,
            SimProfile::default(),
            Arc::clone(&w),
            Arc::new(index),
        ));
        let recording = Arc::new(Recording {
            inner: sim,
            seen: Mutex::new(Vec::new()),
        });
        let p = Planner::llm_in(
            Arc::clone(&recording) as Arc<dyn ChatModel>,
            Recorder::new(),
            step_llm::Selection::MaxLogprob,
            Arc::clone(&w),
            Arc::new(pool(&w)),
            PipelineConfig::default(),
        )
        .unwrap();
        let h = HandOver::new(steps[..k].to_vec(), scene_png(&w, &states[k]));
        let mut plans = Vec::new();
        for method in METHODS {
            plans.push(serde_json::to_string(&p.run(method, &h).await.unwrap()).unwrap());
        }
        let seen = recording.seen.lock().unwrap().clone();
        assert!(seen.len() > 20, "{} calls", seen.len());
        assert!(
            seen.iter().all(|(_, a)| !a.contains(NOT_UNDERSTOOD)),
            "every Blocksworld prompt is understood"
        );
        transcripts.push((seen, plans));
    }
    assert_eq!(transcripts[0].0.len(), transcripts[1].0.len());
    for (x, y) in transcripts[0].0.iter().zip(&transcripts[1].0) {
        assert_eq!(x, y, "an identical request got another answer");
    }
    assert_eq!(
        transcripts[0].1, transcripts[1].1,
        "identical hand-overs, other plans"
    );
}

#[tokio::test]
async fn every_query_form_is_read_and_answered_in_blocksworld() {
    let w = world();
    let all = plans(&w);
    let cases = cases(&w);
    let forms = [
        (Propagation::Fused, StateText::Json, StateEstimation::Chain),
        (
            Propagation::Batched,
            StateText::Compact,
            StateEstimation::Chain,
        ),
        (
            Propagation::RuleGuided,
            StateText::Json,
            StateEstimation::OneCall,
        ),
        (
            Propagation::TwoStep,
            StateText::Compact,
            StateEstimation::OneCall,
        ),
    ];
    for (propagation, state_text, state_estimation) in forms {
        let p = Planner::sim_in(
            7,
            SimProfile::perfect(),
            Arc::new(index_of(&w, &all)),
            Recorder::new(),
            Arc::clone(&w),
            Arc::new(pool(&w)),
            PipelineConfig {
                propagation,
                state_text,
                state_estimation,
                ..PipelineConfig::default()
            },
        )
        .unwrap();
        let mut closer = 0;
        for c in &cases {
            let r = p.run(Method::Step, &c.hand_over).await.unwrap();
            let form = format!("{propagation:?} {state_text:?} {state_estimation:?}");
            assert!(r.failures.is_empty(), "{form}: {:?}", r.failures);
            assert_eq!(r.state.as_ref(), Some(&c.state), "{form}");
            assert!(
                r.flags.is_empty(),
                "{form}: a propagated state no outcome reaches"
            );
            let before = w.goal_distance(w.find_task(&c.task).unwrap(), &c.state);
            closer += usize::from(executed_distance(&w, c, &r.steps) < before);
        }
        assert!(2 * closer > cases.len(), "{propagation:?}: {closer}");
    }
}
