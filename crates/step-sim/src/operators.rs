//! Simulated teleoperators: who builds each instance of the synthetic dataset, and how.
//!
//! The paper's 495 instances came from 19 people teleoperating two arms. People differ: some
//! favour one arm, some work both arms at once, some hesitate, some make many mistakes. An
//! [`Operator`] is one such person, with an [`OperatorStyle`] derived deterministically from
//! its index (see [`OperatorStyle::for_index`]; the table is in `docs/DATASET.md`).
//!
//! An operator builds a task's goal from a start state:
//!
//! * it picks a relabeling of the goal (the blocks are identical, so any numbering of the
//!   roles will do) and a construction order: support level by support level, bottom first,
//!   ties in random order;
//! * each arm cycles `Pick` → place → `Withdraw`; a block is picked once every block of a
//!   lower level is built or in the other arm's hands, and placed once its bases are built;
//! * both arms act in one step as often as the style's `parallel_pct` says;
//! * teleoperation errors, as often as `error_pct` says: the wrong block picked and put back
//!   as it lay, a block placed with the wrong orientation, top face or spot and then picked
//!   again and placed right; idle habits (hesitation steps, an arm lingering before it
//!   withdraws) as often as `idle_pct` says.
//!
//! Every step is checked with [`step_world::apply`] before it is recorded, so every recorded
//! step is executable from the recorded state with the recorded assistance parameters. When
//! the two arms' wishes conflict, one arm acts alone; an operator that makes no progress backs
//! off (puts down what it holds, takes wrong blocks off the structure) and finishes with one
//! arm. All loops are bounded; failure is an [`OperatorError`], never a panic.

use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use step_world::action::PlaceTarget;
use step_world::rules::candidate_params;
use step_world::{
    ArmAction, ArmMode, ArmParams, AssistanceParams, BlockId, Location, Orientation, Relabeling,
    Side, State, StepAction, TopFace, apply,
};

/// Number of simulated operators by default, as in the paper.
pub const DEFAULT_OPERATORS: usize = 19;

/// Longest episode an operator may record before it gives up.
pub const MAX_STEPS: usize = 400;

/// How an operator works. All rates are integer percentages, so the style serialises exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorStyle {
    /// Arm preference: the chance that the left arm takes the next block when both are free,
    /// and acts first when only one arm may act (50 = ambidextrous).
    pub left_share_pct: u8,
    /// The chance that, in a step where one arm acts, the other arm acts too (if it has
    /// something to do).
    pub parallel_pct: u8,
    /// Idle habits: the chance of a hesitation step (both arms idle) before a step, and of an
    /// arm lingering one step at a block it released before withdrawing.
    pub idle_pct: u8,
    /// Error rate: the chance, per block, of picking a wrong block first (then putting it
    /// back), and, independently, of placing the block wrong first (then correcting it).
    pub error_pct: u8,
}

const LEFT_SHARE: [u8; 5] = [50, 80, 20, 95, 5];
const PARALLEL: [u8; 4] = [10, 40, 70, 90];
const IDLE: [u8; 3] = [0, 8, 20];
const ERROR: [u8; 4] = [3, 8, 15, 25];

impl OperatorStyle {
    /// The style of operator `i`: `left_share_pct = [50, 80, 20, 95, 5][i % 5]`,
    /// `parallel_pct = [10, 40, 70, 90][i % 4]`, `idle_pct = [0, 8, 20][i % 3]`,
    /// `error_pct = [3, 8, 15, 25][(i + i / 4) % 4]`. The moduli are coprime-ish, so the
    /// 19 default operators cover many combinations.
    pub fn for_index(i: usize) -> Self {
        OperatorStyle {
            left_share_pct: LEFT_SHARE[i % LEFT_SHARE.len()],
            parallel_pct: PARALLEL[i % PARALLEL.len()],
            idle_pct: IDLE[i % IDLE.len()],
            error_pct: ERROR[(i + i / 4) % ERROR.len()],
        }
    }

