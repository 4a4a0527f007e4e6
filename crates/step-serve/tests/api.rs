//! The API through the one router, request by request (`oneshot`): plans, streams,
//! the small routes, errors and caps.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use common::*;
use serde_json::{Value, json};
use step_planner::Method;

#[tokio::test]
async fn a_plan_answers_the_json_of_step_plan_and_the_stream_ends_with_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let id = first_instance(&app).await;
    let body = hand_over_body(&app, &id).await;
    let a = post_json(&app, "/v1/plan", &body).await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.text());
    let plan = a.json();
    let keys: Vec<&String> = plan.as_object().unwrap().keys().collect();
    assert_eq!(keys, ["calls", "result", "wall_ms"]);
    assert_eq!(plan["result"]["method"], "step");
    assert_eq!(plan["result"]["label"], "simulated model");
    assert!(plan["calls"]["calls"].as_u64().unwrap() > 0);
    assert!(!plan["result"]["steps"].as_array().unwrap().is_empty());

    let s = post_json(&app, "/v1/plan?stream=true", &body).await;
    assert_eq!(s.status, StatusCode::OK);
    assert_eq!(s.headers[header::CONTENT_TYPE], "text/event-stream");
    let ev = events(&s.text());
    let names: Vec<&str> = ev.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names.last(), Some(&"done"), "{names:?}");
    let (_, done) = ev.last().unwrap();
    assert_eq!(timeless(done.clone()), timeless(plan.clone()));
    // Task and state first (in either order), every step in order before done, with
    // the parameters of the final plan.
    let mut first_two = names[..2].to_vec();
    first_two.sort();
    assert_eq!(first_two, ["state_estimated", "task_estimated"]);
    let steps: Vec<&Value> = ev
        .iter()
        .filter(|(n, _)| n == "step")
        .map(|(_, d)| d)
        .collect();
    let result = &plan["result"];
    assert_eq!(steps.len(), result["steps"].as_array().unwrap().len());
    for (i, s) in steps.iter().enumerate() {
        assert_eq!(s["index"], i);
        assert_eq!(s["step"], result["steps"][i]);
        assert_eq!(s["params"], result["params"][i]);
        assert_eq!(s["state"], result["states"][i + 1]);
    }
    let rollouts = ev.iter().filter(|(n, _)| n == "rollout").count();
    assert_eq!(rollouts, result["rollouts"].as_array().unwrap().len());
}

#[tokio::test]
async fn a_multipart_upload_plans_like_the_json_body() {
    use base64::Engine as _;
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let id = first_instance(&app).await;
    let mut body = hand_over_body(&app, &id).await;
    body["rollouts"] = json!(2);
    let json_plan = post_json(&app, "/v1/plan", &body).await.json();
    let png = base64::engine::general_purpose::STANDARD
        .decode(body["image_png_base64"].as_str().unwrap())
        .unwrap();
    let steps: Vec<&str> = body["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    let b = "step-boundary-1234";
    let mut mp = Vec::new();
    mp.extend(format!("--{b}\r\nContent-Disposition: form-data; name=\"steps\"; filename=\"a.txt\"\r\n\r\n{}\n\r\n", steps.join("\n")).bytes());
    mp.extend(format!("--{b}\r\nContent-Disposition: form-data; name=\"image\"; filename=\"i.png\"\r\nContent-Type: image/png\r\n\r\n").bytes());
    mp.extend(&png);
    mp.extend(
        format!(
            "\r\n--{b}\r\nContent-Disposition: form-data; name=\"rollouts\"\r\n\r\n2\r\n--{b}--\r\n"
        )
        .bytes(),
    );
    let a = send(
        &app,
        Request::post("/v1/plan")
            .header("content-type", format!("multipart/form-data; boundary={b}"))
            .body(Body::from(mp))
            .unwrap(),
    )
    .await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.text());
    assert_eq!(timeless(a.json()), timeless(json_plan));
}

#[tokio::test]
async fn every_method_of_the_planner_is_offered_and_planned() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let o = get(&app, "/v1/options").await.json();
    let methods: Vec<String> = Method::ALL.iter().map(ToString::to_string).collect();
    assert_eq!(o["methods"], json!(methods));
    let profiles = step_llm::StepConfig::builtin().unwrap().profiles;
    for p in profiles.keys() {
        assert!(o["models"].as_array().unwrap().contains(&json!(p)), "{p}");
    }
    let id = first_instance(&app).await;
    let mut body = hand_over_body(&app, &id).await;
    for m in Method::ALL {
        body["method"] = json!(m.as_str());
        let a = post_json(&app, "/v1/plan", &body).await;
        assert_eq!(a.status, StatusCode::OK, "{m}: {}", a.text());
        assert_eq!(a.json()["result"]["method"], m.as_str());
    }
}

