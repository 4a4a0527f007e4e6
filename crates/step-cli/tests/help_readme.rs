//! The README's command table and the binary's help agree, both ways: every subcommand
//! of `step help` (down to the leaves: `domain tasks`, `bench latency`) has a row, every
//! row names a subcommand that exists, and each row names exactly the flags of its
//! subcommand's `--help`. A new flag or subcommand fails this test until the README
//! says what it is.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Flags every command has, which the table does not repeat.
const COMMON: [&str; 3] = ["help", "version", "verbose"];

/// `step PATH --help` (the long help), or with `short` the one-line-per-option `-h`.
fn help_as(path: &[&str], short: bool) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_step"))
        .args(path)
        .arg(if short { "-h" } else { "--help" })
        .output()
        .unwrap();
    assert!(out.status.success(), "step {path:?} --help");
    String::from_utf8(out.stdout).unwrap()
}

fn help(path: &[&str]) -> String {
    help_as(path, false)
}

/// The lines of a help section (`Commands:`, `Options:`), up to the next blank line.
fn section<'a>(text: &'a str, name: &str) -> Vec<&'a str> {
    text.lines()
        .skip_while(|l| l.trim() != name)
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .collect()
}

fn flags_in(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let b = text.as_bytes();
    let mut i = 0;
    while let Some(at) = text[i..].find("--") {
        let start = i + at + 2;
        let end = start
            + text[start..]
                .find(|c: char| !(c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-'))
                .unwrap_or(text.len() - start);
        // `--x` only at a word start, and followed by a letter.
        let word_start = i + at == 0 || !b[i + at - 1].is_ascii_alphanumeric();
        if word_start && end > start && b[start].is_ascii_lowercase() {
            out.insert(text[start..end].trim_end_matches('-').to_string());
        }
        i = end.max(start);
    }
    out
}

/// Every leaf subcommand of the binary with its flags.
fn leaves(path: &mut Vec<&'static str>, out: &mut BTreeMap<String, BTreeSet<String>>) {
    let text = help_as(path, true);
    let subs: Vec<&'static str> = section(&text, "Commands:")
        .iter()
        .filter(|l| l.starts_with("  ") && !l.starts_with("   "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(|c| &*Box::leak(c.to_string().into_boxed_str()))
        .collect();
    if subs.is_empty() {
        let flags = section(&text, "Options:")
            .iter()
            .filter(|l| l.starts_with("  -") || l.starts_with("      --"))
            .filter_map(|l| {
                flags_in(l.split("  ").find(|s| !s.is_empty()).unwrap_or(""))
                    .into_iter()
                    .next()
            })
            .filter(|f| !COMMON.contains(&f.as_str()))
            .collect();
        out.insert(path.join(" "), flags);
        return;
    }
    for s in subs {
        path.push(s);
        leaves(path, out);
        path.pop();
    }
}

/// The README's table rows: the subcommands of the row's first cell, and every flag the
/// row names.
fn readme_rows() -> Vec<(Vec<String>, BTreeSet<String>)> {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    let table: Vec<&str> = readme
        .lines()
        .skip_while(|l| !l.starts_with("| command | what it does |"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .collect();
    assert!(!table.is_empty(), "the README's command table is missing");
    table
        .iter()
        .map(|row| {
            let first = row
                .trim_start_matches('|')
                .split(" | ")
                .next()
                .unwrap_or_default();
            let commands = first
                .split('`')
                .skip(1)
                .step_by(2)
                .filter_map(|span| span.strip_prefix("step "))
                .map(|rest| {
                    rest.split_whitespace()
                        .take_while(|w| {
                            w.chars().all(|c| c.is_ascii_lowercase() || c == '-')
                                && !w.starts_with('-')
                        })
                        .collect::<Vec<_>>()
                        .join(" ")
                })
                .collect();
            let flags = flags_in(row)
                .into_iter()
                .filter(|f| !COMMON.contains(&f.as_str()))
                .collect();
            (commands, flags)
        })
        .collect()
}

#[test]
fn the_readme_table_and_the_help_name_the_same_commands_and_flags() {
    let mut binary = BTreeMap::new();
    leaves(&mut Vec::new(), &mut binary);
    assert!(binary.contains_key("domain tasks"), "{binary:?}");
    assert!(binary.contains_key("bench latency"), "{binary:?}");
    let rows = readme_rows();
    let mut problems = Vec::new();
    let documented: BTreeSet<&String> = rows.iter().flat_map(|(c, _)| c).collect();
    for cmd in binary.keys() {
        if !documented.contains(cmd) {
            problems.push(format!(
                "`step {cmd}` has no row in the README's command table"
            ));
        }
    }
    for (commands, row_flags) in &rows {
        let mut union = BTreeSet::new();
        for cmd in commands {
            let Some(flags) = binary.get(cmd) else {
                problems.push(format!(
                    "README row `step {cmd}`: no such subcommand in `step help`"
                ));
                continue;
            };
            for f in flags.difference(row_flags) {
                problems.push(format!("`step {cmd} --{f}` is not in its README row"));
            }
            union.extend(flags.iter().cloned());
        }
        for f in row_flags.difference(&union) {
            problems.push(format!(
                "README row {commands:?} names --{f}, which none of its subcommands has"
            ));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_help_names_every_schedule_and_what_a_report_writes() {
    for path in [&["eval"][..], &["plan"], &["bench", "latency"]] {
        let text = help(path);
        if path == ["bench", "latency"] {
            // The bench runs every schedule as a mode; it has no --schedule.
            assert!(!flags_in(&text).contains("schedule"));
            continue;
        }
        for s in [
            "sequential",
            "concurrent",
            "pipelined",
            "speculative",
            "streaming",
        ] {
            assert!(
                text.contains(s),
                "step {path:?} --help omits the schedule {s}"
            );
        }
    }
    let report = help(&["report"]);
    for what in [
        "report.html",
        "plots",
        "storyboards",
        "report.md",
        "report.json",
    ] {
        assert!(
            report.contains(what),
            "step report --help omits {what}:\n{report}"
        );
    }
}

#[test]
fn flag_parsing_finds_words_only() {
    let f = flags_in("`step x [--out DIR] [--no-images]` a--b --9 --state-text T");
    assert_eq!(
        f.into_iter().collect::<Vec<_>>(),
        ["no-images", "out", "state-text"]
    );
}
