//! Generating a synthetic dataset: operators × tasks × random starts, rendered.
//!
//! Instance `i` builds task `i mod 8` (so task counts differ by at most one) and is recorded
//! by operator `i mod operators`. Its randomness comes from two ChaCha8 streams seeded from
//! `(seed, i, attempt)`: stream 0 drives the operator, stream 1 the geometry (start layout,
//! table positions). Instances are built in parallel (rayon), each writing its own images,
//! and `instances.jsonl` is written in index order, so the same seed gives the same bytes.
//! An attempt whose episode finds no physical layout (e.g. a structure that would overlap a
//! block lying in its way) is retried with the next attempt number, at most
//! [`MAX_ATTEMPTS`] times.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use step_world::{Arms, State, TaskSet};

use super::format::InstanceOut;
use super::{
    Counts, DatasetError, DatasetMeta, EXAMPLE_POOL_RULE, ExamplePool, FORMAT, GeneratorInfo,
    INSTANCES_FILE, ImageSize, Instance, META_FILE, OperatorInfo, TaskCount,
    recorded_possible_tasks,
};
use crate::geometry::{Layout, after_step, random_start, to_abstract};
use crate::operators::{DEFAULT_OPERATORS, Operator, operators};
use crate::outdir::Staged;
use crate::render::{RenderOptions, render_png};

/// Attempts per instance before generation gives up.
pub const MAX_ATTEMPTS: u64 = 32;

/// What to generate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GenerateConfig {
    /// Master seed.
    pub seed: u64,
    /// Number of instances (paper: 495).
    pub instances: usize,
    /// Number of simulated operators (paper: 19).
    pub operators: usize,
    /// The first this many operators form the in-context example pool.
    pub example_operators: usize,
    /// Render `images/<id>/<k>.png`.
    pub images: bool,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        GenerateConfig {
            seed: 0,
            instances: 495,
            operators: DEFAULT_OPERATORS,
            example_operators: 4,
            images: true,
            width: 640,
            height: 480,
        }
    }
}

impl GenerateConfig {
    pub(crate) fn validate(&self) -> Result<(), DatasetError> {
        let bad = |field: &str, message: String| {
            Err(DatasetError::Config {
                field: field.into(),
                message,
            })
        };
        if self.instances == 0 {
            return bad("instances", "at least one instance".into());
        }
        if self.operators < 2 {
            return bad(
                "operators",
                "at least two operators (one for the example pool, one evaluated)".into(),
            );
        }
        if self.example_operators == 0 || self.example_operators >= self.operators {
            return bad(
                "example_operators",
                format!(
                    "must be between 1 and {} (operators - 1)",
                    self.operators - 1
                ),
            );
        }
        if self.images
            && (self.width < 16 || self.height < 16 || self.width > 4096 || self.height > 4096)
        {
            return bad(
                "width/height",
                format!("{}×{} is not a usable image size", self.width, self.height),
            );
        }
        Ok(())
    }
}

/// What [`generate`] made.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSummary {
    /// The output directory.
    pub dir: PathBuf,
    /// Instances written.
    pub instances: usize,
    /// Steps over all instances.
    pub steps: usize,
    /// Images written.
    pub images: usize,
    /// Instances per task, in task-file order.
    pub per_task: Vec<(String, usize)>,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Instance `index`'s id.
pub fn instance_id(index: usize) -> String {
    format!("{index:04}")
}

/// SplitMix64: a fixed, well-mixed map from a counter to a seed.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of instance `index`'s attempt `attempt` under master seed `seed`.
pub fn instance_seed(seed: u64, index: usize, attempt: u64) -> u64 {
    splitmix(splitmix(splitmix(seed) ^ index as u64) ^ attempt)
}

/// A previous dataset (or nothing) at `out` may be replaced; anything else is the user's.
fn is_dataset(out: &Path) -> Result<(), String> {
    if out.join(META_FILE).is_file() {
        Ok(())
    } else {
        Err(format!("not empty and not a dataset (no {META_FILE})"))
    }
}

/// One episode with its layouts, or why the attempt failed.
fn episode(
    op: &Operator,
    goal: &State,
    seed: u64,
) -> Result<(crate::operators::Episode, Vec<Layout>), String> {
    let mut op_rng = ChaCha8Rng::seed_from_u64(seed);
    let mut geo_rng = ChaCha8Rng::seed_from_u64(seed);
    geo_rng.set_stream(1);
    let start_layout = random_start(&mut geo_rng).quantized();
    let start =
        to_abstract(&start_layout, Arms::default()).map_err(|e| format!("start layout: {e}"))?;
    let mut layouts = vec![start_layout];
    let mut accept = |prev: &State, next: &State| -> bool {
        let Some(last) = layouts.last() else {
            return false;
        };
        let Ok(l) = after_step(last, prev, next, &mut geo_rng) else {
            return false;
        };
        let q = l.quantized();
        // The layout must read back exactly as the state, after its JSON rounding.
        match to_abstract(&q, next.arms) {
            Ok(s) if s.blocks == next.blocks => {
                layouts.push(q);
                true
            }
            _ => false,
        }
    };
    let ep = op
        .perform_with(goal, &start, &mut op_rng, &mut accept)
        .map_err(|e| e.to_string())?;
    if layouts.len() != ep.steps.len() + 1 {
        return Err(format!(
            "{} layouts for {} steps",
            layouts.len(),
            ep.steps.len()
        ));
    }
    Ok((ep, layouts))
}

