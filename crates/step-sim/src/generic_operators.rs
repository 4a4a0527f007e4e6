//! Simulated teleoperators for any PDDL scenario: the generic engine's planner with the
//! block world's error styles where they are generic.
//!
//! The block world's operators ([`crate::operators`]) know planks: they build level by
//! level, place a plank with the wrong orientation and turn it, linger at a released
//! plank. A scenario written as data (a `domain.pddl` and a state view, [`step_pddl`])
//! has none of that vocabulary, so these operators work from the engine alone: its steps
//! ([`step_pddl::search::step_successors`]) and its optimal planner
//! ([`step_pddl::search::plan`]). The same 19 [`Operator`]s with the same
//! [`OperatorStyle`](crate::operators::OperatorStyle)s (`docs/DATASET.md`) record the
//! instances; a style's rates mean here:
//!
//! | style | generic meaning |
//! | --- | --- |
//! | relabeling | the goal is built under a random permutation of the interchangeable objects ([`ViewGoal::relabelings`]), so instances of one task differ |
//! | order | at every step the operator takes one of the steps that keep it on *some* optimal plan, at random, not the planner's first: many construction orders |
//! | `parallel_pct` | with two arms or more, how often the operator takes one of the optimal steps (several arms acting at once where they can); otherwise it acts with one arm, taking alone an arm action of some optimal step while the others idle |
//! | `left_share_pct` | acting with one arm, how often the first arm (the block world's left) is preferred |
//! | `idle_pct` | hesitation: the chance (half of it, as in the block world) of a step in which every arm idles before a step, if the scenario has an idle action |
//! | `error_pct` | the chance per step of a teleoperation error (at most one at each distance to the goal, each closer than the last, so an operator always finishes): a wrong but executable one-arm step, one that leaves every optimal plan; then, half the time, it is **undone** (the operator plans back to the state before it and then goes on) and otherwise the operator makes a **detour** (it replans to the goal from where it is) |
//!
//! **Counting** (`operator_errors`, as in the block world: arm actions made only because
//! of an error): an undone error counts the wrong step's arm actions and every arm action
//! of its undoing; a detour counts the wrong step's arm actions and how many more arm
//! actions the optimal plan from the detour's state has than the one the operator left
//! (never less than zero), so an instance's count is the arm actions beyond its plan that
//! errors caused.
//!
//! **Block-only styles** (no generic counterpart, not simulated here): placing a plank
//! with a wrong orientation, top face or spot and correcting it (attributes of the block
//! world), lingering at a released plank before withdrawing (its release/withdraw cycle),
//! and the back-off that puts everything down and finishes with one arm (an operator here
//! that finds no plan stops with [`OperatorError::Stuck`]).
//!
//! **Starts** ([`scrambled_start`]): a seeded random walk of one-arm steps from the
//! problem's `:init`; the start is the walk's first state, after at least twice as many
//! steps as there are interchangeable objects, that agrees with `:init` on every fluent
//! atom naming no interchangeable object (the arms' own atoms, `(handempty)` in
//! Blocksworld: every arm is back as it was) and is far enough from the task's goal
//! (datasets ask for `d_T` of at least the task file's `min_goal_distance`, and at least
//! 1). The walk goes on for at most eight times that many steps; then its last such
//! state, or `:init` itself, so a start always exists.
//!
//! Every recorded step is applied with [`StateView::apply`] from the recorded state with
//! the recorded ground actions before it is kept; all loops are bounded.

use std::collections::HashMap;

use rand::Rng;
use rand::seq::IndexedRandom;
use step_pddl::search::{GoalAtoms, SearchOptions, plan, step_successors};
use step_pddl::{ActionId, ArmStep, State, StateView, Step, ViewGoal, ViewState, World};

use crate::operators::{MAX_STEPS, Operator, OperatorError};

/// One recorded step of a PDDL scenario.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PddlStep {
    /// The step (one arm action per arm).
    pub step: Step,
    /// The ground action each arm took (`None`: it idled): the assistance parameters.
    pub actions: Vec<Option<ActionId>>,
    /// The state after it.
    pub state: State,
}

