//! # The checks every command applies to its numeric options, once
//!
//! `step plan`, `step eval`, `step demo` and `step bench latency` (and `step serve`) take
//! the same kinds of numbers: a task completion, a number of rollouts, of executor draws,
//! of instances, of things in flight at once, of samples per query. Each is checked here,
//! so every command accepts the same values and refuses the rest with the same message
//! ([`EvalError::Flag`]: `--completion 150: ...`, exit code 2 in the binary). Nothing is
//! clamped silently.
//!
//! The upper bounds are not the paper's; they keep a typo (`--draws 1000000`) from
//! running for hours or exhausting memory, and sit well above any useful value:
//!
//! | option | accepted | why the bound |
//! | --- | --- | --- |
//! | `--completion` | 1 ..= 99 % | 0 gives no step and 100 leaves none to predict |
//! | `--rollouts` | 1 ..= [`MAX_ROLLOUTS`] | the paper uses 1–3; each rollout is a round of calls |
//! | `--draws` | 1 ..= [`MAX_DRAWS`] | draws are the executor's fallback where the exact expectation is too large; their mean converges long before |
//! | `--instances` | 1 ..= [`MAX_INSTANCES`] | the paper has 495; every instance is rendered and kept in memory |
//! | `--parallel`, `--concurrency` | 1 ..= [`MAX_IN_FLIGHT`] | tasks in flight at once, each holding its prompts |
//! | `--n` (samples per query) | 1 ..= [`MAX_SAMPLES`] | OpenAI's own limit for `n` |
//! | `--sample` | at least the number of tasks | the sample covers every task (the help promises it) |

use crate::error::EvalError;

/// Most rollouts a STEP run may be asked for.
pub const MAX_ROLLOUTS: u32 = 20;
/// Most executor draws per unit.
pub const MAX_DRAWS: u32 = 10_000;
/// Most instances a command may generate or evaluate.
pub const MAX_INSTANCES: usize = 100_000;
/// Most units, hand-overs or requests in flight at once.
pub const MAX_IN_FLIGHT: usize = 1024;
/// Most samples per query (`n`).
pub const MAX_SAMPLES: u32 = 128;

fn flag(name: &str, value: impl std::fmt::Display, message: impl Into<String>) -> EvalError {
    EvalError::Flag {
        flag: name.into(),
        value: value.to_string(),
        message: message.into(),
    }
}

/// A task completion in % (`--completion`): 1..=99.
pub fn check_completion(percent: u32) -> Result<(), EvalError> {
    if (1..=99).contains(&percent) {
        Ok(())
    } else {
        Err(flag(
            "completion",
            percent,
            "a completion is a percentage in 1..=99 (at least one step is given and one is left to predict)",
        ))
    }
}

/// A list of completions: at least one, each in 1..=99.
pub fn check_completions(percents: &[u32]) -> Result<(), EvalError> {
    if percents.is_empty() {
        return Err(flag(
            "completion",
            "",
            "give one or more percentages in 1..=99",
        ));
    }
    percents.iter().try_for_each(|&c| check_completion(c))
}

/// STEP's maximum rollouts (`--rollouts`): 1..=[`MAX_ROLLOUTS`].
pub fn check_rollouts(rollouts: u32) -> Result<(), EvalError> {
    if (1..=MAX_ROLLOUTS).contains(&rollouts) {
        Ok(())
    } else {
        Err(flag(
            "rollouts",
            rollouts,
            format!("rollouts run from 1 to {MAX_ROLLOUTS} (the paper uses 1 to 3)"),
        ))
    }
}

/// A list of rollouts values: at least one, each in 1..=[`MAX_ROLLOUTS`].
pub fn check_rollouts_list(values: &[u32]) -> Result<(), EvalError> {
    if values.is_empty() {
        return Err(flag(
            "rollouts",
            "",
            format!("give one or more values in 1..={MAX_ROLLOUTS}"),
        ));
    }
    values.iter().try_for_each(|&r| check_rollouts(r))
}

