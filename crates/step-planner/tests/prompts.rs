//! Rendered prompts, snapshot-tested: a prompt change shows up as a reviewed diff.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::BTreeMap;

use common::*;
use serde_json::json;
use step_planner::Prompts;
use step_planner::prompts::{TEMPLATE_NAMES, message_preview};

fn images(n: usize) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::from([("current".to_string(), vec![1u8; 10])]);
    for i in 0..n {
        m.insert(format!("example_{i}"), vec![2u8; 20 + i]);
    }
    m
}

/// Every query through the pipeline, with its requests captured from a scripted model.
#[tokio::test]
async fn every_query_as_sent() {
    let ts = tasks();
    let (h, truth) = case(&ts, "Bridge", 4);
    let (_, states) = sequence(&ts, "Bridge");
    let model = std::sync::Arc::new(oracle_script(&truth, truth.remaining[..1].to_vec(), states));
    let (p, _) = pipeline(
        model.clone(),
        step_planner::PipelineConfig {
            n: 1,
            max_rollouts: 1,
            task_examples: 2,
            action_examples: 1,
            propagation_examples: 1,
            ..Default::default()
        },
    );
    p.run_step(&h).await.unwrap();
    let mut seen = BTreeMap::new();
    for r in model.requests() {
        // one of each stage (the first block question)
        seen.entry(r.stage.clone()).or_insert(r);
    }
    assert_eq!(seen.len(), 7, "{:?}", seen.keys());
    for (stage, r) in seen {
        assert_eq!(r.messages.len(), 1);
        let text = message_preview(&r.messages[0]);
        let schema = r.json_schema.as_ref().map(|s| s.name.clone());
        insta::assert_snapshot!(
            stage.clone(),
            format!("json_schema: {schema:?}\n---\n{text}")
        );
    }
}

/// `hybrid` and `step-verified` **[ext]** send the paper's queries unchanged: each of
/// their requests of a stage STEP has is checked against STEP's snapshot of it (the
/// same snapshot names as [`every_query_as_sent`]); the corrective re-ask and the
/// one-call state estimation have snapshots of their own.
#[tokio::test]
async fn the_extensions_send_step_s_queries_and_their_own() {
    use step_planner::{StateEstimation, stage};
    let ts = tasks();
    let (h, truth) = case(&ts, "Bridge", 4);
    let (_, states) = sequence(&ts, "Bridge");
    let cfg = step_planner::PipelineConfig {
        n: 1,
        max_rollouts: 1,
        task_examples: 2,
        action_examples: 1,
        propagation_examples: 1,
        ..Default::default()
    };
    // hybrid: STEP's four perception queries.
    let model = std::sync::Arc::new(oracle_script(
        &truth,
        truth.remaining[..1].to_vec(),
        states.clone(),
    ));
    let (p, _) = pipeline(model.clone(), cfg.clone());
    p.run_hybrid(&h).await.unwrap();
    let mut seen = BTreeMap::new();
    for r in model.requests() {
        seen.entry(r.stage.clone()).or_insert(r);
    }
    assert_eq!(seen.len(), 4, "{:?}", seen.keys());
    for (stage, r) in seen {
        let text = message_preview(&r.messages[0]);
        let schema = r.json_schema.as_ref().map(|s| s.name.clone());
        insta::assert_snapshot!(
            stage.clone(),
            format!("json_schema: {schema:?}\n---\n{text}")
        );
    }
    // step-verified: a first predicted step the rules reject (a place with a free arm),
    // then STEP's queries and the corrective re-ask.
    let bad = "Left: Stand block 1 | Right: Idle";
    let script = oracle_script(&truth, truth.remaining[..1].to_vec(), states.clone());
    let model = std::sync::Arc::new(Recording::new(std::sync::Arc::new(
        Override::new(script)
            .on(stage::ACTION_PREDICTION, bad)
            .on(stage::ACTION_CORRECTION, &truth.remaining[0].to_string()),
    )));
    let (p, _) = pipeline(model.clone(), cfg.clone());
    let r = p.run_step_verified(&h).await.unwrap();
    assert_eq!(r.rollouts[0].verification.len(), 1);
    let mut seen = BTreeMap::new();
    for r in model.take() {
        seen.entry(r.stage.clone()).or_insert(r);
    }
    assert_eq!(seen.len(), 8, "{:?}", seen.keys());
    for (stage, r) in seen {
        let text = message_preview(&r.messages[0]);
        let schema = r.json_schema.as_ref().map(|s| s.name.clone());
        insta::assert_snapshot!(
            stage.clone(),
            format!("json_schema: {schema:?}\n---\n{text}")
        );
    }
    // One-call state estimation.
    let model = std::sync::Arc::new(Recording::new(std::sync::Arc::new(oracle_script(
        &truth,
        truth.remaining[..1].to_vec(),
        states,
    ))));
    let (p, _) = pipeline(
        model.clone(),
        step_planner::PipelineConfig {
            state_estimation: StateEstimation::OneCall,
            ..cfg
        },
    );
    let _ = p.run_hybrid(&h).await.unwrap();
    let direct = model
        .take()
        .into_iter()
        .find(|r| r.stage == stage::STATE_DIRECT)
        .unwrap();
    let text = message_preview(&direct.messages[0]);
    let schema = direct.json_schema.as_ref().map(|s| s.name.clone());
    insta::assert_snapshot!(
        "state_direct",
        format!("json_schema: {schema:?}\n---\n{text}")
    );
}

