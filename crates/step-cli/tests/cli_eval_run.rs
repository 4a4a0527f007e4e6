//! `step eval` as real processes against the fake OpenAI-compatible server: one writer
//! per run directory (a second `step eval` refuses at once; a SIGKILLed holder releases
//! the lock), Ctrl-C (SIGINT) saves and exits 130 with the units in flight pending, and
//! `--dry-run` prints its estimate without calling the server.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use step_llm::fake_server::{Behaviour, FakeReply, FakeServer};
use step_sim::dataset::{GenerateConfig, generate};

/// A fake server that answers after `latency`, on a runtime that keeps serving while
/// the binary runs.
fn serve(latency: Duration) -> (tokio::runtime::Runtime, FakeServer) {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let server = rt.block_on(FakeServer::start()).unwrap();
    server.set_default(FakeReply::text("Arch"));
    server.set_behaviour(Behaviour {
        latency,
        ..Behaviour::default()
    });
    (rt, server)
}

/// A dataset and a step.toml with profile `fake` at `server`.
fn setup(dir: &Path, server: &FakeServer) -> (PathBuf, PathBuf) {
    let ds = dir.join("ds");
    generate(
        &GenerateConfig {
            seed: 4,
            // Two evaluated instances (operator op01), two in the example pool: a
            // `--sample` must cover every task, so the dataset is kept this small.
            instances: 4,
            operators: 2,
            example_operators: 1,
            images: true,
            width: 96,
            height: 72,
        },
        &ds,
        false,
    )
    .unwrap();
    let toml = dir.join("step.toml");
    std::fs::write(
        &toml,
        format!(
            "[profiles.fake]\nmodel = \"fake-model\"\nbase_url = \"{}\"\nrequires_key = false\n\n\
             [profiles.fake.client]\ntimeout_ms = 600000\nmax_attempts = 1\nmax_total_ms = 600000\n\
             initial_backoff_ms = 1\nmax_backoff_ms = 5\nmax_concurrency = 8\n\n\
             [prices]\n\"fake-model\" = {{ input_per_mtok = 2.5, output_per_mtok = 10.0 }}\n",
            server.base_url()
        ),
    )
    .unwrap();
    (ds, toml)
}

/// `step eval` of the baseline on two instances at 50 % (two units, both in flight at
/// once), plus `extra`.
fn eval(ds: &Path, toml: &Path, run: &Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_step"));
    cmd.args(["eval", "--dataset"])
        .arg(ds)
        .arg("--out")
        .arg(run)
        .arg("--config")
        .arg(toml)
        .args([
            "--model",
            "fake",
            "--methods",
            "baseline",
            "--completion",
            "50",
            "--draws",
            "1",
            "--quiet",
        ])
        .args(extra)
        .env_remove("RUST_LOG");
    cmd
}

fn text(out: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Waits until the server has received `n` requests (the child is then past its lock
/// and in its units), failing if the child exits first.
fn wait_for_requests(server: &FakeServer, child: &mut Child, n: usize) {
    let started = Instant::now();
    while server.request_count() < n {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("step eval ended before it was stopped: {status}");
        }
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "step eval never reached the server"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn spawn(cmd: &mut Command) -> Child {
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn a_second_writer_is_refused_and_a_killed_holder_releases_the_run() {
    // The holder's calls hang, so it holds the run for as long as the test needs.
    let (_rt, server) = serve(Duration::from_secs(3600));
    let tmp = tempfile::tempdir().unwrap();
    let (ds, toml) = setup(tmp.path(), &server);
    let run = tmp.path().join("run");

    let mut holder = spawn(&mut eval(&ds, &toml, &run, &[]));
    wait_for_requests(&server, &mut holder, 1);

    let second = eval(&ds, &toml, &run, &[]).output().unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{}", text(&second));
    assert!(
        err.contains("is in use by another `step eval`")
            && err.contains(&format!("process {}", holder.id())),
        "{}",
        text(&second)
    );
    let sent = server.request_count();

    // SIGKILL: no chance to clean up; the kernel releases the lock with the process.
    holder.kill().unwrap();
    holder.wait().unwrap();
    server.set_behaviour(Behaviour::default());
    let third = eval(&ds, &toml, &run, &[]).output().unwrap();
    assert_eq!(third.status.code(), Some(0), "{}", text(&third));
    assert!(server.request_count() > sent, "the third run did the work");
}

#[test]
fn ctrl_c_saves_marks_the_units_in_flight_pending_and_exits_130() {
    let (_rt, server) = serve(Duration::from_secs(3600));
    let tmp = tempfile::tempdir().unwrap();
    let (ds, toml) = setup(tmp.path(), &server);
    let run = tmp.path().join("run");

    let mut child = spawn(&mut eval(&ds, &toml, &run, &[]));
    // Both units are waiting on their first call.
    wait_for_requests(&server, &mut child, 2);
    // The shell's builtin kill: no procps needed.
    let kill = Command::new("sh")
        .args(["-c", &format!("kill -INT {}", child.id())])
        .status()
        .unwrap();
    assert!(kill.success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("interrupted") && err.contains("2 units in flight"),
        "{}",
        text(&out)
    );
    // Saved: the abandoned units are pending, results.jsonl is written.
    let conn = rusqlite::Connection::open(run.join("results.sqlite")).unwrap();
    let pending: i64 = conn
        .query_row(
            "SELECT COUNT(*) FROM units WHERE status = 'pending' AND metrics IS NULL",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(pending, 2);
    let jsonl = std::fs::read_to_string(run.join("results.jsonl")).unwrap();
    assert_eq!(jsonl.lines().count(), 2);
    assert!(jsonl.contains("\"status\":\"pending\""), "{jsonl}");

    // The same command continues and finishes.
    server.set_behaviour(Behaviour::default());
    let again = eval(&ds, &toml, &run, &[]).output().unwrap();
    assert_eq!(again.status.code(), Some(0), "{}", text(&again));
    let pending: i64 = conn
        .query_row(
            "SELECT COUNT(*) FROM units WHERE status = 'pending'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(pending, 0);
}

#[test]
fn dry_run_prints_the_estimate_and_calls_nothing() {
    let (_rt, server) = serve(Duration::ZERO);
    let tmp = tempfile::tempdir().unwrap();
    let (ds, toml) = setup(tmp.path(), &server);
    let run = tmp.path().join("run");
    let out = eval(&ds, &toml, &run, &["--dry-run"]).output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "no model was called",
        "fake (fake-model)",
        "input tokens",
        "output tokens (est.)",
        "USD (est.)",
    ] {
        assert!(stdout.contains(needle), "{needle} missing:\n{stdout}");
    }
    assert_eq!(server.request_count(), 0);
    assert!(!run.exists());
}
