//! Grounding: a domain and a problem become a [`World`] of ground atoms and ground actions
//! over which states are bitsets.
//!
//! **Static and fluent.** A predicate that no action adds or deletes is *static*: its truth
//! is the problem's `:init` for good. Static atoms are never part of a state; they prune
//! the grounding instead: an action's parameters are bound one at a time (objects of the
//! parameter's type, in declaration order), and each static literal and equality is
//! checked as soon as its variables are bound, so a binding that can never apply is cut at
//! the first parameter that makes it so. Every other predicate is *fluent*; its ground
//! atoms that occur in a ground action, the initial state or the goal are interned, sorted
//! by (predicate, arguments), and a [`State`] is the set of those that hold, as a bitset.
//!
//! **Actions.** A ground action has positive and negative fluent preconditions, an add and
//! a delete list ([`GroundAction`]). Applying it removes the deletes, then adds the adds
//! (PDDL's order: an atom both deleted and added holds afterwards). [`World::applicable`]
//! finds the actions that apply in a state through an index keyed by each action's most
//! selective positive precondition, so it looks at few actions per true atom.
//!
//! **Acting together.** [`World::apply_together`] applies several actions at once (one per
//! arm: see [`crate::view`]): each must apply in the state before, and no two may
//! *interfere*, i.e. neither deletes an atom the other needs or adds, nor adds an atom the
//! other needs false or deletes. Then all effects happen together, and the arms' order
//! does not matter. This is the classical parallel-plan (Graphplan) semantics; it needs no
//! rule in the scenario data.

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::hash::{BuildHasherDefault, Hasher};

use crate::domain::{ActionDef, AtomDef, Condition, Domain, Problem, Term};
use crate::error::PddlError;

/// Most ground actions a world may have: beyond this, grounding stops with an error
/// instead of eating the machine's memory.
pub const MAX_GROUND_ACTIONS: usize = 2_000_000;

/// A small fast hasher for the engine's own keys (object ids, atom ids): grounding and
/// step lookups hash millions of short slices, where the default SipHash dominates.
/// Not for untrusted keys, which the engine does not hash.
#[derive(Debug, Default, Clone, Copy)]
pub struct Fx(u64);

impl Fx {
    fn add(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

impl Hasher for Fx {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.add(u64::from(*b));
        }
    }
    fn write_u32(&mut self, i: u32) {
        self.add(u64::from(i));
    }
    fn write_u64(&mut self, i: u64) {
        self.add(i);
    }
    fn write_usize(&mut self, i: usize) {
        self.add(i as u64);
    }
}

/// A hash map with [`Fx`].
pub type FxMap<K, V> = HashMap<K, V, BuildHasherDefault<Fx>>;
type FxSet<K> = HashSet<K, BuildHasherDefault<Fx>>;

/// An object (constants first, then the problem's objects, in declaration order).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
pub struct ObjectId(pub u32);

/// A fluent ground atom of a [`World`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct AtomId(pub u32);

/// A ground action of a [`World`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ActionId(pub u32);

/// A ground atom as a predicate and its objects.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Fact {
    /// Index into the domain's predicates.
    pub pred: usize,
    /// Its objects.
    pub args: Box<[ObjectId]>,
}

/// A set of fluent atoms: one bit per atom of its world.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct State {
    words: Box<[u64]>,
}

impl State {
    /// The empty state of a world with `atoms` atoms.
    pub fn empty(atoms: usize) -> State {
        State {
            words: vec![0; atoms.div_ceil(64)].into_boxed_slice(),
        }
    }

    /// Does `a` hold?
    pub fn contains(&self, a: AtomId) -> bool {
        let i = a.0 as usize;
        self.words
            .get(i / 64)
            .is_some_and(|w| w & (1u64 << (i % 64)) != 0)
    }

    /// Make `a` hold (ignored if `a` is not of this state's world).
    pub fn insert(&mut self, a: AtomId) {
        let i = a.0 as usize;
        if let Some(w) = self.words.get_mut(i / 64) {
            *w |= 1u64 << (i % 64);
        }
    }

