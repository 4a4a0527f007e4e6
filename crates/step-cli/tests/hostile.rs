//! The `step` binary over a corpus of hostile inputs (issue #12): devices, FIFOs and
//! symlinks to them where a file belongs, truncated and oversized images, byte-order
//! marks, non-UTF-8 text, files over their cap, missing and escaping dataset files, bad
//! configs. Each case is a row of [`cases`]: the arguments, the exit code, and fragments
//! stderr (or stdout) must and must not contain.
//!
//! Every run has a watchdog: a case that blocks (a FIFO read) is killed and reported as
//! hung. That is a guard against a test that never ends, not a timing assertion: the
//! expected behaviour is an immediate refusal, and any finite run time passes.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// Long enough for any case on a loaded 2-core machine; only a hung case reaches it.
const WATCHDOG: Duration = Duration::from_secs(300);

struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn run(args: &[String], cwd: &Path) -> Run {
    let child = Command::new(env!("CARGO_BIN_EXE_step"))
        .args(args)
        .current_dir(cwd)
        .env_remove("OPENAI_API_KEY")
        .env_remove("OPENAI_BASE_URL")
        .env_remove("STEP_CONFIG")
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(WATCHDOG) {
        Ok(out) => {
            let out = out.unwrap();
            Run {
                code: out.status.code(),
                stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
                stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
            }
        }
        Err(_) => {
            // The shell's builtin kill: no procps needed.
            let _ = Command::new("sh")
                .arg("-c")
                .arg(format!("kill -9 {pid}"))
                .status();
            panic!("step {} hung (killed by the watchdog)", args.join(" "));
        }
    }
}

fn step(dir: &Path, args: &[&str]) -> Run {
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    run(&args, dir)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).unwrap();
        }
    }
}

fn mkfifo(path: &Path) {
    let _ = std::fs::remove_file(path);
    let ok = Command::new("mkfifo").arg(path).status().unwrap();
    assert!(ok.success(), "mkfifo {}", path.display());
}

/// A PNG header claiming `w`×`h`, nothing after it.
fn header_only(w: u32, h: u32) -> Vec<u8> {
    let mut v = vec![
        0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n', 0, 0, 0, 13,
    ];
    v.extend_from_slice(b"IHDR");
    v.extend_from_slice(&w.to_be_bytes());
    v.extend_from_slice(&h.to_be_bytes());
    v.extend_from_slice(&[8, 2, 0, 0, 0, 0, 0, 0, 0]);
    v
}

/// The corpus's files, made once.
struct World {
    root: tempfile::TempDir,
    /// An evaluated (not example-pool) instance of the dataset.
    instance: String,
    /// The first step of that instance, as a step line.
    first_step: String,
}

impl World {
    fn p(&self, rel: &str) -> String {
        self.root.path().join(rel).display().to_string()
    }
}

