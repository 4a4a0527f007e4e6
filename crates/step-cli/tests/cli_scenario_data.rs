//! `step dataset … --scenario` and `step render --scenario` on a PDDL scenario
//! (Blocksworld), end to end through the binary: generate, check, stats, a corrupted
//! dataset caught with the instance and field named, rendering a view state.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;
use std::process::Output;

use common::{step, text};

use serde_json::{Value, json};

fn generate(dir: &Path, seed: &str) -> Output {
    step(&[
        "dataset",
        "generate",
        "--scenario",
        "blocksworld",
        "--instances",
        "12",
        "--seed",
        seed,
        "--out",
        dir.to_str().unwrap(),
    ])
}

/// Rewrite line `line` (zero-based) of `instances.jsonl`.
fn rewrite(dir: &Path, line: usize, f: impl Fn(&mut Value)) {
    let path = dir.join("instances.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut out = String::new();
    for (i, l) in text.lines().enumerate() {
        if i == line {
            let mut v: Value = serde_json::from_str(l).unwrap();
            f(&mut v);
            out.push_str(&serde_json::to_string(&v).unwrap());
        } else {
            out.push_str(l);
        }
        out.push('\n');
    }
    std::fs::write(&path, out).unwrap();
}

fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[1..4], b"PNG");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

