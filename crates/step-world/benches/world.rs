//! World-layer benchmark: `d_T` evaluations per second and planner time per (start, task).
//!
//! `cargo bench -p step-world --bench world` prints, for a fixed set of 200 random start
//! layouts × the 8 tasks:
//! * `d_T` per second with the precomputed relabelings, and the ratio against a naive
//!   `d_T` that relabels the goal on every call (the reference, measured in the same run);
//! * planner median and maximum time per (state, task), two arms, and the one-arm mode.
//!
//! Targets (release, one core): `d_T` ≥ 200,000/s; planner median < 10 ms, max < 200 ms.

use std::hint::black_box;
use std::time::{Duration, Instant};

use step_world::solver::{ArmUse, SolveOptions, solve};
use step_world::{BlockState, Orientation, Relabeling, State, TaskSet, TopFace, distance};

/// A small deterministic generator (splitmix64) so the bench needs no RNG crate.
struct Mix(u64);
impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
}

fn starts(n: usize) -> Vec<State> {
    let mut rng = Mix(7);
    (0..n)
        .map(|_| {
            let mut blocks = [BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel); 5];
            for b in &mut blocks {
                let o = if rng.next().is_multiple_of(2) {
                    Orientation::LieOnFace
                } else {
                    Orientation::LieOnSide
                };
                let t = if rng.next().is_multiple_of(2) {
                    TopFace::Parallel
                } else {
                    TopFace::Perpendicular
                };
                *b = BlockState::on_table(o, t);
            }
            State::from_blocks(blocks)
        })
        .collect()
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted.get(i).copied().unwrap_or_default()
}

fn main() {
    let set = match TaskSet::builtin() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let starts = starts(200);
    // Probe states along the way to each goal, so d_T sees varied inputs.
    let mut probes: Vec<State> = starts.clone();
    probes.extend(set.tasks.iter().map(|t| t.goal));

    // d_T, precomputed relabelings.
    let iters = 200usize;
    let t0 = Instant::now();
    let mut acc = 0u32;
    for _ in 0..iters {
        for s in &probes {
            for t in &set.tasks {
                acc = acc.wrapping_add(t.relabeled.distance(black_box(s)));
            }
        }
    }
    let fast = t0.elapsed();
    let n_fast = iters * probes.len() * set.tasks.len();
    // Reference: relabel the goal on every call.
    let perms = Relabeling::all();
    let t0 = Instant::now();
    let ref_iters = 20usize;
    for _ in 0..ref_iters {
        for s in &probes {
            for t in &set.tasks {
                let d = perms
                    .iter()
                    .map(|r| distance(black_box(s), &State::from_blocks(r.apply(&t.goal.blocks))))
                    .min()
                    .unwrap_or(20);
                acc = acc.wrapping_add(d);
            }
        }
    }
    let slow = t0.elapsed();
    let n_slow = ref_iters * probes.len() * set.tasks.len();
    let rate_fast = n_fast as f64 / fast.as_secs_f64();
    let rate_slow = n_slow as f64 / slow.as_secs_f64();
    println!("d_T: {rate_fast:>12.0} per second (precomputed relabelings)");
    println!("d_T: {rate_slow:>12.0} per second (reference: relabel per call)");
    println!(
        "d_T: ratio {:.1}x against the reference (checksum {acc})",
        rate_fast / rate_slow
    );

    for (label, arms) in [("two arms", ArmUse::Two), ("one arm", ArmUse::One)] {
        let mut times = Vec::new();
        let mut expanded = Vec::new();
        let mut failures = 0;
        for s in &starts {
            for t in &set.tasks {
                let t0 = Instant::now();
                match solve(
                    s,
                    &t.relabeled,
                    &SolveOptions {
                        arms,
                        ..Default::default()
                    },
                ) {
                    Ok(p) => expanded.push(p.expanded),
                    Err(_) => failures += 1,
                }
                times.push(t0.elapsed());
            }
        }
        times.sort();
        expanded.sort();
        let total: Duration = times.iter().sum();
        println!(
            "planner ({label}): {} plans, median {:.2} ms, p90 {:.2} ms, max {:.2} ms, mean {:.2} ms, median expanded {}, failures {failures}",
            times.len(),
            percentile(&times, 0.5).as_secs_f64() * 1e3,
            percentile(&times, 0.9).as_secs_f64() * 1e3,
            times.last().copied().unwrap_or_default().as_secs_f64() * 1e3,
            total.as_secs_f64() * 1e3 / times.len() as f64,
            expanded.get(expanded.len() / 2).copied().unwrap_or(0),
        );
    }
}
