//! `step domain …` end to end, through the binary.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::{Command, Output};

fn step(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_step"))
        .args(args)
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

const FLAT: &str = r#"{
 "block 1": {"location": "table", "orientation": "lie on face", "top_face": "parallel", "specific_location": "NA"},
 "block 2": {"location": "table", "orientation": "lie on face", "top_face": "parallel", "specific_location": "NA"},
 "block 3": {"location": "table", "orientation": "lie on side", "top_face": "parallel", "specific_location": "NA"},
 "block 4": {"location": "table", "orientation": "lie on face", "top_face": "perpendicular", "specific_location": "NA"},
 "block 5": {"location": "table", "orientation": "lie on face", "top_face": "parallel", "specific_location": "NA"}
}"#;

#[test]
fn tasks_lists_the_eight_tasks() {
    let out = step(&["domain", "tasks", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<&str> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    assert_eq!(names.len(), 8);
    assert!(names.contains(&"Low base tuning fork"));
    let out = step(&["domain", "tasks"]);
    assert!(text(&out.stdout).contains("Stacking"));
}

#[test]
fn schema_prints_the_state_schema() {
    let out = step(&["domain", "schema"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["required"].as_array().unwrap().len(), 5);
}

#[test]
fn check_applies_steps_and_stops_at_the_first_violation() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s.json");
    std::fs::write(&s, FLAT).unwrap();
    let a = dir.path().join("a.txt");
    std::fs::write(
        &a,
        "Left: Pick block 1 | Right: Pick block 2\nLeft: Stand block 1 | Right: Idle\nLeft: Pick block 3 | Right: Idle\nLeft: Idle | Right: Idle\n",
    )
    .unwrap();
    let out = step(&[
        "domain",
        "check",
        "--state",
        s.to_str().unwrap(),
        "--actions",
        a.to_str().unwrap(),
        "--task",
        "Arch",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let o = text(&out.stdout);
    assert!(
        o.contains("step 2: Left: Stand block 1 | Right: Idle"),
        "{o}"
    );
    assert!(o.contains("step 3: Left: Pick block 3 | Right: Idle: NOT EXECUTABLE: left arm, `Pick block 3`: the arm must be free to pick, but it is released 1"), "{o}");
    assert!(!o.contains("step 4"), "{o}");
}

#[test]
fn solve_prints_an_optimal_plan() {
    let dir = tempfile::tempdir().unwrap();
    let s = dir.path().join("s.json");
    std::fs::write(&s, FLAT).unwrap();
    let out = step(&[
        "domain",
        "solve",
        "--state",
        s.to_str().unwrap(),
        "--task",
        "stacking",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let d: Vec<u64> = v["d_T"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect();
    assert_eq!(d.last(), Some(&0));
    assert_eq!(
        v["states"].as_array().unwrap().len(),
        v["steps"].as_array().unwrap().len() + 1
    );
    let one = step(&[
        "domain",
        "solve",
        "--state",
        s.to_str().unwrap(),
        "--task",
        "Stacking",
        "--arms",
        "one",
    ]);
    assert!(text(&one.stdout).contains("Right: Idle"));
}

#[test]
fn bad_input_is_a_one_line_error_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.json");
    let out = step(&[
        "domain",
        "solve",
        "--state",
        missing.to_str().unwrap(),
        "--task",
        "Arch",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert_eq!(e.trim().lines().count(), 1, "{e}");
    assert!(e.contains("nope.json"), "{e}");

    let bad = dir.path().join("bad.json");
    std::fs::write(
        &bad,
        FLAT.replace(
            "\"block 3\": {\"location\": \"table\"",
            "\"block 3\": {\"location\": \"block 7\"",
        ),
    )
    .unwrap();
    let out = step(&[
        "domain",
        "solve",
        "--state",
        bad.to_str().unwrap(),
        "--task",
        "Arch",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.contains("bad.json") && e.contains("block 7"), "{e}");

    let good = dir.path().join("s.json");
    std::fs::write(&good, FLAT).unwrap();
    let out = step(&[
        "domain",
        "solve",
        "--state",
        good.to_str().unwrap(),
        "--task",
        "Pyramid",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("unknown task `Pyramid`"));
}

#[test]
fn pddl_writes_a_domain_and_a_problem_per_task() {
    let dir = tempfile::tempdir().unwrap();
    let out = step(&["domain", "pddl", "--out", dir.path().to_str().unwrap()]);
    assert!(out.status.success());
    let files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(files.len(), 9);
    assert!(
        std::fs::read_to_string(dir.path().join("problem-arch.pddl"))
            .unwrap()
            .contains("(:goal")
    );
}

/// A SPEC JSON state file from the compact text form (one `N: location; orientation;
/// top_face; specific_location` line per block).
fn state_file(dir: &std::path::Path, name: &str, compact: &str) -> String {
    let s = step_world::State::from_compact(compact).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, s.to_json_pretty()).unwrap();
    p.to_str().unwrap().to_string()
}

/// Start states a few actions from a goal, for a classical planner in Python. Each is
/// built under some other numbering than the task file's, and the first is the one where
/// the old export (one fixed relabeling, the closest under `d`) needed about 20 actions.
const NEAR_GOALS: [(&str, &str, &str); 4] = [
    (
        "Stacking",
        "generated instance 0407 at k = 15 (seed 0): a column of three beside a lone block",
        "1: table; lie on face; parallel; NA
         2: block 5; lie on face; parallel; center
         3: block 2; lie on face; parallel; center
         4: table; lie on face; parallel; NA
         5: block 4; lie on face; parallel; center",
    ),
    (
        "Snake",
        "the snake's last block held by the left arm",
        "1: block 5; lie on face; parallel; right
         2: block 1; lie on face; perpendicular; left
         3: table; lie on face; parallel; NA
         4: left gripper; NA; NA; NA
         5: block 3; lie on face; perpendicular; right",
    ),
    (
        "Frame",
        "the frame with its top block lying on the table",
        "1: block 2; stand; parallel; left
         2: table; lie on face; parallel; NA
         3: table; lie on side; perpendicular; NA
         4: block 2; stand; parallel; right
         5: blocks 1,4; lie on face; parallel; center",
    ),
    (
        "Arch",
        "the arch without its two top blocks",
        "1: table; lie on face; perpendicular; NA
         2: table; stand; parallel; NA
         3: table; lie on face; parallel; NA
         4: table; stand; parallel; NA
         5: blocks 2,4; lie on face; parallel; center",
    ),
];

#[test]
fn pyperplan_plan_lengths_equal_the_one_arm_planner() {
    let probe = Command::new("python3")
        .args(["-c", "import pyperplan"])
        .output();
    assert!(
        probe.as_ref().is_ok_and(|o| o.status.success()),
        "this test needs the pyperplan planner: `pip install pyperplan==2.1` (.ci/run installs it)"
    );
    let dir = tempfile::tempdir().unwrap();
    for (i, (task, what, compact)) in NEAR_GOALS.iter().enumerate() {
        let state = state_file(dir.path(), &format!("s{i}.json"), compact);
        let solved = step(&[
            "domain", "solve", "--state", &state, "--task", task, "--arms", "one", "--json",
        ]);
        assert!(solved.status.success(), "{}", text(&solved.stderr));
        let v: serde_json::Value = serde_json::from_slice(&solved.stdout).unwrap();
        let ours = v["steps"].as_array().unwrap().len();

        let out = dir.path().join(format!("pddl{i}"));
        let export = step(&[
            "domain",
            "pddl",
            "--out",
            out.to_str().unwrap(),
            "--state",
            &state,
            "--arms",
            "one",
        ]);
        assert!(export.status.success(), "{}", text(&export.stderr));
        let slug = task.to_ascii_lowercase();
        let problem = format!("problem-{slug}.pddl");
        // A* with h_max: optimal (h_max is admissible), and quick enough on these.
        let planned = Command::new("python3")
            .current_dir(&out)
            .args(["-m", "pyperplan", "-s", "astar", "-H", "hmax"])
            .args(["domain.pddl", &problem])
            .output()
            .unwrap();
        assert!(planned.status.success(), "{}", text(&planned.stderr));
        let plan = std::fs::read_to_string(out.join(format!("{problem}.soln"))).unwrap();
        let actions: Vec<&str> = plan.lines().filter(|l| l.trim().starts_with('(')).collect();
        // The export's plans end with the task's `finish` action, which recognises the
        // structure under any relabeling; every other action is one arm's, as in a
        // one-arm plan of the symbolic planner, whose steps each have one arm action.
        let (finish, arm_actions) = actions.split_last().unwrap();
        assert!(finish.starts_with(&format!("(finish-{slug} ")), "{plan}");
        assert_eq!(
            arm_actions.len(),
            ours,
            "{task}, {what}: pyperplan's optimal plan has {} arm actions, `step domain solve \
             --arms one` {ours} steps:\n{plan}",
            arm_actions.len()
        );
        assert_eq!(actions.len(), ours + 1);
    }
}

/// Run `step` with its stdout a pipe whose reader has already gone, as under
/// `step … | head -c 10` once head has exited: every write fails with a broken pipe.
fn step_into_closed_pipe(args: &[&str]) -> Output {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let child = Command::new(env!("CARGO_BIN_EXE_step"))
        .args(args)
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child.wait_with_output().unwrap()
}

#[test]
fn a_closed_stdout_ends_every_command_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let s = state_file(dir.path(), "s.json", NEAR_GOALS[0].2);
    let a = dir.path().join("a.txt");
    std::fs::write(
        &a,
        "Left: Pick block 1 | Right: Idle\nLeft: Pick block 2 | Right: Idle\n",
    )
    .unwrap();
    let a = a.to_str().unwrap();
    let pddl = dir.path().join("pddl");
    let ds = dir.path().join("ds");
    let ds = ds.to_str().unwrap();
    // (arguments, the exit code the command has with a reader)
    let commands: Vec<(Vec<&str>, i32)> = vec![
        (vec!["domain", "tasks"], 0),
        (vec!["domain", "tasks", "--json"], 0),
        (vec!["domain", "schema"], 0),
        (
            vec!["domain", "solve", "--state", &s, "--task", "Arch", "--json"],
            0,
        ),
        (vec!["domain", "solve", "--state", &s, "--task", "Arch"], 0),
        // The second pick breaks a rule: the code says so even with nobody reading.
        (vec!["domain", "check", "--state", &s, "--actions", a], 1),
        (vec!["domain", "pddl", "--out", pddl.to_str().unwrap()], 0),
        (
            vec![
                "dataset",
                "generate",
                "--out",
                ds,
                "--instances",
                "2",
                "--no-images",
            ],
            0,
        ),
        (vec!["dataset", "stats", ds], 0),
        (vec!["--help"], 0),
        // Still printed with `println!`: the panic hook ends it with 0.
        (
            vec![
                "bench",
                "latency",
                "--instances",
                "1",
                "--latency-scale",
                "0.001",
                // Its progress lines are stderr by design; the pipe must add nothing.
                "--quiet",
            ],
            0,
        ),
    ];
    for (args, code) in &commands {
        let out = step_into_closed_pipe(args);
        assert_eq!(
            out.status.code(),
            Some(*code),
            "step {}: {}",
            args.join(" "),
            text(&out.stderr)
        );
        assert!(
            out.stderr.is_empty(),
            "step {}: {}",
            args.join(" "),
            text(&out.stderr)
        );
    }
    // The commands did their work all the same.
    assert!(pddl.join("domain.pddl").exists());
}

#[test]
fn a_megabyte_of_input_is_echoed_in_a_short_one_line_error() {
    let dir = tempfile::tempdir().unwrap();
    // As long as each file's cap allows (a state 64 KiB, a step list 1 MiB: step-io).
    let big = "x".repeat(60 << 10);
    let huge = "x".repeat((1 << 20) - 100);
    let s = dir.path().join("big.json");
    std::fs::write(
        &s,
        FLAT.replace(
            "\"block 3\": {\"location\": \"table\", \"orientation\": \"lie on side\"",
            &format!("\"block 3\": {{\"location\": \"table\", \"orientation\": \"{big}\""),
        ),
    )
    .unwrap();
    let s = s.to_str().unwrap();
    let out = step(&["domain", "solve", "--state", s, "--task", "Arch"]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert_eq!(e.trim_end().lines().count(), 1, "{e}");
    assert!(e.len() < 400, "{} bytes: {e}", e.len());
    assert!(
        e.contains("big.json") && e.contains("block 3") && e.contains("orientation"),
        "{e}"
    );
    assert!(e.contains("xxx…"), "{e}");

    // A megabyte of action text on line 2: the line is named once, the text cut.
    let good = state_file(dir.path(), "s.json", NEAR_GOALS[0].2);
    let a = dir.path().join("a.txt");
    std::fs::write(
        &a,
        format!("Left: Idle | Right: Idle\nLeft: Pick block 1{huge} | Right: Idle\n"),
    )
    .unwrap();
    let out = step(&[
        "domain",
        "check",
        "--state",
        &good,
        "--actions",
        a.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.len() < 400 && e.trim_end().lines().count() == 1, "{e}");
    assert!(e.contains("a.txt: line 2: `Pick block 1xxx"), "{e}");
    assert_eq!(e.matches("is not an arm action").count(), 1, "{e}");

    // A task name as long as the command line allows.
    let name = "T".repeat(100_000);
    let out = step(&["domain", "solve", "--state", &good, "--task", &name]);
    assert_eq!(out.status.code(), Some(2));
    let e = text(&out.stderr);
    assert!(e.len() < 400 && e.contains("unknown task `TTT"), "{e}");
}