/// An operator's recording of one task of a PDDL scenario.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PddlEpisode {
    /// `S_0`.
    pub start: State,
    /// The steps in order.
    pub steps: Vec<PddlStep>,
    /// The relabeled goal the operator built (`d(S_n, goal) = 0`).
    pub goal: ViewState,
    /// Arm actions made only because of an error (see the module docs).
    pub operator_errors: u32,
}

fn pct<R: Rng + ?Sized>(rng: &mut R, p: u8) -> bool {
    rng.random_range(0..100u8) < p
}

fn arm_actions(actions: &[Option<ActionId>]) -> u32 {
    actions.iter().filter(|a| a.is_some()).count() as u32
}

/// The atoms of `s` that name no object of an interchangeable class: the arms' own.
fn arm_atoms(world: &World, view: &StateView, s: &State) -> Vec<step_pddl::AtomId> {
    let inter: Vec<step_pddl::ObjectId> = view
        .classes
        .iter()
        .filter(|c| c.interchangeable)
        .flat_map(|c| c.objects.iter().copied())
        .collect();
    s.atoms()
        .filter(|a| {
            world
                .fact(*a)
                .is_some_and(|f| !f.args.iter().any(|o| inter.contains(o)))
        })
        .collect()
}

/// Does `s` agree with `init` on every fluent atom naming no interchangeable object?
fn arms_as_in(world: &World, view: &StateView, init: &State, s: &State) -> bool {
    arm_atoms(world, view, init) == arm_atoms(world, view, s)
}

/// The steps in which exactly one arm acts, from `s`.
fn one_arm_steps(
    world: &World,
    view: &StateView,
    s: &State,
) -> Vec<(Step, Vec<Option<ActionId>>, State)> {
    step_successors(world, view, s)
        .into_iter()
        .filter(|(_, acts, _)| arm_actions(acts) == 1)
        .collect()
}

/// A start for an instance: a seeded random walk from `:init` (see the module docs),
/// taken at its first state after `2 ×` the interchangeable objects' count of steps where
/// every arm is as at `:init` and that `far` accepts (a start already at the goal would
/// make an instance without steps); walking on for up to `8 ×` that count, then the last
/// such state, or `:init` itself when none is.
pub fn scrambled_start<R: Rng + ?Sized>(
    world: &World,
    view: &StateView,
    rng: &mut R,
    far: &dyn Fn(&State) -> bool,
) -> State {
    let init = world.initial_state().clone();
    let objects: usize = view
        .classes
        .iter()
        .filter(|c| c.interchangeable)
        .map(|c| c.objects.len())
        .sum();
    let mut s = init.clone();
    let mut start = init.clone();
    for k in 1..=objects * 8 {
        let next = one_arm_steps(world, view, &s);
        let Some((_, _, n)) = next.choose(rng) else {
            break;
        };
        s = n.clone();
        if arms_as_in(world, view, &init, &s) && far(&s) {
            start = s.clone();
            if k >= objects * 2 {
                break;
            }
        }
    }
    start
}

/// The optimal plan's length (steps and arm actions) from a state, remembered.
struct Distances<'a> {
    world: &'a World,
    view: &'a StateView,
    goal: GoalAtoms,
    opts: SearchOptions,
    memo: HashMap<State, Option<(u32, u32)>>,
}

impl Distances<'_> {
    /// Steps and arm actions of an optimal plan from `s` (`None`: no plan).
    fn of(&mut self, s: &State) -> Option<(u32, u32)> {
        if let Some(d) = self.memo.get(s) {
            return *d;
        }
        match plan(self.world, self.view, s, &self.goal, &self.opts) {
            Ok(p) => {
                // Every state on an optimal plan is as far from the goal as the plan says.
                let mut acts: u32 = p.steps.iter().map(|(_, a)| arm_actions(a)).sum();
                let n = p.steps.len() as u32;
                for (i, st) in p.states.iter().enumerate() {
                    self.memo
                        .entry(st.clone())
                        .or_insert(Some((n - i as u32, acts)));
                    if let Some((_, a)) = p.steps.get(i) {
                        acts -= arm_actions(a);
                    }
                }
                self.memo.get(s).copied().flatten()
            }
            Err(_) => {
                self.memo.insert(s.clone(), None);
                None
            }
        }
    }
}

