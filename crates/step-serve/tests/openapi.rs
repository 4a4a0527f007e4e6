//! `GET /openapi.json` matches the router: its paths and methods are exactly
//! `step_serve::ROUTES`, each of which the router answers (no 404 or 405), and it is a
//! valid OpenAPI 3.1 document under `openapi-spec-validator` (installed by `.ci/run`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::BTreeSet;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use common::*;

#[tokio::test]
async fn the_document_lists_exactly_the_routes_the_router_answers() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = app_of(config(dir.path()));
    let doc = get(&app, "/openapi.json").await.json();
    assert_eq!(doc["openapi"], "3.1.0");
    let mut documented = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys() {
            documented.insert((method.to_ascii_uppercase(), path.clone()));
        }
    }
    let listed: BTreeSet<(String, String)> = step_serve::ROUTES
        .iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    assert_eq!(documented, listed);
    for (method, path) in &listed {
        let concrete = path.replace("{id}", "no-such-instance");
        let req = Request::builder()
            .method(method.as_str())
            .uri(&concrete)
            .header("content-type", "application/json")
            .body(Body::from("{}"))
            .unwrap();
        let a = send(&app, req).await;
        assert_ne!(a.status, StatusCode::METHOD_NOT_ALLOWED, "{method} {path}");
        // A 404 may only be the instance lookup's own answer, not the router's.
        if a.status == StatusCode::NOT_FOUND {
            assert_ne!(
                a.json()["error"]["message"],
                "no such route (see /openapi.json)",
                "{method} {path}"
            );
        }
    }
    // And an unlisted route is the router's 404.
    let a = get(&app, "/v1/planx").await;
    assert_eq!(a.status, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn the_document_is_valid_openapi_3_1() {
    let dir = tempfile::tempdir().unwrap();
    common::assert_valid_openapi(&step_serve::openapi::document(), dir.path());
}
