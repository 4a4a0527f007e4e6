//! `step serve --scenario` through the binary, over real HTTP on 127.0.0.1: the built-in
//! Blocksworld served without a dataset, a Blocksworld dataset served with the scenario
//! its `dataset.json` names (sim and the oracle plan an instance), and a `--scenario`
//! that contradicts the dataset refused with exit code 2.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

use serde_json::{Value, json};

fn step(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_step"))
        .args(args)
        .env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .env_remove("STEP_SERVE_TOKEN")
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A running `step serve ARGS --addr 127.0.0.1:0`; killed when dropped.
struct Server {
    child: Child,
    addr: String,
    banner: String,
}

impl Server {
    fn start(args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_step"))
            .arg("serve")
            .args(args)
            .args(["--addr", "127.0.0.1:0"])
            .env_remove("OPENAI_API_KEY")
            .env_remove("OPENAI_BASE_URL")
            .env_remove("STEP_SERVE_TOKEN")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut banner = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut banner)
            .unwrap();
        let addr = banner
            .split("http://")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .unwrap_or_else(|| panic!("no address in {banner:?}"))
            .to_string();
        Server {
            child,
            addr,
            banner,
        }
    }

    /// One HTTP/1.1 request on its own connection: (status, JSON body).
    fn request(&self, method: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
        let mut s = TcpStream::connect(&self.addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
        let payload = body.map(Value::to_string).unwrap_or_default();
        write!(
            s,
            "{method} {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{payload}",
            self.addr,
            payload.len()
        )
        .unwrap();
        let mut raw = Vec::new();
        s.read_to_end(&mut raw).unwrap();
        let raw = String::from_utf8_lossy(&raw).into_owned();
        let (head, body) = raw.split_once("\r\n\r\n").unwrap_or((&raw, ""));
        let status = head
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        let body = serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"));
        (status, body)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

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