/// Executor draws per unit (`--draws`): 1..=[`MAX_DRAWS`].
pub fn check_draws(draws: u32) -> Result<(), EvalError> {
    if (1..=MAX_DRAWS).contains(&draws) {
        Ok(())
    } else {
        Err(flag(
            "draws",
            draws,
            format!("draws run from 1 to {MAX_DRAWS}"),
        ))
    }
}

/// Instances to generate or evaluate (`--instances`): 1..=[`MAX_INSTANCES`].
pub fn check_instances(instances: usize) -> Result<(), EvalError> {
    check_count("instances", instances, MAX_INSTANCES)
}

/// A count of instances under another flag's name (`--quality-instances`):
/// 1..=[`MAX_INSTANCES`].
pub fn check_instances_named(name: &str, instances: usize) -> Result<(), EvalError> {
    check_count(name, instances, MAX_INSTANCES)
}

/// Things in flight at once (`--parallel`, `--concurrency`): 1..=[`MAX_IN_FLIGHT`].
pub fn check_in_flight(name: &str, n: usize) -> Result<(), EvalError> {
    check_count(name, n, MAX_IN_FLIGHT)
}

/// Samples per query (`--n`): 1..=[`MAX_SAMPLES`].
pub fn check_samples(n: u32) -> Result<(), EvalError> {
    if (1..=MAX_SAMPLES).contains(&n) {
        Ok(())
    } else {
        Err(flag(
            "n",
            n,
            format!("samples per query run from 1 to {MAX_SAMPLES}"),
        ))
    }
}

fn check_count(name: &str, n: usize, max: usize) -> Result<(), EvalError> {
    if (1..=max).contains(&n) {
        Ok(())
    } else {
        Err(flag(name, n, format!("the accepted values are 1 to {max}")))
    }
}

/// A seeded sample (`--sample N`) covers every task, so it needs at least one instance
/// of each of the `tasks` tasks the evaluated instances build.
pub fn check_sample(sample: usize, tasks: usize) -> Result<(), EvalError> {
    if sample == 0 {
        return Err(flag("sample", sample, "a sample has at least one instance"));
    }
    if sample < tasks {
        return Err(flag(
            "sample",
            sample,
            format!(
                "a sample covers every task, and the evaluated instances build {tasks} tasks: use --sample {tasks} or more"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bound_is_inclusive_and_the_values_past_it_are_refused() {
        for ok in [1, 50, 99] {
            check_completion(ok).unwrap();
        }
        for bad in [0, 100, 150] {
            let e = check_completion(bad).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--completion {bad}: ")), "{e}");
        }
        check_rollouts(1).unwrap();
        check_rollouts(MAX_ROLLOUTS).unwrap();
        assert!(check_rollouts(0).is_err());
        assert!(check_rollouts(MAX_ROLLOUTS + 1).is_err());
        check_draws(MAX_DRAWS).unwrap();
        let e = check_draws(1_000_000).unwrap_err().to_string();
        assert_eq!(
            e,
            format!("--draws 1000000: draws run from 1 to {MAX_DRAWS}")
        );
        assert!(check_draws(0).is_err());
        check_instances(1).unwrap();
        assert!(check_instances(0).is_err());
        assert!(check_instances(MAX_INSTANCES + 1).is_err());
        check_in_flight("parallel", MAX_IN_FLIGHT).unwrap();
        let e = check_in_flight("parallel", 0).unwrap_err().to_string();
        assert!(e.starts_with("--parallel 0: "), "{e}");
        check_samples(MAX_SAMPLES).unwrap();
        assert!(check_samples(0).is_err());
        assert!(check_samples(MAX_SAMPLES + 1).is_err());
        assert!(check_completions(&[]).is_err());
        assert!(check_completions(&[30, 100]).is_err());
        assert!(check_rollouts_list(&[1, 0]).is_err());
    }

    #[test]
    fn a_sample_smaller_than_the_task_list_says_it_cannot_cover_every_task() {
        check_sample(8, 8).unwrap();
        check_sample(45, 8).unwrap();
        let e = check_sample(5, 8).unwrap_err().to_string();
        assert!(
            e.starts_with("--sample 5: a sample covers every task"),
            "{e}"
        );
        assert!(e.contains("--sample 8 or more"), "{e}");
        assert!(check_sample(0, 8).is_err());
    }
}
