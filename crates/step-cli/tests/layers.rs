//! The layers' dependencies point one way (STYLE.md): world → sim → llm → planner → eval →
//! serve → cli. A crate may depend only on the workspace crates listed for it here. `step-pddl`
//! sits at the world layer beside `step-world` and depends on no workspace crate (its
//! cross-check uses `step-world` and `step-sim` as dev-dependencies only).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::Path;

const ALLOWED: &[(&str, &[&str])] = &[
    ("step-world", &[]),
    ("step-pddl", &[]),
    ("step-sim", &["step-world"]),
    ("step-llm", &[]),
    ("step-planner", &["step-world", "step-sim", "step-llm"]),
    (
        "step-eval",
        &["step-world", "step-sim", "step-llm", "step-planner"],
    ),
    (
        "step-serve",
        &[
            "step-world",
            "step-sim",
            "step-llm",
            "step-planner",
            "step-eval",
        ],
    ),
    (
        "step-cli",
        &[
            "step-world",
            "step-sim",
            "step-llm",
            "step-planner",
            "step-eval",
            "step-serve",
        ],
    ),
];

#[test]
fn layers_depend_only_downwards() {
    let crates = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let allowed: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    let mut seen = 0;
    for entry in std::fs::read_dir(&crates).unwrap() {
        let dir = entry.unwrap().path();
        let manifest = dir.join("Cargo.toml");
        if !manifest.exists() {
            continue;
        }
        let doc: toml::Table = std::fs::read_to_string(&manifest).unwrap().parse().unwrap();
        let name = doc["package"]["name"].as_str().unwrap().to_string();
        let ok = allowed
            .get(name.as_str())
            .unwrap_or_else(|| panic!("{name}: a new crate needs a place in the layer list"));
        // Normal dependencies only: tests may use lower or higher layers' fakes.
        if let Some(deps) = doc.get("dependencies").and_then(|d| d.as_table()) {
            for dep in deps.keys().filter(|d| d.starts_with("step-")) {
                assert!(
                    ok.contains(&dep.as_str()),
                    "{name} must not depend on {dep}"
                );
            }
        }
        seen += 1;
    }
    assert_eq!(seen, ALLOWED.len());
}
