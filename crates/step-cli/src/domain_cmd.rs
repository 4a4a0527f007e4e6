//! `step domain …`: the world model from the command line.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use step_world::solver::{ArmUse, SolveOptions, solve};
use step_world::{State, StepAction, TaskSet};

use crate::output;
use step_eval::recorded::AnyScenario;

use crate::scenario_arg::ScenarioArg;

/// `step domain` subcommands.
#[derive(Subcommand)]
pub enum DomainCmd {
    /// List the tasks: name, one-line description and goal state.
    Tasks {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        scenario: ScenarioArg,
    },
    /// Print the JSON Schema of the state (OpenAI strict structured-output form).
    Schema {
        #[command(flatten)]
        scenario: ScenarioArg,
    },
    /// Apply steps to a state and print each resulting state's d_T per task.
    Check(CheckArgs),
    /// An optimal plan from a state to a task's goal.
    Solve(SolveArgs),
    /// Write a STRIPS domain and one problem per task, for classical planners. For the
    /// block world a problem's goal is any relabeling of the task's goal, and plans end
    /// with one `finish` action; a PDDL scenario's own domain is written as it is, with
    /// each task's goal as its task file writes it.
    Pddl {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Start state (default: every block lying on its face on the table; a PDDL
        /// scenario's problem :init).
        #[arg(long)]
        state: Option<PathBuf>,
        /// Both arms (one acting at a time) or the left arm only, as `solve --arms one`
        /// (default: two; the block world only).
        #[arg(long, value_enum)]
        arms: Option<ArmsFlag>,
        #[command(flatten)]
        scenario: ScenarioArg,
    },
}

/// `step domain check`.
#[derive(Args)]
pub struct CheckArgs {
    /// The state, as SPEC JSON (`"block 1"` … `"block 5"`; arms are free unless a block is
    /// in a gripper), or in a PDDL scenario's view form (default: the scenario's start:
    /// every block lying on its face on the table, or the problem's :init).
    #[arg(long)]
    pub(crate) state: Option<PathBuf>,
    /// Steps, one per line: `Left: <action> | Right: <action>` (a PDDL scenario: its
    /// view's step texts).
    #[arg(long)]
    pub(crate) actions: PathBuf,
    /// Choose each step's assistance parameters to get closest to this task's goal
    /// (default: the first valid parameters in the rules' fixed order).
    #[arg(long)]
    pub(crate) task: Option<String>,
    #[command(flatten)]
    pub(crate) scenario: ScenarioArg,
}

/// Which arms the planner uses.
#[derive(Clone, Copy, ValueEnum)]
pub enum ArmsFlag {
    /// Both arms, at once where possible.
    Two,
    /// The left arm only.
    One,
}

impl From<ArmsFlag> for ArmUse {
    fn from(a: ArmsFlag) -> Self {
        match a {
            ArmsFlag::Two => ArmUse::Two,
            ArmsFlag::One => ArmUse::One,
        }
    }
}

/// `step domain solve`.
#[derive(Args)]
pub struct SolveArgs {
    /// The start state, as SPEC JSON or in a PDDL scenario's view form (default: the
    /// scenario's start).
    #[arg(long)]
    pub(crate) state: Option<PathBuf>,
    /// The task whose goal to reach (any relabeling).
    #[arg(long)]
    pub(crate) task: String,
    /// Two arms or one (default: two; the block world only: a PDDL scenario plans with
    /// its view's arms).
    #[arg(long, value_enum)]
    pub(crate) arms: Option<ArmsFlag>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub(crate) json: bool,
    #[command(flatten)]
    pub(crate) scenario: ScenarioArg,
}

fn read_state(path: &Path) -> Result<State> {
    let text = step_io::read_text(path, step_io::Kind::State)?;
    let s = State::from_json(&text).with_context(|| format!("{}", path.display()))?;
    s.validate()
        .with_context(|| format!("{}", path.display()))?;
    Ok(s)
}

/// The scenario flag of a subcommand.
fn scenario_of(cmd: &DomainCmd) -> &ScenarioArg {
    match cmd {
        DomainCmd::Tasks { scenario, .. }
        | DomainCmd::Schema { scenario }
        | DomainCmd::Pddl { scenario, .. } => scenario,
        DomainCmd::Check(a) => &a.scenario,
        DomainCmd::Solve(a) => &a.scenario,
    }
}

/// Run a `step domain` subcommand; returns the exit code.
pub fn run(cmd: &DomainCmd) -> Result<i32> {
    match scenario_of(cmd).load()? {
        AnyScenario::Blocks { world, .. } => run_blocks(cmd, world.task_set()),
        AnyScenario::Pddl(w) => crate::domain_pddl::run(cmd, w.scenario()),
    }
}

fn run_blocks(cmd: &DomainCmd, tasks: &TaskSet) -> Result<i32> {
    match cmd {
        DomainCmd::Tasks { json, .. } => {
            if *json {
                let v: Vec<_> = tasks
                    .tasks
                    .iter()
                    .map(|t| serde_json::json!({"name": t.name, "description": t.description, "goal": t.goal}))
                    .collect();
                output::print(&(serde_json::to_string_pretty(&v)? + "\n"))?;
            } else {
                let mut out = String::new();
                for t in &tasks.tasks {
                    writeln!(out, "{:<22} {}", t.name, t.description)?;
                    for (b, bs) in t.goal.iter() {
                        writeln!(
                            out,
                            "    block {b}: {:<13} {:<12} {:<13} {}",
                            bs.location.to_string(),
                            bs.orientation.to_string(),
                            bs.top_face.to_string(),
                            bs.specific_location
                        )?;
                    }
                }
                output::print(&out)?;
            }
            Ok(0)
        }
        DomainCmd::Schema { .. } => {
            let schema = serde_json::to_string_pretty(&step_world::schema::state_schema())?;
            output::print(&(schema + "\n"))?;
            Ok(0)
        }
        DomainCmd::Check(args) => check(tasks, args),
        DomainCmd::Solve(args) => solve_cmd(tasks, args),
        DomainCmd::Pddl {
            out, state, arms, ..
        } => {
            let start = read_start(state.as_deref())?;
            let arms = arms.unwrap_or(ArmsFlag::Two);
            let files = step_world::pddl::files(&start, tasks, arms.into())?;
            write_files(out, &files)
        }
    }
}

/// Write `(name, text)` files into `out` and list them.
pub(crate) fn write_files(out: &Path, files: &[(String, String)]) -> Result<i32> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut listing = String::new();
    for (name, text) in files {
        let p = out.join(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
        writeln!(listing, "{}", p.display())?;
    }
    output::print(&listing)?;
    Ok(0)
}

/// The block world's start: the given state, or every block lying on its face.
fn read_start(state: Option<&Path>) -> Result<State> {
    match state {
        Some(p) => read_state(p),
        None => Ok(step_world::task::flat_start()),
    }
}

fn distances(tasks: &TaskSet, s: &State) -> String {
    tasks
        .tasks
        .iter()
        .map(|t| format!("{} {}", t.name, t.distance(s)))
        .collect::<Vec<_>>()
        .join(", ")
}

fn check(tasks: &TaskSet, args: &CheckArgs) -> Result<i32> {
    let mut state = read_start(args.state.as_deref())?;
    let text = step_io::read_text(&args.actions, step_io::Kind::Actions)?;
    let steps =
        StepAction::parse_lines(&text).with_context(|| format!("{}", args.actions.display()))?;
    let target = args.task.as_deref().map(|n| tasks.get(n)).transpose()?;
    output::print(&format!("S_0: d_T: {}\n", distances(tasks, &state)))?;
    for (i, step) in steps.iter().enumerate() {
        let outs = step_world::outcomes(&state, step);
        let chosen = match target {
            Some(t) => outs.iter().min_by_key(|(_, s)| t.distance(s)),
            None => outs.first(),
        };
        let Some((params, next)) = chosen else {
            let why = step_world::rules::explain(&state, step)
                .map(|v| v.to_string())
                .unwrap_or_else(|| "no outcome".into());
            output::print(&format!("step {}: {step}: NOT EXECUTABLE: {why}\n", i + 1))?;
            return Ok(1);
        };
        output::print(&format!(
            "step {}: {step}\n    params: left {}; right {}\n    d_T: {}\n",
            i + 1,
            params.left,
            params.right,
            distances(tasks, next)
        ))?;
        state = *next;
    }
    Ok(0)
}

fn solve_cmd(tasks: &TaskSet, args: &SolveArgs) -> Result<i32> {
    let start = read_start(args.state.as_deref())?;
    let task = tasks.get(&args.task)?;
    let arms = args.arms.unwrap_or(ArmsFlag::Two).into();
    let plan = match solve(
        &start,
        &task.relabeled,
        &SolveOptions {
            arms,
            ..Default::default()
        },
    ) {
        Ok(p) => p,
        Err(e) => bail!("{}: {e}", task.name),
    };
    if args.json {
        let v = serde_json::json!({
            "task": task.name,
            "steps": plan.steps,
            "params": plan.params,
            "states": plan.states,
            "d_T": plan.states.iter().map(|s| task.distance(s)).collect::<Vec<_>>(),
            "expanded": plan.expanded,
        });
        output::print(&(serde_json::to_string_pretty(&v)? + "\n"))?;
    } else {
        let mut out = String::new();
        writeln!(
            out,
            "{}: {} steps, {} arm actions (d_T {} -> 0)",
            task.name,
            plan.steps.len(),
            plan.active_actions(),
            task.distance(&start)
        )?;
        for (i, (step, p)) in plan.steps.iter().zip(&plan.params).enumerate() {
            let d = plan
                .states
                .get(i + 1)
                .map(|s| task.distance(s))
                .unwrap_or(0);
            writeln!(out, "{:>3}. {step}   [d_T {d}]", i + 1)?;
            for (side, ap) in p.given() {
                writeln!(out, "       {side}: {ap}")?;
            }
        }
        output::print(&out)?;
    }
    Ok(0)
}
