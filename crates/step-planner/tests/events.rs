//! Progress events (`step_planner::events`): they change no plan, they tell the plan
//! exactly (every step with its parameters and state, in order), and behind the
//! latency model the first step is reported before the plan is complete, in virtual
//! time (paused tokio clock), whenever the plan's first step is final before its last
//! query returns.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::*;
use step_llm::{ChatModel, LatencyModel, LatencyProfile};
use step_planner::rollout::keep_until_first_min;
use step_planner::{
    Method, PipelineConfig, PlanEvent, PlanEvents, Planner, Propagation, Schedule, SimProfile,
};
use tokio::time::Instant;

const CASES: [(&str, usize); 4] = [("Bridge", 3), ("Snake", 5), ("Horse", 6), ("Arch", 1)];

fn slow_sim(seed: u64) -> Arc<dyn ChatModel> {
    Arc::new(LatencyModel::new(
        sim(seed, SimProfile::default()),
        LatencyProfile::default(),
    ))
}

type Log = Arc<Mutex<Vec<(Duration, PlanEvent)>>>;

fn recording(t0: Instant) -> (PlanEvents, Log) {
    let log: Log = Arc::default();
    let l = log.clone();
    let sink = PlanEvents::new(move |e| l.lock().unwrap().push((t0.elapsed(), e)));
    (sink, log)
}

#[tokio::test(start_paused = true)]
async fn events_tell_the_plan_change_nothing_and_the_first_step_comes_early() {
    let ts = tasks();
    let mut early = 0;
    let mut cases = 0;
    for schedule in [
        Schedule::Concurrent,
        Schedule::Pipelined,
        Schedule::Streaming,
    ] {
        let modes: &[Propagation] = if schedule == Schedule::Concurrent {
            &[Propagation::TwoStep, Propagation::RuleGuided]
        } else {
            &[Propagation::TwoStep]
        };
        for &propagation in modes {
            for (task, k) in CASES {
                let h = handover(&ts, task, k);
                let what = format!("{task} at {k}, {schedule}, {propagation}");
                let config = PipelineConfig {
                    schedule,
                    propagation,
                    ..PipelineConfig::default()
                };
                let (plain, _) = pipeline(slow_sim(0), config.clone());
                let expected = Planner::Llm(plain).run(Method::Step, &h).await.unwrap();

                let (p, _) = pipeline(slow_sim(0), config);
                let t0 = Instant::now();
                let (sink, log) = recording(t0);
                let got = Planner::Llm(p)
                    .run_with_events(Method::Step, &h, &sink)
                    .await
                    .unwrap();
                let done = t0.elapsed();
                assert_eq!(got, expected, "{what}: events changed the plan");

                let log = log.lock().unwrap().clone();
                let names: Vec<&str> = log.iter().map(|(_, e)| e.name()).collect();
                assert!(
                    names.contains(&"task_estimated") && names.contains(&"state_estimated"),
                    "{what}: {names:?}"
                );
                let steps: Vec<(Duration, &PlanEvent)> = log
                    .iter()
                    .filter(|(_, e)| e.name() == "step")
                    .map(|(t, e)| (*t, e))
                    .collect();
                assert_eq!(steps.len(), got.steps.len(), "{what}");
                for (i, (_, e)) in steps.iter().enumerate() {
                    let PlanEvent::Step {
                        index,
                        step,
                        params,
                        flagged,
                        state,
                        d_t,
                    } = e
                    else {
                        unreachable!()
                    };
                    assert_eq!(*index, i, "{what}");
                    assert_eq!(*step, got.steps[i], "{what}");
                    assert_eq!(*params, got.params[i], "{what}");
                    assert_eq!(*flagged, got.flags.contains(&i), "{what}");
                    assert_eq!(*state, Some(got.states[i + 1]), "{what}");
                    assert_eq!(*d_t, Some(got.d_t[i + 1]), "{what}");
                }
                let rollouts = names.iter().filter(|n| **n == "rollout").count();
                assert_eq!(rollouts, got.rollouts.len(), "{what}");
                // Events come in time order, none after the plan is returned.
                assert!(log.windows(2).all(|w| w[0].0 <= w[1].0), "{what}");
                assert!(log.iter().all(|(t, _)| *t <= done), "{what}");
                if let Some((first, _)) = steps.first() {
                    cases += 1;
                    // The first step is final at the first propagated state of rollout 0
                    // that puts it before the first minimum of d_T; if any query comes
                    // after that one (more propagation, another rollout), the report
                    // precedes the plan's end behind the latency model. Speculative
                    // schedules send a rollout's propagations together, so only the
                    // schedules that send them one by one are held to it.
                    let r0 = &got.rollouts[0];
                    let j = (1..r0.d_t.len())
                        .find(|&j| keep_until_first_min(&r0.d_t[..=j]) >= 1)
                        .unwrap();
                    let later_queries = j + 1 < r0.d_t.len() || got.rollouts.len() > 1;
                    if later_queries && !matches!(schedule, Schedule::Streaming) {
                        assert!(
                            *first < done,
                            "{what}: first step at {first:?}, plan done at {done:?}"
                        );
                    }
                    if *first < done {
                        early += 1;
                    }
                }
            }
        }
    }
    // Most hand-overs leave room for the early report: it must have happened.
    eprintln!("the first step came before the plan's end in {early} of {cases} plans");
    assert!(early * 2 > cases, "{early} of {cases}");
}