    /// Make `a` false.
    pub fn remove(&mut self, a: AtomId) {
        let i = a.0 as usize;
        if let Some(w) = self.words.get_mut(i / 64) {
            *w &= !(1u64 << (i % 64));
        }
    }

    /// The atoms that hold, in id order.
    pub fn atoms(&self) -> impl Iterator<Item = AtomId> + '_ {
        self.words.iter().enumerate().flat_map(|(wi, &w)| {
            let mut w = w;
            std::iter::from_fn(move || {
                if w == 0 {
                    return None;
                }
                let b = w.trailing_zeros();
                w &= w - 1;
                Some(AtomId(wi as u32 * 64 + b))
            })
        })
    }

    /// How many atoms hold.
    pub fn len(&self) -> usize {
        self.words.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// No atom holds?
    pub fn is_empty(&self) -> bool {
        self.words.iter().all(|w| *w == 0)
    }
}

/// A ground action: its schema, its arguments, and its lists of fluent atoms (ranges into
/// the world's arena).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroundAction {
    /// Index into the domain's actions.
    pub schema: usize,
    /// One object per parameter.
    pub args: Box<[ObjectId]>,
    pre: (u32, u32),
    pre_neg: (u32, u32),
    add: (u32, u32),
    del: (u32, u32),
}

/// Why actions cannot be applied (together).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// The action's precondition does not hold: the literals that fail (`true`: an atom
    /// that should hold and does not; `false`: one that should not and does).
    Unmet(ActionId, Vec<(AtomId, bool)>),
    /// Two actions of one step interfere over this atom.
    Interfere(ActionId, ActionId, AtomId),
}

/// A grounded domain and problem.
#[derive(Debug, Clone)]
pub struct World {
    domain: Domain,
    problem: Problem,
    fluent: Vec<bool>,
    statics: Vec<FxSet<Box<[ObjectId]>>>,
    static_by_pred: Vec<Vec<Box<[ObjectId]>>>,
    atoms: Vec<Fact>,
    atom_ids: Vec<FxMap<Box<[ObjectId]>, AtomId>>,
    atoms_by_pred: Vec<(u32, u32)>,
    actions: Vec<GroundAction>,
    arena: Vec<AtomId>,
    by_schema: Vec<(u32, u32)>,
    trigger: Vec<(u32, u32)>,
    trigger_list: Vec<ActionId>,
    untriggered: Vec<ActionId>,
    init: State,
    goal: Vec<(AtomId, bool)>,
    goal_possible: bool,
    by_type: Vec<Vec<ObjectId>>,
}

/// Interns fluent atoms while grounding, in first-seen order (renumbered at the end).
struct Interner {
    ids: Vec<FxMap<Box<[ObjectId]>, u32>>,
    facts: Vec<Fact>,
}

impl Interner {
    fn id(&mut self, pred: usize, args: &[ObjectId]) -> AtomId {
        let Some(map) = self.ids.get_mut(pred) else {
            return AtomId(u32::MAX);
        };
        if let Some(&i) = map.get(args) {
            return AtomId(i);
        }
        let i = self.facts.len() as u32;
        map.insert(args.into(), i);
        self.facts.push(Fact {
            pred,
            args: args.into(),
        });
        AtomId(i)
    }
}

/// Ground `args` under `binding` into `buf`.
fn ground_into(args: &[Term], binding: &[ObjectId], buf: &mut Vec<ObjectId>) {
    buf.clear();
    buf.extend(args.iter().map(|t| match t {
        Term::Object(o) => ObjectId(*o as u32),
        Term::Var(v) => binding.get(*v).copied().unwrap_or(ObjectId(u32::MAX)),
    }));
}

fn ground_args(args: &[Term], binding: &[ObjectId]) -> Box<[ObjectId]> {
    let mut buf = Vec::with_capacity(args.len());
    ground_into(args, binding, &mut buf);
    buf.into_boxed_slice()
}

fn term_vars(t: &Term) -> Option<usize> {
    match t {
        Term::Var(v) => Some(*v),
        Term::Object(_) => None,
    }
}

/// One schema's literals sorted for grounding: static checks by the deepest parameter
/// they need, and the fluent preconditions.
struct Compiled<'a> {
    checks: Vec<Vec<&'a Condition>>,
    pre: Vec<&'a AtomDef>,
    pre_neg: Vec<&'a AtomDef>,
}