struct Run<'a, R: Rng + ?Sized> {
    op: &'a Operator,
    world: &'a World,
    view: &'a StateView,
    rng: &'a mut R,
    noop: Option<usize>,
    state: State,
    steps: Vec<PddlStep>,
    errors: u32,
    /// The distance to the goal at which the last error was made.
    erred_at: Option<u32>,
}

impl<R: Rng + ?Sized> Run<'_, R> {
    fn stuck(&self, reason: impl Into<String>) -> OperatorError {
        OperatorError::Stuck {
            operator: self.op.id.clone(),
            steps: self.steps.len(),
            reason: reason.into(),
        }
    }

    fn idle_step(&self) -> Option<Step> {
        let noop = self.noop?;
        Some(Step {
            arms: vec![
                ArmStep {
                    action: noop,
                    args: Vec::new(),
                };
                self.view.arms.len()
            ],
        })
    }

    /// Apply and record a step; `Err` if the engine refuses it (a bug of the caller).
    fn record(&mut self, step: Step, actions: Vec<Option<ActionId>>) -> Result<(), OperatorError> {
        let next = self
            .view
            .apply(self.world, &self.state, &step, &actions)
            .map_err(|r| {
                let text = self.view.step_text(&step);
                let why = self.view.describe(self.world, &step, &r);
                self.stuck(format!("step `{text}` does not apply: {why}"))
            })?;
        self.state = next.clone();
        self.steps.push(PddlStep {
            step,
            actions,
            state: next,
        });
        if self.steps.len() > MAX_STEPS {
            return Err(self.stuck(format!("more than {MAX_STEPS} steps")));
        }
        Ok(())
    }

    /// Go to a state meeting `d.goal`, taking a random optimal step each time. While
    /// `undoing` an error, every arm action counts as an error and no new error is made.
    fn walk_to(&mut self, d: &mut Distances<'_>, undoing: bool) -> Result<(), OperatorError> {
        let mut hesitated = false;
        for _ in 0..MAX_STEPS {
            if d.goal.holds(&self.state) {
                return Ok(());
            }
            let Some((here, _)) = d.of(&self.state) else {
                return Err(self.stuck("no plan reaches the goal from here"));
            };
            if !hesitated
                && pct(self.rng, self.op.style.idle_pct / 2)
                && let Some(idle) = self.idle_step()
            {
                let n = idle.arms.len();
                self.record(idle, vec![None; n])?;
                hesitated = true;
                continue;
            }
            hesitated = false;
            let succ = step_successors(self.world, self.view, &self.state);
            // At most one error per distance to the goal, each closer than the last: the
            // operator always gets there, whatever its error rate.
            let may_err = !undoing && self.erred_at.is_none_or(|e| here < e);
            if may_err && pct(self.rng, self.op.style.error_pct) {
                self.erred_at = Some(here);
                self.error(d, here, &succ)?;
                continue;
            }
            let mut optimal = Vec::new();
            let mut progress: Vec<(Step, Vec<Option<ActionId>>)> = Vec::new();
            let mut one_arm = Vec::new();
            for (step, acts, next) in succ {
                match d.of(&next) {
                    Some((n, _)) if n + 1 == here => optimal.push((step, acts)),
                    Some(_) if arm_actions(&acts) == 1 => one_arm.push((step, acts)),
                    _ => {}
                }
            }
            // One arm at a time (the style's `parallel_pct` missed): an arm action of some
            // optimal step, taken alone, by the preferred arm where it can.
            let parallel = self.view.arms.len() < 2 || pct(self.rng, self.op.style.parallel_pct);
            if !parallel {
                let in_optimal = |acts: &[Option<ActionId>]| {
                    acts.iter().enumerate().any(|(i, a)| {
                        a.is_some()
                            && optimal
                                .iter()
                                .any(|(_, o)| o.get(i).copied().flatten() == *a)
                    })
                };
                progress.extend(optimal.iter().filter(|(_, a)| arm_actions(a) == 1).cloned());
                progress.extend(one_arm.into_iter().filter(|(_, a)| in_optimal(a)));
            }
            let pool = if progress.is_empty() {
                optimal
            } else {
                let first = pct(self.rng, self.op.style.left_share_pct);
                let (liked, other): (Vec<_>, Vec<_>) = progress
                    .into_iter()
                    .partition(|(_, a)| a.first().is_some_and(Option::is_some) == first);
                if liked.is_empty() { other } else { liked }
            };
            let Some((step, acts)) = pool.choose(self.rng).cloned() else {
                return Err(self.stuck("no step keeps to an optimal plan"));
            };
            if undoing {
                self.errors += arm_actions(&acts);
            }
            self.record(step, acts)?;
        }
        Err(self.stuck(format!("the goal is not reached in {MAX_STEPS} steps")))
    }

    /// A teleoperation error: a wrong one-arm step, then undone or a detour.
    fn error(
        &mut self,
        d: &mut Distances<'_>,
        here: u32,
        succ: &[(Step, Vec<Option<ActionId>>, State)],
    ) -> Result<(), OperatorError> {
        let wrong: Vec<&(Step, Vec<Option<ActionId>>, State)> = succ
            .iter()
            .filter(|(_, acts, next)| {
                arm_actions(acts) == 1 && d.of(next).is_some_and(|(n, _)| n >= here)
            })
            .collect();
        let Some(&(step, acts, next)) = wrong.choose(self.rng) else {
            // Nothing is wrong to do here: the operator just goes on.
            return Ok(());
        };
        let (step, acts, next) = (step.clone(), acts.clone(), next.clone());
        let before = self.state.clone();
        let left = d.of(&before).map(|(_, a)| a).unwrap_or(0);
        self.errors += arm_actions(&acts);
        self.record(step, acts)?;
        if pct(self.rng, 50) {
            // Undo: back to a state with every atom of the one before the error.
            let mut back = Distances {
                world: self.world,
                view: self.view,
                goal: GoalAtoms {
                    alternatives: vec![before.atoms().collect()],
                },
                opts: d.opts,
                memo: HashMap::new(),
            };
            if back.of(&self.state).is_some() {
                return self.walk_to(&mut back, true);
            }
        }
        // Detour: the operator replans from where it is.
        let now = d
            .of(&next)
            .map(|(_, a)| a)
            .ok_or_else(|| self.stuck("the wrong step leads where no plan reaches the goal"))?;
        // Plans are optimal in steps, not arm actions, so the new plan may even be shorter
        // in arm actions: never count less than the wrong step itself.
        self.errors += now.saturating_sub(left);
        Ok(())
    }
}

