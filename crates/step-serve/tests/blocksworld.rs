//! A service of the planning competitions' Blocksworld (a scenario written as data, the
//! generic engine): its dataset generated here, served with the scenario its
//! `dataset.json` names. Plans with `sim` (JSON, multipart, streamed) and with the
//! oracle, tasks and schema of Blocksworld, the stacks renderer's PNG of a state, step
//! texts read with the scenario (a bad one names its field), the OpenAPI document of the
//! scenario, and the load test over real HTTP on 127.0.0.1.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;
use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use base64::Engine as _;
use common::{events, get, post_json, send, timeless};
use serde_json::{Value, json};
use step_eval::recorded::AnyScenario;
use step_planner::Method;
use step_scenario::{PddlWorld, Scenario};
use step_serve::{AnyServeConfig, AppState, ServeConfig};
use step_sim::dataset::GenerateConfig;

/// A small Blocksworld dataset (12 instances, 160×120 images) in `dir`.
fn generate(dir: &Path) {
    let bw = AnyScenario::find(Some("blocksworld")).unwrap();
    step_eval::recorded::generate(
        &bw,
        &GenerateConfig {
            seed: 5,
            instances: 12,
            operators: 3,
            example_operators: 1,
            images: true,
            width: 160,
            height: 120,
        },
        dir,
        false,
    )
    .unwrap();
}

/// The service of the dataset in `dir`, as `step serve --scenes DIR` opens it.
fn config(dir: &Path) -> ServeConfig<PddlWorld> {
    generate(dir);
    match AnyServeConfig::open(Some(dir), None, step_llm::StepConfig::builtin().unwrap()) {
        Ok(AnyServeConfig::Pddl(c)) => c,
        Ok(AnyServeConfig::Blocks(_)) => panic!("a Blocksworld dataset served as the block world"),
        Err(e) => panic!("{e}"),
    }
}

fn app_of(c: ServeConfig<PddlWorld>) -> (Router, Arc<AppState<PddlWorld>>) {
    let state = AppState::new(c);
    (step_serve::app(state.clone()), state)
}

async fn first_instance(app: &Router) -> String {
    let list = get(app, "/v1/instances").await.json();
    list[0]["id"].as_str().unwrap().to_string()
}

async fn hand_over_body(app: &Router, id: &str) -> Value {
    let h = get(app, &format!("/v1/instances/{id}?completion=50")).await;
    assert_eq!(h.status, StatusCode::OK, "{}", h.text());
    let h = h.json();
    json!({"steps": h["steps"], "image_png_base64": h["image_png_base64"]})
}

/// `v` is a state in Blocksworld's JSON view: exactly the five blocks, each with its
/// `location`, read back by the scenario.
fn assert_view_state(w: &PddlWorld, v: &Value) {
    let keys: Vec<&String> = v.as_object().unwrap().keys().collect();
    assert_eq!(
        keys,
        ["block a", "block b", "block c", "block d", "block e"],
        "{v}"
    );
    for (k, b) in v.as_object().unwrap() {
        assert!(b["location"].is_string(), "{k}: {b}");
    }
    w.read_state_json(&v.to_string(), &[])
        .unwrap_or_else(|e| panic!("{e}: {v}"));
}

#[tokio::test]
async fn the_dataset_names_its_scenario_and_a_different_scenario_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let c = config(dir.path());
    assert_eq!(c.scenario.name(), "blocksworld");
    assert_eq!(c.dataset.as_ref().unwrap().instances.len(), 12);
    let e = AnyServeConfig::open(
        Some(dir.path()),
        Some("blocks"),
        step_llm::StepConfig::builtin().unwrap(),
    )
    .err()
    .expect("a block-world server of a Blocksworld dataset");
    let m = e.to_string();
    assert!(
        m.contains("the dataset is of scenario `blocksworld`") && m.contains("`blocks`"),
        "{m}"
    );
    // The same scenario named is accepted; no dataset and no scenario is the block world.
    let same = AnyServeConfig::open(
        Some(dir.path()),
        Some("blocksworld"),
        step_llm::StepConfig::builtin().unwrap(),
    )
    .unwrap();
    assert_eq!(same.scenario_name(), "blocksworld");
    let none = AnyServeConfig::open(None, None, step_llm::StepConfig::builtin().unwrap()).unwrap();
    assert!(matches!(none, AnyServeConfig::Blocks(_)));
    let named = AnyServeConfig::open(
        None,
        Some("blocksworld"),
        step_llm::StepConfig::builtin().unwrap(),
    )
    .unwrap();
    assert!(matches!(named, AnyServeConfig::Pddl(_)));
}