impl World {
    /// Ground `problem` of `domain`.
    pub fn new(domain: Domain, problem: Problem) -> Result<World, PddlError> {
        let npred = domain.predicates.len();
        let mut fluent = vec![false; npred];
        for a in &domain.actions {
            for atom in a.add.iter().chain(&a.del) {
                if let Some(f) = fluent.get_mut(atom.pred) {
                    *f = true;
                }
            }
        }
        let mut statics: Vec<FxSet<Box<[ObjectId]>>> = vec![FxSet::default(); npred];
        let mut static_by_pred: Vec<Vec<Box<[ObjectId]>>> = vec![Vec::new(); npred];
        let mut interner = Interner {
            ids: vec![FxMap::default(); npred],
            facts: Vec::new(),
        };
        let mut init_ids = Vec::new();
        for (pred, args) in &problem.init {
            let args: Box<[ObjectId]> = args.iter().map(|&o| ObjectId(o as u32)).collect();
            if fluent.get(*pred).copied().unwrap_or(false) {
                init_ids.push(interner.id(*pred, &args));
            } else if let (Some(set), Some(list)) =
                (statics.get_mut(*pred), static_by_pred.get_mut(*pred))
                && set.insert(args.clone())
            {
                list.push(args);
            }
        }
        for list in &mut static_by_pred {
            list.sort();
        }
        let mut world = World {
            domain,
            problem,
            fluent,
            statics,
            static_by_pred,
            atoms: Vec::new(),
            atom_ids: Vec::new(),
            atoms_by_pred: Vec::new(),
            actions: Vec::new(),
            arena: Vec::new(),
            by_schema: Vec::new(),
            trigger: Vec::new(),
            trigger_list: Vec::new(),
            untriggered: Vec::new(),
            init: State::empty(0),
            goal: Vec::new(),
            goal_possible: true,
            by_type: Vec::new(),
        };
        world.by_type = (0..world.domain.types.len())
            .map(|ty| {
                world
                    .problem
                    .objects
                    .iter()
                    .enumerate()
                    .filter(|(_, o)| world.domain.is_subtype(o.ty, ty))
                    .map(|(i, _)| ObjectId(i as u32))
                    .collect()
            })
            .collect();
        world.ground_all(&mut interner)?;
        let mut goal = Vec::new();
        for c in &world.problem.goal {
            match c {
                Condition::Atom(a, positive) => {
                    let args = ground_args(&a.args, &[]);
                    if world.is_fluent(a.pred) {
                        goal.push((interner.id(a.pred, &args), *positive));
                    } else if world.static_holds(a.pred, &args) != *positive {
                        world.goal_possible = false;
                    }
                }
                Condition::Equal(a, b, positive) => {
                    if (a == b) != *positive {
                        world.goal_possible = false;
                    }
                }
            }
        }
        // Renumber the atoms in (predicate, arguments) order.
        let mut order: Vec<u32> = (0..interner.facts.len() as u32).collect();
        order.sort_by(|&x, &y| {
            interner
                .facts
                .get(x as usize)
                .cmp(&interner.facts.get(y as usize))
        });
        let mut remap = vec![AtomId(u32::MAX); order.len()];
        for (new, &old) in order.iter().enumerate() {
            if let Some(r) = remap.get_mut(old as usize) {
                *r = AtomId(new as u32);
            }
        }
        let re = |a: AtomId| remap.get(a.0 as usize).copied().unwrap_or(AtomId(u32::MAX));
        let mut facts: Vec<Option<Fact>> = interner.facts.into_iter().map(Some).collect();
        world.atoms = order
            .iter()
            .filter_map(|&old| facts.get_mut(old as usize).and_then(Option::take))
            .collect();
        for a in &mut world.arena {
            *a = re(*a);
        }
        // Keep precondition lists sorted by the new ids (duplicates were removed).
        for g in &world.actions {
            for r in [g.pre, g.pre_neg] {
                if let Some(list) = world.arena.get_mut(r.0 as usize..r.1 as usize) {
                    list.sort_unstable();
                }
            }
        }
        world.atom_ids = vec![FxMap::default(); npred];
        for (i, f) in world.atoms.iter().enumerate() {
            if let Some(map) = world.atom_ids.get_mut(f.pred) {
                map.insert(f.args.clone(), AtomId(i as u32));
            }
        }
        world.atoms_by_pred = (0..npred)
            .map(|p| {
                let lo = world.atoms.partition_point(|f| f.pred < p) as u32;
                let hi = world.atoms.partition_point(|f| f.pred <= p) as u32;
                (lo, hi)
            })
            .collect();
        let mut init = State::empty(world.atoms.len());
        for a in init_ids {
            init.insert(re(a));
        }
        world.init = init;
        world.goal = goal.into_iter().map(|(a, p)| (re(a), p)).collect();
        world.build_trigger_index();
        Ok(world)
    }

