//! The layers' dependencies point one way (STYLE.md): io → world → scenario → sim → llm →
//! planner → eval → serve → cli. A crate may depend only on the workspace crates listed for it here.
//! `step-io` (the one way a file is read) is the lowest layer and depends on nothing of
//! the workspace. `step-pddl` sits at the world layer beside `step-world` and depends on
//! no workspace crate but `step-io` (its cross-check uses `step-world` and `step-sim` as
//! dev-dependencies only). `step-scenario`, the scenario boundary, sits above both worlds
//! and below everything that plans, simulates or evaluates; `step-sim` draws and simulates
//! every scenario, so it may use both worlds.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::Path;

const ALLOWED: &[(&str, &[&str])] = &[
    ("step-io", &[]),
    ("step-world", &["step-io"]),
    ("step-pddl", &["step-io"]),
    ("step-scenario", &["step-io", "step-world", "step-pddl"]),
    (
        "step-sim",
        &["step-io", "step-world", "step-pddl", "step-scenario"],
    ),
    ("step-llm", &["step-io"]),
    (
        "step-planner",
        &[
            "step-io",
            "step-world",
            "step-pddl",
            "step-scenario",
            "step-sim",
            "step-llm",
        ],
    ),
    (
        "step-eval",
        &[
            "step-io",
            "step-world",
            "step-pddl",
            "step-scenario",
            "step-sim",
            "step-llm",
            "step-planner",
        ],
    ),
    (
        "step-serve",
        &[
            "step-io",
            "step-world",
            "step-pddl",
            "step-scenario",
            "step-sim",
            "step-llm",
            "step-planner",
            "step-eval",
        ],
    ),
    (
        "step-cli",
        &[
            "step-io",
            "step-world",
            "step-pddl",
            "step-scenario",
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

/// Ways of reading a file that bypass `step-io`'s checks (regular file, size cap,
/// confinement, whole-PNG decode).
const RAW_READS: &[&str] = &[
    "fs::read(",
    "fs::read_to_string(",
    "File::open(",
    "read_to_end(",
    "read_to_string(",
    "png::Decoder",
];

/// Reads that stay: `(file, pattern, why)`.
const ALLOWED_RAW_READS: &[(&str, &str, &str)] = &[
    (
        "step-eval/src/lock.rs",
        "read_to_string(",
        "the holder's pid, from the handle just locked, checked regular and read through take(64)",
    ),
    (
        "step-serve/src/bench.rs",
        "read_to_string(",
        "the kernel's /proc/self/status (the load test's RSS), a fixed path no user names",
    ),
    (
        "step-serve/src/bench.rs",
        "fs::read_to_string(",
        "the same line as above",
    ),
];

/// Library and binary code reads files only through `step-io` (tests may read what they
/// wrote). Code after a file's first `#[cfg(test)]` is test code.
#[test]
fn files_are_read_only_through_step_io() {
    let crates = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut stack = vec![crates.clone()];
    let mut offenders = Vec::new();
    let mut scanned = 0;
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let rel = path.strip_prefix(&crates).unwrap().display().to_string();
            if path.is_dir() {
                let top = rel.split('/').next().unwrap_or("");
                let inside_src = rel.split('/').nth(1).is_none_or(|d| d == "src");
                if top != "step-io" && inside_src && !rel.ends_with("target") {
                    stack.push(path);
                }
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") || !rel.contains("/src/") {
                continue;
            }
            scanned += 1;
            let text = std::fs::read_to_string(&path).unwrap();
            let code = text.split("#[cfg(test)]").next().unwrap_or("");
            for (i, line) in code.lines().enumerate() {
                let t = line.trim_start();
                if t.starts_with("//") {
                    continue;
                }
                for p in RAW_READS {
                    let allowed = ALLOWED_RAW_READS
                        .iter()
                        .any(|(f, q, _)| rel.ends_with(f) && q == p);
                    if t.contains(p) && !allowed {
                        offenders.push(format!("{rel}:{}: {}", i + 1, t));
                    }
                }
            }
        }
    }
    assert!(scanned > 50, "scanned only {scanned} files");
    assert!(
        offenders.is_empty(),
        "read files through step_io::read_bytes / read_text / read_png:\n{}",
        offenders.join("\n")
    );
}
