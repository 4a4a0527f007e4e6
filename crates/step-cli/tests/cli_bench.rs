//! `step bench latency` runs end to end at a tiny latency scale and prints every mode and
//! the ratios (the figures themselves are for BENCHMARKS.md, not asserted here).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

#[test]
fn bench_latency_prints_every_mode_and_the_ratios() {
    let out = Command::new(env!("CARGO_BIN_EXE_step"))
        .args([
            "bench",
            "latency",
            "--instances",
            "1",
            "--latency-scale",
            "0.001",
        ])
        .output()
        .unwrap();
    let o = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{o}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for mode in ["baseline", "step-sequential", "step-concurrent"] {
        assert!(
            o.lines().any(|l| l.starts_with(mode)),
            "{mode} row missing:\n{o}"
        );
    }
    assert!(
        o.contains("median / baseline:") && o.contains("median / step-sequential:"),
        "{o}"
    );
    assert!(o.contains("local overhead"), "{o}");
}