    /// A one-line description in words, for `dataset.json` and the docs.
    pub fn describe(&self) -> String {
        let hand = match self.left_share_pct {
            0..=10 => "strongly right-handed",
            11..=35 => "right-handed",
            36..=64 => "ambidextrous",
            65..=89 => "left-handed",
            _ => "strongly left-handed",
        };
        let par = match self.parallel_pct {
            0..=25 => "mostly one arm at a time",
            26..=55 => "sometimes both arms at once",
            56..=80 => "often both arms at once",
            _ => "nearly always both arms at once",
        };
        let idle = match self.idle_pct {
            0 => "never hesitates",
            1..=10 => "hesitates now and then",
            _ => "hesitates often",
        };
        let err = match self.error_pct {
            0..=5 => "rarely errs",
            6..=10 => "errs sometimes",
            11..=20 => "errs often",
            _ => "errs a lot",
        };
        format!("{hand}, {par}, {idle}, {err}")
    }
}

/// One simulated operator.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Operator {
    /// Zero-based index.
    pub index: usize,
    /// Identifier used in the dataset (`op00`, `op01`, ...).
    pub id: String,
    /// How it works.
    pub style: OperatorStyle,
}

impl Operator {
    /// Operator number `index` with its derived style.
    pub fn new(index: usize) -> Self {
        Operator {
            index,
            id: operator_id(index),
            style: OperatorStyle::for_index(index),
        }
    }
}

/// The identifier of operator `index`: `op00`, `op01`, ...
pub fn operator_id(index: usize) -> String {
    format!("op{index:02}")
}

/// The first `n` operators.
pub fn operators(n: usize) -> Vec<Operator> {
    (0..n).map(Operator::new).collect()
}

/// Why an operator could not finish an episode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OperatorError {
    /// Even backing off and building with one arm failed or took too long.
    #[error("operator {operator} is stuck after {steps} steps: {reason}")]
    Stuck {
        /// The operator's id.
        operator: String,
        /// Steps recorded so far.
        steps: usize,
        /// What went wrong.
        reason: String,
    },
    /// The start state is not a legal state with both arms free.
    #[error("operator {operator}: bad start state: {reason}")]
    BadStart {
        /// The operator's id.
        operator: String,
        /// Why.
        reason: String,
    },
}

/// One recorded step: the action, its assistance parameters, and the state after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordedStep {
    /// `A_i`.
    pub action: StepAction,
    /// The assistance parameters the operator's step had.
    pub params: AssistanceParams,
    /// `S_i`, the state after the step.
    pub state: State,
}

/// An operator's recording of one task: `S_0`, then `(A_i, params_i, S_i)` for `i = 1..n`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Episode {
    /// `S_0`.
    pub start: State,
    /// The steps in order.
    pub steps: Vec<RecordedStep>,
    /// The relabeled goal the operator built (`d(S_n, goal) = 0`).
    pub goal: State,
    /// Arm actions the operator made only because of an error: a wrong pick, its put-back
    /// and the withdraw after it; a wrong placement, the withdraw after it and the re-pick;
    /// the put-downs and removals of a back-off.
    pub operator_errors: u32,
}

/// What an arm is working on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Job {
    /// Build `block` into its goal state.
    Build {
        block: BlockId,
        /// Decided at the pick: place it wrong first.
        place_wrong: bool,
        /// Placed wrong; the withdraw and re-pick that follow are error actions.
        fixing: bool,
    },
    /// A wrong block was picked: put it back as it lay.
    PutBack {
        block: BlockId,
        orientation: Orientation,
        top_face: TopFace,
    },
}

impl Job {
    fn block(self) -> BlockId {
        match self {
            Job::Build { block, .. } | Job::PutBack { block, .. } => block,
        }
    }
}

/// What an arm wants to do this step and how to account for it afterwards.
#[derive(Debug, Clone, Copy)]
struct Wish {
    action: ArmAction,
    params: ArmParams,
    /// Counts as an error action.
    error: bool,
    /// A wrong placement (the job goes into fixing).
    wrong_place: bool,
}