#[tokio::test]
async fn options_tasks_and_schema_are_blocksworlds() {
    let dir = tempfile::tempdir().unwrap();
    let c = config(dir.path());
    let w = c.scenario.clone();
    let (app, _) = app_of(c);
    let o = get(&app, "/v1/options").await.json();
    assert_eq!(o["scenario"]["name"], "blocksworld");
    assert_eq!(o["scenario"]["renderer"], "stacks");
    assert_eq!(o["scenario"]["arms"], json!(["Arm"]));
    assert_eq!(
        o["scenario"]["objects"],
        json!(["block a", "block b", "block c", "block d", "block e"])
    );
    let example = o["scenario"]["step_example"].as_str().unwrap();
    w.parse_step(example).unwrap();
    assert_eq!(
        o["methods"],
        json!(
            Method::ALL
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
        )
    );

    let tasks = get(&app, "/v1/tasks").await.json();
    let names: Vec<&str> = tasks
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, w.task_names());
    assert!(names.contains(&"Tower"), "{names:?}");
    let block_world: Vec<String> = step_world::TaskSet::builtin()
        .unwrap()
        .tasks
        .iter()
        .map(|t| t.name.clone())
        .collect();
    assert!(names.iter().all(|n| !block_world.contains(&n.to_string())));
    // Each goal in Blocksworld's view, as its task file writes it.
    let tower = tasks
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "Tower")
        .unwrap();
    assert_eq!(tower["goal"]["block b"]["location"], "block a");
    assert_eq!(tower["goal"]["block a"]["location"], "table");
    for t in tasks.as_array().unwrap() {
        assert!(!t["description"].as_str().unwrap().is_empty());
        assert_view_state(&w, &t["goal"]);
    }

    let schema = get(&app, "/v1/schema").await.json();
    assert_eq!(schema, w.state_schema());
    assert_ne!(schema, step_world::schema::state_schema());
    assert!(schema.to_string().contains("block e"), "{schema}");
}