#[tokio::test]
async fn the_oracle_plans_a_named_instance_only() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let id = first_instance(&app).await;
    let a = post_json(
        &app,
        "/v1/plan",
        &json!({"instance": id, "model": "oracle"}),
    )
    .await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.text());
    assert_eq!(a.json()["result"]["method"], "oracle");
    let mut body = hand_over_body(&app, &id).await;
    body["model"] = json!("oracle");
    let a = post_json(&app, "/v1/plan", &body).await;
    assert_eq!(a.status, StatusCode::BAD_REQUEST);
    assert!(
        a.json()["error"]["message"]
            .as_str()
            .unwrap()
            .contains("instance")
    );
}

#[tokio::test]
async fn bad_requests_are_400_with_the_field_named() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let id = first_instance(&app).await;
    let good = hand_over_body(&app, &id).await;
    // A PNG cut in half: its header is fine, its data is not, and it must be refused before
    // any model sees it.
    let truncated = {
        use base64::Engine as _;
        let b64 = base64::engine::general_purpose::STANDARD;
        let png = b64
            .decode(good["image_png_base64"].as_str().unwrap())
            .unwrap();
        b64.encode(&png[..png.len() / 2])
    };
    let cases: Vec<(Value, &str)> = vec![
        (
            json!({"steps": good["steps"], "image_png_base64": good["image_png_base64"], "rollouts": 0}),
            "rollouts: 0: rollouts run from 1 to 20",
        ),
        (
            json!({"instance": id, "completion": 100}),
            "completion: 100: a completion is a percentage in 1..=99",
        ),
        (
            json!({"steps": good["steps"], "image_png_base64": truncated}),
            "image",
        ),
        (
            json!({"steps": ["Left: Fly | Right: Idle"], "image_png_base64": good["image_png_base64"]}),
            "steps[0]",
        ),
        (
            json!({"steps": good["steps"], "image_png_base64": "!!!"}),
            "image_png_base64",
        ),
        (
            json!({"steps": good["steps"], "image_png_base64": "aGVsbG8="}),
            "not a PNG",
        ),
        (json!({"steps": good["steps"]}), "give a hand-over"),
        (
            json!({"steps": good["steps"], "image_png_base64": good["image_png_base64"], "method": "magic"}),
            "unknown method `magic`",
        ),
        (
            json!({"steps": good["steps"], "image_png_base64": good["image_png_base64"], "model": "gpt-9"}),
            "unknown model `gpt-9`",
        ),
        (
            json!({"steps": good["steps"], "image_png_base64": good["image_png_base64"], "schedule": "later"}),
            "schedule",
        ),
        (
            json!({"steps": good["steps"], "image_png_base64": good["image_png_base64"], "rollout": 2}),
            "unknown field `rollout`",
        ),
        (json!({"instance": "nope"}), "no instance"),
    ];
    for (body, needle) in cases {
        let a = post_json(&app, "/v1/plan", &body).await;
        assert!(a.status.is_client_error(), "{needle}: {}", a.status);
        let m = a.json()["error"]["message"].as_str().unwrap().to_string();
        assert!(m.contains(needle), "{needle}: {m}");
        assert!(!m.contains('\n'));
    }
    let a = send(
        &app,
        Request::post("/v1/plan")
            .header("content-type", "application/json")
            .body(Body::from("{not json"))
            .unwrap(),
    )
    .await;
    assert_eq!(a.status, StatusCode::BAD_REQUEST);
    assert!(
        a.json()["error"]["message"]
            .as_str()
            .unwrap()
            .contains("line 1")
    );
    let a = send(
        &app,
        Request::post("/v1/plan")
            .header("content-type", "text/plain")
            .body(Body::from("{}"))
            .unwrap(),
    )
    .await;
    assert_eq!(a.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    let a = get(&app, "/v2/nothing").await;
    assert_eq!(
        (a.status, a.json()["error"]["code"].clone()),
        (StatusCode::NOT_FOUND, json!("not_found"))
    );
    let a = get(&app, "/v1/plan").await;
    assert_eq!(a.status, StatusCode::METHOD_NOT_ALLOWED);
}