#[derive(Debug, Clone, Copy, Default)]
struct ArmPlan {
    job: Option<Job>,
    /// Linger one step at the released block before withdrawing.
    linger: bool,
}

/// The goal placement of `b` in `goal`: the place action and its parameters.
fn goal_placement(goal: &State, b: BlockId) -> Option<(ArmAction, ArmParams)> {
    step_world::rules::placement_into(b, goal.block(b))
}

/// Put `b` down on the table lying as given (a put-back or a back-off).
fn table_lie(b: BlockId, orientation: Orientation, top_face: TopFace) -> (ArmAction, ArmParams) {
    let action = if orientation == Orientation::LieOnSide {
        ArmAction::SideLie(b)
    } else {
        ArmAction::Lie(b)
    };
    (action, ArmParams::Table { top_face })
}

fn one_arm(side: Side, action: ArmAction, params: ArmParams) -> (StepAction, AssistanceParams) {
    match side {
        Side::Left => (
            StepAction::new(action, ArmAction::Idle),
            AssistanceParams {
                left: params,
                right: ArmParams::None,
            },
        ),
        Side::Right => (
            StepAction::new(ArmAction::Idle, action),
            AssistanceParams {
                left: ArmParams::None,
                right: params,
            },
        ),
    }
}

fn pct<R: Rng + ?Sized>(rng: &mut R, p: u8) -> bool {
    rng.random_range(0u32..100) < u32::from(p)
}

/// One episode in progress.
struct Run<'a, R: Rng + ?Sized> {
    op: &'a Operator,
    rng: &'a mut R,
    goal: State,
    /// Blocks in construction order (by goal level, ties shuffled).
    order: Vec<BlockId>,
    levels: [usize; 5],
    state: State,
    steps: Vec<RecordedStep>,
    errors: u32,
    plans: [ArmPlan; 2],
    /// Accepts or vetoes a transition before it is recorded (e.g. the geometry's check that
    /// the blocks can physically be put there).
    accept: &'a mut dyn FnMut(&State, &State) -> bool,
}

fn side_index(side: Side) -> usize {
    match side {
        Side::Left => 0,
        Side::Right => 1,
    }
}

