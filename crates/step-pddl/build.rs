//! Embeds every scenario directory under the workspace's `scenarios/` into the crate, so
//! that `--scenario NAME` works from any folder: a generated table of
//! `(scenario, [(relative path, include_bytes!)])`, sorted, re-generated when anything
//! under `scenarios/` changes. No scenario is named here: a new directory is a new entry.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn main() {
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let root = manifest.join("..").join("..").join("scenarios");
    println!("cargo:rerun-if-changed={}", root.display());
    let mut scenarios: Vec<(String, Vec<(String, PathBuf)>)> = Vec::new();
    if let Ok(entries) = std::fs::read_dir(&root) {
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        for dir in dirs {
            let Some(name) = dir.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            if name.starts_with('.') {
                continue;
            }
            println!("cargo:rerun-if-changed={}", dir.display());
            let mut files = Vec::new();
            walk(&dir, &dir, &mut files);
            files.sort();
            scenarios.push((name.to_string(), files));
        }
    }
    let mut out = String::new();
    out.push_str(
        "/// Every directory under `scenarios/`, embedded at build time: (name, files), each \
         file as (path relative to the scenario's folder, bytes), both sorted.\n",
    );
    out.push_str("pub static BUILTIN: &[EmbeddedScenario] = &[\n");
    for (name, files) in &scenarios {
        let _ = writeln!(out, "    ({name:?}, &[");
        for (rel, path) in files {
            let abs = std::fs::canonicalize(path).unwrap_or_else(|_| path.clone());
            let _ = writeln!(
                out,
                "        ({rel:?}, include_bytes!({:?})),",
                abs.display().to_string()
            );
        }
        out.push_str("    ]),\n");
    }
    out.push_str("];\n");
    let dest = PathBuf::from(std::env::var_os("OUT_DIR").unwrap_or_default()).join("builtin.rs");
    if let Err(e) = std::fs::write(&dest, out) {
        println!("cargo:warning=cannot write {}: {e}", dest.display());
        std::process::exit(1);
    }
}

/// Every regular file under `dir` (hidden ones skipped), as (path relative to `base` with
/// `/` separators, path).
fn walk(base: &Path, dir: &Path, out: &mut Vec<(String, PathBuf)>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.filter_map(Result::ok) {
        let path = e.path();
        let hidden = path
            .file_name()
            .and_then(|n| n.to_str())
            .is_none_or(|n| n.starts_with('.'));
        if hidden {
            continue;
        }
        if path.is_dir() {
            println!("cargo:rerun-if-changed={}", path.display());
            walk(base, &path, out);
        } else if path.is_file() {
            let Ok(rel) = path.strip_prefix(base) else {
                continue;
            };
            let parts: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            out.push((parts.join("/"), path));
        }
    }
}
