//! The recorded instances of any scenario's dataset, and the scenario they are read with.
//!
//! The evaluation needs the same few things of every recorded instance, whatever its
//! scenario: its id, operator and task, `A_1..A_n`, `S_0..S_n`, `Tp_0..Tp_n` and the
//! images. [`Recorded`] holds them in the scenario's own types and [`Recordings`] is a
//! loaded dataset of them, with the scenario. The block world's [`step_sim::dataset::Dataset`]
//! and a PDDL scenario's [`step_sim::dataset::pddl::PddlDataset`] each convert into one.
//!
//! [`open`] loads a dataset with its scenario: `--scenario` if given (it must be the one
//! `dataset.json` names), else the one `dataset.json` names (the block world when it
//! names none). [`AnyRecordings`] is the result, one variant per engine; the
//! [`with_recordings!`](crate::with_recordings) macro runs generic code on either.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use step_pddl::{Engine, PddlScenario, ScenarioDir, Source};
use step_scenario::{Blocks, PddlWorld, Scenario};
use step_sim::dataset::pddl::PddlDataset;
use step_sim::dataset::{BLOCKS_SCENARIO, Dataset, DatasetMeta, META_FILE};
use step_world::TaskSet;

use crate::error::EvalError;

/// One recorded instance of scenario `S`.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded<S: Scenario> {
    /// Line of `instances.jsonl` (one-based).
    pub line: usize,
    /// Unique identifier.
    pub id: String,
    /// Who recorded it.
    pub operator: String,
    /// The task (its name in the task file).
    pub task: String,
    /// `A_1..A_n`.
    pub actions: Vec<S::Step>,
    /// `S_0..S_n`.
    pub states: Vec<S::State>,
    /// `Tp_0..Tp_n`.
    pub possible_tasks: Vec<Vec<String>>,
    /// `I_0..I_n`, relative to the dataset directory; empty without images.
    pub images: Vec<String>,
}

impl<S: Scenario> Recorded<S> {
    /// Number of steps `n`.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// No steps at all.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// `S_k`.
    pub fn state(&self, k: usize) -> Option<&S::State> {
        self.states.get(k)
    }

    /// `A_1..A_k`.
    pub fn history(&self, k: usize) -> &[S::Step] {
        &self.actions[..k.min(self.actions.len())]
    }

    /// `A_{k+1}..A_n`.
    pub fn remaining(&self, k: usize) -> &[S::Step] {
        &self.actions[k.min(self.actions.len())..]
    }

    /// `Tp_k`.
    pub fn possible_tasks_at(&self, k: usize) -> Option<&[String]> {
        self.possible_tasks.get(k).map(Vec::as_slice)
    }

    /// `I_k`'s path relative to the dataset.
    pub fn image(&self, k: usize) -> Option<&str> {
        self.images.get(k).map(String::as_str)
    }

    /// `S_n`.
    pub fn final_state(&self) -> Option<&S::State> {
        self.states.last()
    }
}

/// A loaded dataset of scenario `S`, with the scenario.
#[derive(Debug)]
pub struct Recordings<S: Scenario> {
    /// The directory it was loaded from.
    pub dir: PathBuf,
    /// `dataset.json`.
    pub meta: DatasetMeta,
    /// The scenario its instances are read with.
    pub scenario: Arc<S>,
    /// The instances in file order.
    pub instances: Vec<Recorded<S>>,
}

impl<S: Scenario> Recordings<S> {
    /// The scenario's name as `dataset.json` gives it (`blocks` when it names none).
    pub fn scenario_name(&self) -> &str {
        self.meta.scenario_name()
    }

    /// Is `inst` in the in-context example pool?
    pub fn is_example(&self, inst: &Recorded<S>) -> bool {
        self.meta.example_pool.operators.contains(&inst.operator)
    }

    /// The in-context example pool, in file order.
    pub fn example_pool(&self) -> impl Iterator<Item = &Recorded<S>> {
        self.instances.iter().filter(|i| self.is_example(i))
    }

    /// The evaluated instances (all but the example pool), in file order.
    pub fn evaluated(&self) -> impl Iterator<Item = &Recorded<S>> {
        self.instances.iter().filter(|i| !self.is_example(i))
    }

    /// The instance with this id.
    pub fn get(&self, id: &str) -> Option<&Recorded<S>> {
        self.instances.iter().find(|i| i.id == id)
    }

    /// The full path of `I_k` of `inst`, if the dataset has images.
    pub fn image_path(&self, inst: &Recorded<S>, k: usize) -> Option<PathBuf> {
        inst.image(k).map(|p| self.dir.join(p))
    }
}

impl Recordings<Blocks> {
    /// A block-world dataset, read with its own tasks.
    pub fn from_blocks(ds: Dataset) -> Self {
        let Dataset {
            dir,
            meta,
            tasks,
            instances,
        } = ds;
        let instances = instances
            .into_iter()
            .map(|i| Recorded {
                line: i.line,
                id: i.id,
                operator: i.operator,
                task: i.task,
                actions: i.actions,
                states: i.states,
                possible_tasks: i.possible_tasks,
                images: i.images,
            })
            .collect();
        Recordings {
            dir,
            meta,
            scenario: Arc::new(Blocks::new(Arc::new(tasks))),
            instances,
        }
    }
}