impl<R: Rng + ?Sized> Run<'_, R> {
    fn correct(&self, b: BlockId) -> bool {
        self.state.block(b) == self.goal.block(b)
    }

    fn done(&self) -> bool {
        self.state.blocks == self.goal.blocks
            && self.state.arms.left == ArmMode::Free
            && self.state.arms.right == ArmMode::Free
    }

    fn stuck(&self, reason: impl Into<String>) -> OperatorError {
        OperatorError::Stuck {
            operator: self.op.id.clone(),
            steps: self.steps.len(),
            reason: reason.into(),
        }
    }

    fn plan(&self, side: Side) -> &ArmPlan {
        &self.plans[side_index(side)]
    }

    fn plan_mut(&mut self, side: Side) -> &mut ArmPlan {
        &mut self.plans[side_index(side)]
    }

    fn pickable(&self, side: Side, b: BlockId) -> bool {
        !matches!(self.state.block(b).location, Location::Gripper(_))
            && self.state.resting_on(b).next().is_none()
            && self.state.arms.get(side.other()) != ArmMode::Released(b)
    }

    fn reserved_by(&self, side: Side, b: BlockId) -> bool {
        self.plan(side).job.is_some_and(|j| j.block() == b)
    }

    /// Are `b`'s goal bases built (and not held)?
    fn bases_ready(&self, b: BlockId) -> bool {
        match self.goal.block(b).location.base() {
            None => true,
            Some(base) => base.blocks().all(|x| self.correct(x)),
        }
    }

    fn level(&self, b: BlockId) -> usize {
        self.levels[b.index()]
    }

    /// The next block `side` may take: the first in the order that is not built, not taken by
    /// the other arm, pickable, and whose lower levels are built or in the other arm's hands.
    fn next_block(&self, side: Side) -> Option<BlockId> {
        self.order.iter().copied().find(|&b| {
            !self.correct(b)
                && !self.reserved_by(side.other(), b)
                && self.pickable(side, b)
                && self.order.iter().all(|&x| {
                    self.level(x) >= self.level(b)
                        || self.correct(x)
                        || self.reserved_by(side.other(), x)
                })
        })
    }

    /// A wrong block to pick by mistake: lying on the table, not built, free, not taken.
    fn wrong_block(&mut self, side: Side, intended: BlockId) -> Option<BlockId> {
        let cands: Vec<BlockId> = BlockId::ALL
            .iter()
            .copied()
            .filter(|&z| {
                z != intended
                    && !self.correct(z)
                    && !self.reserved_by(side.other(), z)
                    && self.pickable(side, z)
                    && self.state.block(z).location == Location::Table
                    && self.state.block(z).orientation.is_lying()
            })
            .collect();
        if cands.is_empty() {
            None
        } else {
            cands.get(self.rng.random_range(0..cands.len())).copied()
        }
    }

    /// A wrong placement of held block `b`: on the table or on its goal base, reachable,
    /// and not its goal state.
    fn wrong_placement(&mut self, side: Side, b: BlockId) -> Option<(ArmAction, ArmParams)> {
        let goal = *self.goal.block(b);
        let mut cands = Vec::new();
        for action in ArmAction::placements(b) {
            let on_block = matches!(action.placement(), Some((_, _, PlaceTarget::OnBlock)));
            if on_block && goal.location.base().is_none() {
                continue;
            }
            for p in candidate_params(action) {
                if let ArmParams::OnBlock { base, .. } = p
                    && Some(base) != goal.location.base()
                {
                    continue;
                }
                let (step, ap) = one_arm(side, action, p);
                if let Ok(next) = apply(&self.state, &step, &ap)
                    && *next.block(b) != goal
                {
                    cands.push((action, p));
                }
            }
        }
        if cands.is_empty() {
            None
        } else {
            cands.get(self.rng.random_range(0..cands.len())).copied()
        }
    }

    /// What `side` wants to do now, assigning it a job if it is free and has none.
    fn wish(&mut self, side: Side) -> Option<Wish> {
        let plan = *self.plan(side);
        match self.state.arms.get(side) {
            ArmMode::Released(_) => {
                if plan.linger {
                    self.plan_mut(side).linger = false;
                    return None;
                }
                let error = match plan.job {
                    Some(Job::PutBack { .. }) => true,
                    Some(Job::Build { fixing, .. }) => fixing,
                    None => false,
                };
                Some(Wish {
                    action: ArmAction::Withdraw,
                    params: ArmParams::None,
                    error,
                    wrong_place: false,
                })
            }
            ArmMode::Holding(x) => match plan.job {
                Some(Job::PutBack {
                    block,
                    orientation,
                    top_face,
                }) if block == x => {
                    let (action, params) = table_lie(x, orientation, top_face);
                    Some(Wish {
                        action,
                        params,
                        error: true,
                        wrong_place: false,
                    })
                }
                Some(Job::Build {
                    block, place_wrong, ..
                }) if block == x => {
                    if !self.bases_ready(x) {
                        return None;
                    }
                    if place_wrong && let Some((action, params)) = self.wrong_placement(side, x) {
                        return Some(Wish {
                            action,
                            params,
                            error: true,
                            wrong_place: true,
                        });
                    }
                    let (action, params) = goal_placement(&self.goal, x)?;
                    Some(Wish {
                        action,
                        params,
                        error: false,
                        wrong_place: false,
                    })
                }
                _ => {
                    // Holding a block with no job for it: put it down.
                    let (action, params) = table_lie(x, Orientation::LieOnFace, TopFace::Parallel);
                    Some(Wish {
                        action,
                        params,
                        error: true,
                        wrong_place: false,
                    })
                }
            },
            ArmMode::Free => {
                let job = match plan.job {
                    Some(job @ Job::Build { block, .. }) => {
                        if self.correct(block) {
                            None
                        } else {
                            Some(job)
                        }
                    }
                    // A put-back job ends at its withdraw; anything else is stale.
                    Some(Job::PutBack { .. }) | None => None,
                };
                let job = match job {
                    Some(j) => j,
                    None => {
                        let b = self.next_block(side)?;
                        let mistake = if pct(self.rng, self.op.style.error_pct) {
                            self.wrong_block(side, b)
                        } else {
                            None
                        };
                        match mistake {
                            Some(z) => {
                                let zs = *self.state.block(z);
                                Job::PutBack {
                                    block: z,
                                    orientation: zs.orientation,
                                    top_face: zs.top_face,
                                }
                            }
                            None => Job::Build {
                                block: b,
                                place_wrong: false,
                                fixing: false,
                            },
                        }
                    }
                };
                self.plan_mut(side).job = Some(job);
                let b = job.block();
                if !self.pickable(side, b) {
                    return None;
                }
                let error = match job {
                    Job::PutBack { .. } => true,
                    Job::Build { fixing, .. } => fixing,
                };
                Some(Wish {
                    action: ArmAction::Pick(b),
                    params: ArmParams::None,
                    error,
                    wrong_place: false,
                })
            }
        }
    }

    /// Book-keeping after `side` executed `wish`.
    fn executed(&mut self, side: Side, wish: Wish) {
        if wish.error {
            self.errors += 1;
        }
        let error_pct = self.op.style.error_pct;
        let idle_pct = self.op.style.idle_pct;
        match wish.action {
            ArmAction::Idle => {}
            ArmAction::Pick(_) => {
                let wrong = pct(self.rng, error_pct);
                if let Some(Job::Build {
                    block,
                    place_wrong,
                    fixing,
                }) = self.plan(side).job
                {
                    // A re-pick after a wrong placement is placed right.
                    let place_wrong = if fixing { false } else { wrong || place_wrong };
                    self.plan_mut(side).job = Some(Job::Build {
                        block,
                        place_wrong,
                        fixing: false,
                    });
                }
            }
            ArmAction::Withdraw => {
                let keep = match self.plan(side).job {
                    Some(Job::Build { block, .. }) => !self.correct(block),
                    _ => false,
                };
                if !keep {
                    self.plan_mut(side).job = None;
                }
            }
            _ => {
                // A placement.
                let linger = pct(self.rng, idle_pct);
                let plan = self.plan_mut(side);
                plan.linger = linger;
                if let Some(Job::Build { block, .. }) = plan.job {
                    plan.job = Some(Job::Build {
                        block,
                        place_wrong: false,
                        fixing: wish.wrong_place,
                    });
                }
            }
        }
    }

    /// Record a step the rules allow, if the hook accepts it.
    fn record(&mut self, action: StepAction, params: AssistanceParams, next: State) -> bool {
        if !(self.accept)(&self.state, &next) {
            return false;
        }
        self.state = next;
        self.steps.push(RecordedStep {
            action,
            params,
            state: next,
        });
        true
    }

    /// Try one step; `Ok(true)` if something was recorded.
    fn try_step(&mut self, wishes: &[(Side, Wish)]) -> bool {
        let mut action = StepAction::IDLE;
        let mut params = AssistanceParams::NONE;
        for &(side, w) in wishes {
            match side {
                Side::Left => {
                    action.left = w.action;
                    params.left = w.params;
                }
                Side::Right => {
                    action.right = w.action;
                    params.right = w.params;
                }
            }
        }
        match apply(&self.state, &action, &params) {
            Ok(next) => {
                if !self.record(action, params, next) {
                    return false;
                }
                for &(side, w) in wishes {
                    self.executed(side, w);
                }
                true
            }
            Err(_) => false,
        }
    }

    /// The operator's normal way of working. Returns when done, or when it stops making
    /// progress (then the caller backs off).
    fn work(&mut self) {
        let mut failures = 0;
        let mut hesitated = false;
        let mut rounds = 0;
        while !self.done() && self.steps.len() < MAX_STEPS / 2 && failures < 4 && rounds < MAX_STEPS
        {
            rounds += 1;
            let style = self.op.style;
            if !hesitated && pct(self.rng, style.idle_pct / 2) {
                let s = self.state;
                // A vetoed idle step is simply not recorded.
                let _ = self.record(StepAction::IDLE, AssistanceParams::NONE, s);
                hesitated = true;
                continue;
            }
            hesitated = false;
            let left_first = pct(self.rng, style.left_share_pct);
            let (first, second) = if left_first {
                (Side::Left, Side::Right)
            } else {
                (Side::Right, Side::Left)
            };
            // An arm that lingers this round (its wish clears the flag).
            let lingering = Side::BOTH.iter().any(|&s| {
                self.plan(s).linger && matches!(self.state.arms.get(s), ArmMode::Released(_))
            });
            let w1 = self.wish(first);
            let w2 = self.wish(second);
            let mid = |s: Side, st: &State| st.arms.get(s) != ArmMode::Free;
            let mut order: Vec<(Side, Wish)> = Vec::new();
            match (w1, w2) {
                (Some(a), Some(b)) => {
                    // The arm in mid-cycle leads; else the preferred arm.
                    let (lead, other) = if mid(second, &self.state) && !mid(first, &self.state) {
                        ((second, b), (first, a))
                    } else {
                        ((first, a), (second, b))
                    };
                    if pct(self.rng, style.parallel_pct) {
                        order.push(lead);
                        order.push(other);
                    } else {
                        order.push(lead);
                    }
                    // Fallbacks, in order: both (if chosen), lead alone, other alone.
                    let tries: Vec<Vec<(Side, Wish)>> = if order.len() == 2 {
                        vec![order.clone(), vec![lead], vec![other]]
                    } else {
                        vec![vec![lead], vec![other]]
                    };
                    if tries.iter().any(|t| self.try_step(t)) {
                        failures = 0;
                    } else {
                        failures += 1;
                    }
                    continue;
                }
                (Some(a), None) => order.push((first, a)),
                (None, Some(b)) => order.push((second, b)),
                (None, None) => {}
            }
            if !order.is_empty() && self.try_step(&order) {
                failures = 0;
            } else if lingering {
                // An arm lingered and nothing else was to do: the step is an idle one.
                let s = self.state;
                if !self.record(StepAction::IDLE, AssistanceParams::NONE, s) {
                    failures += 1;
                }
            } else {
                failures += 1;
            }
        }
    }

    /// One-arm step of the back-off, checked.
    fn forced(
        &mut self,
        side: Side,
        action: ArmAction,
        params: ArmParams,
        error: bool,
    ) -> Result<(), OperatorError> {
        let (step, ap) = one_arm(side, action, params);
        let next = apply(&self.state, &step, &ap)
            .map_err(|e| self.stuck(format!("back-off step `{step}` fails: {e}")))?;
        if !self.record(step, ap, next) {
            return Err(self.stuck(format!(
                "back-off step `{step}` is vetoed (no physical layout)"
            )));
        }
        if error {
            self.errors += 1;
        }
        if self.steps.len() > MAX_STEPS {
            return Err(self.stuck("the back-off takes too long"));
        }
        Ok(())
    }

    /// Back off and finish with one arm: withdraw, put down what is held, take wrong blocks
    /// off the structure from the top, then build what is missing in order.
    fn back_off(&mut self) -> Result<(), OperatorError> {
        self.plans = [ArmPlan::default(); 2];
        for side in Side::BOTH {
            if let ArmMode::Released(_) = self.state.arms.get(side) {
                self.forced(side, ArmAction::Withdraw, ArmParams::None, false)?;
            }
        }
        for side in Side::BOTH {
            if let ArmMode::Holding(x) = self.state.arms.get(side) {
                let (a, p) = table_lie(x, Orientation::LieOnFace, TopFace::Parallel);
                self.forced(side, a, p, true)?;
                self.forced(side, ArmAction::Withdraw, ArmParams::None, true)?;
            }
        }
        let side = Side::Left;
        for _ in 0..(BlockId::ALL.len() * 2) {
            let wrong = BlockId::ALL.iter().copied().find(|&b| {
                !self.correct(b)
                    && matches!(self.state.block(b).location, Location::On(_))
                    && self.state.resting_on(b).next().is_none()
            });
            let Some(b) = wrong else { break };
            self.forced(side, ArmAction::Pick(b), ArmParams::None, true)?;
            let (a, p) = table_lie(b, Orientation::LieOnFace, TopFace::Parallel);
            self.forced(side, a, p, true)?;
            self.forced(side, ArmAction::Withdraw, ArmParams::None, true)?;
        }
        for b in self.order.clone() {
            if self.correct(b) {
                continue;
            }
            let (a, p) = goal_placement(&self.goal, b)
                .ok_or_else(|| self.stuck(format!("block {b} has no goal placement")))?;
            self.forced(side, ArmAction::Pick(b), ArmParams::None, false)?;
            self.forced(side, a, p, false)?;
            self.forced(side, ArmAction::Withdraw, ArmParams::None, false)?;
        }
        if self.done() {
            Ok(())
        } else {
            Err(self.stuck("the back-off did not reach the goal"))
        }
    }
}

