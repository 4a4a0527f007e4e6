//! `step serve` through the binary, over real HTTP on 127.0.0.1: the plan JSON is the
//! one `step plan --json` prints for the same hand-over, the README's curl example is
//! accepted, SIGTERM lets the plan in flight finish and refuses new ones, and binding
//! beyond loopback needs a token.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::io::Read;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::{Server, http, step, text};

use serde_json::{Value, json};

fn dataset(dir: &Path) {
    let out = step(&[
        "dataset",
        "generate",
        "--out",
        dir.to_str().unwrap(),
        "--instances",
        "8",
        "--seed",
        "3",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
}

/// `step serve --model sim --scenes DS EXTRA`.
fn serve(ds: &Path, extra: &[&str]) -> Server {
    let mut args = vec!["--model", "sim", "--scenes", ds.to_str().unwrap()];
    args.extend_from_slice(extra);
    Server::start(&args)
}

fn timeless(mut v: Value) -> Value {
    for p in [
        "/wall_ms",
        "/calls/critical_path_ms",
        "/calls/total_latency_ms",
    ] {
        if let Some(x) = v.pointer_mut(p) {
            *x = Value::Null;
        }
    }
    v
}

#[test]
fn the_service_answers_exactly_what_step_plan_json_prints() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let d = ds.to_str().unwrap();
    let server = serve(&ds, &[]);

    // A dataset hand-over, named by instance.
    let cli = step(&[
        "plan",
        "--dataset",
        d,
        "--instance",
        "0005",
        "--model",
        "sim",
        "--json",
    ]);
    assert!(
        matches!(cli.status.code(), Some(0 | 1)),
        "{}",
        text(&cli.stderr)
    );
    let cli: Value = serde_json::from_slice(&cli.stdout).unwrap();
    let a = http(
        &server.addr,
        "POST",
        "/v1/plan",
        Some(&json!({"instance": "0005", "model": "sim"})),
    )
    .unwrap();
    assert_eq!(a.status, 200, "{}", a.body);
    assert_eq!(timeless(a.json()), timeless(cli.clone()));

    // The same hand-over as steps and an image, with options.
    let h = http(
        &server.addr,
        "GET",
        "/v1/instances/0005?completion=50",
        None,
    )
    .unwrap()
    .json();
    let steps: Vec<String> = h["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect();
    let actions = tmp.path().join("a.txt");
    std::fs::write(&actions, steps.join("\n") + "\n").unwrap();
    let image = tmp.path().join("i.png");
    use base64::Engine as _;
    let png = base64::engine::general_purpose::STANDARD
        .decode(h["image_png_base64"].as_str().unwrap())
        .unwrap();
    std::fs::write(&image, png).unwrap();
    let cli = step(&[
        "plan",
        "--actions",
        actions.to_str().unwrap(),
        "--image",
        image.to_str().unwrap(),
        "--scenes",
        d,
        "--examples",
        d,
        "--model",
        "sim",
        "--rollouts",
        "2",
        "--propagation",
        "rule-guided",
        "--seed",
        "4",
        "--json",
    ]);
    assert!(
        matches!(cli.status.code(), Some(0 | 1)),
        "{}",
        text(&cli.stderr)
    );
    let cli: Value = serde_json::from_slice(&cli.stdout).unwrap();
    let body = json!({
        "steps": steps, "image_png_base64": h["image_png_base64"], "model": "sim",
        "rollouts": 2, "propagation": "rule-guided", "seed": 4,
    });
    let a = http(&server.addr, "POST", "/v1/plan", Some(&body)).unwrap();
    assert_eq!(a.status, 200, "{}", a.body);
    assert_eq!(timeless(a.json()), timeless(cli));

    // The README's curl example: its JSON body is accepted as it stands.
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../README.md"))
            .unwrap();
    let curl = readme
        .lines()
        .skip_while(|l| !l.starts_with("curl") || !l.contains("/v1/plan"))
        .take_while(|l| !l.starts_with("```"))
        .collect::<Vec<_>>()
        .join("\n");
    let body = curl
        .split("-d '")
        .nth(1)
        .and_then(|r| r.split('\'').next())
        .unwrap_or_else(|| panic!("no curl -d '…' body in the README: {curl}"));
    let body: Value = serde_json::from_str(body).unwrap();
    let a = http(&server.addr, "POST", "/v1/plan", Some(&body)).unwrap();
    assert_eq!(a.status, 200, "{}", a.body);
    assert!(!a.json()["result"]["steps"].as_array().unwrap().is_empty());
}

/// The README's Python example, run as it stands (its address replaced by the test
/// server's) with `requests` (installed by `.ci/run`): it streams a plan and prints each
/// final step and the plan.
#[test]
fn the_readme_python_example_streams_a_plan() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    dataset(&ds);
    let server = serve(&ds, &[]);
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../README.md"))
            .unwrap();
    let script: String = readme
        .split("```python\n")
        .nth(1)
        .and_then(|r| r.split("```").next())
        .unwrap_or_else(|| panic!("no Python example in the README"))
        .to_string();
    assert!(script.contains("http://127.0.0.1:8780"), "{script}");
    let script = script.replace("http://127.0.0.1:8780", &format!("http://{}", server.addr));
    let out = Command::new("python3")
        .arg("-c")
        .arg(&script)
        .current_dir(dir.path())
        .output()
        .expect("python3 runs (with requests: pip install requests)");
    assert!(
        out.status.success(),
        "the README's Python example failed:\n{}",
        text(&out.stderr)
    );
    let printed = text(&out.stdout);
    let plan = printed
        .lines()
        .find(|l| l.starts_with("plan: "))
        .unwrap_or_else(|| panic!("no plan line in {printed}"));
    // Every streamed step line comes before the plan, numbered from 0.
    let steps: Vec<&str> = printed
        .lines()
        .take_while(|l| !l.starts_with("plan: "))
        .collect();
    for (i, l) in steps.iter().enumerate() {
        assert!(l.starts_with(&format!("{i} ")), "{l:?} in {printed}");
    }
    assert!(plan.contains("cost: 0"), "{plan}");
}

#[test]
fn sigterm_lets_the_plan_in_flight_finish_and_refuses_new_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    // Behind the latency model a plan takes seconds: long enough to be caught in flight.
    let mut server = serve(&ds, &["--sim-latency", "0.5", "--grace", "60"]);
    let addr = server.addr.clone();
    let in_flight = std::thread::spawn(move || {
        http(
            &addr,
            "POST",
            "/v1/plan",
            Some(&json!({"instance": "0005"})),
        )
        .unwrap()
    });
    let started = Instant::now();
    loop {
        let h = http(&server.addr, "GET", "/healthz", None).unwrap().json();
        if h["plans_in_flight"] == 1 {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the plan never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = server.child.id().to_string();
    let killed = Command::new("sh")
        .args(["-c", &format!("kill -TERM {pid}")])
        .status()
        .unwrap();
    assert!(killed.success());
    // Once the server has seen the signal (it says it is draining, or has closed its
    // listener), new plans are refused: the connection, or a 503.
    let t = Instant::now();
    loop {
        match http(&server.addr, "GET", "/healthz", None) {
            Err(_) => break,
            // A connection the closing server accepted but did not answer (an empty or
            // cut body) has seen the signal too.
            Ok(a)
                if serde_json::from_str::<Value>(&a.body)
                    .map_or(true, |v| v["status"] == "draining") =>
            {
                break;
            }
            Ok(_) => {
                assert!(
                    t.elapsed() < Duration::from_secs(30),
                    "SIGTERM was not seen"
                );
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    let refused = match http(
        &server.addr,
        "POST",
        "/v1/plan",
        Some(&json!({"instance": "0005"})),
    ) {
        Err(_) => true,
        Ok(a) => a.status == 503,
    };
    assert!(refused, "a new plan was accepted after SIGTERM");
    let a = in_flight.join().unwrap();
    assert_eq!(a.status, 200, "{}\n{}", a.head, a.body);
    assert!(!a.json()["result"]["steps"].as_array().unwrap().is_empty());
    let status = server.child.wait().unwrap();
    assert_eq!(status.code(), Some(0));
    let mut err = String::new();
    server
        .child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(
        err.contains("no new plans") && err.contains("stopped"),
        "{err}"
    );
}

#[test]
fn binding_beyond_loopback_needs_a_token_and_bad_flags_are_exit_2() {
    let out = step(&["serve", "--model", "sim", "--addr", "0.0.0.0:0"]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(err.contains("--token") && err.lines().count() == 1, "{err}");
    let out = step(&["serve", "--model", "gpt-9"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("unknown model `gpt-9`"));
    let out = step(&["serve", "--timeout", "0"]);
    assert_eq!(out.status.code(), Some(2));
}
