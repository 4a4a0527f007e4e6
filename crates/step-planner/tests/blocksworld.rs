//! The planner in a scenario written as data: Blocksworld (a published PDDL domain,
//! its own task file, state view and prompt templates; no Rust of its own) planned by
//! the oracle and by STEP through the scenario boundary, with a scripted model that
//! answers from the prompt only. The prompts are snapshots.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;

use step_llm::{ChatModel, ChatRequest, ChatResponse, Part, Recorder, ScriptedModel, Selection};
use step_pddl::search::SearchOptions;
use step_pddl::{PddlScenario, Step, ViewState};
use step_planner::{Example, ExamplePool, HandOver, Method, PipelineConfig, Planner};
use step_scenario::{PddlWorld, Scenario};

fn world() -> Arc<PddlWorld> {
    Arc::new(PddlWorld::new(Arc::new(PddlScenario::find("blocksworld").unwrap())).unwrap())
}

fn png() -> Vec<u8> {
    step_llm::tiny_png().unwrap()
}

/// One example per task: its optimal plan from the start, cut at half.
fn pool(w: &PddlWorld) -> ExamplePool<ViewState, Step> {
    let examples = w
        .tasks()
        .iter()
        .map(|t| {
            let plan = w.solve(&w.start(), t, &SearchOptions::default()).unwrap();
            let k = plan.steps.len() / 2;
            Example {
                id: format!("pool-{}", w.task_name(t)),
                task: w.task_name(t).to_string(),
                actions: plan.steps[..k].to_vec(),
                image_png: png(),
                states: plan.states,
                remaining: plan.steps[k..].to_vec(),
            }
        })
        .collect();
    ExamplePool::new(examples)
}

fn text_of(req: &ChatRequest) -> String {
    req.messages
        .iter()
        .flat_map(|m| &m.parts)
        .map(|p| match p {
            Part::Text { text } => text.clone(),
            Part::Image { .. } => "<image>".to_string(),
        })
        .collect()
}

/// The text after `label` on its line, in the prompt's last section.
fn after<'t>(prompt: &'t str, label: &str) -> Option<&'t str> {
    let last = prompt.rfind(label)?;
    prompt[last + label.len()..].lines().next().map(str::trim)
}

/// The JSON object after the last `Current state:` of the prompt.
fn current_state(prompt: &str) -> &str {
    let at = prompt.rfind("Current state:").unwrap();
    let rest = &prompt[at..];
    let start = rest.find('{').unwrap();
    let end = rest.find("\n}").unwrap() + 2;
    &rest[start..end]
}

/// A model that reads each question from its prompt and answers it knowing
/// Blocksworld's rules: every block on the table, a constant plan, and propagation of
/// the prompt's state by the rules.
fn scripted(w: Arc<PddlWorld>) -> ScriptedModel {
    let (w1, w2) = (Arc::clone(&w), Arc::clone(&w));
    let propagate = move |prompt: &str| {
        let state = w1.read_state_json(current_state(prompt), &[]).unwrap();
        let step = w1
            .parse_step(after(prompt, "Next action:").unwrap())
            .unwrap();
        let next = w1
            .outcomes(&state, &step)
            .first()
            .map_or_else(|| state.clone(), |(_, s)| s.clone());
        (state, next)
    };
    let describe = {
        let p = propagate.clone();
        move |r: &ChatRequest| {
            let (s, n) = p(&text_of(r));
            Ok(ChatResponse::text(w2.describe_change(&s, &n)))
        }
    };
    let w3 = Arc::clone(&w);
    let next_state = move |r: &ChatRequest| {
        let (_, n) = propagate(&text_of(r));
        Ok(ChatResponse::text(w3.state_json(&n)))
    };
    ScriptedModel::new()
        .when(
            |r| text_of(r).trim_end().ends_with("-> Task:"),
            |_| Ok(ChatResponse::text("Tower")),
        )
        .on_stage(
            "block_regions",
            "block a: center\nblock b: center left\nblock c: center right\nblock d: bottom left\nblock e: bottom right",
        )
        .when(
            |r| r.stage == "block_question",
            |r| {
                let prompt = text_of(r);
                assert!(prompt.contains("Describe block "), "{prompt}");
                Ok(ChatResponse::text("location: table"))
            },
        )
        .when(
            |r| r.stage == "state_format",
            |r| {
                let prompt = text_of(r);
                let mut obj = serde_json::Map::new();
                for section in prompt.split("\nBlock ").skip(1) {
                    let (label, body) = section.split_once(":\n").unwrap();
                    let location = body.lines().next().unwrap().trim_start_matches("location: ");
                    obj.insert(
                        format!("block {label}"),
                        serde_json::json!({ "location": location }),
                    );
                }
                Ok(ChatResponse::text(serde_json::Value::Object(obj).to_string()))
            },
        )
        .on_stage(
            "action_prediction",
            "Pick up block b\nStack block b on block a\nPick up block c\nStack block c on block b",
        )
        .when(|r| r.stage == "propagation_describe", describe)
        .when(|r| r.stage == "propagation_state", next_state)
}