impl Operator {
    /// Build `goal` (a task of a PDDL scenario) from `start`, recording every step.
    ///
    /// The operator builds a random relabeling of the goal; the episode ends at a state
    /// whose visible values equal it, so `d_T(S_n, T) = 0`.
    pub fn perform_pddl<R: Rng + ?Sized>(
        &self,
        world: &World,
        view: &StateView,
        goal: &ViewGoal,
        start: &State,
        rng: &mut R,
    ) -> Result<PddlEpisode, OperatorError> {
        let relabeled = goal.relabelings();
        let i = rng.random_range(0..relabeled.len().max(1));
        let (Some(target), Some(core)) = (relabeled.get(i), goal.core_states().get(i)) else {
            return Err(OperatorError::BadStart {
                operator: self.id.clone(),
                reason: "the task has no goal".into(),
            });
        };
        let mut d = Distances {
            world,
            view,
            goal: GoalAtoms {
                alternatives: vec![core.atoms().collect()],
            },
            opts: SearchOptions::default(),
            memo: HashMap::new(),
        };
        if d.of(start).is_none() {
            return Err(OperatorError::BadStart {
                operator: self.id.clone(),
                reason: "no plan reaches the goal from the start".into(),
            });
        }
        let mut run = Run {
            op: self,
            world,
            view,
            rng,
            noop: view.actions.iter().position(|a| a.noop),
            state: start.clone(),
            steps: Vec::new(),
            errors: 0,
            erred_at: None,
        };
        run.walk_to(&mut d, false)?;
        Ok(PddlEpisode {
            start: start.clone(),
            steps: run.steps,
            goal: target.clone(),
            operator_errors: run.errors,
        })
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use step_pddl::search::{GoalAtoms, SearchOptions, plan};
    use step_pddl::{StateView, ViewGoal, World};

    use super::*;
    use crate::operators::{OperatorStyle, operators};

    /// The planning competitions' 4-operator Blocksworld (step-pddl's test data), with an
    /// `Idle` step text added so hesitation can be recorded.
    fn blocksworld() -> (World, StateView) {
        let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../step-pddl/tests/data");
        let world =
            World::load(&data.join("bw-domain.pddl"), &data.join("bw-problem.pddl")).unwrap();
        let text = std::fs::read_to_string(data.join("bw-view.json")).unwrap();
        let text = text.replace(
            r#""actions": ["#,
            r#""actions": [{"text": "Idle", "noop": true},"#,
        );
        let view = StateView::parse(&text, "bw-view.json", &world).unwrap();
        (world, view)
    }

    fn goal(world: &World, view: &StateView, json: serde_json::Value) -> ViewGoal {
        let v = view.read_json(world, &json, false).unwrap();
        view.goal(world, &v).unwrap()
    }

    fn tower(world: &World, view: &StateView) -> ViewGoal {
        goal(
            world,
            view,
            serde_json::json!({
            "block a": {"location": "block b"}, "block b": {"location": "block c"},
            "block c": {"location": "block d"}, "block d": {"location": "table"}}),
        )
    }

    fn pairs(world: &World, view: &StateView) -> ViewGoal {
        goal(
            world,
            view,
            serde_json::json!({
            "block a": {"location": "block b"}, "block b": {"location": "table"},
            "block c": {"location": "block d"}, "block d": {"location": "table"}}),
        )
    }

    /// Replay an episode with the engine: every step applies to the recorded state with the
    /// recorded ground actions and gives the next recorded state; the last meets the goal.
    fn replays(world: &World, view: &StateView, goal: &ViewGoal, ep: &PddlEpisode) {
        let mut s = ep.start.clone();
        for (i, st) in ep.steps.iter().enumerate() {
            let next = view
                .apply(world, &s, &st.step, &st.actions)
                .unwrap_or_else(|r| panic!("step {i}: {}", view.describe(world, &st.step, &r)));
            assert_eq!(next, st.state, "step {i}");
            s = next;
        }
        let last = view.of_state(world, &s).unwrap();
        assert_eq!(view.distance(&last, &ep.goal), 0);
        assert_eq!(goal.distance(view, &last), 0);
    }

    #[test]
    fn every_operator_builds_every_goal_with_legal_steps() {
        let (world, view) = blocksworld();
        let goals = [tower(&world, &view), pairs(&world, &view)];
        let mut errors = 0;
        let mut idle = 0;
        for op in operators(19) {
            for (g, goal) in goals.iter().enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(op.index as u64 * 7 + g as u64);
                let start = scrambled_start(&world, &view, &mut rng, &|_| true);
                let ep = op
                    .perform_pddl(&world, &view, goal, &start, &mut rng)
                    .unwrap();
                replays(&world, &view, goal, &ep);
                errors += ep.operator_errors;
                idle += ep
                    .steps
                    .iter()
                    .filter(|s| s.actions.iter().all(Option::is_none))
                    .count();
            }
        }
        assert!(errors > 0, "some operator erred");
        assert!(idle > 0, "some operator hesitated");
    }