fn world() -> World {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let generated = step(
        r,
        &[
            "dataset",
            "generate",
            "--out",
            "ds",
            "--instances",
            "8",
            "--seed",
            "3",
            "--width",
            "160",
            "--height",
            "120",
        ],
    );
    assert_eq!(generated.code, Some(0), "{}", generated.stderr);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.join("ds/dataset.json")).unwrap()).unwrap();
    let pool: Vec<String> = meta["example_pool"]["operators"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o.as_str().unwrap().to_string())
        .collect();
    let lines = std::fs::read_to_string(r.join("ds/instances.jsonl")).unwrap();
    let first: serde_json::Value = lines
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| !pool.contains(&v["operator"].as_str().unwrap().to_string()))
        .unwrap();
    let instance = first["id"].as_str().unwrap().to_string();
    let first_step = first["actions"][0].as_str().unwrap().to_string();
    let state0 = serde_json::to_string_pretty(&first["states"][0]["blocks"]).unwrap();
    let image = |k: usize| r.join(format!("ds/images/{instance}/{k}.png"));
    let good = std::fs::read(image(1)).unwrap();

    // Plain files.
    std::fs::write(r.join("actions.txt"), format!("{first_step}\n")).unwrap();
    std::fs::write(r.join("bom.txt"), format!("\u{feff}{first_step}\n")).unwrap();
    std::fs::write(r.join("state.json"), &state0).unwrap();
    std::fs::write(r.join("bom-state.json"), format!("\u{feff}{state0}")).unwrap();
    let mut latin = format!("{first_step}\n").into_bytes();
    latin.extend_from_slice(b"Left: Pick block 2 | Right: Idle \xe9t\xe9\n");
    std::fs::write(r.join("latin1.txt"), latin).unwrap();
    let mut latin_state = state0.clone().into_bytes();
    latin_state.splice(2..2, b"\xff\xfe".iter().copied());
    std::fs::write(r.join("latin1-state.json"), latin_state).unwrap();
    std::fs::write(r.join("big-state.json"), " ".repeat(70 * 1024) + &state0).unwrap();
    // A sparse 2 GiB actions file: refused from its size, never read.
    let sparse = std::fs::File::create(r.join("huge-actions.txt")).unwrap();
    sparse.set_len(2 << 30).unwrap();
    std::fs::write(r.join("good.png"), &good).unwrap();
    std::fs::write(r.join("truncated.png"), &good[..good.len() / 2]).unwrap();
    std::fs::write(r.join("huge.png"), header_only(100_000, 100_000)).unwrap();
    std::fs::write(r.join("bad.toml"), "default = \"x\"\n\n[profiles.a\n").unwrap();
    std::fs::create_dir(r.join("a-dir")).unwrap();
    // Devices, FIFOs and symlinks to them.
    std::os::unix::fs::symlink("/dev/zero", r.join("zero-link.png")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", r.join("zero-link.txt")).unwrap();
    mkfifo(&r.join("fifo.png"));
    mkfifo(&r.join("fifo.json"));

    // Datasets, each broken one way.
    let n_images = std::fs::read_dir(r.join(format!("ds/images/{instance}")))
        .unwrap()
        .count();
    copy_dir(&r.join("ds"), &r.join("ds-fifo"));
    copy_dir(&r.join("ds"), &r.join("ds-trunc"));
    copy_dir(&r.join("ds"), &r.join("ds-escape"));
    copy_dir(&r.join("ds"), &r.join("ds-zero"));
    copy_dir(&r.join("ds"), &r.join("ds-latin"));
    copy_dir(&r.join("ds"), &r.join("ds-badline"));
    for k in 0..n_images {
        let rel = format!("images/{instance}/{k}.png");
        mkfifo(&r.join("ds-fifo").join(&rel));
        let t = r.join("ds-trunc").join(&rel);
        let bytes = std::fs::read(&t).unwrap();
        std::fs::write(&t, &bytes[..bytes.len() / 2]).unwrap();
        let e = r.join("ds-escape").join(&rel);
        std::fs::remove_file(&e).unwrap();
        std::os::unix::fs::symlink(r.join("good.png"), &e).unwrap();
    }
    std::fs::remove_file(r.join("ds-zero/instances.jsonl")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", r.join("ds-zero/instances.jsonl")).unwrap();
    let mut bad = lines.clone().into_bytes();
    let third = bad
        .iter()
        .enumerate()
        .filter(|(_, b)| **b == b'\n')
        .nth(1)
        .unwrap()
        .0;
    bad.splice(third + 2..third + 2, b"\xc3\x28".iter().copied());
    std::fs::write(r.join("ds-latin/instances.jsonl"), bad).unwrap();
    let relabelled = lines.replacen(
        &format!("\"task\":\"{}\"", first["task"].as_str().unwrap()),
        "\"task\":\"Pyramid\"",
        1,
    );
    assert_ne!(
        relabelled, lines,
        "the task field is written without spaces"
    );
    std::fs::write(r.join("ds-badline/instances.jsonl"), relabelled).unwrap();
    World {
        root,
        instance,
        first_step,
    }
}

/// One hostile input and what `step` must do with it.
struct Case {
    name: &'static str,
    args: Vec<String>,
    /// Accepted exit codes.
    codes: &'static [i32],
    /// Fragments stderr must contain.
    stderr: Vec<String>,
    /// Fragments stdout must contain.
    stdout: Vec<String>,
    /// Fragments neither may contain.
    never: Vec<String>,
    /// Paths that must not exist afterwards (nothing written for a bad input).
    absent: Vec<String>,
}

fn case(name: &'static str, args: &[&str], codes: &'static [i32]) -> Case {
    Case {
        name,
        args: args.iter().map(|s| s.to_string()).collect(),
        codes,
        stderr: Vec::new(),
        stdout: Vec::new(),
        never: Vec::new(),
        absent: Vec::new(),
    }
}

impl Case {
    fn err(mut self, fragments: &[&str]) -> Self {
        self.stderr.extend(fragments.iter().map(|s| s.to_string()));
        self
    }
    fn out(mut self, fragments: &[&str]) -> Self {
        self.stdout.extend(fragments.iter().map(|s| s.to_string()));
        self
    }
    fn never(mut self, fragments: &[&str]) -> Self {
        self.never.extend(fragments.iter().map(|s| s.to_string()));
        self
    }
    fn absent(mut self, path: String) -> Self {
        self.absent.push(path);
        self
    }
}

const BAD: &[i32] = &[2];
const FOUND: &[i32] = &[1];
const RAN: &[i32] = &[0, 1];
const OK: &[i32] = &[0];

fn cases(w: &World) -> Vec<Case> {
    let id = w.instance.as_str();
    let f = |rel: &str| w.p(rel);
    let (actions, good, state) = (f("actions.txt"), f("good.png"), f("state.json"));
    let plan_image = |image: &str| -> Vec<String> {
        [
            "plan",
            "--actions",
            &actions,
            "--image",
            image,
            "--model",
            "sim",
            "--scenes",
            &f("ds"),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let with = |mut c: Case, args: Vec<String>| {
        c.args = args;
        c
    };
    let image_path = |ds: &str| format!("{ds}/images/{id}/");
    let bom = "\u{feff}";
    let eval = |ds: &str, out: &str| -> Vec<String> {
        [
            "eval",
            "--dataset",
            ds,
            "--out",
            out,
            "--model",
            "sim",
            "--methods",
            "step",
            "--completion",
            "50",
            "--rollouts",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    vec![
        // Devices and FIFOs where a file belongs.
        with(
            case("image is /dev/zero", &[], BAD),
            plan_image("/dev/zero"),
        )
        .err(&["/dev/zero: a character device, not a regular file"]),
        with(
            case("image is a symlink to /dev/zero", &[], BAD),
            plan_image(&f("zero-link.png")),
        )
        .err(&["zero-link.png: a character device, not a regular file"]),
        with(
            case("image is a FIFO", &[], BAD),
            plan_image(&f("fifo.png")),
        )
        .err(&["fifo.png: a FIFO (named pipe), not a regular file"]),
        with(
            case("image is a directory", &[], BAD),
            plan_image(&f("a-dir")),
        )
        .err(&["a-dir: a directory, not a regular file"]),
        case(
            "actions are /dev/zero",
            &["plan", "--actions", "/dev/zero", "--image", &good],
            BAD,
        )
        .err(&["/dev/zero: a character device"]),
        case(
            "actions are a symlink to /dev/zero",
            &["plan", "--actions", &f("zero-link.txt"), "--image", &good],
            BAD,
        )
        .err(&["zero-link.txt: a character device"]),
        case(
            "actions file of 2 GiB",
            &[
                "plan",
                "--actions",
                &f("huge-actions.txt"),
                "--image",
                &good,
            ],
            BAD,
        )
        .err(&["huge-actions.txt: larger than the 1 MiB cap of an actions file"]),
        case(
            "state is /dev/zero",
            &[
                "domain",
                "check",
                "--state",
                "/dev/zero",
                "--actions",
                &actions,
            ],
            BAD,
        )
        .err(&["/dev/zero: a character device"]),
        case(
            "state is a FIFO",
            &[
                "domain",
                "solve",
                "--state",
                &f("fifo.json"),
                "--task",
                "Bridge",
            ],
            BAD,
        )
        .err(&["fifo.json: a FIFO (named pipe)"]),
        case(
            "render state is /dev/zero",
            &[
                "render",
                "--state",
                "/dev/zero",
                "--out",
                &f("out-zero.png"),
            ],
            BAD,
        )
        .err(&["/dev/zero: a character device"])
        .absent(f("out-zero.png")),
        case(
            "render state is a symlink to /dev/zero",
            &[
                "render",
                "--state",
                &f("zero-link.txt"),
                "--out",
                &f("out-link.png"),
            ],
            BAD,
        )
        .err(&["zero-link.txt: a character device"])
        .absent(f("out-link.png")),
        case(
            "render state is a directory",
            &["render", "--state", &f("a-dir"), "--out", &f("out-dir.png")],
            BAD,
        )
        .err(&["a-dir: a directory"]),
        case(
            "state over its cap",
            &[
                "render",
                "--state",
                &f("big-state.json"),
                "--out",
                &f("out-big.png"),
            ],
            BAD,
        )
        .err(&["big-state.json: larger than the 64 KiB cap of a state file"]),
        case(
            "config is /dev/zero",
            &[
                "plan",
                "--actions",
                &actions,
                "--image",
                &good,
                "--model",
                "sim",
                "--scenes",
                &f("ds"),
                "--config",
                "/dev/zero",
            ],
            BAD,
        )
        .err(&["/dev/zero: a character device"]),
        case(
            "config with a syntax error",
            &[
                "plan",
                "--actions",
                &actions,
                "--image",
                &good,
                "--model",
                "sim",
                "--scenes",
                &f("ds"),
                "--config",
                &f("bad.toml"),
            ],
            BAD,
        )
        .err(&["bad.toml: line 3, column"]),
        case(
            "examples are /dev/zero",
            &[
                "plan",
                "--actions",
                &actions,
                "--image",
                &good,
                "--examples",
                "/dev/zero",
            ],
            BAD,
        )
        .err(&["/dev/zero: not a directory"]),
        case(
            "scenes are a FIFO",
            &[
                "plan",
                "--actions",
                &actions,
                "--image",
                &good,
                "--model",
                "sim",
                "--scenes",
                &f("fifo.json"),
            ],
            BAD,
        )
        .err(&["fifo.json: not a directory"]),
        // Images that are not whole, or too large.
        with(
            case("truncated PNG", &[], BAD),
            plan_image(&f("truncated.png")),
        )
        .err(&["truncated.png: corrupt or truncated PNG"]),
        with(
            case("huge dimensions", &[], BAD),
            plan_image(&f("huge.png")),
        )
        .err(&["huge.png: the image is 100000×100000; the cap is 8192 pixels a side"]),
        case(
            "dataset image truncated: plan",
            &[
                "plan",
                "--dataset",
                &f("ds-trunc"),
                "--instance",
                id,
                "--model",
                "sim",
            ],
            BAD,
        )
        .err(&[&image_path(&f("ds-trunc")), "corrupt or truncated PNG"]),
        with(
            case("dataset image truncated: eval", &[], BAD),
            eval(&f("ds-trunc"), &f("run-trunc")),
        )
        .err(&[&image_path(&f("ds-trunc")), "corrupt or truncated PNG"])
        .absent(f("run-trunc")),
        with(case("dataset image truncated: dry run", &[], BAD), {
            let mut a = eval(&f("ds-trunc"), &f("run-trunc-dry"));
            a.push("--dry-run".into());
            a
        })
        .err(&["corrupt or truncated PNG"]),
        case(
            "dataset image truncated: check",
            &["dataset", "check", &f("ds-trunc")],
            FOUND,
        )
        .out(&["corrupt or truncated PNG"]),
        // FIFOs and escapes inside a dataset.
        case(
            "dataset images are FIFOs: check",
            &["dataset", "check", &f("ds-fifo")],
            FOUND,
        )
        .out(&["a FIFO (named pipe), not a regular file"]),
        case(
            "dataset images are FIFOs: plan",
            &[
                "plan",
                "--dataset",
                &f("ds-fifo"),
                "--instance",
                id,
                "--model",
                "sim",
            ],
            BAD,
        )
        .err(&[&image_path(&f("ds-fifo")), "a FIFO (named pipe)"]),
        with(
            case("dataset images are FIFOs: eval", &[], BAD),
            eval(&f("ds-fifo"), &f("run-fifo")),
        )
        .err(&["a FIFO (named pipe)"])
        .absent(f("run-fifo")),
        case(
            "dataset images escape by symlink",
            &[
                "plan",
                "--dataset",
                &f("ds-escape"),
                "--instance",
                id,
                "--model",
                "sim",
            ],
            BAD,
        )
        .err(&["outside the directory"]),
        case(
            "dataset images escape: check",
            &["dataset", "check", &f("ds-escape")],
            FOUND,
        )
        .out(&["outside the directory"]),
        case(
            "instances.jsonl is a symlink to /dev/zero: stats",
            &["dataset", "stats", &f("ds-zero")],
            BAD,
        )
        .err(&["instances.jsonl: resolves to /dev/zero, outside the directory"]),
        with(
            case("instances.jsonl is a symlink to /dev/zero: eval", &[], BAD),
            eval(&f("ds-zero"), &f("run-zero")),
        )
        .err(&["instances.jsonl"])
        .absent(f("run-zero")),
        case(
            "missing dataset: check",
            &["dataset", "check", &f("no-such-ds")],
            BAD,
        )
        .err(&["no-such-ds: no such directory"]),
        case(
            "missing dataset: stats",
            &["dataset", "stats", &f("no-such-ds")],
            BAD,
        )
        .err(&["no-such-ds: no such directory"]),
        with(
            case("missing dataset: eval", &[], BAD),
            eval(&f("no-such-ds"), &f("run-none")),
        )
        .err(&["no-such-ds: no such directory"])
        .absent(f("run-none")),
        case(
            "missing scenes: sim serve",
            &["sim", "serve", "--scenes", &f("no-such-ds")],
            BAD,
        )
        .err(&["no-such-ds: no such directory"]),
        // Text: a BOM is nothing, bad UTF-8 is named by its line.
        case(
            "actions with a BOM: domain check",
            &[
                "domain",
                "check",
                "--state",
                &state,
                "--actions",
                &f("bom.txt"),
            ],
            OK,
        )
        .out(&[&format!("step 1: {}", w.first_step)])
        .never(&[bom]),
        case(
            "actions with a BOM: plan",
            &[
                "plan",
                "--actions",
                &f("bom.txt"),
                "--image",
                &good,
                "--model",
                "sim",
                "--scenes",
                &f("ds"),
            ],
            RAN,
        )
        .never(&[bom]),
        case(
            "state with a BOM",
            &[
                "render",
                "--state",
                &f("bom-state.json"),
                "--out",
                &f("out-bom.png"),
            ],
            OK,
        ),
        case(
            "actions not UTF-8",
            &["plan", "--actions", &f("latin1.txt"), "--image", &good],
            BAD,
        )
        .err(&["latin1.txt: line 2: not UTF-8"]),
        case(
            "state not UTF-8",
            &[
                "domain",
                "check",
                "--state",
                &f("latin1-state.json"),
                "--actions",
                &actions,
            ],
            BAD,
        )
        .err(&["latin1-state.json: line 2: not UTF-8 (invalid byte at byte 1 of the line)"]),
        case(
            "dataset line not UTF-8",
            &["dataset", "stats", &f("ds-latin")],
            BAD,
        )
        .err(&["instances.jsonl: line 3: not UTF-8"]),
        // Messages: the cause once, the right file blamed.
        with(
            case("eval names a bad line once", &[], BAD),
            eval(&f("ds-badline"), &f("run-badline")),
        )
        .err(&["ds-badline/instances.jsonl:", ": field task: "])
        .absent(f("run-badline")),
        case(
            "image size blames the flags, not the state",
            &[
                "render",
                "--state",
                &state,
                "--width",
                "5",
                "--out",
                &f("out-size.png"),
            ],
            BAD,
        )
        .err(&["--width/--height: bad image size 5x480"])
        .never(&["state.json"]),
    ]
}

#[test]
fn the_hostile_corpus() {
    let w = world();
    let mut failures = Vec::new();
    let all = cases(&w);
    assert!(all.len() >= 40, "{} cases", all.len());
    for c in &all {
        let r = run(&c.args, w.root.path());
        let mut why = Vec::new();
        if !r.code.is_some_and(|code| c.codes.contains(&code)) {
            why.push(format!("exit {:?}, expected one of {:?}", r.code, c.codes));
        }
        if c.codes == BAD {
            let lines: Vec<&str> = r
                .stderr
                .lines()
                .filter(|l| l.starts_with("error:"))
                .collect();
            if lines.len() != 1 {
                why.push(format!("{} error lines", lines.len()));
            }
            if r.stderr.contains("panicked") {
                why.push("panicked".into());
            }
        }
        for frag in &c.stderr {
            if !r.stderr.contains(frag.as_str()) {
                why.push(format!("stderr lacks {frag:?}"));
            }
        }
        for frag in &c.stdout {
            if !r.stdout.contains(frag.as_str()) {
                why.push(format!("stdout lacks {frag:?}"));
            }
        }
        for frag in &c.never {
            if r.stderr.contains(frag.as_str()) || r.stdout.contains(frag.as_str()) {
                why.push(format!("output contains {frag:?}"));
            }
        }
        for p in &c.absent {
            if PathBuf::from(p).exists() {
                why.push(format!("{p} was written"));
            }
        }
        // One cause chain: no sentence of the error appears twice.
        if let Some(line) = r.stderr.lines().find(|l| l.starts_with("error:")) {
            let parts: Vec<&str> = line.split(": ").filter(|p| p.len() > 12).collect();
            for (i, p) in parts.iter().enumerate() {
                if parts[i + 1..].contains(p) {
                    why.push(format!("repeats {p:?}"));
                }
            }
        }
        if !why.is_empty() {
            failures.push(format!(
                "{}: {}\n    step {}\n    stderr: {}\n    stdout: {}",
                c.name,
                why.join("; "),
                c.args.join(" "),
                r.stderr.trim(),
                r.stdout.lines().take(5).collect::<Vec<_>>().join(" / ")
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