    /// Read, check and ground a domain file and a problem file.
    pub fn load(domain: &std::path::Path, problem: &std::path::Path) -> Result<World, PddlError> {
        let d = Domain::load(domain)?;
        let p = Problem::load(problem, &d)?;
        World::new(d, p)
    }

    /// Read, check and ground a domain and a problem given as texts.
    pub fn parse(
        domain: &str,
        domain_file: &str,
        problem: &str,
        problem_file: &str,
    ) -> Result<World, PddlError> {
        let d = Domain::parse(domain, domain_file)?;
        let p = Problem::parse(problem, problem_file, &d)?;
        World::new(d, p)
    }

    /// Bind every schema's parameters, pruning with static literals, and record the
    /// ground actions in (schema, arguments) order.
    fn ground_all(&mut self, interner: &mut Interner) -> Result<(), PddlError> {
        let domain = self.domain.clone();
        let mut by_schema = vec![(0u32, 0u32); domain.actions.len()];
        let mut buf = Vec::new();
        for (si, a) in domain.actions.iter().enumerate() {
            let cands: Vec<Vec<ObjectId>> = a
                .params
                .iter()
                .map(|p| self.objects_of_type(p.ty).to_vec())
                .collect();
            let n = a.params.len();
            let mut c = Compiled {
                checks: vec![Vec::new(); n.max(1)],
                pre: Vec::new(),
                pre_neg: Vec::new(),
            };
            for cond in &a.pre {
                let (vars, is_static): (Vec<usize>, bool) = match cond {
                    Condition::Atom(atom, _) => (
                        atom.args.iter().filter_map(term_vars).collect(),
                        !self.is_fluent(atom.pred),
                    ),
                    Condition::Equal(x, y, _) => {
                        ([x, y].into_iter().filter_map(term_vars).collect(), true)
                    }
                };
                match (is_static, cond) {
                    (true, _) => {
                        let depth = vars.iter().copied().max().unwrap_or(0);
                        if let Some(list) = c.checks.get_mut(depth) {
                            list.push(cond);
                        }
                    }
                    (false, Condition::Atom(atom, true)) => c.pre.push(atom),
                    (false, Condition::Atom(atom, false)) => c.pre_neg.push(atom),
                    (false, Condition::Equal(..)) => {}
                }
            }
            let first = self.actions.len() as u32;
            if n == 0 {
                if c.checks
                    .iter()
                    .flatten()
                    .all(|x| self.condition_holds(x, &[], &mut buf))
                {
                    self.push_instance(si, a, &c, &[], interner, &mut buf);
                }
            } else {
                // An odometer over the candidates, cut where a static check fails.
                let mut idx = vec![0usize; n];
                let mut binding = vec![ObjectId(0); n];
                let mut depth = 0usize;
                while let (Some(list), Some(&i)) = (cands.get(depth), idx.get(depth)) {
                    if let Some(&o) = list.get(i) {
                        if let Some(b) = binding.get_mut(depth) {
                            *b = o;
                        }
                        let ok = c.checks.get(depth).is_none_or(|cs| {
                            cs.iter()
                                .all(|x| self.condition_holds(x, &binding, &mut buf))
                        });
                        if ok && depth + 1 == n {
                            self.push_instance(si, a, &c, &binding, interner, &mut buf);
                            if self.actions.len() > MAX_GROUND_ACTIONS {
                                return Err(PddlError::Io {
                                    file: domain.file.clone(),
                                    message: format!(
                                        "grounding makes more than {MAX_GROUND_ACTIONS} actions \
                                         (at `{}`): too large for this engine",
                                        a.name
                                    ),
                                });
                            }
                        }
                        if ok && depth + 1 < n {
                            depth += 1;
                            if let Some(x) = idx.get_mut(depth) {
                                *x = 0;
                            }
                        } else if let Some(x) = idx.get_mut(depth) {
                            *x += 1;
                        }
                    } else {
                        if depth == 0 {
                            break;
                        }
                        depth -= 1;
                        if let Some(x) = idx.get_mut(depth) {
                            *x += 1;
                        }
                    }
                }
            }
            if let Some(r) = by_schema.get_mut(si) {
                *r = (first, self.actions.len() as u32);
            }
        }
        self.by_schema = by_schema;
        Ok(())
    }

