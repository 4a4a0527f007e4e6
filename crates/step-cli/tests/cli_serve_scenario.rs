//! `step serve --scenario` through the binary, over real HTTP on 127.0.0.1: the built-in
//! Blocksworld served without a dataset, a Blocksworld dataset served with the scenario
//! its `dataset.json` names (sim and the oracle plan an instance), and a `--scenario`
//! that contradicts the dataset refused with exit code 2.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;

use common::{Server, step, text};
use serde_json::{Value, json};

fn blocksworld_dataset(dir: &Path) {
    let out = step(&[
        "dataset",
        "generate",
        "--scenario",
        "blocksworld",
        "--out",
        dir.to_str().unwrap(),
        "--instances",
        "8",
        "--operators",
        "3",
        "--example-operators",
        "1",
        "--width",
        "160",
        "--height",
        "120",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
}

#[test]
fn the_built_in_blocksworld_is_served_without_a_dataset() {
    let server = Server::start(&["--scenario", "blocksworld", "--model", "sim"]);
    assert!(
        server.banner.contains("scenario blocksworld"),
        "{}",
        server.banner
    );
    let (status, o) = server.request("GET", "/v1/options", None);
    assert_eq!(status, 200);
    assert_eq!(o["scenario"]["name"], "blocksworld");
    assert_eq!(o["scenario"]["arms"], json!(["Arm"]));
    let (_, tasks) = server.request("GET", "/v1/tasks", None);
    assert!(
        tasks
            .as_array()
            .unwrap()
            .iter()
            .any(|t| t["name"] == "Tower"),
        "{tasks}"
    );
    let (_, schema) = server.request("GET", "/v1/schema", None);
    assert!(schema.to_string().contains("block a"), "{schema}");
    let (status, _) = server.request("GET", "/v1/instances", None);
    assert_eq!(status, 404);
}

#[test]
fn a_blocksworld_dataset_is_served_with_its_scenario_and_a_contradicting_one_is_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    blocksworld_dataset(&ds);
    let d = ds.to_str().unwrap();

    let server = Server::start(&["--scenes", d, "--model", "sim"]);
    assert!(
        server.banner.contains("scenario blocksworld"),
        "{}",
        server.banner
    );
    let (_, list) = server.request("GET", "/v1/instances", None);
    let id = list[0]["id"].as_str().unwrap().to_string();
    let (status, plan) = server.request("POST", "/v1/plan", Some(&json!({"instance": id})));
    assert_eq!(status, 200, "{plan}");
    assert_eq!(plan["result"]["label"], "simulated model");
    assert_eq!(plan["result"]["options"]["tasks"], "blocksworld");
    let (status, plan) = server.request(
        "POST",
        "/v1/plan",
        Some(&json!({"instance": id, "model": "oracle"})),
    );
    assert_eq!(status, 200, "{plan}");
    assert_eq!(plan["result"]["method"], "oracle");
    assert_eq!(
        plan["result"]["d_t"].as_array().unwrap().last(),
        Some(&json!(0))
    );
    drop(server);

    // Naming the dataset's own scenario is the same service.
    let server = Server::start(&["--scenes", d, "--scenario", "blocksworld"]);
    assert!(server.banner.contains("scenario blocksworld"));
    drop(server);

    // Another scenario than the dataset's: one line naming both, exit 2.
    let out = step(&["serve", "--scenes", d, "--scenario", "blocks"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(
        err.contains("dataset.json")
            && err.contains("`blocksworld`")
            && err.contains("`blocks`")
            && err.trim().lines().count() == 1,
        "{err}"
    );
    let out = step(&["serve", "--scenario", "no-such-scenario"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));

    // The load test over the same dataset.
    let out = step(&[
        "bench",
        "serve",
        "--scenes",
        d,
        "--clients",
        "1",
        "--requests",
        "2",
        "--method",
        "baseline",
        "--json",
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((r["ok"].clone(), r["errors"].clone()), (json!(2), json!(0)));
}
