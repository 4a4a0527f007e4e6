//! `step domain … --scenario X` for a scenario of the generic PDDL engine: the same
//! subcommands as the block world's, through the scenario's state view.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail};
use step_pddl::search::{SearchOptions, plan};
use step_pddl::{PddlScenario, State, ViewState};

use crate::domain_cmd::{CheckArgs, DomainCmd, SolveArgs, write_files};
use crate::output;

/// Run a `step domain` subcommand on a PDDL scenario; returns the exit code.
pub fn run(cmd: &DomainCmd, s: &PddlScenario) -> Result<i32> {
    match cmd {
        DomainCmd::Tasks { json, .. } => tasks(s, *json),
        DomainCmd::Schema { .. } => {
            let schema = step_pddl::schema::state_schema(&s.world, &s.view)?;
            output::print(&(serde_json::to_string_pretty(&schema)? + "\n"))?;
            Ok(0)
        }
        DomainCmd::Check(args) => check(s, args),
        DomainCmd::Solve(args) => solve(s, args),
        DomainCmd::Pddl {
            out, state, arms, ..
        } => {
            no_arms_flag(s, arms.is_some())?;
            let (start, _) = read_start(s, state.as_deref())?;
            let mut files = vec![("domain.pddl".to_string(), s.domain_text()?)];
            for t in &s.tasks.tasks {
                files.push((
                    format!("problem-{}.pddl", step_pddl::scenario::slug(&t.name)),
                    s.problem_text(&start, t),
                ));
            }
            write_files(out, &files)
        }
    }
}

fn no_arms_flag(s: &PddlScenario, given: bool) -> Result<()> {
    if given {
        let names: Vec<&str> = s.arms().iter().map(|a| a.name.as_str()).collect();
        bail!(
            "--arms is for the block world; scenario `{}` plans with its view's arms ({})",
            s.manifest().name,
            names.join(", ")
        );
    }
    Ok(())
}

/// The start: a state file in the view's form, or the scenario's default start.
fn read_start(s: &PddlScenario, path: Option<&Path>) -> Result<(State, ViewState)> {
    let Some(path) = path else {
        return Ok((s.start.clone(), s.start_view.clone()));
    };
    let text = step_io::read_text(path, step_io::Kind::State)?;
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let st = s
        .state_from_json(&json)
        .with_context(|| format!("{}", path.display()))?;
    Ok(st)
}

/// The visible values of a state, one line per object: `block b: block a`.
fn lines(s: &PddlScenario, v: &ViewState, indent: &str, out: &mut String) -> Result<()> {
    for (slot, values) in s.view.slots.iter().zip(&v.values) {
        let Some(class) = s.view.classes.get(slot.class) else {
            continue;
        };
        let Some(values) = values else { continue };
        if class.hidden {
            continue;
        }
        let shown: Vec<String> = if class.attributes.len() == 1 {
            values.clone()
        } else {
            class
                .attributes
                .iter()
                .zip(values)
                .map(|(a, x)| format!("{a} {x}"))
                .collect()
        };
        writeln!(out, "{indent}{}: {}", slot.key, shown.join(", "))?;
    }
    Ok(())
}

fn tasks(s: &PddlScenario, json: bool) -> Result<i32> {
    if json {
        let v: Vec<_> = s
            .tasks
            .tasks
            .iter()
            .map(|t| {
                serde_json::json!({
                    "name": t.name,
                    "description": t.description,
                    "goal": s.view.to_json(&t.goal, false),
                })
            })
            .collect();
        output::print(&(serde_json::to_string_pretty(&v)? + "\n"))?;
    } else {
        let mut out = String::new();
        for t in &s.tasks.tasks {
            writeln!(out, "{:<22} {}", t.name, t.description)?;
            lines(s, &t.goal, "    ", &mut out)?;
        }
        output::print(&out)?;
    }
    Ok(0)
}

fn distances(s: &PddlScenario, v: &ViewState) -> String {
    s.tasks
        .tasks
        .iter()
        .map(|t| format!("{} {}", t.name, t.distance(&s.view, v)))
        .collect::<Vec<_>>()
        .join(", ")
}