    /// Record one ground action of schema `schema` under `binding`.
    fn push_instance(
        &mut self,
        schema: usize,
        a: &ActionDef,
        c: &Compiled<'_>,
        binding: &[ObjectId],
        interner: &mut Interner,
        buf: &mut Vec<ObjectId>,
    ) {
        let mut list = |arena: &mut Vec<AtomId>, atoms: &[&AtomDef], dedup: bool| {
            let mut ids: Vec<AtomId> = atoms
                .iter()
                .map(|atom| {
                    ground_into(&atom.args, binding, buf);
                    interner.id(atom.pred, buf)
                })
                .collect();
            if dedup {
                ids.sort_unstable();
                ids.dedup();
            }
            let lo = arena.len() as u32;
            arena.extend(ids);
            (lo, arena.len() as u32)
        };
        let add: Vec<&AtomDef> = a.add.iter().collect();
        let del: Vec<&AtomDef> = a.del.iter().collect();
        let pre = list(&mut self.arena, &c.pre, true);
        let pre_neg = list(&mut self.arena, &c.pre_neg, true);
        let add = list(&mut self.arena, &add, false);
        let del = list(&mut self.arena, &del, false);
        self.actions.push(GroundAction {
            schema,
            args: binding.into(),
            pre,
            pre_neg,
            add,
            del,
        });
    }

    fn condition_holds(
        &self,
        c: &Condition,
        binding: &[ObjectId],
        buf: &mut Vec<ObjectId>,
    ) -> bool {
        match c {
            Condition::Equal(a, b, positive) => {
                ground_into(&[*a, *b], binding, buf);
                (buf.first() == buf.get(1)) == *positive
            }
            Condition::Atom(atom, positive) => {
                ground_into(&atom.args, binding, buf);
                self.static_holds(atom.pred, buf) == *positive
            }
        }
    }

    fn build_trigger_index(&mut self) {
        let n = self.atoms.len();
        let mut count = vec![0u32; n];
        for a in &self.actions {
            for x in self.slice(a.pre) {
                if let Some(c) = count.get_mut(x.0 as usize) {
                    *c += 1;
                }
            }
        }
        let mut lists: Vec<Vec<ActionId>> = vec![Vec::new(); n];
        for (i, a) in self.actions.iter().enumerate() {
            let best = self
                .slice(a.pre)
                .iter()
                .min_by_key(|x| (count.get(x.0 as usize).copied().unwrap_or(u32::MAX), x.0));
            match best.and_then(|x| lists.get_mut(x.0 as usize)) {
                Some(l) => l.push(ActionId(i as u32)),
                None => self.untriggered.push(ActionId(i as u32)),
            }
        }
        for l in lists {
            let lo = self.trigger_list.len() as u32;
            self.trigger_list.extend(l);
            self.trigger.push((lo, self.trigger_list.len() as u32));
        }
    }

    fn slice(&self, r: (u32, u32)) -> &[AtomId] {
        self.arena.get(r.0 as usize..r.1 as usize).unwrap_or(&[])
    }

    /// The domain.
    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// The problem.
    pub fn problem(&self) -> &Problem {
        &self.problem
    }