#[tokio::test]
async fn bodies_images_and_step_lists_over_their_caps_are_413() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(dir.path());
    c.limits.max_steps = 3;
    c.limits.max_image_bytes = 2_000;
    c.limits.max_body_bytes = 50_000;
    let (app, state) = app_of(c);
    let id = first_instance(&app).await;
    let good = hand_over_body(&app, &id).await;
    let steps = vec![json!("Left: Idle | Right: Idle"); 4];
    let a = post_json(
        &app,
        "/v1/plan",
        &json!({"steps": steps, "image_png_base64": good["image_png_base64"]}),
    )
    .await;
    assert_eq!(a.status, StatusCode::PAYLOAD_TOO_LARGE, "{}", a.text());
    assert!(a.text().contains("over the cap of 3"));
    let big = base64_png(3_000);
    let a = post_json(
        &app,
        "/v1/plan",
        &json!({"steps": ["Left: Idle | Right: Idle"], "image_png_base64": big}),
    )
    .await;
    assert_eq!(a.status, StatusCode::PAYLOAD_TOO_LARGE, "{}", a.text());
    let huge = "x".repeat(60_000);
    let a = post_json(&app, "/v1/plan", &json!({"steps": huge})).await;
    assert_eq!(a.status, StatusCode::PAYLOAD_TOO_LARGE, "{}", a.text());
    assert_eq!(a.json()["error"]["code"], "too_large");
    let m = state.metrics().render(0);
    assert!(
        m.contains("step_plans_refused_total{reason=\"too_large\"} 3"),
        "{m}"
    );
}

/// A PNG signature followed by `len` bytes, in base64.
fn base64_png(len: usize) -> String {
    use base64::Engine as _;
    let mut v = b"\x89PNG\r\n\x1a\n".to_vec();
    v.resize(len, 0);
    base64::engine::general_purpose::STANDARD.encode(v)
}

#[tokio::test(start_paused = true)]
async fn a_full_server_answers_503_with_retry_after_and_a_slow_plan_times_out() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(dir.path());
    c.limits.max_concurrent_plans = 1;
    c.limits.retry_after_secs = 7;
    c.limits.plan_timeout = Duration::from_secs(3);
    // GPT-4o-like latency: a STEP plan takes far longer than 3 s of (virtual) time.
    c.sim_latency = Some(1.0);
    let (app, state) = app_of(c);
    let id = first_instance(&app).await;
    let body = hand_over_body(&app, &id).await;
    let app2 = app.clone();
    let body2 = body.clone();
    let slow = tokio::spawn(async move { post_json(&app2, "/v1/plan", &body2).await });
    while state.plans_in_flight() == 0 {
        tokio::task::yield_now().await;
    }
    let busy = post_json(&app, "/v1/plan", &body).await;
    assert_eq!(
        busy.status,
        StatusCode::SERVICE_UNAVAILABLE,
        "{}",
        busy.text()
    );
    assert_eq!(busy.headers[header::RETRY_AFTER], "7");
    assert_eq!(busy.json()["error"]["code"], "busy");
    let slow = slow.await.unwrap();
    assert_eq!(slow.status, StatusCode::GATEWAY_TIMEOUT, "{}", slow.text());
    assert_eq!(slow.json()["error"]["code"], "timeout");
    assert_eq!(state.plans_in_flight(), 0);
    let m = state.metrics().render(0);
    assert!(m.contains("outcome=\"timeout\"} 1"), "{m}");
    assert!(
        m.contains("step_plans_refused_total{reason=\"busy\"} 1"),
        "{m}"
    );
}