#[tokio::test]
async fn the_baseline_and_the_oracle_report_their_steps_too() {
    let ts = tasks();
    let (mut h, truth) = case(&ts, "Bridge", 3);
    let (p, _) = pipeline(sim(0, SimProfile::default()), PipelineConfig::default());
    let (sink, log) = recording(Instant::now());
    let r = Planner::Llm(p)
        .run_with_events(Method::Baseline, &h, &sink)
        .await
        .unwrap();
    let log = log.lock().unwrap().clone();
    let steps = log.iter().filter(|(_, e)| e.name() == "step").count();
    assert_eq!(steps, r.steps.len());
    assert_eq!(log[0].1.name(), "task_estimated");

    h.given_task = Some(truth.task.clone());
    h.given_state = Some(truth.state);
    let (sink, log) = recording(Instant::now());
    let r = Planner::oracle(ts.clone())
        .run_with_events(Method::Step, &h, &sink)
        .await
        .unwrap();
    let log = log.lock().unwrap().clone();
    assert_eq!(
        log.iter().filter(|(_, e)| e.name() == "step").count(),
        r.steps.len()
    );
    assert!(!r.steps.is_empty());
}

/// `hybrid` reports its perception stages and every step of its symbolic plan, with the
/// plan's parameters and states, exactly as the result has them.
#[tokio::test]
async fn hybrid_reports_its_stages_and_every_step() {
    let ts = tasks();
    let mut planned = 0;
    for (name, k) in CASES {
        let (h, _) = case(&ts, name, k);
        let (p, _) = pipeline(sim(0, SimProfile::default()), PipelineConfig::default());
        let (sink, log) = recording(Instant::now());
        let r = Planner::Llm(p)
            .run_with_events(Method::Hybrid, &h, &sink)
            .await
            .unwrap();
        let log = log.lock().unwrap().clone();
        let names: Vec<&str> = log.iter().map(|(_, e)| e.name()).collect();
        assert!(names.contains(&"task_estimated"), "{name}: {names:?}");
        assert!(names.contains(&"state_estimated"), "{name}: {names:?}");
        let steps: Vec<_> = log
            .iter()
            .filter_map(|(_, e)| match e {
                PlanEvent::Step {
                    index,
                    step,
                    params,
                    state,
                    ..
                } => Some((*index, *step, *params, *state)),
                _ => None,
            })
            .collect();
        assert_eq!(steps.len(), r.steps.len(), "{name}");
        for (i, (index, step, params, state)) in steps.into_iter().enumerate() {
            assert_eq!(index, i);
            assert_eq!(step, r.steps[i]);
            assert_eq!(params, r.params[i]);
            assert_eq!(state, r.states.get(i + 1).copied());
        }
        planned += usize::from(!r.steps.is_empty());
    }
    assert!(planned > 0, "no hybrid plan among the cases");
}