impl Recordings<PddlWorld> {
    /// A PDDL scenario's dataset, read with `world`.
    pub fn from_pddl(ds: PddlDataset, world: Arc<PddlWorld>) -> Self {
        let instances = ds
            .instances
            .into_iter()
            .map(|i| Recorded {
                line: i.line,
                id: i.id,
                operator: i.operator,
                task: i.task,
                actions: i.steps,
                states: i.states,
                possible_tasks: i.possible_tasks,
                images: i.images,
            })
            .collect();
        Recordings {
            dir: ds.dir,
            meta: ds.meta,
            scenario: world,
            instances,
        }
    }
}

/// A scenario loaded for a command, one variant per engine.
#[derive(Debug, Clone)]
pub enum AnyScenario {
    /// The block world in Rust (engine `blocks`), with the tasks of its folder.
    Blocks {
        /// The folder and manifest.
        dir: Box<ScenarioDir>,
        /// The scenario.
        world: Arc<Blocks>,
    },
    /// A scenario of the generic engine.
    Pddl(Arc<PddlWorld>),
}

impl AnyScenario {
    /// Find `NAME|DIR` (`None`: the built-in block world) and load it.
    pub fn find(arg: Option<&str>) -> Result<AnyScenario, EvalError> {
        let source = match arg {
            Some(arg) => Source::find(arg)?,
            None => Source::builtin(BLOCKS_SCENARIO).ok_or_else(|| EvalError::Scenario {
                scenario: BLOCKS_SCENARIO.into(),
                message: "the built-in scenario is missing from the binary".into(),
            })?,
        };
        let dir = ScenarioDir::open(source)?;
        Self::load(dir, arg.is_none())
    }

    /// Load the scenario of `dir`. `builtin_tasks`: the block world's tasks are the
    /// built-in [`TaskSet::builtin`] (exactly as before scenarios existed).
    fn load(dir: ScenarioDir, builtin_tasks: bool) -> Result<AnyScenario, EvalError> {
        Ok(match dir.manifest.engine {
            Engine::Blocks => {
                let tasks = if builtin_tasks {
                    TaskSet::builtin()?
                } else {
                    let (text, file) = dir.tasks_text()?;
                    TaskSet::from_json(&text, &file)?
                };
                AnyScenario::Blocks {
                    dir: Box::new(dir),
                    world: Arc::new(Blocks::new(Arc::new(tasks))),
                }
            }
            Engine::Pddl => {
                let scn = PddlScenario::load(dir)?;
                let name = scn.manifest().name.clone();
                let world = PddlWorld::new(Arc::new(scn)).map_err(|e| EvalError::Scenario {
                    scenario: name,
                    message: e.to_string(),
                })?;
                AnyScenario::Pddl(Arc::new(world))
            }
        })
    }

    /// The scenario's name (its manifest's).
    pub fn name(&self) -> &str {
        match self {
            AnyScenario::Blocks { dir, .. } => &dir.manifest.name,
            AnyScenario::Pddl(w) => &w.scenario().manifest().name,
        }
    }
}

/// A loaded dataset of either engine.
#[derive(Debug)]
pub enum AnyRecordings {
    /// A block-world dataset.
    Blocks(Recordings<Blocks>),
    /// A PDDL scenario's dataset.
    Pddl(Recordings<PddlWorld>),
}

/// Runs `$body` with `$r` bound to the [`Recordings`] inside an [`AnyRecordings`],
/// whichever its scenario: the one place that matches on the engine.
#[macro_export]
macro_rules! with_recordings {
    ($any:expr, $r:ident => $body:expr) => {
        match $any {
            $crate::recorded::AnyRecordings::Blocks($r) => $body,
            $crate::recorded::AnyRecordings::Pddl($r) => $body,
        }
    };
}

impl AnyRecordings {
    /// The scenario's name.
    pub fn scenario_name(&self) -> &str {
        with_recordings!(self, r => r.scenario_name())
    }
}

/// The scenario a dataset is read with: `scenario` if given (it must be the one
/// `dataset.json` names), else the one `dataset.json` names. A `dataset.json` that cannot
/// be read names none: the block world's loader then reports what is wrong with it.
pub fn dataset_scenario(dir: &Path, scenario: Option<&str>) -> Result<AnyScenario, EvalError> {
    let recorded = step_sim::dataset::scenario_of(dir).ok();
    let arg = match (scenario, recorded.as_deref()) {
        (Some(s), _) => Some(s),
        // The block world's datasets load exactly as before scenarios existed.
        (None, None) => None,
        (None, Some(r)) if r == BLOCKS_SCENARIO => None,
        (None, Some(r)) => Some(r),
    };
    let loaded = match AnyScenario::find(arg) {
        // A scenario of one's own is found by its folder, not by the name the dataset
        // records: say so.
        Err(EvalError::ScenarioDir(step_pddl::ScenarioError::Unknown { name, known }))
            if scenario.is_none() =>
        {
            return Err(EvalError::ScenarioNotBuiltIn {
                file: dir.join(META_FILE).display().to_string(),
                name,
                known,
            });
        }
        other => other?,
    };
    if let Some(recorded) = recorded
        && loaded.name() != recorded
    {
        return Err(EvalError::ScenarioMismatch {
            file: dir.join(META_FILE).display().to_string(),
            recorded,
            given: loaded.name().to_string(),
        });
    }
    Ok(loaded)
}