fn check(s: &PddlScenario, args: &CheckArgs) -> Result<i32> {
    let (mut state, shown) = read_start(s, args.state.as_deref())?;
    let text = step_io::read_text(&args.actions, step_io::Kind::Actions)?;
    let mut steps = Vec::new();
    for (i, line) in step_io::strip_bom(&text).lines().enumerate() {
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let step = s
            .view
            .parse_step(&s.world, t)
            .with_context(|| format!("{}:{}", args.actions.display(), i + 1))?;
        steps.push(step);
    }
    let target = args.task.as_deref().map(|n| s.tasks.get(n)).transpose()?;
    output::print(&format!("S_0: d_T: {}\n", distances(s, &shown)))?;
    for (i, step) in steps.iter().enumerate() {
        let text = s.view.step_text(step);
        let mut outs = Vec::new();
        for o in s.view.outcomes(&s.world, &state, step) {
            let v = s.view.of_state(&s.world, &o.next)?;
            outs.push((o, v));
        }
        let chosen = match target {
            Some(t) => outs.iter().min_by_key(|(_, v)| t.distance(&s.view, v)),
            None => outs.first(),
        };
        let Some((o, v)) = chosen else {
            let why = s
                .view
                .explain(&s.world, &state, step)
                .map(|r| s.view.describe(&s.world, step, &r))
                .unwrap_or_else(|| "no outcome".into());
            output::print(&format!("step {}: {text}: NOT EXECUTABLE: {why}\n", i + 1))?;
            return Ok(1);
        };
        let actions: Vec<String> = s
            .arms()
            .iter()
            .zip(&o.actions)
            .map(|(arm, a)| {
                let g = a
                    .map(|a| s.world.action_text(a))
                    .unwrap_or_else(|| "noop".into());
                format!("{} {g}", arm.name)
            })
            .collect();
        output::print(&format!(
            "step {}: {text}\n    actions: {}\n    d_T: {}\n",
            i + 1,
            actions.join("; "),
            distances(s, v)
        ))?;
        state = o.next.clone();
    }
    Ok(0)
}

fn solve(s: &PddlScenario, args: &SolveArgs) -> Result<i32> {
    no_arms_flag(s, args.arms.is_some())?;
    let (start, start_view) = read_start(s, args.state.as_deref())?;
    let task = s.tasks.get(&args.task)?;
    let p = match plan(
        &s.world,
        &s.view,
        &start,
        &task.view_goal.atoms(),
        &SearchOptions::default(),
    ) {
        Ok(p) => p,
        Err(e) => bail!("{}: {e}", task.name),
    };
    let mut views = Vec::with_capacity(p.states.len());
    for st in &p.states {
        views.push(s.view.of_state(&s.world, st)?);
    }
    let d: Vec<u32> = views.iter().map(|v| task.distance(&s.view, v)).collect();
    let ground = |acts: &[Option<step_pddl::ActionId>]| -> Vec<Option<String>> {
        acts.iter()
            .map(|a| a.map(|a| s.world.action_text(a)))
            .collect()
    };
    if args.json {
        let v = serde_json::json!({
            "scenario": s.manifest().name,
            "task": task.name,
            "steps": p.steps.iter().map(|(st, _)| s.view.step_text(st)).collect::<Vec<_>>(),
            "actions": p.steps.iter().map(|(_, a)| ground(a)).collect::<Vec<_>>(),
            "states": views.iter().map(|v| s.view.to_json(v, false)).collect::<Vec<_>>(),
            "d_T": d,
            "expanded": p.expanded,
        });
        output::print(&(serde_json::to_string_pretty(&v)? + "\n"))?;
    } else {
        let active: usize = p
            .steps
            .iter()
            .map(|(_, a)| a.iter().flatten().count())
            .sum();
        let mut out = String::new();
        writeln!(
            out,
            "{}: {} steps, {} arm actions (d_T {} -> 0)",
            task.name,
            p.steps.len(),
            active,
            task.distance(&s.view, &start_view)
        )?;
        for (i, (step, acts)) in p.steps.iter().enumerate() {
            let di = d.get(i + 1).copied().unwrap_or(0);
            writeln!(out, "{:>3}. {}   [d_T {di}]", i + 1, s.view.step_text(step))?;
            for (arm, a) in s.arms().iter().zip(ground(acts)) {
                if let Some(a) = a {
                    writeln!(out, "       {}: {a}", arm.name)?;
                }
            }
        }
        output::print(&out)?;
    }
    Ok(0)
}