#[tokio::test]
async fn the_oracle_plans_every_blocksworld_task() {
    let w = world();
    let oracle = Planner::oracle_in(Arc::clone(&w));
    for task in w.tasks() {
        let h = HandOver {
            given_task: Some(w.task_name(task).to_string()),
            given_state: Some(w.start()),
            ..HandOver::new(Vec::new(), png())
        };
        let r = oracle.run(Method::Step, &h).await.unwrap();
        assert_eq!(r.method, "oracle");
        assert_eq!(
            r.options.get("tasks").map(String::as_str),
            Some("blocksworld")
        );
        assert_eq!(r.d_t.last(), Some(&0), "{}", w.task_name(task));
        assert!(r.d_t.first() >= Some(&2));
        assert_eq!(r.params.len(), r.steps.len());
        assert!(r.params.iter().all(Option::is_some));
        // one arm: every step is one action text of the view
        for s in &r.steps {
            assert_eq!(w.parse_step(&w.step_text(s)).unwrap(), *s);
        }
    }
}

#[tokio::test]
async fn step_plans_in_blocksworld_through_the_scenario_boundary() {
    let w = world();
    let model = Arc::new(scripted(Arc::clone(&w)));
    let recorder = Recorder::new();
    let planner = Planner::llm_in(
        Arc::clone(&model) as Arc<dyn ChatModel>,
        recorder,
        Selection::MaxLogprob,
        Arc::clone(&w),
        Arc::new(pool(&w)),
        PipelineConfig {
            n: 1,
            ..PipelineConfig::default()
        },
    )
    .unwrap();
    let h = HandOver::new(Vec::new(), png());
    let r = planner.run(Method::Step, &h).await.unwrap();
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    assert_eq!(r.task.as_deref(), Some("Tower"));
    assert_eq!(r.state.as_ref(), Some(&w.start()));
    // the first rollout's four steps bring the tower closer; the second rollout's plan
    // starts with a step the rules reject, which changes nothing and is cut
    assert_eq!(
        r.steps.iter().map(|s| w.step_text(s)).collect::<Vec<_>>(),
        [
            "Pick up block b",
            "Stack block b on block a",
            "Pick up block c",
            "Stack block c on block b"
        ]
    );
    assert_eq!(r.d_t.first(), Some(&4));
    assert_eq!(r.d_t.last(), Some(&2));
    assert_eq!(r.rollouts.len(), 2);
    assert_eq!(r.rollouts[1].kept, 0);
    assert!(r.flags.is_empty());
    assert_eq!(
        r.params[1],
        Some(vec![Some("(stack b a)".to_string())]),
        "assistance parameters: the ground action"
    );
    // the state questions went out with Blocksworld's own strict schema
    let requests = model.requests();
    let format = requests.iter().find(|r| r.stage == "state_format").unwrap();
    assert_eq!(
        format.json_schema.as_ref().map(|s| &s.schema),
        Some(&w.state_schema())
    );
    // one question per block, a to e
    let asked: Vec<String> = requests
        .iter()
        .filter(|r| r.stage == "block_question")
        .map(|r| after(&text_of(r), "Describe block ").unwrap().to_string())
        .collect();
    assert_eq!(asked, ["a.", "b.", "c.", "d.", "e."]);
    // the prompts of every stage, as the model read them
    let mut seen = std::collections::BTreeSet::new();
    for req in &requests {
        if seen.insert(req.stage.clone()) {
            insta::assert_snapshot!(format!("blocksworld_{}", req.stage), text_of(req));
        }
    }
    assert_eq!(seen.len(), 7, "{seen:?}");
}