#[tokio::test]
async fn sim_plans_a_hand_over_as_json_multipart_and_a_stream_that_ends_with_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let c = config(dir.path());
    let w = c.scenario.clone();
    let (app, _) = app_of(c);
    // `sim` errs as a model does (a plan may keep no step): the first instance whose plan
    // has steps with parameters (the dataset and `sim` are seeded: always the same one).
    let list = get(&app, "/v1/instances").await.json();
    let mut found = None;
    for i in list.as_array().unwrap() {
        let id = i["id"].as_str().unwrap().to_string();
        let body = hand_over_body(&app, &id).await;
        // The hand-over's steps are Blocksworld's texts.
        for s in body["steps"].as_array().unwrap() {
            w.parse_step(s.as_str().unwrap()).unwrap();
        }
        let a = post_json(&app, "/v1/plan", &body).await;
        assert_eq!(a.status, StatusCode::OK, "{}", a.text());
        let plan = a.json();
        let params = plan["result"]["params"].as_array().unwrap();
        if params.iter().any(|p| !p.is_null()) {
            found = Some((id, body, plan));
            break;
        }
    }
    let (id, body, plan) = found.expect("no instance's plan has a step with parameters");
    let result = &plan["result"];
    assert_eq!(result["method"], "step");
    assert_eq!(result["label"], "simulated model");
    assert!(plan["calls"]["calls"].as_u64().unwrap() > 0);
    assert!(w.task_names().contains(&result["task"].as_str().unwrap()));
    let steps = result["steps"].as_array().unwrap();
    assert!(!steps.is_empty(), "{plan}");
    for s in steps {
        w.parse_step(s.as_str().unwrap()).unwrap();
    }
    assert_view_state(&w, &result["state"]);
    for s in result["states"].as_array().unwrap() {
        assert_view_state(&w, s);
    }
    // A parameter is the ground action of the one arm, as the domain writes it.
    let some_param = result["params"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| !p.is_null())
        .unwrap_or_else(|| panic!("no step has parameters: {plan}"));
    let arm = some_param[0].as_str().unwrap();
    assert!(arm.starts_with('(') && arm.ends_with(')'), "{some_param}");

    let s = post_json(&app, "/v1/plan?stream=true", &body).await;
    assert_eq!(s.status, StatusCode::OK);
    assert_eq!(s.headers[header::CONTENT_TYPE], "text/event-stream");
    let ev = events(&s.text());
    let names: Vec<&str> = ev.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names.last(), Some(&"done"), "{names:?}");
    assert_eq!(
        timeless(ev.last().unwrap().1.clone()),
        timeless(plan.clone())
    );
    let mut first_two = names[..2].to_vec();
    first_two.sort();
    assert_eq!(first_two, ["state_estimated", "task_estimated"]);
    let state_event = &ev.iter().find(|(n, _)| n == "state_estimated").unwrap().1;
    assert_eq!(state_event["state"], result["state"]);
    let streamed: Vec<&Value> = ev
        .iter()
        .filter(|(n, _)| n == "step")
        .map(|(_, d)| d)
        .collect();
    assert_eq!(streamed.len(), steps.len());
    for (i, e) in streamed.iter().enumerate() {
        assert_eq!(e["index"], i);
        assert_eq!(e["step"], result["steps"][i]);
        assert_eq!(e["params"], result["params"][i]);
        assert_eq!(e["state"], result["states"][i + 1]);
    }
    let rollouts: Vec<&Value> = ev
        .iter()
        .filter(|(n, _)| n == "rollout")
        .map(|(_, d)| d)
        .collect();
    assert_eq!(rollouts.len(), result["rollouts"].as_array().unwrap().len());
    for (i, r) in rollouts.iter().enumerate() {
        assert_eq!(r["trace"], result["rollouts"][i]);
    }

    // The instance named instead: the same hand-over, the same plan.
    let named = post_json(&app, "/v1/plan", &json!({"instance": id, "completion": 50})).await;
    assert_eq!(named.status, StatusCode::OK, "{}", named.text());
    assert_eq!(timeless(named.json()), timeless(plan.clone()));

    // The same hand-over uploaded as multipart: the same plan.
    let png = base64::engine::general_purpose::STANDARD
        .decode(body["image_png_base64"].as_str().unwrap())
        .unwrap();
    let lines: Vec<&str> = body["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    let b = "bw-boundary-77";
    let mut mp = Vec::new();
    mp.extend(
        format!(
            "--{b}\r\nContent-Disposition: form-data; name=\"steps\"\r\n\r\n{}\n\r\n",
            lines.join("\n")
        )
        .bytes(),
    );
    mp.extend(format!("--{b}\r\nContent-Disposition: form-data; name=\"image\"; filename=\"i.png\"\r\nContent-Type: image/png\r\n\r\n").bytes());
    mp.extend(&png);
    mp.extend(format!("\r\n--{b}--\r\n").bytes());
    let m = send(
        &app,
        Request::post("/v1/plan")
            .header("content-type", format!("multipart/form-data; boundary={b}"))
            .body(Body::from(mp))
            .unwrap(),
    )
    .await;
    assert_eq!(m.status, StatusCode::OK, "{}", m.text());
    assert_eq!(timeless(m.json()), timeless(plan));
}