#[test]
fn a_blocksworld_dataset_is_generated_checked_and_described() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bw");
    let out = generate(&dir, "5");
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("wrote 12 instances"),
        "{}",
        text(&out.stdout)
    );
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(meta["scenario"], "blocksworld");
    assert_eq!(meta["counts"]["instances"], 12);
    assert_eq!(meta["image_size"], json!({"width": 640, "height": 480}));
    let first: Value = serde_json::from_str(
        std::fs::read_to_string(dir.join("instances.jsonl"))
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    let img = std::fs::read(dir.join(first["images"][0].as_str().unwrap())).unwrap();
    assert_eq!(png_size(&img), (640, 480));
    assert!(first["states"][0]["block a"]["location"].is_string());

    // The same seed, the same bytes.
    let again = tmp.path().join("bw2");
    assert!(generate(&again, "5").status.success());
    for f in ["dataset.json", "instances.jsonl", "images/0003/2.png"] {
        assert_eq!(
            std::fs::read(dir.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }

    let out = step(&["dataset", "check", dir.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    assert!(
        text(&out.stdout).contains("12 instances"),
        "{}",
        text(&out.stdout)
    );
    assert!(text(&out.stdout).contains("0 problem(s)"));

    let out = step(&["dataset", "stats", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("instances: 12"),
        "{}",
        text(&out.stdout)
    );
    let out = step(&["dataset", "stats", dir.to_str().unwrap(), "--json"]);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["instances"], 12);
    assert_eq!(v["both_arms_pct"], 0.0);

    // The scenario given as a directory works too, and must be the dataset's.
    let scn = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/blocksworld");
    let out = step(&[
        "dataset",
        "check",
        dir.to_str().unwrap(),
        "--scenario",
        scn.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    let out = step(&[
        "dataset",
        "check",
        dir.to_str().unwrap(),
        "--scenario",
        "blocks",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stdout));
    assert!(
        text(&out.stderr).contains("blocksworld"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn check_catches_a_wrong_action_and_a_wrong_state_by_instance_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bw");
    assert!(generate(&dir, "1").status.success());
    // Instance 0001: its first step replaced by one that does not apply (nothing is
    // held at the start, so nothing can be put down or stacked).
    rewrite(&dir, 1, |v| {
        v["actions"][0] = json!("Put down block a");
        v["params"][0] = json!(["(put-down a)"]);
    });
    // Instance 0004: S_2 says block e is held when it is not (or the other way round).
    rewrite(&dir, 4, |v| {
        let s = &mut v["states"][2]["block e"]["location"];
        *s = json!(if s == "gripper" { "table" } else { "gripper" });
    });
    let out = step(&["dataset", "check", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stderr));
    let report = text(&out.stdout);
    assert!(
        report.contains("instance 0001, step 1, field actions[0]")
            && report.contains("does not apply"),
        "{report}"
    );
    assert!(
        report.contains("instance 0004, step 2, field states[2]")
            || report.contains("instance 0004, step 3, field states[2]"),
        "{report}"
    );
    assert!(report.contains("block e"), "{report}");
}

#[test]
fn render_draws_a_blocksworld_state_and_names_a_bad_one() {
    let tmp = tempfile::tempdir().unwrap();
    let state = tmp.path().join("s.json");
    std::fs::write(
        &state,
        json!({
            "block a": {"location": "block b"}, "block b": {"location": "table"},
            "block c": {"location": "gripper"}, "block d": {"location": "table"},
            "block e": {"location": "block d"}})
        .to_string(),
    )
    .unwrap();
    let png = tmp.path().join("i.png");
    let args = [
        "render",
        "--scenario",
        "blocksworld",
        "--state",
        state.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ];
    let out = step(&args);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(png_size(&bytes), (640, 480));
    // Deterministic.
    assert!(step(&args).status.success());
    assert_eq!(std::fs::read(&png).unwrap(), bytes);

    // Two blocks on one: a one-line error naming the file and what is wrong.
    std::fs::write(
        &state,
        json!({
            "block a": {"location": "block b"}, "block b": {"location": "table"},
            "block c": {"location": "block b"}, "block d": {"location": "table"},
            "block e": {"location": "table"}})
        .to_string(),
    )
    .unwrap();
    let out = step(&args);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.contains("s.json") && e.lines().count() == 1, "{e}");
    assert!(e.contains("block a") && e.contains("block c"), "{e}");
    // A value the view does not know.
    std::fs::write(
        &state,
        json!({
            "block a": {"location": "block z"}, "block b": {"location": "table"},
            "block c": {"location": "table"}, "block d": {"location": "table"},
            "block e": {"location": "table"}})
        .to_string(),
    )
    .unwrap();
    let out = step(&args);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.contains("s.json") && e.contains("block a"), "{e}");
}

/// Copy `scenarios/blocksworld` into `to`, editing its manifest with `f`.
fn own_scenario(to: &Path, f: impl Fn(&mut Value)) {
    let from = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/blocksworld");
    common::copy_tree(&from, to);
    let m = to.join("scenario.json");
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&m).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&m, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

#[test]
fn a_teams_own_scenario_folder_generates_and_an_unknown_renderer_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let scn = tmp.path().join("cell");
    own_scenario(&scn, |_| {});
    let ds = tmp.path().join("ds");
    let out = step(&[
        "dataset",
        "generate",
        "--scenario",
        scn.to_str().unwrap(),
        "--instances",
        "5",
        "--no-images",
        "--out",
        ds.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    // check finds the scenario by its folder.
    let out = step(&[
        "dataset",
        "check",
        ds.to_str().unwrap(),
        "--scenario",
        scn.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}{}",
        text(&out.stdout),
        text(&out.stderr)
    );

    let bad = tmp.path().join("bad");
    own_scenario(&bad, |v| v["renderer"] = json!({"name": "voxels"}));
    let state = tmp.path().join("s.json");
    std::fs::write(
        &state,
        json!({"block a": {"location": "table"}, "block b": {"location": "table"},
            "block c": {"location": "table"}, "block d": {"location": "table"},
            "block e": {"location": "table"}})
        .to_string(),
    )
    .unwrap();
    let out = step(&[
        "render",
        "--scenario",
        bad.to_str().unwrap(),
        "--state",
        state.to_str().unwrap(),
        "--out",
        tmp.path().join("i.png").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(
        e.contains("scenario.json") && e.contains("renderer.name") && e.contains("voxels"),
        "{e}"
    );
    let out = step(&[
        "dataset",
        "generate",
        "--scenario",
        bad.to_str().unwrap(),
        "--instances",
        "2",
        "--out",
        tmp.path().join("ds2").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("renderer.name"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn a_block_world_dataset_checks_as_before_even_with_a_broken_dataset_json() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("blocks");
    let out = step(&[
        "dataset",
        "generate",
        "--instances",
        "2",
        "--no-images",
        "--out",
        ds.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(ds.join("dataset.json")).unwrap()).unwrap();
    assert!(
        meta.get("scenario").is_none(),
        "the block world's dataset.json is unchanged"
    );
    let out = step(&["dataset", "check", ds.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stdout));
    // Read with another scenario: refused, naming both.
    let out = step(&[
        "dataset",
        "check",
        ds.to_str().unwrap(),
        "--scenario",
        "blocksworld",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.contains("`blocks`") && e.contains("`blocksworld`"), "{e}");
    // A broken dataset.json is a problem the check reports (exit 1), not a refusal.
    std::fs::write(ds.join("dataset.json"), "{").unwrap();
    let out = step(&["dataset", "check", ds.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("dataset.json"),
        "{}",
        text(&out.stdout)
    );
}
