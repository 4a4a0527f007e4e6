//! `step render --state S.json --out I.png [--scenario NAME|DIR]`: draw a state as the
//! scenario's renderer sees it (thin glue over `step_sim::render` for the block world,
//! blocks laid out canonically, and `step_sim::stacks` for a scenario that selects it).

use std::path::PathBuf;

use anyhow::anyhow;
use step_sim::render::{RenderOptions, render_state_png};
use step_sim::stacks::StacksError;
use step_world::State;

use step_eval::recorded::AnyScenario;

use crate::scenario_arg::ScenarioArg;

/// `step render` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct RenderArgs {
    /// The state as SPEC JSON (`{"block 1": {...}, ..., "block 5": {...}}`), or in the
    /// scenario's view JSON form with `--scenario`.
    #[arg(long)]
    pub state: PathBuf,
    /// Where to write the PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// The scenario whose renderer draws the state.
    #[command(flatten)]
    pub scenario: ScenarioArg,
}

/// Render the state file to the PNG file; `Ok(0)` on success. Every error is one line
/// naming the file and what is wrong with it.
pub fn run(args: &RenderArgs) -> anyhow::Result<i32> {
    let path = args.state.display();
    let text = step_io::read_text(&args.state, step_io::Kind::State)
        .map_err(|e| anyhow!("cannot read state file {e}"))?;
    if let AnyScenario::Pddl(w) = args.scenario.load()? {
        let scn = w.scenario();
        return run_pddl(args, scn, &text);
    }
    let state = State::from_json(&text).map_err(|e| anyhow!("{path}: {e}"))?;
    state.validate().map_err(|e| anyhow!("{path}: {e}"))?;
    let opts = RenderOptions {
        width: args.width,
        height: args.height,
    };
    // A bad size is the flags' fault, not the state file's: name what is wrong.
    let png = render_state_png(&state, &opts).map_err(|e| match e {
        step_sim::render::RenderError::BadSize { .. } => anyhow!("--width/--height: {e}"),
        e => anyhow!("{path}: {e}"),
    })?;
    std::fs::write(&args.out, png)
        .map_err(|e| anyhow!("cannot write {}: {e}", args.out.display()))?;
    Ok(0)
}

/// Render a state of a PDDL scenario: read through the view (legal, canonical), drawn
/// from its visible keys by the scenario's renderer.
fn run_pddl(args: &RenderArgs, scn: &step_pddl::PddlScenario, text: &str) -> anyhow::Result<i32> {
    let path = args.state.display();
    let json: serde_json::Value =
        serde_json::from_str(text).map_err(|e| anyhow!("{path}: bad state JSON: {e}"))?;
    let (_, shown) = scn
        .state_from_json(&json)
        .map_err(|e| anyhow!("{path}: {e}"))?;
    let renderer = step_sim::dataset::pddl::renderer(scn)?;
    let boxes = step_sim::dataset::pddl::boxes(scn, &renderer)?;
    let opts = RenderOptions {
        width: args.width,
        height: args.height,
    };
    let png = renderer
        .render_png(&scn.view.to_json(&shown, false), &boxes, &opts)
        .map_err(|e| match e {
            StacksError::Render(step_sim::render::RenderError::BadSize { .. }) => {
                anyhow!("--width/--height: {e}")
            }
            e => anyhow!("{path}: {e}"),
        })?;
    std::fs::write(&args.out, png)
        .map_err(|e| anyhow!("cannot write {}: {e}", args.out.display()))?;
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(dir: &std::path::Path, state: &str) -> RenderArgs {
        let s = dir.join("s.json");
        std::fs::write(&s, state).unwrap();
        RenderArgs {
            state: s,
            out: dir.join("i.png"),
            width: 320,
            height: 240,
            scenario: ScenarioArg::default(),
        }
    }

    #[test]
    fn renders_a_state_file() {
        let dir = tempfile::tempdir().unwrap();
        let goal = step_world::TaskSet::builtin().unwrap().tasks[0].goal;
        let a = args(dir.path(), &goal.to_json_pretty());
        assert_eq!(run(&a).unwrap(), 0);
        let png = std::fs::read(&a.out).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }

    #[test]
    fn errors_are_one_line_and_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = args(dir.path(), "{");
        let e = format!("{:#}", run(&a).unwrap_err());
        assert!(e.contains("bad state JSON") && !e.contains('\n'), "{e}");

        a.state = dir.path().join("missing.json");
        let e = format!("{:#}", run(&a).unwrap_err());
        assert!(
            e.contains("cannot read") && e.contains("missing.json"),
            "{e}"
        );

        // Block 2 on itself: parses, but is not a legal state.
        let mut goal = step_world::TaskSet::builtin().unwrap().tasks[0].goal;
        goal.blocks[1].location = "block 2".parse().unwrap();
        let a = args(dir.path(), &goal.to_json_pretty());
        let e = format!("{:#}", run(&a).unwrap_err());
        assert!(e.contains("illegal state") && !e.contains('\n'), "{e}");
    }
}