/// Build instance `index`: record it, render and write its images, return it.
fn build_instance(
    config: &GenerateConfig,
    tasks: &TaskSet,
    ops: &[Operator],
    out: &Path,
    index: usize,
) -> Result<Instance, DatasetError> {
    let task = tasks
        .tasks
        .get(index % tasks.tasks.len().max(1))
        .ok_or_else(|| DatasetError::Config {
            field: "tasks".into(),
            message: "the task set is empty".into(),
        })?;
    let op = ops
        .get(index % ops.len().max(1))
        .ok_or_else(|| DatasetError::Config {
            field: "operators".into(),
            message: "no operators".into(),
        })?;
    let gen_err = |message: String| DatasetError::Generate {
        index,
        task: task.name.clone(),
        operator: op.id.clone(),
        message,
    };
    let mut last = String::new();
    let mut found = None;
    for attempt in 0..MAX_ATTEMPTS {
        match episode(op, &task.goal, instance_seed(config.seed, index, attempt)) {
            Ok(x) => {
                found = Some(x);
                break;
            }
            Err(e) => last = e,
        }
    }
    let (ep, layouts) =
        found.ok_or_else(|| gen_err(format!("{MAX_ATTEMPTS} attempts failed; last: {last}")))?;
    let id = instance_id(index);
    let mut states = vec![ep.start];
    states.extend(ep.steps.iter().map(|s| s.state));
    let mut images = Vec::new();
    if config.images {
        let dir = out.join("images").join(&id);
        std::fs::create_dir_all(&dir).map_err(|e| DatasetError::io(&dir, e))?;
        let opts = RenderOptions {
            width: config.width,
            height: config.height,
        };
        let mut previous: Option<(&Layout, Arms, Vec<u8>)> = None;
        for (k, (layout, state)) in layouts.iter().zip(&states).enumerate() {
            // Idle steps and withdraws change nothing visible to the renderer's inputs:
            // reuse the bytes.
            let bytes = match &previous {
                Some((l, a, b)) if *l == layout && *a == state.arms => b.clone(),
                _ => render_png(layout, state.arms, &opts)
                    .map_err(|e| gen_err(format!("rendering S_{k}: {e}")))?,
            };
            let rel = format!("images/{id}/{k}.png");
            let path = out.join(&rel);
            std::fs::write(&path, &bytes).map_err(|e| DatasetError::io(&path, e))?;
            images.push(rel);
            previous = Some((layout, state.arms, bytes));
        }
    }
    let possible_tasks = states
        .iter()
        .map(|s| recorded_possible_tasks(tasks, s, &task.name))
        .collect();
    Ok(Instance {
        line: index + 1,
        id,
        operator: op.id.clone(),
        task: task.name.clone(),
        operator_errors: Some(ep.operator_errors),
        actions: ep.steps.iter().map(|s| s.action).collect(),
        params: ep.steps.iter().map(|s| s.params).collect(),
        states,
        poses: layouts.into_iter().map(Some).collect(),
        possible_tasks,
        images,
    })
}

pub(crate) fn progress_bar(n: usize, progress: bool) -> ProgressBar {
    let target = if progress && std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let bar = ProgressBar::with_draw_target(Some(n as u64), target);
    if let Ok(style) =
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} instances ({eta} left)")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message("generating");
    bar
}

/// Generate a dataset into `out` (created, or replaced if it holds a previous dataset).
///
/// The dataset is built in a hidden sibling of `out` and renamed into place when
/// complete ([`crate::outdir`]), so an interrupted run leaves nothing in the way of the
/// next one.
///
/// Writes `dataset.json`, `instances.jsonl` and (unless `config.images` is false)
/// `images/<id>/<k>.png`. Same config, same bytes. `progress` shows a bar on a terminal.
pub fn generate(
    config: &GenerateConfig,
    out: &Path,
    progress: bool,
) -> Result<DatasetSummary, DatasetError> {
    let started = Instant::now();
    config.validate()?;
    let tasks = TaskSet::builtin().map_err(|e| DatasetError::Config {
        field: "tasks".into(),
        message: e.to_string(),
    })?;
    // Built in a hidden sibling and renamed into place when complete (crate::outdir): a
    // killed run leaves the previous dataset, or none, never half of one.
    let staged = Staged::begin(out, is_dataset)?;
    let dir = staged.path().to_path_buf();
    let ops = operators(config.operators);
    let bar = progress_bar(config.instances, progress);
    let built: Result<Vec<Instance>, DatasetError> = (0..config.instances)
        .into_par_iter()
        .map(|i| {
            let r = build_instance(config, &tasks, &ops, &dir, i);
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    let instances = built?;

    let names: Vec<&str> = tasks.tasks.iter().map(|t| t.name.as_str()).collect();
    write_dataset(
        Generated {
            staged,
            out,
            started,
            config,
            ops: &ops,
            task_names: &names,
            scenario: None,
        },
        &instances,
        |inst| serde_json::to_string(&InstanceOut::from_instance(inst)),
        |inst| (inst.task.as_str(), inst.len(), inst.images.len()),
    )
}

/// A generated dataset's frame: where it is staged, how it was made, for which tasks
/// and scenario (`None`: the block world's, which `dataset.json` leaves unnamed).
pub(crate) struct Generated<'a> {
    pub(crate) staged: Staged,
    pub(crate) out: &'a Path,
    pub(crate) started: Instant,
    pub(crate) config: &'a GenerateConfig,
    pub(crate) ops: &'a [Operator],
    pub(crate) task_names: &'a [&'a str],
    pub(crate) scenario: Option<String>,
}