impl Operator {
    /// Build `task_goal` from `start` (both arms free), recording every step.
    ///
    /// The operator chooses a random relabeling of the goal and a random order among blocks
    /// of equal support level; the episode ends with both arms free at a state whose blocks
    /// equal the relabeled goal, so `d_T(S_n, T) = 0`.
    pub fn perform<R: Rng + ?Sized>(
        &self,
        task_goal: &State,
        start: &State,
        rng: &mut R,
    ) -> Result<Episode, OperatorError> {
        self.perform_with(task_goal, start, rng, &mut |_, _| true)
    }

    /// [`Operator::perform`] with a hook that may veto a transition `(S_{i-1}, S_i)` before
    /// it is recorded, e.g. because no physical layout has the blocks there. A vetoed step is
    /// handled like one the rules reject: the operator tries something else.
    pub fn perform_with<R: Rng + ?Sized>(
        &self,
        task_goal: &State,
        start: &State,
        rng: &mut R,
        accept: &mut dyn FnMut(&State, &State) -> bool,
    ) -> Result<Episode, OperatorError> {
        let bad = |reason: String| OperatorError::BadStart {
            operator: self.id.clone(),
            reason,
        };
        start.validate().map_err(|e| bad(e.to_string()))?;
        if start.arms.left != ArmMode::Free || start.arms.right != ArmMode::Free {
            return Err(bad("both arms must be free".into()));
        }
        let relabelings = Relabeling::all();
        let r = relabelings
            .get(rng.random_range(0..relabelings.len()))
            .copied()
            .unwrap_or(Relabeling::IDENTITY);
        let goal = State::from_blocks(r.apply(&task_goal.blocks));
        let mut levels = [0usize; 5];
        for b in BlockId::ALL {
            levels[b.index()] = goal
                .level(b)
                .ok_or_else(|| bad(format!("goal block {b} has no support level")))?;
        }
        let mut order: Vec<BlockId> = BlockId::ALL.to_vec();
        order.shuffle(rng);
        order.sort_by_key(|b| levels[b.index()]);
        let mut run = Run {
            op: self,
            rng,
            goal,
            order,
            levels,
            state: *start,
            steps: Vec::new(),
            errors: 0,
            plans: [ArmPlan::default(); 2],
            accept,
        };
        run.work();
        if !run.done() {
            run.back_off()?;
        }
        Ok(Episode {
            start: *start,
            steps: run.steps,
            goal: run.goal,
            operator_errors: run.errors,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use step_world::{BlockState, TaskSet};

    fn random_start(rng: &mut ChaCha8Rng) -> State {
        let mut blocks = [BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel); 5];
        for b in &mut blocks {
            let o = if rng.random_bool(0.5) {
                Orientation::LieOnFace
            } else {
                Orientation::LieOnSide
            };
            let t = if rng.random_bool(0.5) {
                TopFace::Parallel
            } else {
                TopFace::Perpendicular
            };
            *b = BlockState::on_table(o, t);
        }
        State::from_blocks(blocks)
    }

    #[test]
    fn back_off_recovers_from_a_mess() {
        let set = TaskSet::builtin().unwrap();
        let task = set.get("Bridge").unwrap();
        let b = |n| BlockId::new(n).unwrap();
        // Left holds block 1, block 4 lies wrongly on block 5, the right arm is still at it.
        let mut s = State::from_blocks(
            [BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel); 5],
        );
        let s1 = apply(
            &s,
            &"Left: Pick block 1 | Right: Pick block 4".parse().unwrap(),
            &AssistanceParams::NONE,
        )
        .unwrap();
        let p = AssistanceParams {
            left: ArmParams::None,
            right: ArmParams::OnBlock {
                base: step_world::Base::One(b(5)),
                spot: step_world::SpecificLocation::Center,
                top_face: TopFace::Parallel,
            },
        };
        s = apply(
            &s1,
            &"Left: Idle | Right: Lie-on-block block 4".parse().unwrap(),
            &p,
        )
        .unwrap();
        let op = Operator::new(0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut yes = |_: &State, _: &State| true;
        let mut run = Run {
            accept: &mut yes,
            op: &op,
            rng: &mut rng,
            goal: task.goal,
            order: BlockId::ALL.to_vec(),
            levels: [0, 0, 1, 2, 2],
            state: s,
            steps: Vec::new(),
            errors: 0,
            plans: [ArmPlan::default(); 2],
        };
        run.back_off().unwrap();
        assert!(run.done());
        assert!(run.errors >= 4, "{}", run.errors);
        let mut t = s;
        for st in &run.steps {
            t = apply(&t, &st.action, &st.params).unwrap();
        }
        assert_eq!(task.distance(&t), 0);
    }

    #[test]
    fn styles_are_derived_from_the_index_and_differ() {
        let ops = operators(DEFAULT_OPERATORS);
        assert_eq!(ops.len(), 19);
        assert_eq!(ops[0].id, "op00");
        assert_eq!(ops[18].id, "op18");
        assert_eq!(ops[3].style, OperatorStyle::for_index(3));
        let mut distinct: Vec<_> = ops.iter().map(|o| o.style).collect();
        distinct.sort_by_key(|s| (s.left_share_pct, s.parallel_pct, s.idle_pct, s.error_pct));
        distinct.dedup();
        assert_eq!(distinct.len(), 19);
        assert!(ops[1].style.describe().contains("left-handed"));
    }

    #[test]
    fn every_operator_builds_every_task_with_legal_steps() {
        let set = TaskSet::builtin().unwrap();
        let mut total_errors = 0;
        let mut both_arms = 0;
        for seed in 0..40u64 {
            for (ti, task) in set.tasks.iter().enumerate() {
                let op = Operator::new((seed as usize * 8 + ti) % 19);
                let mut rng = ChaCha8Rng::seed_from_u64(seed * 100 + ti as u64);
                let start = random_start(&mut rng);
                let ep = op.perform(&task.goal, &start, &mut rng).unwrap();
                let mut s = ep.start;
                for st in &ep.steps {
                    s = apply(&s, &st.action, &st.params).unwrap();
                    assert_eq!(s, st.state);
                    if st.action.active_arms() == 2 {
                        both_arms += 1;
                    }
                }
                assert_eq!(task.distance(&s), 0, "{}", task.name);
                assert_eq!(s.arms, step_world::Arms::default());
                total_errors += ep.operator_errors;
            }
        }
        assert!(total_errors > 0);
        assert!(both_arms > 0);
    }
}