#[tokio::test]
async fn draining_refuses_new_plans_but_answers_health() {
    let dir = tempfile::tempdir().unwrap();
    let (app, state) = app_of(config(dir.path()));
    let id = first_instance(&app).await;
    let body = hand_over_body(&app, &id).await;
    state.drain();
    let a = post_json(&app, "/v1/plan", &body).await;
    assert_eq!(a.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(a.json()["error"]["code"], "shutting_down");
    assert!(a.headers.contains_key(header::RETRY_AFTER));
    assert_eq!(get(&app, "/healthz").await.json()["status"], "draining");
}

#[tokio::test]
async fn a_token_guards_every_route_but_health_and_the_page() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(dir.path());
    c.token = step_serve::Token::new("cell-7-token");
    let (app, _) = app_of(c);
    for path in [
        "/v1/tasks",
        "/metrics",
        "/openapi.json",
        "/v1/options",
        "/v1/instances",
    ] {
        let a = get(&app, path).await;
        assert_eq!(a.status, StatusCode::UNAUTHORIZED, "{path}");
        assert!(!a.text().contains("cell-7-token"));
    }
    let wrong = send(
        &app,
        Request::get("/v1/tasks")
            .header("authorization", "Bearer cell-7-tokeX")
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert_eq!(wrong.status, StatusCode::UNAUTHORIZED);
    let right = send(
        &app,
        Request::get("/v1/tasks")
            .header("authorization", "Bearer cell-7-token")
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert_eq!(right.status, StatusCode::OK);
    assert_eq!(get(&app, "/healthz").await.status, StatusCode::OK);
    assert_eq!(get(&app, "/").await.status, StatusCode::OK);
    let a = post_json(&app, "/v1/plan", &json!({})).await;
    assert_eq!(a.status, StatusCode::UNAUTHORIZED);
}

#[tokio::test]
async fn no_cors_headers_unless_an_origin_is_configured() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let preflight = || {
        Request::options("/v1/plan")
            .header("origin", "http://hmi.local")
            .header("access-control-request-method", "POST")
            .body(Body::empty())
            .unwrap()
    };
    let a = send(&app, preflight()).await;
    assert!(!a.headers.contains_key(header::ACCESS_CONTROL_ALLOW_ORIGIN));
    assert_eq!(a.status, StatusCode::FORBIDDEN);
    assert!(
        !get(&app, "/v1/tasks")
            .await
            .headers
            .contains_key(header::ACCESS_CONTROL_ALLOW_ORIGIN)
    );

    let mut c = config(dir.path().join("b").as_path());
    c.cors_origin = Some("http://hmi.local".into());
    let (app, _) = app_of(c);
    let a = send(&app, preflight()).await;
    assert_eq!(a.status, StatusCode::NO_CONTENT);
    assert_eq!(
        a.headers[header::ACCESS_CONTROL_ALLOW_ORIGIN],
        "http://hmi.local"
    );
    assert_eq!(
        get(&app, "/v1/tasks").await.headers[header::ACCESS_CONTROL_ALLOW_ORIGIN],
        "http://hmi.local"
    );
}

#[tokio::test]
async fn tasks_schema_render_instances_and_the_page() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let tasks = get(&app, "/v1/tasks").await.json();
    let names: Vec<&str> = tasks
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    assert_eq!(names.len(), 8);
    assert!(names.contains(&"Tuning fork") && names.contains(&"Stacking"));
    assert_eq!(
        get(&app, "/v1/schema").await.json(),
        step_world::schema::state_schema()
    );
    let goal = &tasks[0]["goal"];
    let a = post_json(
        &app,
        "/v1/render",
        &json!({"state": goal, "width": 64, "height": 48}),
    )
    .await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.text());
    assert_eq!(a.headers[header::CONTENT_TYPE], "image/png");
    assert!(a.body.starts_with(b"\x89PNG"));
    let a = post_json(&app, "/v1/render", &json!({"state": {"block 1": {}}})).await;
    assert_eq!(a.status, StatusCode::BAD_REQUEST);
    // A state that breaks a rule (a perception error) cannot be drawn: the rule is named.
    let mut bad = goal.clone();
    bad["block 1"]["specific_location"] = json!("center");
    bad["block 1"]["location"] = json!("table");
    let a = post_json(&app, "/v1/render", &json!({"state": bad})).await;
    assert_eq!(a.status, StatusCode::BAD_REQUEST);
    assert!(
        a.text()
            .contains("specific_location is NA unless on a block"),
        "{}",
        a.text()
    );
    // Instances carry no task: that is the scorer's.
    let list = get(&app, "/v1/instances").await.json();
    assert!(list[0].get("task").is_none());
    let id = first_instance(&app).await;
    let h = get(&app, &format!("/v1/instances/{id}?completion=30"))
        .await
        .json();
    assert_eq!(
        h["k"].as_u64().unwrap() as usize,
        h["steps"].as_array().unwrap().len()
    );
    let page = get(&app, "/").await;
    assert_eq!(page.status, StatusCode::OK);
    assert!(page.text().contains("/v1/plan?stream=true"));
}

#[tokio::test]
async fn metrics_count_requests_plans_calls_and_tokens() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let id = first_instance(&app).await;
    let body = hand_over_body(&app, &id).await;
    let plan = post_json(&app, "/v1/plan", &body).await.json();
    let m = get(&app, "/metrics").await;
    assert!(
        m.headers[header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("text/plain; version=0.0.4")
    );
    let m = m.text();
    assert!(
        m.contains("step_http_requests_total{route=\"/v1/plan\",status=\"200\"} 1"),
        "{m}"
    );
    assert!(
        m.contains("step_plans_total{method=\"step\",model=\"sim\",outcome=\""),
        "{m}"
    );
    let calls = plan["calls"]["calls"].as_u64().unwrap();
    assert!(
        m.contains(&format!("step_model_calls_total {calls}\n")),
        "{m}"
    );
    let tin = plan["calls"]["tokens_in"].as_u64().unwrap();
    assert!(
        m.contains(&format!(
            "step_model_tokens_total{{direction=\"in\"}} {tin}\n"
        )),
        "{m}"
    );
    assert!(m.contains("step_plan_duration_seconds_count 1\n"), "{m}");
    assert!(
        m.contains("step_http_request_duration_seconds_bucket{le=\"+Inf\"}"),
        "{m}"
    );
    // Every sample line is `name{labels} value` or `name value`.
    for line in m.lines().filter(|l| !l.starts_with('#')) {
        let (_, v) = line.rsplit_once(' ').unwrap();
        assert!(v.parse::<f64>().is_ok(), "{line}");
    }
}