/// The queries of the output-changing modes **[ext]**, and the compact state text in the
/// paper's queries, from the simulated model's run.
#[tokio::test]
async fn every_mode_query_as_sent() {
    use step_planner::{Propagation, SimModel, SimProfile, StateText};
    let ts = tasks();
    let h = handover(&ts, "Bridge", 4);
    let sim = std::sync::Arc::new(SimModel::new(
        1,
        SimProfile::perfect(),
        tasks(),
        std::sync::Arc::new(scenes()),
    ));
    let model = std::sync::Arc::new(Recording::new(sim));
    let mut seen = BTreeMap::new();
    for (propagation, text, suffix) in [
        (Propagation::TwoStep, StateText::Compact, "compact"),
        (Propagation::Fused, StateText::Json, "json"),
        (Propagation::Batched, StateText::Json, "json"),
        (Propagation::RuleGuided, StateText::Json, "json"),
        (Propagation::Fused, StateText::Compact, "compact"),
    ] {
        let (p, _) = pipeline(
            model.clone(),
            step_planner::PipelineConfig {
                n: 1,
                max_rollouts: 1,
                task_examples: 2,
                action_examples: 1,
                propagation_examples: 1,
                propagation,
                state_text: text,
                ..Default::default()
            },
        );
        p.run_step(&h).await.unwrap();
        for r in model.take() {
            let new_stage =
                r.stage.starts_with("propagation_") && propagation != Propagation::TwoStep;
            let compact_stage = text == StateText::Compact
                && [
                    "state_format",
                    "propagation_state",
                    "propagation_describe",
                    "block_regions",
                ]
                .contains(&r.stage.as_str());
            if new_stage || compact_stage {
                seen.entry(format!("{}_{suffix}", r.stage)).or_insert(r);
            }
        }
    }
    let names: Vec<&String> = seen.keys().collect();
    assert_eq!(
        names,
        [
            "block_regions_compact",
            "propagation_batched_json",
            "propagation_choice_json",
            "propagation_describe_compact",
            "propagation_fused_compact",
            "propagation_fused_json",
            "propagation_state_compact",
            "state_format_compact",
        ]
    );
    for (name, r) in seen {
        let text = message_preview(&r.messages[0]);
        let schema = r.json_schema.as_ref().map(|s| s.name.clone());
        insta::assert_snapshot!(name, format!("json_schema: {schema:?}\n---\n{text}"));
    }
}

#[test]
fn images_become_parts_in_place() {
    let p = Prompts::builtin().unwrap();
    let ctx = json!({"compact": false, "examples": [{"state_text": "{}"}]});
    let m = p.render("block_regions.j2", &ctx, &images(1)).unwrap();
    let kinds: Vec<bool> = m
        .parts
        .iter()
        .map(|x| matches!(x, step_llm::Part::Image { .. }))
        .collect();
    assert_eq!(kinds, vec![false, true, false, true]);
    // an image the query does not have is an error, not a silent drop
    let e = p.render("block_regions.j2", &ctx, &images(0)).unwrap_err();
    assert!(e.to_string().contains("example_0"), "{e}");
}

#[test]
fn a_missing_variable_is_an_error() {
    let p = Prompts::builtin().unwrap();
    assert!(
        p.render_text("block_question.j2", &json!({"regions": "x"}))
            .is_err()
    );
}

