//! The block world behind the scenario boundary against the same calls made directly
//! into `step-world`, measured in the same run: what the trait costs the native block
//! world (`cargo bench -p step-scenario`).
//!
//! Over every state and step of the optimal plans of the 8 tasks from the flat start:
//! `outcomes` and `d_T` per second, direct and through `Scenario` (called from generic
//! code, as the planner calls them), with the ratio; and the symbolic planner's total
//! time over the 8 plans, both ways. Each figure is the best of five interleaved rounds.
//! Nothing is asserted: timings belong here.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use step_scenario::{Blocks, Scenario};
use step_world::solver::{SolveOptions, solve};
use step_world::task::flat_start;
use step_world::{State, StepAction, Task, TaskSet, outcomes};

/// Interleaved rounds per figure.
const ROUNDS: usize = 5;

/// Items per second over `items`, repeated for at least `min`.
fn rate<T>(items: &[T], min: Duration, mut f: impl FnMut(&T)) -> f64 {
    let start = Instant::now();
    let mut n = 0usize;
    while start.elapsed() < min || n == 0 {
        for x in items {
            f(x);
        }
        n += items.len();
    }
    n as f64 / start.elapsed().as_secs_f64()
}

fn line(what: &str, direct: f64, through: f64) {
    println!(
        "{what:<22} direct {direct:>12.0}/s   through the trait {through:>12.0}/s   trait/direct {:>6.3}",
        through / direct
    );
}

/// Generic code, as the planner is: the scenario known only by its trait.
fn outcomes_of<S: Scenario>(s: &S, state: &S::State, step: &S::Step) -> usize {
    s.outcomes(state, step).len()
}

fn distance_of<S: Scenario>(s: &S, task: &S::Task, state: &S::State) -> u32 {
    s.goal_distance(task, state)
}

fn solve_all<S: Scenario>(s: &S, start: &S::State) -> usize {
    s.tasks()
        .iter()
        .map(|t| {
            s.solve(start, t, &S::SolveOptions::default())
                .unwrap()
                .steps
                .len()
        })
        .sum()
}

fn main() {
    let tasks = Arc::new(TaskSet::builtin().unwrap());
    let blocks = Blocks::new(Arc::clone(&tasks));
    let mut pairs: Vec<(State, StepAction)> = Vec::new();
    let mut states: Vec<(&Task, State)> = Vec::new();
    for t in &tasks.tasks {
        let plan = solve(&flat_start(), &t.relabeled, &SolveOptions::default()).unwrap();
        for (s, a) in plan.states.iter().zip(&plan.steps) {
            pairs.push((*s, *a));
        }
        for s in &plan.states {
            states.push((t, *s));
        }
    }
    println!(
        "{} (state, step) pairs and {} (task, state) pairs from the 8 tasks' optimal plans",
        pairs.len(),
        states.len()
    );
    // Interleaved rounds, the best of each: a loaded machine slows whichever runs when
    // another build does, and the best round is the least disturbed.
    let min = Duration::from_millis(700);
    let (mut direct, mut through) = (0f64, 0f64);
    for _ in 0..ROUNDS {
        direct = direct.max(rate(&pairs, min, |(s, a)| {
            black_box(outcomes(black_box(s), black_box(a)).len());
        }));
        through = through.max(rate(&pairs, min, |(s, a)| {
            black_box(outcomes_of(&blocks, black_box(s), black_box(a)));
        }));
    }
    line("outcomes", direct, through);
    let (mut direct, mut through) = (0f64, 0f64);
    for _ in 0..ROUNDS {
        direct = direct.max(rate(&states, min, |(t, s)| {
            black_box(t.distance(black_box(s)));
        }));
        through = through.max(rate(&states, min, |(t, s)| {
            black_box(distance_of(&blocks, t, black_box(s)));
        }));
    }
    line("d_T", direct, through);
    let start = flat_start();
    let (mut direct, mut through) = (Duration::MAX, Duration::MAX);
    for _ in 0..ROUNDS {
        let t0 = Instant::now();
        let n_direct: usize = tasks
            .tasks
            .iter()
            .map(|t| {
                solve(&start, &t.relabeled, &SolveOptions::default())
                    .unwrap()
                    .steps
                    .len()
            })
            .sum();
        direct = direct.min(t0.elapsed());
        let t1 = Instant::now();
        let n_through = solve_all(&blocks, &start);
        through = through.min(t1.elapsed());
        assert_eq!(n_direct, n_through);
    }
    println!(
        "planner, 8 tasks          direct {:>9.1?}   through the trait {:>9.1?}   trait/direct {:>6.3}",
        direct,
        through,
        through.as_secs_f64() / direct.as_secs_f64()
    );
}