#[tokio::test]
async fn every_method_plans_with_sim_and_the_oracle_reaches_the_goal_of_an_instance() {
    let dir = tempfile::tempdir().unwrap();
    let c = config(dir.path());
    let w = c.scenario.clone();
    let ds = c.dataset.clone().unwrap();
    let (app, _) = app_of(c);
    let id = first_instance(&app).await;
    let mut body = hand_over_body(&app, &id).await;
    for m in Method::ALL {
        body["method"] = json!(m.as_str());
        let a = post_json(&app, "/v1/plan", &body).await;
        assert_eq!(a.status, StatusCode::OK, "{m}: {}", a.text());
        assert_eq!(a.json()["result"]["method"], m.as_str());
    }

    // The oracle, handed the instance's truth, plans from its true state to its task.
    let inst = ds.get(&id).unwrap();
    let a = post_json(
        &app,
        "/v1/plan",
        &json!({"instance": id, "model": "oracle", "completion": 50}),
    )
    .await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.text());
    let r = a.json()["result"].clone();
    assert_eq!(r["method"], "oracle");
    assert_eq!(r["task"], inst.task.as_str());
    let k = step_eval::cut(inst.len(), 50);
    let truth = inst.state(k).unwrap();
    assert_eq!(
        r["state"],
        serde_json::from_str::<Value>(&w.state_json(truth)).unwrap()
    );
    // Replayed with the scenario's rules from the true state, its steps reach the goal.
    let task = w.find_task(&inst.task).unwrap();
    let mut s = truth.clone();
    for text in r["steps"].as_array().unwrap() {
        let step = w.parse_step(text.as_str().unwrap()).unwrap();
        let next = w.outcomes(&s, &step);
        assert!(!next.is_empty(), "{text} cannot be done from {s:?}");
        s = next[0].1.clone();
    }
    assert_eq!(w.goal_distance(task, &s), 0);
    assert_eq!(r["d_t"].as_array().unwrap().last(), Some(&json!(0)));
    // Streamed: its whole plan step by step, then the same result.
    let s = post_json(
        &app,
        "/v1/plan?stream=true",
        &json!({"instance": id, "model": "oracle", "completion": 50}),
    )
    .await;
    let ev = events(&s.text());
    let (name, done) = ev.last().unwrap();
    assert_eq!(name, "done");
    assert_eq!(done["result"], r);
    let streamed: Vec<&Value> = ev
        .iter()
        .filter(|(n, _)| n == "step")
        .map(|(_, d)| &d["step"])
        .collect();
    assert_eq!(
        streamed,
        r["steps"].as_array().unwrap().iter().collect::<Vec<_>>()
    );
    // The oracle plans a named instance only.
    body["method"] = json!("step");
    body["model"] = json!("oracle");
    let a = post_json(&app, "/v1/plan", &body).await;
    assert_eq!(a.status, StatusCode::BAD_REQUEST);
}

#[tokio::test]
async fn a_bad_step_names_its_field_and_block_world_steps_are_not_blocksworlds() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let id = first_instance(&app).await;
    let good = hand_over_body(&app, &id).await;
    let first = good["steps"][0].clone();
    for (steps, needle) in [
        (json!([first, "Pick up block z"]), "steps[1]"),
        (json!(["Left: Pick block 1 | Right: Idle"]), "steps[0]"),
        (json!("Fly block a\n"), "steps[0]"),
    ] {
        let a = post_json(
            &app,
            "/v1/plan",
            &json!({"steps": steps, "image_png_base64": good["image_png_base64"]}),
        )
        .await;
        assert_eq!(a.status, StatusCode::BAD_REQUEST, "{steps}: {}", a.text());
        let m = a.json()["error"]["message"].as_str().unwrap().to_string();
        assert!(m.starts_with(needle), "{needle}: {m}");
        assert!(!m.contains('\n'), "{m}");
    }
}

#[tokio::test]
async fn render_draws_a_state_as_the_datasets_images_are_drawn() {
    let dir = tempfile::tempdir().unwrap();
    let c = config(dir.path());
    let w = c.scenario.clone();
    let ds = c.dataset.clone().unwrap();
    let (app, _) = app_of(c);
    // A recorded state in the view: the PNG is the dataset's own image of it, byte for byte.
    let inst = ds.evaluated().next().unwrap();
    for k in [0, inst.len() / 2, inst.len()] {
        let state: Value = serde_json::from_str(&w.state_json(&inst.states[k])).unwrap();
        let a = post_json(
            &app,
            "/v1/render",
            &json!({"state": state, "width": 160, "height": 120}),
        )
        .await;
        assert_eq!(a.status, StatusCode::OK, "{}", a.text());
        assert_eq!(a.headers[header::CONTENT_TYPE], "image/png");
        assert_eq!(step_io::decode_png(&a.body).unwrap(), (160, 120));
        let recorded = std::fs::read(ds.image_path(inst, k).unwrap()).unwrap();
        assert!(
            a.body == recorded,
            "state {k} of {} drawn differently",
            inst.id
        );
    }
    // A task's goal at the default size: a real PNG of it, unlike the start's.
    let tasks = get(&app, "/v1/tasks").await.json();
    let goal = post_json(&app, "/v1/render", &json!({"state": tasks[0]["goal"]})).await;
    assert_eq!(goal.status, StatusCode::OK, "{}", goal.text());
    assert_eq!(step_io::decode_png(&goal.body).unwrap(), (320, 240));
    let start: Value = serde_json::from_str(&w.state_json(&w.start())).unwrap();
    let start = post_json(&app, "/v1/render", &json!({"state": start})).await;
    assert_ne!(goal.body, start.body);

    // Not a Blocksworld state: a block on itself, a missing block, the block world's JSON.
    let mut on_itself = tasks[0]["goal"].clone();
    on_itself["block a"]["location"] = json!("block a");
    let mut missing = tasks[0]["goal"].clone();
    missing.as_object_mut().unwrap().remove("block c");
    let block_world = json!(step_world::TaskSet::builtin().unwrap().tasks[0].goal);
    for bad in [on_itself, missing, block_world] {
        let a = post_json(&app, "/v1/render", &json!({"state": bad})).await;
        assert_eq!(a.status, StatusCode::BAD_REQUEST, "{bad}: {}", a.text());
        let m = a.json()["error"]["message"].as_str().unwrap().to_string();
        assert!(m.starts_with("state: "), "{m}");
        assert!(!m.contains('\n'), "{m}");
    }
}