/// Writes `instances.jsonl` (`line` of each instance) and `dataset.json` (counts from
/// `count`: each instance's task, steps and images) into the staged directory, renames
/// it into place and returns the summary: the one writer of the block world's and
/// every PDDL scenario's generator, so their files cannot drift apart.
pub(crate) fn write_dataset<I>(
    g: Generated<'_>,
    instances: &[I],
    line: impl Fn(&I) -> Result<String, serde_json::Error>,
    count: impl Fn(&I) -> (&str, usize, usize),
) -> Result<DatasetSummary, DatasetError> {
    let dir = g.staged.path().to_path_buf();
    let path = dir.join(INSTANCES_FILE);
    let file = std::fs::File::create(&path).map_err(|e| DatasetError::io(&path, e))?;
    let mut w = std::io::BufWriter::new(file);
    for inst in instances {
        let text = line(inst).map_err(|e| DatasetError::io(&path, e))?;
        writeln!(w, "{text}").map_err(|e| DatasetError::io(&path, e))?;
    }
    w.flush().map_err(|e| DatasetError::io(&path, e))?;
    drop(w);

    let per_task: Vec<(String, usize)> = g
        .task_names
        .iter()
        .map(|t| {
            (
                (*t).to_string(),
                instances.iter().filter(|i| count(i).0 == *t).count(),
            )
        })
        .collect();
    let steps: usize = instances.iter().map(|i| count(i).1).sum();
    let images: usize = instances.iter().map(|i| count(i).2).sum();
    let (config, ops) = (g.config, g.ops);
    let meta = DatasetMeta {
        format: FORMAT.into(),
        generator: Some(GeneratorInfo {
            name: env!("CARGO_PKG_NAME").into(),
            version: env!("CARGO_PKG_VERSION").into(),
            seed: config.seed,
        }),
        counts: Some(Counts {
            instances: instances.len(),
            operators: ops.len(),
            steps,
            images,
        }),
        tasks: per_task
            .iter()
            .map(|(name, n)| TaskCount {
                name: name.clone(),
                instances: *n,
            })
            .collect(),
        operators: ops
            .iter()
            .map(|o| OperatorInfo {
                id: o.id.clone(),
                description: Some(o.style.describe()),
                style: Some(o.style),
            })
            .collect(),
        example_pool: ExamplePool {
            rule: EXAMPLE_POOL_RULE
                .replace("`example_operators`", &config.example_operators.to_string()),
            operators: ops
                .iter()
                .take(config.example_operators)
                .map(|o| o.id.clone())
                .collect(),
        },
        image_size: config.images.then_some(ImageSize {
            width: config.width,
            height: config.height,
        }),
        scenario: g.scenario,
    };
    let meta_path = dir.join(META_FILE);
    let mut text =
        serde_json::to_string_pretty(&meta).map_err(|e| DatasetError::io(&meta_path, e))?;
    text.push('\n');
    std::fs::write(&meta_path, text).map_err(|e| DatasetError::io(&meta_path, e))?;
    g.staged.commit()?;
    Ok(DatasetSummary {
        dir: g.out.to_path_buf(),
        instances: instances.len(),
        steps,
        images,
        per_task,
        seconds: g.started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_seeds_differ_by_seed_index_and_attempt() {
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..4 {
            for index in 0..50 {
                for attempt in 0..3 {
                    assert!(seen.insert(instance_seed(seed, index, attempt)));
                }
            }
        }
        assert_eq!(instance_seed(0, 7, 1), instance_seed(0, 7, 1));
        assert_eq!(instance_id(7), "0007");
        assert_eq!(instance_id(495), "0495");
    }

    #[test]
    fn configs_are_validated() {
        assert!(GenerateConfig::default().validate().is_ok());
        let small = GenerateConfig {
            images: true,
            width: 8,
            ..GenerateConfig::default()
        };
        assert!(small.validate().is_err());
        let one = GenerateConfig {
            operators: 1,
            ..GenerateConfig::default()
        };
        assert!(one.validate().is_err());
    }
}