    #[test]
    fn episodes_are_seeded() {
        let (world, view) = blocksworld();
        let goal = tower(&world, &view);
        let op = Operator::new(5);
        let run = |seed: u64| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let start = scrambled_start(&world, &view, &mut rng, &|_| true);
            op.perform_pddl(&world, &view, &goal, &start, &mut rng)
                .unwrap()
        };
        assert_eq!(run(3), run(3));
        let distinct: std::collections::BTreeSet<Vec<State>> = (0..8)
            .map(|s| run(s).steps.into_iter().map(|x| x.state).collect())
            .collect();
        assert!(
            distinct.len() > 4,
            "{} distinct episodes of 8",
            distinct.len()
        );
    }

    fn optimal_len(world: &World, view: &StateView, goal: &ViewState, start: &State) -> usize {
        let g = view.goal(world, goal).unwrap();
        let atoms = GoalAtoms {
            alternatives: vec![g.core_states()[0].atoms().collect()],
        };
        plan(world, view, start, &atoms, &SearchOptions::default())
            .unwrap()
            .steps
            .len()
    }

    #[test]
    fn an_error_free_operator_keeps_to_an_optimal_plan_and_errors_are_counted() {
        let (world, view) = blocksworld();
        let goal = tower(&world, &view);
        let with = |error_pct: u8, idle_pct: u8| Operator {
            index: 0,
            id: "op00".into(),
            style: OperatorStyle {
                left_share_pct: 50,
                parallel_pct: 50,
                idle_pct,
                error_pct,
            },
        };
        for seed in 0..6 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let start = scrambled_start(&world, &view, &mut rng, &|_| true);
            let ep = with(0, 0)
                .perform_pddl(&world, &view, &goal, &start, &mut rng)
                .unwrap();
            assert_eq!(ep.operator_errors, 0);
            assert_eq!(
                ep.steps.len(),
                optimal_len(&world, &view, &ep.goal, &start),
                "seed {seed}"
            );
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let start = scrambled_start(&world, &view, &mut rng, &|_| true);
            let ep = with(100, 0)
                .perform_pddl(&world, &view, &goal, &start, &mut rng)
                .unwrap();
            replays(&world, &view, &goal, &ep);
            let optimal = optimal_len(&world, &view, &ep.goal, &start);
            assert!(ep.operator_errors > 0, "seed {seed}");
            assert!(ep.steps.len() > optimal, "seed {seed}");
        }
    }

    #[test]
    fn starts_are_scrambled_with_the_arm_as_at_init() {
        let (world, view) = blocksworld();
        let init = world.initial_state().clone();
        let mut starts = std::collections::BTreeSet::new();
        for seed in 0..10 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let s = scrambled_start(&world, &view, &mut rng, &|_| true);
            let handempty = world
                .atom_of(world.domain().predicate("handempty").unwrap(), &[])
                .unwrap();
            assert!(s.contains(handempty), "seed {seed}");
            assert!(super::arms_as_in(&world, &view, &init, &s));
            starts.insert(s);
        }
        assert!(starts.len() > 3, "{} distinct starts of 10", starts.len());
    }

    /// Blocksworld with two hands (`tests/data/hands-*`).
    pub(crate) fn two_hands() -> (World, StateView) {
        let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
        let world = World::load(
            &data.join("hands-domain.pddl"),
            &data.join("hands-problem.pddl"),
        )
        .unwrap();
        let view = StateView::load(&data.join("hands-view.json"), &world).unwrap();
        (world, view)
    }

    #[test]
    fn two_arms_act_at_once_as_often_as_the_style_says() {
        let (world, view) = two_hands();
        let goal = goal(
            &world,
            &view,
            serde_json::json!({
            "block a": {"location": "block b"}, "block b": {"location": "table"},
            "block c": {"location": "block d"}, "block d": {"location": "table"}}),
        );
        let with = |parallel_pct: u8, left_share_pct: u8| Operator {
            index: 0,
            id: "op00".into(),
            style: OperatorStyle {
                left_share_pct,
                parallel_pct,
                idle_pct: 0,
                error_pct: 0,
            },
        };
        let both = |ep: &PddlEpisode| {
            ep.steps
                .iter()
                .filter(|s| arm_actions(&s.actions) == 2)
                .count()
        };
        let (mut together, mut apart, mut left, mut right) = (0, 0, 0, 0);
        for seed in 0..6 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let start = world.initial_state().clone();
            let ep = with(100, 50)
                .perform_pddl(&world, &view, &goal, &start, &mut rng)
                .unwrap();
            replays(&world, &view, &goal, &ep);
            together += both(&ep);
            let ep = with(0, 100)
                .perform_pddl(&world, &view, &goal, &start, &mut rng)
                .unwrap();
            replays(&world, &view, &goal, &ep);
            apart += both(&ep);
            for s in &ep.steps {
                left += usize::from(s.actions[0].is_some());
                right += usize::from(s.actions[1].is_some());
            }
        }
        assert!(together > 0, "both arms acted at once");
        assert_eq!(
            apart, 0,
            "a one-arm-at-a-time operator never uses both arms in a step"
        );
        assert!(
            left > right,
            "a left-handed operator: left {left}, right {right}"
        );
    }
}