#[tokio::test]
async fn the_openapi_document_carries_blocksworlds_state_and_is_valid() {
    let dir = tempfile::tempdir().unwrap();
    let c = config(dir.path());
    let w = c.scenario.clone();
    let (app, _) = app_of(c);
    let doc = get(&app, "/openapi.json").await.json();
    assert_eq!(doc, step_serve::openapi::document_for(w.as_ref()));
    let state = &doc["components"]["schemas"]["State"];
    assert_eq!(
        state["required"],
        json!(["block a", "block b", "block c", "block d", "block e"]),
        "{state}"
    );
    let mut documented = std::collections::BTreeSet::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys() {
            documented.insert((method.to_ascii_uppercase(), path.clone()));
        }
    }
    let listed: std::collections::BTreeSet<(String, String)> = step_serve::ROUTES
        .iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    assert_eq!(documented, listed);
    common::assert_valid_openapi(&doc, dir.path());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_load_test_plans_blocksworld_hand_overs_over_real_http() {
    let dir = tempfile::tempdir().unwrap();
    let r = step_serve::bench::load(config(dir.path()), 2, 3, "step")
        .await
        .unwrap();
    assert_eq!((r.ok, r.errors), (6, 0), "{:?}", r.first_error);
    assert_eq!(r.model, "sim");
}

#[tokio::test]
async fn a_model_profile_is_asked_with_blocksworlds_prompts_and_answers_its_steps() {
    use step_llm::fake_server::{FakeReply, FakeServer};
    let server = FakeServer::start().await.unwrap();
    // The task question is answered with a Blocksworld task; every other question with
    // a one-step plan in Blocksworld's step texts.
    server.set_default(FakeReply::text("Pick up block a"));
    server.reply_when_contains("estimate which structure", FakeReply::text("Tower"));
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(dir.path());
    c.step_config = step_llm::StepConfig::parse(
        &format!(
            "[profiles.fake]\nmodel = \"fake-model\"\nbase_url = \"{}\"\napi_key_env = \"CELL_KEY\"\n\n\
             [profiles.fake.client]\ntimeout_ms = 5000\nmax_attempts = 1\nmax_total_ms = 10000\n\
             initial_backoff_ms = 1\nmax_backoff_ms = 5\nmax_concurrency = 8\n",
            server.base_url()
        ),
        "test.toml",
    )
    .unwrap();
    c.env = Arc::new(|k| (k == "CELL_KEY").then(|| "sk-test".to_string()));
    let (app, _) = app_of(c);
    let id = first_instance(&app).await;
    let mut body = hand_over_body(&app, &id).await;
    body["model"] = json!("fake");
    body["method"] = json!("baseline");
    let a = post_json(&app, "/v1/plan", &body).await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.text());
    let r = a.json()["result"].clone();
    assert!(
        r["label"].as_str().unwrap().starts_with("fake-model@"),
        "{}",
        r["label"]
    );
    assert_eq!(r["method"], "baseline");
    // The prompts the endpoint was sent are Blocksworld's: its tasks and its step texts,
    // none of the block world's.
    let sent: String = server
        .requests()
        .iter()
        .map(|q| step_llm::fake_server::last_user_text(&q.body))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(!sent.is_empty());
    assert!(sent.contains("Tower") && sent.contains("block a"), "{sent}");
    assert!(
        !sent.contains("Tuning fork") && !sent.contains("Lie-on-block"),
        "{sent}"
    );
    assert_eq!(r["task"], "Tower", "{r}");
    assert_eq!(r["steps"], json!(["Pick up block a"]), "{r}");
}