    /// Is the predicate fluent (changed by some action)?
    pub fn is_fluent(&self, pred: usize) -> bool {
        self.fluent.get(pred).copied().unwrap_or(false)
    }

    /// Does the static atom hold (in the problem's `:init`)?
    pub fn static_holds_fact(&self, f: &Fact) -> bool {
        self.static_holds(f.pred, &f.args)
    }

    /// Does the static atom of `pred` over `args` hold?
    pub fn static_holds(&self, pred: usize, args: &[ObjectId]) -> bool {
        self.statics.get(pred).is_some_and(|s| s.contains(args))
    }

    /// The fluent atom of `pred` over `args`, if the world has it.
    pub fn atom_of(&self, pred: usize, args: &[ObjectId]) -> Option<AtomId> {
        self.atom_ids.get(pred).and_then(|m| m.get(args)).copied()
    }

    /// The static atoms of a predicate, sorted by arguments.
    pub fn static_facts(&self, pred: usize) -> &[Box<[ObjectId]>] {
        self.static_by_pred
            .get(pred)
            .map(Vec::as_slice)
            .unwrap_or(&[])
    }

    /// Number of fluent atoms.
    pub fn atom_count(&self) -> usize {
        self.atoms.len()
    }

    /// The atom's predicate and objects.
    pub fn fact(&self, a: AtomId) -> Option<&Fact> {
        self.atoms.get(a.0 as usize)
    }

    /// The fluent atom of a predicate and objects, if the world has it.
    pub fn atom(&self, f: &Fact) -> Option<AtomId> {
        self.atom_of(f.pred, &f.args)
    }