/// Load the dataset in `dir` with its scenario (see [`dataset_scenario`]).
pub fn open(dir: &Path, scenario: Option<&str>) -> Result<AnyRecordings, EvalError> {
    Ok(match dataset_scenario(dir, scenario)? {
        AnyScenario::Blocks { world, .. } => {
            AnyRecordings::Blocks(Blocks::read_dataset(&world, dir)?)
        }
        AnyScenario::Pddl(world) => AnyRecordings::Pddl(PddlWorld::read_dataset(&world, dir)?),
    })
}

/// Generate a dataset of `scenario` into `out` (see [`step_sim::dataset::generate`]):
/// the block world's generator, or the generic one of a PDDL scenario.
pub fn generate(
    scenario: &AnyScenario,
    config: &step_sim::dataset::GenerateConfig,
    out: &Path,
    progress: bool,
) -> Result<step_sim::dataset::DatasetSummary, EvalError> {
    Ok(match scenario {
        AnyScenario::Blocks { .. } => step_sim::dataset::generate(config, out, progress)?,
        AnyScenario::Pddl(world) => {
            step_sim::dataset::pddl::generate(world.scenario(), config, out, progress)?
        }
    })
}

/// A scenario whose datasets [`Recordings`] can read: the block world's and the PDDL
/// engine's.
pub trait RecordedScenario: Scenario + Sized {
    /// Read the dataset in `dir` as one of `scn` (its `dataset.json` must name `scn`).
    fn read_dataset(scn: &Arc<Self>, dir: &Path) -> Result<Recordings<Self>, EvalError>;

    /// How its states are drawn (the storyboards' panels): by the renderer it selects.
    fn drawer(&self) -> Result<crate::storyboard::Drawer<'_, Self>, EvalError>;
}

/// `dir`'s `dataset.json` names `scn` (a file that cannot be read names none: the
/// loader then says what is wrong with it).
fn check_named<S: Scenario>(scn: &S, dir: &Path) -> Result<(), EvalError> {
    match step_sim::dataset::scenario_of(dir) {
        Ok(recorded) if recorded != scn.name() => Err(EvalError::ScenarioMismatch {
            file: dir.join(META_FILE).display().to_string(),
            recorded,
            given: scn.name().to_string(),
        }),
        _ => Ok(()),
    }
}

impl RecordedScenario for Blocks {
    fn read_dataset(scn: &Arc<Self>, dir: &Path) -> Result<Recordings<Self>, EvalError> {
        check_named(scn.as_ref(), dir)?;
        let ds = Dataset::load_with_tasks(dir, scn.task_set().as_ref().clone())?;
        Ok(Recordings {
            scenario: Arc::clone(scn),
            ..Recordings::from_blocks(ds)
        })
    }

    /// The block world's camera, with the arms' modes the state carries.
    fn drawer(&self) -> Result<crate::storyboard::Drawer<'_, Self>, EvalError> {
        Ok(Box::new(|s: &step_world::State, opts| {
            s.validate().map_err(|e| e.to_string())?;
            let layout = step_sim::geometry::canonical_layout(s).map_err(|e| e.to_string())?;
            step_sim::render::render_rgba(&layout, s.arms, opts).map_err(|e| e.to_string())
        }))
    }
}

impl RecordedScenario for PddlWorld {
    fn read_dataset(scn: &Arc<Self>, dir: &Path) -> Result<Recordings<Self>, EvalError> {
        check_named(scn.as_ref(), dir)?;
        let ds = PddlDataset::load(dir, scn.scenario())?;
        Ok(Recordings::from_pddl(ds, Arc::clone(scn)))
    }

    /// The manifest's renderer, from the state's view JSON.
    fn drawer(&self) -> Result<crate::storyboard::Drawer<'_, Self>, EvalError> {
        let scn = self.scenario();
        let bad = |e: step_sim::stacks::StacksError| EvalError::Scenario {
            scenario: scn.manifest().name.clone(),
            message: e.to_string(),
        };
        let renderer = step_sim::dataset::pddl::renderer(scn).map_err(bad)?;
        let boxes = step_sim::dataset::pddl::boxes(scn, &renderer).map_err(bad)?;
        Ok(Box::new(move |s: &step_pddl::ViewState, opts| {
            renderer
                .render_rgba(&scn.view.to_json(s, false), &boxes, opts)
                .map_err(|e| e.to_string())
        }))
    }
}
