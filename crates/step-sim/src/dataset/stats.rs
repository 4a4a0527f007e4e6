//! `step dataset stats`: what a dataset contains, in numbers.

use std::fmt;

use serde::Serialize;

use super::Dataset;

/// Min, median, mean and max of a list of counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Distribution {
    /// Smallest value.
    pub min: u64,
    /// Median (the lower middle value for an even count).
    pub median: u64,
    /// Mean.
    pub mean: f64,
    /// Largest value.
    pub max: u64,
}

impl Distribution {
    /// The distribution of `values`; `None` when empty.
    pub fn of(values: &[u64]) -> Option<Distribution> {
        let mut v = values.to_vec();
        v.sort_unstable();
        let min = *v.first()?;
        let max = *v.last()?;
        let median = *v.get((v.len() - 1) / 2)?;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        Some(Distribution {
            min,
            median,
            mean,
            max,
        })
    }
}

impl fmt::Display for Distribution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "min {}, median {}, mean {:.2}, max {}",
            self.min, self.median, self.mean, self.max
        )
    }
}

/// Numbers about a dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stats {
    /// Instances.
    pub instances: usize,
    /// Instances in the example pool.
    pub example_pool: usize,
    /// Evaluated instances.
    pub evaluated: usize,
    /// Instances per task, in task-file order.
    pub per_task: Vec<(String, usize)>,
    /// Instances per operator, in `dataset.json` order.
    pub per_operator: Vec<(String, usize)>,
    /// Steps per instance (`n`).
    pub length: Option<Distribution>,
    /// Error actions per instance (`operator_errors`), over instances that record it.
    pub operator_errors: Option<Distribution>,
    /// Percentage of steps in which both arms act.
    pub both_arms_pct: f64,
    /// States whose recorded `Tp` does not contain the instance's task (a state mid-error
    /// that happens to fit another structure).
    pub states_tp_without_task: usize,
    /// States over all instances.
    pub states: usize,
}

impl Stats {
    /// Compute the numbers.
    pub fn of(ds: &Dataset) -> Stats {
        let per_task = ds
            .tasks
            .tasks
            .iter()
            .map(|t| {
                (
                    t.name.clone(),
                    ds.instances.iter().filter(|i| i.task == t.name).count(),
                )
            })
            .collect();
        let per_operator = ds
            .meta
            .operators
            .iter()
            .map(|o| {
                (
                    o.id.clone(),
                    ds.instances.iter().filter(|i| i.operator == o.id).count(),
                )
            })
            .collect();
        let lengths: Vec<u64> = ds.instances.iter().map(|i| i.len() as u64).collect();
        let errors: Vec<u64> = ds
            .instances
            .iter()
            .filter_map(|i| i.operator_errors.map(u64::from))
            .collect();
        let steps: usize = ds.instances.iter().map(|i| i.len()).sum();
        let both: usize = ds
            .instances
            .iter()
            .flat_map(|i| i.actions.iter())
            .filter(|a| a.active_arms() == 2)
            .count();
        let states: usize = ds.instances.iter().map(|i| i.states.len()).sum();
        let without: usize = ds
            .instances
            .iter()
            .map(|i| {
                i.possible_tasks
                    .iter()
                    .filter(|tp| !tp.contains(&i.task))
                    .count()
            })
            .sum();
        Stats {
            instances: ds.instances.len(),
            example_pool: ds.example_pool().count(),
            evaluated: ds.evaluated().count(),
            per_task,
            per_operator,
            length: Distribution::of(&lengths),
            operator_errors: Distribution::of(&errors),
            both_arms_pct: if steps == 0 {
                0.0
            } else {
                100.0 * both as f64 / steps as f64
            },
            states_tp_without_task: without,
            states,
        }
    }
}

impl fmt::Display for Stats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "instances: {} ({} in the example pool, {} evaluated)",
            self.instances, self.example_pool, self.evaluated
        )?;
        writeln!(f, "per task:")?;
        for (t, n) in &self.per_task {
            writeln!(f, "  {t:<22} {n}")?;
        }
        writeln!(f, "per operator:")?;
        for (o, n) in &self.per_operator {
            writeln!(f, "  {o:<22} {n}")?;
        }
        match &self.length {
            Some(d) => writeln!(f, "steps per instance: {d}")?,
            None => writeln!(f, "steps per instance: -")?,
        }
        match &self.operator_errors {
            Some(d) => writeln!(f, "error actions per instance: {d}")?,
            None => writeln!(f, "error actions per instance: not recorded")?,
        }
        writeln!(f, "steps with both arms active: {:.1}%", self.both_arms_pct)?;
        write!(
            f,
            "states whose Tp excludes the instance's task: {} of {}",
            self.states_tp_without_task, self.states
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distributions() {
        assert_eq!(Distribution::of(&[]), None);
        let d = Distribution::of(&[5, 1, 3, 10]).unwrap();
        assert_eq!((d.min, d.median, d.max), (1, 3, 10));
        assert!((d.mean - 4.75).abs() < 1e-9);
        assert_eq!(d.to_string(), "min 1, median 3, mean 4.75, max 10");
    }
}