    /// The fluent atoms of a predicate, in argument order.
    pub fn atoms_of(&self, pred: usize) -> impl Iterator<Item = AtomId> + '_ {
        let (lo, hi) = self.atoms_by_pred.get(pred).copied().unwrap_or((0, 0));
        (lo..hi).map(AtomId)
    }

    /// The fluent atoms of a predicate whose first argument is `first`, in argument
    /// order (the atoms are sorted, so they are one run).
    pub fn atoms_with_first(
        &self,
        pred: usize,
        first: ObjectId,
    ) -> impl Iterator<Item = AtomId> + '_ {
        let (lo, hi) = self.atoms_by_pred.get(pred).copied().unwrap_or((0, 0));
        let run = self.atoms.get(lo as usize..hi as usize).unwrap_or(&[]);
        let a = run.partition_point(|f| f.args.first().is_some_and(|x| *x < first));
        let b = run.partition_point(|f| f.args.first().is_some_and(|x| *x <= first));
        (lo + a as u32..lo + b as u32).map(AtomId)
    }

    /// The static atoms of a predicate whose first argument is `first`.
    pub fn static_facts_with_first(&self, pred: usize, first: ObjectId) -> &[Box<[ObjectId]>] {
        let all = self.static_facts(pred);
        let a = all.partition_point(|f| f.first().is_some_and(|x| *x < first));
        let b = all.partition_point(|f| f.first().is_some_and(|x| *x <= first));
        all.get(a..b).unwrap_or(&[])
    }

    /// Number of ground actions.
    pub fn action_count(&self) -> usize {
        self.actions.len()
    }

    /// A ground action.
    pub fn action(&self, a: ActionId) -> Option<&GroundAction> {
        self.actions.get(a.0 as usize)
    }

    /// The ground actions of a schema, in argument order.
    pub fn actions_of(&self, schema: usize) -> impl Iterator<Item = ActionId> + '_ {
        let (lo, hi) = self.by_schema.get(schema).copied().unwrap_or((0, 0));
        (lo..hi).map(ActionId)
    }

    /// An action's positive fluent preconditions.
    pub fn pre(&self, a: ActionId) -> &[AtomId] {
        self.action(a).map(|g| self.slice(g.pre)).unwrap_or(&[])
    }

    /// An action's negative fluent preconditions.
    pub fn pre_neg(&self, a: ActionId) -> &[AtomId] {
        self.action(a).map(|g| self.slice(g.pre_neg)).unwrap_or(&[])
    }

    /// An action's add list.
    pub fn add(&self, a: ActionId) -> &[AtomId] {
        self.action(a).map(|g| self.slice(g.add)).unwrap_or(&[])
    }

    /// An action's delete list.
    pub fn del(&self, a: ActionId) -> &[AtomId] {
        self.action(a).map(|g| self.slice(g.del)).unwrap_or(&[])
    }

    /// The object's name.
    pub fn object_name(&self, o: ObjectId) -> &str {
        self.problem
            .objects
            .get(o.0 as usize)
            .map(|d| d.name.as_str())
            .unwrap_or("?")
    }

    /// The object called `name`.
    pub fn object(&self, name: &str) -> Option<ObjectId> {
        self.problem.object(name).map(|i| ObjectId(i as u32))
    }

    /// Number of objects (constants included).
    pub fn object_count(&self) -> usize {
        self.problem.objects.len()
    }

    /// The objects whose type is `ty` or below it, in declaration order.
    pub fn objects_of_type(&self, ty: usize) -> &[ObjectId] {
        self.by_type.get(ty).map(Vec::as_slice).unwrap_or(&[])
    }

    /// `(pred a b)`.
    pub fn fact_text(&self, f: &Fact) -> String {
        let name = self
            .domain
            .predicates
            .get(f.pred)
            .map(|p| p.name.as_str())
            .unwrap_or("?");
        let mut s = format!("({name}");
        for o in &f.args {
            s.push(' ');
            s.push_str(self.object_name(*o));
        }
        s.push(')');
        s
    }

    /// `(pred a b)` for a fluent atom.
    pub fn atom_text(&self, a: AtomId) -> String {
        self.fact(a)
            .map(|f| self.fact_text(f))
            .unwrap_or_else(|| "(?)".into())
    }

    /// `(schema a b)`.
    pub fn action_text(&self, a: ActionId) -> String {
        let Some(g) = self.action(a) else {
            return "(?)".into();
        };
        let name = self
            .domain
            .actions
            .get(g.schema)
            .map(|s| s.name.as_str())
            .unwrap_or("?");
        let mut s = format!("({name}");
        for o in &g.args {
            s.push(' ');
            s.push_str(self.object_name(*o));
        }
        s.push(')');
        s
    }

    /// The problem's initial state.
    pub fn initial_state(&self) -> &State {
        &self.init
    }

    /// The problem's fluent goal literals, and whether its static ones hold.
    pub fn goal(&self) -> (&[(AtomId, bool)], bool) {
        (&self.goal, self.goal_possible)
    }

    /// The empty state of this world.
    pub fn empty_state(&self) -> State {
        State::empty(self.atoms.len())
    }

    /// The failing literals of `a`'s precondition in `s` (empty: it applies).
    pub fn unmet(&self, s: &State, a: ActionId) -> Vec<(AtomId, bool)> {
        let mut out: Vec<(AtomId, bool)> = self
            .pre(a)
            .iter()
            .filter(|x| !s.contains(**x))
            .map(|x| (*x, true))
            .collect();
        out.extend(
            self.pre_neg(a)
                .iter()
                .filter(|x| s.contains(**x))
                .map(|x| (*x, false)),
        );
        out
    }

    /// Does `a` apply in `s`?
    pub fn applies(&self, s: &State, a: ActionId) -> bool {
        self.pre(a).iter().all(|x| s.contains(*x))
            && !self.pre_neg(a).iter().any(|x| s.contains(*x))
    }

    /// Every action that applies in `s`, in id order.
    pub fn applicable(&self, s: &State) -> Vec<ActionId> {
        let mut out: Vec<ActionId> = self
            .untriggered
            .iter()
            .copied()
            .filter(|a| self.applies(s, *a))
            .collect();
        for atom in s.atoms() {
            let (lo, hi) = self.trigger.get(atom.0 as usize).copied().unwrap_or((0, 0));
            if let Some(list) = self.trigger_list.get(lo as usize..hi as usize) {
                out.extend(list.iter().copied().filter(|a| self.applies(s, *a)));
            }
        }
        out.sort_unstable();
        out
    }

    /// `s` after `a`, or why `a` does not apply.
    pub fn apply(&self, s: &State, a: ActionId) -> Result<State, Refusal> {
        self.apply_together(s, &[a])
    }

    /// The effects of `a` on `s`, without checking its precondition.
    fn effect(&self, s: &mut State, a: ActionId) {
        for x in self.del(a) {
            s.remove(*x);
        }
        for x in self.add(a) {
            s.insert(*x);
        }
    }

    /// The atom over which `a` and `b` interfere, if they do: one deletes what the other
    /// needs or adds, or adds what the other needs false or deletes.
    pub fn interference(&self, a: ActionId, b: ActionId) -> Option<AtomId> {
        let one_way = |x: ActionId, y: ActionId| {
            let del = self.del(x);
            let add = self.add(x);
            self.pre(y)
                .iter()
                .chain(self.add(y))
                .find(|p| del.contains(p))
                .or_else(|| {
                    self.pre_neg(y)
                        .iter()
                        .chain(self.del(y))
                        .find(|p| add.contains(p))
                })
                .copied()
        };
        one_way(a, b).or_else(|| one_way(b, a))
    }

    /// `s` after all of `actions` at once: each must apply in `s`, and no two may
    /// interfere ([`World::interference`]).
    pub fn apply_together(&self, s: &State, actions: &[ActionId]) -> Result<State, Refusal> {
        for &a in actions {
            let unmet = self.unmet(s, a);
            if !unmet.is_empty() {
                return Err(Refusal::Unmet(a, unmet));
            }
        }
        for (i, &a) in actions.iter().enumerate() {
            for &b in actions.iter().skip(i + 1) {
                if let Some(x) = self.interference(a, b) {
                    return Err(Refusal::Interfere(a, b, x));
                }
            }
        }
        let mut next = s.clone();
        // Deletes first, then adds, over all actions: with no interference the order
        // between actions cannot matter, and within one action PDDL's order holds.
        for &a in actions {
            for x in self.del(a) {
                next.remove(*x);
            }
        }
        for &a in actions {
            for x in self.add(a) {
                next.insert(*x);
            }
        }
        Ok(next)
    }

    /// Every state one action away from `s`, with the action, in action order.
    pub fn successors(&self, s: &State) -> Vec<(ActionId, State)> {
        self.applicable(s)
            .into_iter()
            .map(|a| {
                let mut next = s.clone();
                self.effect(&mut next, a);
                (a, next)
            })
            .collect()
    }

    /// Do the problem's goal literals hold in `s`?
    pub fn goal_holds(&self, s: &State) -> bool {
        self.goal_possible && self.goal.iter().all(|(a, p)| s.contains(*a) == *p)
    }

    /// The state's atoms as `(pred a b)` texts, one per line (for messages and tests).
    pub fn state_text(&self, s: &State) -> String {
        s.atoms()
            .map(|a| self.atom_text(a))
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// A state from `(pred a b)` texts of fluent atoms.
    pub fn state_from_texts<'t>(
        &self,
        texts: impl IntoIterator<Item = &'t str>,
    ) -> Result<State, PddlError> {
        let mut s = self.empty_state();
        for t in texts {
            let f = self.parse_fact(t)?;
            let a = self.atom(&f).ok_or_else(|| PddlError::BadState {
                field: t.to_string(),
                message: "no fluent atom of this world".into(),
            })?;
            s.insert(a);
        }
        Ok(s)
    }

    /// Read `(pred a b)` over this world's objects.
    pub fn parse_fact(&self, text: &str) -> Result<Fact, PddlError> {
        let nodes = crate::sexpr::read(text, "atom")?;
        let bad = |m: &str| PddlError::BadState {
            field: text.to_string(),
            message: m.to_string(),
        };
        let [node] = nodes.as_slice() else {
            return Err(bad("expected one atom"));
        };
        let atom = self.domain.atom(
            "atom",
            node,
            &crate::domain::Scope::Problem(&self.problem.objects),
        )?;
        Ok(Fact {
            pred: atom.pred,
            args: ground_args(&atom.args, &[]),
        })
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::Unmet(a, lits) => {
                write!(f, "action {} has {} unmet literal(s)", a.0, lits.len())
            }
            Refusal::Interfere(a, b, x) => {
                write!(f, "actions {} and {} interfere over atom {}", a.0, b.0, x.0)
            }
        }
    }
}
