//! `step plan`: run STEP or the baseline on one hand-over.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use step_eval::recorded::{AnyScenario, RecordedScenario, Recordings};
use step_llm::{
    CacheMode, CachedModel, ChatModel, OpenAiClient, Recorder, ResponseCache, Selection,
    StepConfig, process_env,
};
use step_planner::{
    ExamplePool, ExamplePoolOf, HandOver, HandOverOf, Method, PlanResultOf, Planner, Propagation,
    SceneIndex, Schedule, SimProfile, StateEstimation, StateText,
};
use step_scenario::Scenario;

use crate::scenario_arg::ScenarioArg;

/// `step plan`.
#[derive(Args)]
pub struct PlanArgs {
    /// The scenario of the hand-over (default: the block world, or the one the
    /// dataset's dataset.json names).
    #[command(flatten)]
    scenario: ScenarioArg,
    /// The operator's steps so far, one per line in the scenario's step texts (the
    /// block world's: `Left: <action> | Right: <action>`).
    #[arg(long, conflicts_with = "dataset", requires = "image")]
    actions: Option<PathBuf>,
    /// The workstation image after those steps (PNG).
    #[arg(long, conflicts_with = "dataset")]
    image: Option<PathBuf>,
    /// A dataset directory to take the hand-over from (with --instance and --completion).
    #[arg(long, requires = "instance")]
    dataset: Option<PathBuf>,
    /// Instance id in the dataset.
    #[arg(long)]
    instance: Option<String>,
    /// Task completion % at the hand-over (the first round(x·n/100) steps are given).
    #[arg(long, default_value_t = 50)]
    completion: u32,
    /// A dataset whose example pool gives the in-context examples (default: the
    /// hand-over's dataset; none for --actions/--image).
    #[arg(long)]
    examples: Option<PathBuf>,
    /// A dataset whose images the simulated model can see (its scene index; default:
    /// the hand-over's dataset). Needed for `--model sim` with --actions/--image.
    #[arg(long)]
    scenes: Option<PathBuf>,
    /// `step`, `baseline`, `step-verified` (STEP with each step checked by the rules and
    /// one corrective re-ask) or `hybrid` (STEP's perception + the symbolic planner).
    #[arg(long, default_value = "step")]
    method: String,
    /// A model profile from step.toml, `sim` (the simulated model, which sees images
    /// through --scenes) or `oracle` (ground truth + symbolic planner, dataset hand-overs
    /// only). Default: `sim` when no endpoint is configured.
    #[arg(long)]
    model: Option<String>,
    /// Config file (default: $STEP_CONFIG, ./step.toml, the built-in profiles).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Maximum rollouts.
    #[arg(long, default_value_t = 3)]
    rollouts: u32,
    /// The order of STEP's queries: sequential (the paper's), concurrent, pipelined,
    /// speculative or streaming. Time only: the plan is the same.
    #[arg(long, default_value = "concurrent")]
    schedule: Schedule,
    /// STEP's state propagation: two-step (the paper's), or the output-changing
    /// extensions fused, batched, rule-guided.
    #[arg(long, default_value = "two-step")]
    propagation: Propagation,
    /// How states are written in STEP's prompts and answers: json (the paper's) or
    /// compact (an extension).
    #[arg(long, default_value = "json")]
    state_text: StateText,
    /// How the current state is estimated (step, step-verified, hybrid): chain (the
    /// paper's regions → block questions → JSON) or one-call (an extension: the state
    /// straight from the image).
    #[arg(long, default_value = "chain")]
    state_estimation: StateEstimation,
    /// Seed of the simulated model.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Response cache for real models.
    #[arg(long, default_value = "step-cache.sqlite")]
    cache: PathBuf,
    /// Neither read nor write the cache.
    #[arg(long)]
    no_cache: bool,
    /// Ask again and overwrite cached answers.
    #[arg(long)]
    refresh: bool,
    /// Render the current and every predicted state side by side to this PNG (with the
    /// scenario's renderer).
    #[arg(long)]
    storyboard: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

/// Which estimator `--model` names.
enum ModelChoice {
    Sim,
    Oracle,
    Profile(Option<String>),
}

fn choose_model(flag: Option<&str>) -> ModelChoice {
    match flag {
        Some("sim") => ModelChoice::Sim,
        Some("oracle") => ModelChoice::Oracle,
        Some(p) => ModelChoice::Profile(Some(p.to_string())),
        None if process_env("OPENAI_API_KEY").is_some()
            || process_env("OPENAI_BASE_URL").is_some() =>
        {
            ModelChoice::Profile(None)
        }
        None => {
            eprintln!(
                "note: no model endpoint is configured (OPENAI_API_KEY / OPENAI_BASE_URL): using the simulated model"
            );
            ModelChoice::Sim
        }
    }
}

/// Run `step plan`; returns the exit code.
pub fn run(args: &PlanArgs) -> Result<i32> {
    // The same checks and messages as `step eval` (step_eval::options): no clamping.
    step_eval::options::check_completion(args.completion)?;
    step_eval::options::check_rollouts(args.rollouts)?;
    let method: Method = args.method.parse().map_err(anyhow::Error::msg)?;
    let scenario = args.scenario.scenario.as_deref();
    let scenario = match &args.dataset {
        Some(dir) => step_eval::recorded::dataset_scenario(dir, scenario)?,
        None => AnyScenario::find(scenario)?,
    };
    match scenario {
        AnyScenario::Blocks { world, .. } => run_in(args, method, &world),
        AnyScenario::Pddl(world) => run_in(args, method, &world),
    }
}

/// `step plan` in scenario `S`.
fn run_in<S: RecordedScenario>(args: &PlanArgs, method: Method, scn: &Arc<S>) -> Result<i32> {
    let (mut hand_over, truth, pool) = load_hand_over(args, scn)?;
    let recorder = Recorder::new();
    let config = step_eval::plan::PlanOptions {
        rollouts: args.rollouts,
        schedule: args.schedule,
        propagation: args.propagation,
        state_text: args.state_text,
        state_estimation: args.state_estimation,
        seed: args.seed,
    }
    .pipeline_config();
    let step_config = StepConfig::discover(args.config.as_deref())?;
    let choice = choose_model(args.model.as_deref());
    let planner = match choice {
        ModelChoice::Sim => Planner::sim_in(
            args.seed,
            SimProfile::default(),
            Arc::new(scenes(args, scn)?),
            recorder.clone(),
            Arc::clone(scn),
            pool,
            config,
        )?,
        ModelChoice::Oracle => {
            // The oracle is the one planner handed the truth: the instance's task and state.
            let Some(truth) = &truth else {
                bail!(
                    "the oracle plans from the ground truth of a dataset instance: use --dataset DIR --instance ID"
                );
            };
            hand_over.given_task = Some(truth.task.clone());
            hand_over.given_state = Some(truth.state.clone());
            Planner::oracle_in(Arc::clone(scn))
        }
        ModelChoice::Profile(name) => {
            step_llm::install_crypto_provider();
            let client = OpenAiClient::from_config(&step_config, name.as_deref(), &process_env)?;
            let mode = if args.no_cache {
                CacheMode::NoCache
            } else if args.refresh {
                CacheMode::Refresh
            } else {
                CacheMode::Normal
            };
            let cache = ResponseCache::open(&args.cache)?;
            let model: Arc<dyn ChatModel> =
                Arc::new(CachedModel::new(Arc::new(client), cache, mode));
            let planner = Planner::llm_in(
                model,
                recorder.clone(),
                Selection::MaxLogprob,
                Arc::clone(scn),
                pool,
                config,
            )?;
            if step_config
                .resolve(name.as_deref(), &process_env)?
                .simulated
            {
                planner.labelled(step_eval::run::SIM_HTTP_LABEL)
            } else {
                planner
            }
        }
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let started = Instant::now();
    let result = runtime.block_on(planner.run(method, &hand_over))?;
    let wall = started.elapsed();
    let summary = recorder.summary(&step_config.prices);
    if let Some(path) = &args.storyboard {
        let (png, skipped) = step_eval::storyboard::storyboard(
            scn.as_ref(),
            truth.as_ref().map(|t| &t.state),
            &result,
            &step_sim::render::RenderOptions::default(),
        )?;
        for note in skipped {
            eprintln!("storyboard: {note}");
        }
        std::fs::write(path, png).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if args.json {
        let v = step_eval::plan::plan_json_in(scn.as_ref(), &result, &summary, wall);
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_human(scn.as_ref(), &result, &summary, wall);
    }
    Ok(if result.failures.is_empty() { 0 } else { 1 })
}

/// What `step plan` knows of a dataset hand-over beyond what the planner is given: the
/// true task and state, for the oracle and the storyboard only.
struct Truth<S: Scenario> {
    task: String,
    state: S::State,
}

type Loaded<S> = (HandOverOf<S>, Option<Truth<S>>, Arc<ExamplePoolOf<S>>);

fn load_dataset<S: RecordedScenario>(scn: &Arc<S>, dir: &Path) -> Result<Recordings<S>> {
    // The dataset's errors name their file (`DIR/instances.jsonl:3: ...`).
    Ok(S::read_dataset(scn, dir)?)
}

/// The simulated model's scene index: the images of `--scenes`, else of `--dataset`.
fn scenes<S: RecordedScenario>(args: &PlanArgs, scn: &Arc<S>) -> Result<SceneIndex<S>> {
    let Some(dir) = args.scenes.as_ref().or(args.dataset.as_ref()) else {
        bail!(
            "the simulated model sees images only through a scene index: pass --scenes DIR, a dataset whose images include --image"
        );
    };
    Ok(step_eval::handover::scene_index(&load_dataset(scn, dir)?)?)
}

fn load_hand_over<S: RecordedScenario>(args: &PlanArgs, scn: &Arc<S>) -> Result<Loaded<S>> {
    let pool_from = |dir: &PathBuf| -> Result<ExamplePoolOf<S>> {
        Ok(step_eval::handover::example_pool(&load_dataset(scn, dir)?)?)
    };
    if let Some(dir) = &args.dataset {
        let ds = load_dataset(scn, dir)?;
        let id = args.instance.as_deref().unwrap_or_default();
        let Some(inst) = ds.instances.iter().find(|i| i.id == id) else {
            bail!("{}: no instance `{id}`", dir.display());
        };
        let h = step_eval::handover::hand_over(&ds, inst, args.completion)?;
        let k = step_eval::cut(inst.len(), args.completion);
        let truth = inst.state(k).map(|s| Truth {
            task: inst.task.clone(),
            state: s.clone(),
        });
        let pool = match &args.examples {
            Some(e) => pool_from(e)?,
            None => step_eval::handover::example_pool(&ds)?,
        };
        return Ok((h, truth, Arc::new(pool)));
    }
    let (Some(actions), Some(image)) = (&args.actions, &args.image) else {
        bail!("give a hand-over: --actions A.txt --image I.png, or --dataset DIR --instance ID");
    };
    let text = step_io::read_text(actions, step_io::Kind::Actions)?;
    let steps =
        parse_steps(scn.as_ref(), &text).with_context(|| format!("{}", actions.display()))?;
    // Decoded whole here, so a truncated or oversized image fails naming its file before
    // any model is set up or called.
    let png = step_io::read_png(image, None)?.bytes;
    let pool = match &args.examples {
        Some(e) => pool_from(e)?,
        None => ExamplePool::new(Vec::new()),
    };
    Ok((HandOver::new(steps, png), None, Arc::new(pool)))
}

/// The steps of an actions file, one per non-blank line (`#` starts a comment line),
/// read with the scenario's step texts; an error names the line.
fn parse_steps<S: Scenario>(scn: &S, text: &str) -> Result<Vec<S::Step>> {
    let mut steps = Vec::new();
    for (i, line) in step_io::strip_bom(text).lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let step = scn
            .parse_step(line)
            .map_err(|e| anyhow::anyhow!("line {}: {e}", i + 1))?;
        steps.push(step);
    }
    Ok(steps)
}

fn print_human<S: Scenario>(
    scn: &S,
    r: &PlanResultOf<S>,
    s: &step_llm::CallSummary,
    wall: std::time::Duration,
) {
    println!("method: {}   model: {}", r.method, r.label);
    println!("task:   {}", r.task.as_deref().unwrap_or("(not estimated)"));
    if let Some(state) = &r.state {
        println!("current state:");
        for line in scn.state_compact(state).lines() {
            println!("  {line}");
        }
    }
    let task = r.task.as_deref().and_then(|t| scn.find_task(t).ok());
    if let (Some(t), Some(s0)) = (task, r.states.first()) {
        println!("d_T now: {}", scn.goal_distance(t, s0));
    }
    println!("plan ({} steps):", r.steps.len());
    for (i, step) in r.steps.iter().enumerate() {
        let d = r
            .d_t
            .get(i + 1)
            .map(|d| format!("  [d_T {d}]"))
            .unwrap_or_default();
        let flag = if r.flags.contains(&i) {
            "  (no outcome reaches the predicted state)"
        } else {
            ""
        };
        println!("  {:>2}. {}{d}{flag}", i + 1, scn.step_text(step));
        if let Some(Some(p)) = r.params.get(i) {
            for line in scn.params_lines(p) {
                println!("        {line}");
            }
        }
    }
    for (i, t) in r.rollouts.iter().enumerate() {
        for v in &t.verification {
            let what = if v.reasked {
                "asked once for the remaining steps"
            } else {
                "the rollout's plan ends before it"
            };
            println!(
                "verification: rollout {}, step {} `{}` rejected by the rules: {} ({what})",
                i + 1,
                v.step + 1,
                scn.step_text(&v.action),
                v.violation
            );
        }
    }
    for f in &r.failures {
        let why = match f.kind {
            step_planner::FailureKind::Model => "the answer was rejected",
            step_planner::FailureKind::Call => "the call failed",
            step_planner::FailureKind::Input => "an input is missing",
            step_planner::FailureKind::Unsolvable => "no plan from the estimated state",
        };
        println!(
            "stage failure: {} ({why}; asked {} time(s)): {}",
            f.stage, f.asks, f.error
        );
    }
    println!(
        "calls: {} ({} cached, {} failed), tokens in/out: {}/{}, model time (critical path): {:.2} s, wall: {:.2} s, cost: ${:.4}",
        s.calls,
        s.cache_hits,
        s.errors,
        s.tokens_in,
        s.tokens_out,
        s.critical_path_ms as f64 / 1e3,
        wall.as_secs_f64(),
        s.cost_usd
    );
    if r.label.contains("simulated") {
        println!("(simulated model: these figures are not an LLM's)");
    }
}