#[test]
fn templates_load_from_a_directory() {
    let dir = tempfile::tempdir().unwrap();
    let src =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/blocks/prompts");
    for name in TEMPLATE_NAMES {
        std::fs::copy(src.join(name), dir.path().join(name)).unwrap();
    }
    let loaded = Prompts::load_dir(dir.path()).unwrap();
    assert_eq!(loaded.digest(), Prompts::builtin().unwrap().digest());
    std::fs::write(dir.path().join("state_format.j2"), "changed {{ regions }}").unwrap();
    let changed = Prompts::load_dir(dir.path()).unwrap();
    assert_ne!(changed.digest(), loaded.digest());
    std::fs::remove_file(dir.path().join("block_question.j2")).unwrap();
    let e = Prompts::load_dir(dir.path()).unwrap_err().to_string();
    assert!(e.contains("block_question.j2"), "{e}");
}

/// Prompts are ordered static-prefix-first, so providers' prompt caches hit: two
/// hand-overs of the same task send, for every stage, requests that agree on everything
/// (instructions, examples, example images) up to the stage's variable part.
#[tokio::test]
async fn requests_share_their_prefix_up_to_the_variable_part() {
    use step_llm::Part;
    use step_planner::{Propagation, SimModel, SimProfile};
    let ts = tasks();
    let first_of_stage = |reqs: Vec<step_llm::ChatRequest>| {
        let mut m = BTreeMap::new();
        for r in reqs {
            m.entry(r.stage.clone()).or_insert(r);
        }
        m
    };
    // Both hand-overs are of the Bridge: the task is named, so that the examples of the
    // later stages are the same task's in both.
    let sim = std::sync::Arc::new(NamesTask {
        task: "Bridge".into(),
        inner: std::sync::Arc::new(SimModel::new(
            3,
            SimProfile::perfect(),
            tasks(),
            std::sync::Arc::new(scenes()),
        )),
    });
    let model = std::sync::Arc::new(Recording::new(sim));
    let mut runs = Vec::new();
    for k in [3, 6] {
        let h = handover(&ts, "Bridge", k);
        for propagation in [
            Propagation::TwoStep,
            Propagation::Fused,
            Propagation::RuleGuided,
        ] {
            let (p, _) = pipeline(
                model.clone(),
                step_planner::PipelineConfig {
                    n: 1,
                    max_rollouts: 1,
                    propagation,
                    ..Default::default()
                },
            );
            p.run_step(&h).await.unwrap();
        }
        runs.push(first_of_stage(model.take()));
    }
    // Where each stage's variable part starts.
    let markers = [
        ("task_estimation", "Now the current workstation."),
        ("block_regions", "The current image:"),
        ("block_question", "Where the blocks are in the image:"),
        ("state_format", "Where the blocks are in the image:"),
        ("action_prediction", "Now: the operator is building"),
        ("propagation_describe", "Now (Bridge)."),
        ("propagation_state", "Now (Bridge)."),
        ("propagation_fused", "Now (Bridge)."),
        ("propagation_choice", "Now (Bridge)."),
    ];
    for (stage, marker) in markers {
        let (Some(a), Some(b)) = (runs[0].get(stage), runs[1].get(stage)) else {
            panic!("{stage} was not asked in both runs");
        };
        let (pa, pb) = (&a.messages[0].parts, &b.messages[0].parts);
        // Identical parts first, then the first differing part must be text whose shared
        // beginning runs past the marker.
        let same = pa.iter().zip(pb).take_while(|(x, y)| x == y).count();
        let (Some(Part::Text { text: ta }), Some(Part::Text { text: tb })) =
            (pa.get(same), pb.get(same))
        else {
            // The prompts differ only in an image part or not at all: the image must
            // then be the last part (the current image).
            assert!(same + 1 >= pa.len(), "{stage}: a non-final image differs");
            continue;
        };
        let shared = ta
            .char_indices()
            .zip(tb.chars())
            .take_while(|((_, x), y)| x == y)
            .last()
            .map_or(0, |((i, c), _)| i + c.len_utf8());
        let at = ta
            .find(marker)
            .unwrap_or_else(|| panic!("{stage}: no `{marker}`"));
        let before_parts: usize = pa[..same]
            .iter()
            .map(|p| match p {
                Part::Text { text } => text.len(),
                Part::Image { .. } => 0,
            })
            .sum();
        assert!(
            shared >= at,
            "{stage}: the requests differ at byte {} of the text, before `{marker}` (at {}): {:?}",
            before_parts + shared,
            before_parts + at,
            &ta[shared.saturating_sub(40)..(shared + 40).min(ta.len())]
        );
    }
}
