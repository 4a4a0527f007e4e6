//! The state view: which atoms become which per-object attributes in the JSON a model
//! reads and writes, how attribute values go back to atoms, which objects are
//! interchangeable, what the arms are, and which ground actions a step text names.
//!
//! A view is data (`state_view.json`, format `step-state-view/1`); `scenarios/blocks/`
//! holds the block world's. Its parts:
//!
//! * **`labels`**: how objects are named in texts (`"b2": "2"`, `"face": "lie on face"`);
//!   an object without one is named by its PDDL name.
//! * **`classes`**: groups of objects shown alike. A class has a PDDL `type` (its objects
//!   are the problem's objects of that type), a `key` template for its objects' JSON keys
//!   (`"block {?x}"`; `?x` is always the object itself), its `attributes`, and `cases`.
//!   A case is a conjunction of literals (`when`) with the attribute `values` it shows,
//!   as templates over its variables (`"location": "block {?y}"`), and the `atoms` it
//!   stands for when read back (by default the positive literals of `when`). Reading a
//!   state, an object gets the values of the **first** case whose `when` has a solution
//!   with `?x` bound to it, taking the solution with the earliest objects (declaration
//!   order), so a symmetric fact such as a span recorded in both orders reads back as one
//!   canonical text. Reading values, the first case whose templates all match gives the
//!   bindings, and its `atoms` are asserted. A class may be `hidden` (part of the state,
//!   not of the JSON the model sees: the arms' modes) or `interchangeable` (its objects
//!   may be permuted: the blocks).
//! * **`derived`**: rules for the atoms no attribute shows (which spots are free, how
//!   high a top face is, which block no arm is still at). A rule `{"atom": A, "when":
//!   [...], "unless": [[...], ...]}` makes `A` hold for every solution of `when` (head
//!   variables not bound by `when` range over their type) for which no `unless`
//!   conjunction has a solution. Rules with the same head predicate form one stratum,
//!   evaluated to a fixpoint (so `when` may recurse); strata run in the order their head
//!   predicates first appear, and `unless` may name only atoms of values or of earlier
//!   strata.
//! * **`arms`**: the arms in step order, with their names in step texts (`Left`) and the
//!   object each one is in the domain (if any: a one-arm domain may have none).
//! * **`actions`**: step texts (`"Pick block {?b}"`), each naming the action `schemas` it
//!   stands for, the parameter the arm binds (`arm`), and binding the text's variables to
//!   the schemas' parameters of the same names; every other parameter is free: its
//!   bindings are the assistance parameters. `noop: true` marks the action that does
//!   nothing (`Idle`).
//!
//! A **step** is one arm action per arm (`Left: X | Right: Y` for two or more arms; the
//! action alone for one). It applies when every arm has a ground action that applies and
//! the chosen actions do not interfere ([`World::apply_together`]); its outcomes are the
//! distinct next states over all such choices.
//!
//! **Distances.** `d` counts the visible (object, attribute) values that differ;
//! [`ViewGoal`] precomputes the goal under every permutation of the interchangeable
//! objects (renaming atoms, then reading the values back, so texts stay canonical), and
//! `d_T` is the minimum of `d` over them.

use std::collections::{BTreeMap, BTreeSet};

use serde::Deserialize;
use serde_json::Value;

use crate::error::{PddlError, short};
use crate::pattern::{self, Binding, Lit, PTerm, Part, Template, Vars, solve, tokens};
use crate::world::{ActionId, AtomId, Fact, FxMap, ObjectId, Refusal, State, World};

/// The format tag of a view file.
pub const VIEW_FORMAT: &str = "step-state-view/1";

/// Most permutations a goal may be precomputed under (8 interchangeable objects).
pub const MAX_PERMUTATIONS: usize = 40_320;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ViewFile {
    format: String,
    #[serde(default)]
    labels: BTreeMap<String, String>,
    classes: Vec<ClassFile>,
    #[serde(default)]
    derived: Vec<RuleFile>,
    arms: Vec<ArmFile>,
    #[serde(default)]
    actions: Vec<ActionFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ClassFile {
    name: String,
    #[serde(rename = "type")]
    ty: String,
    key: String,
    #[serde(default)]
    hidden: bool,
    #[serde(default)]
    interchangeable: bool,
    attributes: Vec<String>,
    cases: Vec<CaseFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CaseFile {
    when: Vec<String>,
    values: BTreeMap<String, String>,
    #[serde(default)]
    atoms: Option<Vec<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuleFile {
    atom: String,
    #[serde(default)]
    when: Vec<String>,
    #[serde(default)]
    unless: Vec<Vec<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmFile {
    name: String,
    #[serde(default)]
    object: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ActionFile {
    text: String,
    #[serde(default)]
    noop: bool,
    #[serde(default)]
    arm: Option<String>,
    #[serde(default)]
    schemas: Vec<String>,
}

/// One case of a class.
#[derive(Debug, Clone)]
struct Case {
    vars: Vars,
    when: Vec<Lit>,
    atoms: Vec<Lit>,
    values: Vec<Template>,
}

/// A class of objects shown alike.
#[derive(Debug, Clone)]
pub struct Class {
    /// Its name.
    pub name: String,
    /// Its attributes, in order.
    pub attributes: Vec<String>,
    /// Part of the state but not of the model's JSON?
    pub hidden: bool,
    /// May its objects be permuted (for `d_T`)?
    pub interchangeable: bool,
    /// Its objects, in declaration order.
    pub objects: Vec<ObjectId>,
    cases: Vec<Case>,
}

/// One object of a class, as the view shows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Slot {
    /// Index into [`StateView::classes`].
    pub class: usize,
    /// The object.
    pub object: ObjectId,
    /// Its JSON key (`block 2`).
    pub key: String,
    key_tokens: Vec<String>,
}

#[derive(Debug, Clone)]
struct Rule {
    vars: Vars,
    head: Lit,
    when: Vec<Lit>,
    unless: Vec<Vec<Lit>>,
    free: Vec<usize>,
}

/// An arm.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Arm {
    /// Its name in step texts.
    pub name: String,
    /// The domain object it is, if any.
    pub object: Option<ObjectId>,
}

/// A step text of the view.
#[derive(Debug, Clone)]
pub struct ActionText {
    /// The template as written (`Pick block {?b}`).
    pub text: String,
    /// Does nothing (`Idle`)?
    pub noop: bool,
    template: Template,
    vars: Vars,
}

/// What one arm does in a step: an action text of the view and its objects.
#[derive(
    Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
pub struct ArmStep {
    /// Index into [`StateView::actions`].
    pub action: usize,
    /// The objects of the text's variables, in their order.
    pub args: Vec<ObjectId>,
}

/// One arm action per arm, in the view's arm order.
#[derive(
    Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
pub struct Step {
    /// Per arm.
    pub arms: Vec<ArmStep>,
}

/// One way a step can go: the ground action each arm takes (`None`: a no-op), and the
/// next state.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcome {
    /// Per arm.
    pub actions: Vec<Option<ActionId>>,
    /// The state after the step.
    pub next: State,
}

/// Why a step does not apply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StepRefusal {
    /// No ground action stands for this arm's text at all (pruned by static atoms).
    NoAction {
        /// The arm.
        arm: usize,
    },
    /// No ground action for this arm's text applies; the closest one (fewest failing
    /// literals, earliest on ties) and its failing literals.
    Arm {
        /// The arm.
        arm: usize,
        /// The closest ground action.
        action: ActionId,
        /// Its failing literals (`true`: should hold).
        unmet: Vec<(AtomId, bool)>,
    },
    /// Each arm has an applicable action, but every combination interferes; the first.
    Interfere {
        /// The two arms.
        arms: (usize, usize),
        /// Their actions.
        actions: (ActionId, ActionId),
        /// The atom they interfere over.
        atom: AtomId,
    },
}

/// The attribute values of each slot (`None`: not given, for a goal of visible slots).
#[derive(
    Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
pub struct ViewState {
    /// Per slot of [`StateView::slots`], the values in its class's attribute order.
    pub values: Vec<Option<Vec<String>>>,
}

/// A state view loaded for one [`World`]: every method takes that world.
#[derive(Debug, Clone)]
pub struct StateView {
    /// The file it was read from.
    pub file: String,
    /// The classes.
    pub classes: Vec<Class>,
    /// Every object of every class, class by class.
    pub slots: Vec<Slot>,
    /// The arms, in step order.
    pub arms: Vec<Arm>,
    /// The step texts.
    pub actions: Vec<ActionText>,
    labels: Vec<String>,
    label_tokens: Vec<Vec<String>>,
    strata: Vec<Vec<Rule>>,
    index: FxMap<(usize, usize, Vec<ObjectId>), Candidates>,
}

/// The ground actions of one (action text, arm, objects), grouped by a trigger: each
/// action's precondition atom that the fewest of them share, so finding those that apply
/// tests one atom per group before any action.
#[derive(Debug, Clone, Default)]
struct Candidates {
    all: Vec<ActionId>,
    groups: Vec<(AtomId, Vec<ActionId>)>,
    free: Vec<ActionId>,
}

impl Candidates {
    fn build(world: &World, all: Vec<ActionId>) -> Candidates {
        let mut count: FxMap<AtomId, usize> = FxMap::default();
        for a in &all {
            for p in world.pre(*a) {
                *count.entry(*p).or_default() += 1;
            }
        }
        let mut groups: BTreeMap<AtomId, Vec<ActionId>> = BTreeMap::new();
        let mut free = Vec::new();
        for &a in &all {
            match world
                .pre(a)
                .iter()
                .min_by_key(|p| (count.get(p).copied().unwrap_or(0), **p))
            {
                Some(t) => groups.entry(*t).or_default().push(a),
                None => free.push(a),
            }
        }
        Candidates {
            all,
            groups: groups.into_iter().collect(),
            free,
        }
    }

    /// Those that apply in `s`, in id order.
    fn applicable(&self, world: &World, s: &State) -> Vec<ActionId> {
        let mut out: Vec<ActionId> = self
            .free
            .iter()
            .copied()
            .filter(|a| world.applies(s, *a))
            .collect();
        for (t, list) in &self.groups {
            if s.contains(*t) {
                out.extend(list.iter().copied().filter(|a| world.applies(s, *a)));
            }
        }
        out.sort_unstable();
        out
    }
}

fn view_err(file: &str, field: impl Into<String>, message: impl Into<String>) -> PddlError {
    PddlError::View {
        file: file.to_string(),
        field: field.into(),
        message: message.into(),
    }
}

impl StateView {
    /// Read a view file for `world`.
    pub fn load(path: &std::path::Path, world: &World) -> Result<StateView, PddlError> {
        StateView::parse(&PddlError::read(path)?, &path.display().to_string(), world)
    }

    /// Read a view from `text` for `world`; `file` names it in errors.
    pub fn parse(text: &str, file: &str, world: &World) -> Result<StateView, PddlError> {
        let f: ViewFile = serde_json::from_str(text).map_err(|e| PddlError::At {
            file: file.to_string(),
            line: e.line() as u32,
            column: e.column() as u32,
            message: e.to_string(),
        })?;
        if f.format != VIEW_FORMAT {
            return Err(view_err(
                file,
                "format",
                format!("`{}` is not `{VIEW_FORMAT}`", short(&f.format)),
            ));
        }
        let n = world.object_count();
        let mut labels: Vec<String> = (0..n)
            .map(|i| world.object_name(ObjectId(i as u32)).to_string())
            .collect();
        for (name, label) in &f.labels {
            let o = world.object(&name.to_lowercase()).ok_or_else(|| {
                view_err(
                    file,
                    format!("labels.{name}"),
                    "not an object of the problem",
                )
            })?;
            if tokens(label).is_empty() {
                return Err(view_err(
                    file,
                    format!("labels.{name}"),
                    "a label needs a letter or a digit",
                ));
            }
            if let Some(l) = labels.get_mut(o.0 as usize) {
                *l = label.clone();
            }
        }
        let label_tokens: Vec<Vec<String>> = labels.iter().map(|l| tokens(l)).collect();
        let mut view = StateView {
            file: file.to_string(),
            classes: Vec::new(),
            slots: Vec::new(),
            arms: Vec::new(),
            actions: Vec::new(),
            labels,
            label_tokens,
            strata: Vec::new(),
            index: FxMap::default(),
        };
        let mut label_types = BTreeSet::new();
        for (ci, c) in f.classes.iter().enumerate() {
            let class = view.read_class(world, c, &format!("classes[{ci}]"), &mut label_types)?;
            view.classes.push(class);
        }
        if view.classes.is_empty() {
            return Err(view_err(file, "classes", "a view needs at least one class"));
        }
        view.read_slots(&f)?;
        view.read_rules(world, &f.derived)?;
        for (ai, a) in f.arms.iter().enumerate() {
            let field = format!("arms[{ai}]");
            if tokens(&a.name).is_empty() || a.name.contains(['|', ':']) {
                return Err(view_err(
                    file,
                    field,
                    "an arm's name needs a letter or digit and no `|` or `:`",
                ));
            }
            if view.arms.iter().any(|x| tokens(&x.name) == tokens(&a.name)) {
                return Err(view_err(
                    file,
                    field,
                    format!("arm `{}` appears twice", short(&a.name)),
                ));
            }
            let object = match &a.object {
                Some(o) => Some(world.object(&o.to_lowercase()).ok_or_else(|| {
                    view_err(
                        file,
                        format!("{field}.object"),
                        format!("`{}` is not an object", short(o)),
                    )
                })?),
                None => None,
            };
            view.arms.push(Arm {
                name: a.name.clone(),
                object,
            });
        }
        if view.arms.is_empty() {
            return Err(view_err(file, "arms", "a view needs at least one arm"));
        }
        let mut raw: FxMap<(usize, usize, Vec<ObjectId>), Vec<ActionId>> = FxMap::default();
        view.read_actions(world, &f.actions, &mut label_types, &mut raw)?;
        view.index = raw
            .into_iter()
            .map(|(k, all)| (k, Candidates::build(world, all)))
            .collect();
        for ty in label_types {
            let mut seen: BTreeMap<&[String], ObjectId> = BTreeMap::new();
            for &o in world.objects_of_type(ty) {
                let t = view
                    .label_tokens
                    .get(o.0 as usize)
                    .map(Vec::as_slice)
                    .unwrap_or(&[]);
                if let Some(other) = seen.insert(t, o) {
                    return Err(view_err(
                        file,
                        "labels",
                        format!(
                            "`{}` and `{}` have the same label `{}`, so texts could not tell them apart",
                            world.object_name(other),
                            world.object_name(o),
                            view.label(o)
                        ),
                    ));
                }
            }
        }
        Ok(view)
    }

    fn read_class(
        &self,
        world: &World,
        c: &ClassFile,
        field: &str,
        label_types: &mut BTreeSet<usize>,
    ) -> Result<Class, PddlError> {
        let file = &self.file;
        let domain = world.domain();
        let ty = domain.type_named(&c.ty.to_lowercase()).ok_or_else(|| {
            view_err(
                file,
                format!("{field}.type"),
                format!("`{}` is not a type of the domain", short(&c.ty)),
            )
        })?;
        let objects = world.objects_of_type(ty).to_vec();
        if objects.is_empty() {
            return Err(view_err(
                file,
                format!("{field}.type"),
                format!("the problem has no object of type `{}`", c.ty),
            ));
        }
        if c.attributes.is_empty() {
            return Err(view_err(
                file,
                format!("{field}.attributes"),
                "a class needs at least one attribute",
            ));
        }
        let mut seen = BTreeSet::new();
        for a in &c.attributes {
            if !seen.insert(a) {
                return Err(view_err(
                    file,
                    format!("{field}.attributes"),
                    format!("`{}` appears twice", short(a)),
                ));
            }
        }
        let mut cases = Vec::new();
        for (ki, k) in c.cases.iter().enumerate() {
            let cf = format!("{field}.cases[{ki}]");
            let mut vars = Vars::default();
            let x = vars.index("?x");
            vars.narrow(domain, x, ty)
                .map_err(|m| view_err(file, &cf, m))?;
            let mut when = Vec::new();
            for (li, l) in k.when.iter().enumerate() {
                when.push(pattern::parse_lit(
                    world,
                    l,
                    file,
                    &format!("{cf}.when[{li}]"),
                    &mut vars,
                )?);
            }
            check_negations(&when, &[x]).map_err(|m| view_err(file, format!("{cf}.when"), m))?;
            let atoms = match &k.atoms {
                Some(list) => {
                    let mut out = Vec::new();
                    for (li, l) in list.iter().enumerate() {
                        let lit = pattern::parse_lit(
                            world,
                            l,
                            file,
                            &format!("{cf}.atoms[{li}]"),
                            &mut vars,
                        )?;
                        if !lit.positive {
                            return Err(view_err(
                                file,
                                format!("{cf}.atoms[{li}]"),
                                "atoms are asserted: no `not` here",
                            ));
                        }
                        out.push(lit);
                    }
                    out
                }
                None => when.iter().filter(|l| l.positive).cloned().collect(),
            };
            let mut values = Vec::new();
            for a in &c.attributes {
                let t = k.values.get(a).ok_or_else(|| {
                    view_err(
                        file,
                        format!("{cf}.values"),
                        format!("no value for attribute `{a}`"),
                    )
                })?;
                let tpl = Template::parse(t, &mut vars, false)
                    .map_err(|m| view_err(file, format!("{cf}.values.{a}"), m))?;
                values.push(tpl);
            }
            if let Some(extra) = k.values.keys().find(|v| !c.attributes.contains(v)) {
                return Err(view_err(
                    file,
                    format!("{cf}.values.{extra}"),
                    "not an attribute of the class",
                ));
            }
            // Reading values back must bind every variable of the atoms it asserts.
            let shown: BTreeSet<usize> = values.iter().flat_map(|t| t.vars()).chain([x]).collect();
            for lit in &atoms {
                for t in &lit.args {
                    if let PTerm::Var(v) = t
                        && !shown.contains(v)
                    {
                        return Err(view_err(
                            file,
                            format!("{cf}.atoms"),
                            format!(
                                "variable `{}` is in the atoms but in no value, so values cannot be read back",
                                vars.names.get(*v).map(String::as_str).unwrap_or("?")
                            ),
                        ));
                    }
                }
            }
            for v in values.iter().flat_map(|t| t.vars()) {
                if let Some(Some(t)) = vars.types.get(v) {
                    label_types.insert(*t);
                }
            }
            cases.push(Case {
                vars,
                when,
                atoms,
                values,
            });
        }
        if cases.is_empty() {
            return Err(view_err(
                file,
                format!("{field}.cases"),
                "a class needs at least one case",
            ));
        }
        Ok(Class {
            name: c.name.clone(),
            attributes: c.attributes.clone(),
            hidden: c.hidden,
            interchangeable: c.interchangeable,
            objects,
            cases,
        })
    }

    fn read_slots(&mut self, f: &ViewFile) -> Result<(), PddlError> {
        let mut keys: BTreeMap<Vec<String>, String> = BTreeMap::new();
        for (ci, (class, cf)) in self.classes.iter().zip(&f.classes).enumerate() {
            let mut vars = Vars::default();
            vars.index("?x");
            let key = Template::parse(&cf.key, &mut vars, false)
                .map_err(|m| view_err(&self.file, format!("classes[{ci}].key"), m))?;
            if !key.vars().any(|v| v == 0) {
                return Err(view_err(
                    &self.file,
                    format!("classes[{ci}].key"),
                    "a key must contain `{?x}`, the object",
                ));
            }
            for &o in &class.objects {
                let text = key.render(&vec![Some(o)], &|o| self.label(o));
                let toks = tokens(&text);
                if let Some(prev) = keys.insert(toks.clone(), text.clone()) {
                    return Err(view_err(
                        &self.file,
                        format!("classes[{ci}].key"),
                        format!("two objects have the key `{prev}`"),
                    ));
                }
                self.slots.push(Slot {
                    class: ci,
                    object: o,
                    key: text,
                    key_tokens: toks,
                });
            }
        }
        Ok(())
    }

    fn read_rules(&mut self, world: &World, rules: &[RuleFile]) -> Result<(), PddlError> {
        let file = self.file.clone();
        let mut order: Vec<usize> = Vec::new();
        let mut parsed: Vec<(usize, Rule)> = Vec::new();
        for (ri, r) in rules.iter().enumerate() {
            let field = format!("derived[{ri}]");
            let mut vars = Vars::default();
            let head =
                pattern::parse_lit(world, &r.atom, &file, &format!("{field}.atom"), &mut vars)?;
            if !head.positive {
                return Err(view_err(
                    &file,
                    format!("{field}.atom"),
                    "a rule derives an atom: no `not` here",
                ));
            }
            if !world.is_fluent(head.pred) {
                return Err(view_err(
                    &file,
                    format!("{field}.atom"),
                    "the predicate is static: the problem already decides it",
                ));
            }
            let mut when = Vec::new();
            for (li, l) in r.when.iter().enumerate() {
                when.push(pattern::parse_lit(
                    world,
                    l,
                    &file,
                    &format!("{field}.when[{li}]"),
                    &mut vars,
                )?);
            }
            check_negations(&when, &[]).map_err(|m| view_err(&file, format!("{field}.when"), m))?;
            let bound: BTreeSet<usize> = when
                .iter()
                .filter(|l| l.positive)
                .flat_map(lit_vars)
                .collect();
            let free: Vec<usize> = lit_vars(&head)
                .filter(|v| !bound.contains(v))
                .collect::<BTreeSet<_>>()
                .into_iter()
                .collect();
            let mut unless = Vec::new();
            for (ui, u) in r.unless.iter().enumerate() {
                let mut conj = Vec::new();
                for (li, l) in u.iter().enumerate() {
                    conj.push(pattern::parse_lit(
                        world,
                        l,
                        &file,
                        &format!("{field}.unless[{ui}][{li}]"),
                        &mut vars,
                    )?);
                }
                unless.push(conj);
            }
            if !order.contains(&head.pred) {
                order.push(head.pred);
            }
            let stratum = order.iter().position(|p| *p == head.pred).unwrap_or(0);
            parsed.push((
                stratum,
                Rule {
                    vars,
                    head,
                    when,
                    unless,
                    free,
                },
            ));
        }
        // A rule may read its own stratum (recursion) and earlier ones in `when`, earlier
        // ones only in `unless`.
        for (ri, (stratum, rule)) in parsed.iter().enumerate() {
            let later = |p: usize, same_ok: bool| {
                order
                    .iter()
                    .position(|q| *q == p)
                    .is_some_and(|s| s > *stratum || (!same_ok && s == *stratum))
            };
            if let Some(l) = rule.when.iter().find(|l| later(l.pred, l.positive)) {
                return Err(view_err(
                    &file,
                    format!("derived[{ri}].when"),
                    format!(
                        "`{}` is derived by a later rule (or negated in its own)",
                        pred_name(world, l.pred)
                    ),
                ));
            }
            if let Some(l) = rule.unless.iter().flatten().find(|l| later(l.pred, false)) {
                return Err(view_err(
                    &file,
                    format!("derived[{ri}].unless"),
                    format!(
                        "`{}` is derived by this rule's or a later stratum",
                        pred_name(world, l.pred)
                    ),
                ));
            }
        }
        self.strata = vec![Vec::new(); order.len()];
        for (s, r) in parsed {
            if let Some(list) = self.strata.get_mut(s) {
                list.push(r);
            }
        }
        Ok(())
    }

    fn read_actions(
        &mut self,
        world: &World,
        actions: &[ActionFile],
        label_types: &mut BTreeSet<usize>,
        index: &mut FxMap<(usize, usize, Vec<ObjectId>), Vec<ActionId>>,
    ) -> Result<(), PddlError> {
        let file = self.file.clone();
        let domain = world.domain();
        for (ei, a) in actions.iter().enumerate() {
            let field = format!("actions[{ei}]");
            let mut vars = Vars::default();
            let template = Template::parse(&a.text, &mut vars, true)
                .map_err(|m| view_err(&file, format!("{field}.text"), m))?;
            if template
                .parts
                .iter()
                .all(|p| matches!(p, Part::Text(_, t) if t.is_empty()))
                || a.text.contains(['|', ':'])
            {
                return Err(view_err(
                    &file,
                    format!("{field}.text"),
                    "a step text needs a word and no `|` or `:`",
                ));
            }
            if self
                .actions
                .iter()
                .any(|x| x.template.parts == template.parts)
            {
                return Err(view_err(
                    &file,
                    format!("{field}.text"),
                    format!("`{}` appears twice", short(&a.text)),
                ));
            }
            if a.noop
                && (!a.schemas.is_empty() || template.vars().next().is_some() || a.arm.is_some())
            {
                return Err(view_err(
                    &file,
                    &field,
                    "a noop has no schemas, arm or variables",
                ));
            }
            if !a.noop && a.schemas.is_empty() {
                return Err(view_err(
                    &file,
                    format!("{field}.schemas"),
                    "name at least one action schema (or set `noop`)",
                ));
            }
            let e = self.actions.len();
            for (si, sname) in a.schemas.iter().enumerate() {
                let sf = format!("{field}.schemas[{si}]");
                let schema = domain.action(&sname.to_lowercase()).ok_or_else(|| {
                    view_err(
                        &file,
                        &sf,
                        format!("`{}` is not an action of the domain", short(sname)),
                    )
                })?;
                let params = domain
                    .actions
                    .get(schema)
                    .map(|s| s.params.clone())
                    .unwrap_or_default();
                let pos = |name: &str| params.iter().position(|p| p.name == name);
                let mut key_pos = Vec::new();
                for (vi, v) in vars.names.clone().iter().enumerate() {
                    let p = pos(v).ok_or_else(|| {
                        view_err(&file, &sf, format!("`{v}` is not a parameter of `{sname}`"))
                    })?;
                    let ty = params.get(p).map(|q| q.ty).unwrap_or(0);
                    match vars.types.get(vi).copied().flatten() {
                        Some(t) if t != ty => {
                            return Err(view_err(
                                &file,
                                &sf,
                                format!(
                                    "`{v}` has another type in `{sname}` than in the schemas before"
                                ),
                            ));
                        }
                        _ => {
                            if let Some(slot) = vars.types.get_mut(vi) {
                                *slot = Some(ty);
                            }
                        }
                    }
                    key_pos.push(p);
                }
                let arm_pos = match &a.arm {
                    Some(name) => Some(pos(&name.to_lowercase()).ok_or_else(|| {
                        view_err(
                            &file,
                            &sf,
                            format!("`{name}` is not a parameter of `{sname}`"),
                        )
                    })?),
                    None => None,
                };
                for id in world.actions_of(schema) {
                    let Some(g) = world.action(id) else { continue };
                    let arms: Vec<usize> = match arm_pos {
                        Some(p) => {
                            let o = g.args.get(p).copied();
                            self.arms
                                .iter()
                                .position(|arm| arm.object.is_some() && arm.object == o)
                                .into_iter()
                                .collect()
                        }
                        None => (0..self.arms.len()).collect(),
                    };
                    let key: Vec<ObjectId> = key_pos
                        .iter()
                        .filter_map(|&p| g.args.get(p).copied())
                        .collect();
                    for arm in arms {
                        index.entry((e, arm, key.clone())).or_default().push(id);
                    }
                }
            }
            for t in vars.types.iter().flatten() {
                label_types.insert(*t);
            }
            self.actions.push(ActionText {
                text: a.text.clone(),
                noop: a.noop,
                template,
                vars,
            });
        }
        if !self.actions.iter().any(|a| a.noop) && self.arms.len() > 1 {
            return Err(view_err(
                &file,
                "actions",
                "with several arms, one action must be the `noop` an arm does while the other acts",
            ));
        }
        Ok(())
    }

    /// The label of an object.
    pub fn label(&self, o: ObjectId) -> String {
        self.labels.get(o.0 as usize).cloned().unwrap_or_default()
    }

    /// The slot of an object of a class.
    pub fn slot_of(&self, o: ObjectId) -> Option<usize> {
        self.slots.iter().position(|s| s.object == o)
    }

    /// The attribute values of every slot in state `s`.
    pub fn of_state(&self, world: &World, s: &State) -> Result<ViewState, PddlError> {
        let mut values = Vec::with_capacity(self.slots.len());
        for slot in &self.slots {
            values.push(Some(self.read_slot(world, s, slot)?));
        }
        Ok(ViewState { values })
    }

    fn read_slot(&self, world: &World, s: &State, slot: &Slot) -> Result<Vec<String>, PddlError> {
        let class = self.class(slot.class)?;
        for case in &class.cases {
            let mut b: Binding = vec![None; case.vars.names.len()];
            if let Some(x) = b.get_mut(0) {
                *x = Some(slot.object);
            }
            let mut found: Option<Binding> = None;
            solve(world, s, &case.when, &mut b, &mut |sol| {
                found = Some(sol.clone());
                false
            });
            if let Some(sol) = found {
                return Ok(case
                    .values
                    .iter()
                    .map(|t| t.render(&sol, &|o| self.label(o)))
                    .collect());
            }
        }
        Err(PddlError::BadState {
            field: slot.key.clone(),
            message: format!("no case of class `{}` holds in this state", class.name),
        })
    }

    fn class(&self, i: usize) -> Result<&Class, PddlError> {
        self.classes.get(i).ok_or_else(|| PddlError::BadState {
            field: format!("class {i}"),
            message: "no such class".into(),
        })
    }

    /// The case and binding that `values` of `slot` match (the first case that does).
    fn match_slot(
        &self,
        world: &World,
        slot: &Slot,
        values: &[String],
    ) -> Result<(usize, Binding), PddlError> {
        let class = self.class(slot.class)?;
        let input: Vec<Vec<String>> = values.iter().map(|v| tokens(v)).collect();
        for (ci, case) in class.cases.iter().enumerate() {
            let mut b: Binding = vec![None; case.vars.names.len()];
            if let Some(x) = b.get_mut(0) {
                *x = Some(slot.object);
            }
            let objs = |v: usize| {
                world.objects_of_type(case.vars.types.get(v).copied().flatten().unwrap_or(0))
            };
            let label = |o: ObjectId| {
                self.label_tokens
                    .get(o.0 as usize)
                    .map(Vec::as_slice)
                    .unwrap_or(&[])
            };
            if match_all(&case.values, &input, 0, &mut b, &objs, &label) {
                return Ok((ci, b));
            }
        }
        let shown: Vec<String> = class
            .attributes
            .iter()
            .zip(values)
            .map(|(a, v)| format!("{a} `{}`", short(v)))
            .collect();
        Err(PddlError::BadState {
            field: slot.key.clone(),
            message: format!(
                "{} matches no case of class `{}`",
                shown.join(", "),
                class.name
            ),
        })
    }

    /// The atoms that a slot's values assert.
    fn slot_atoms(
        &self,
        world: &World,
        slot: &Slot,
        values: &[String],
    ) -> Result<Vec<Fact>, PddlError> {
        let (ci, b) = self.match_slot(world, slot, values)?;
        let case = self
            .class(slot.class)?
            .cases
            .get(ci)
            .ok_or_else(|| PddlError::BadState {
                field: slot.key.clone(),
                message: "no such case".into(),
            })?;
        let mut out = Vec::new();
        for lit in &case.atoms {
            let f = pattern::fact(lit, &b).ok_or_else(|| PddlError::BadState {
                field: slot.key.clone(),
                message: "a variable of the case's atoms is unbound".into(),
            })?;
            if world.is_fluent(f.pred) {
                out.push(f);
            } else if !world.static_holds_fact(&f) {
                return Err(PddlError::BadState {
                    field: slot.key.clone(),
                    message: format!("{} does not hold in the problem", world.fact_text(&f)),
                });
            }
        }
        Ok(out)
    }

    fn intern(world: &World, field: &str, f: &Fact) -> Result<AtomId, PddlError> {
        world.atom(f).ok_or_else(|| PddlError::BadState {
            field: field.to_string(),
            message: format!(
                "{} is no atom of the grounded world (no action reads or changes it)",
                world.fact_text(f)
            ),
        })
    }

    /// The state the values stand for: every slot's case atoms, then the derived atoms.
    /// Every slot must be given; the values must read back as given (so, e.g., an arm
    /// cannot be free while a block is in its gripper).
    pub fn to_state(&self, world: &World, v: &ViewState) -> Result<State, PddlError> {
        let mut s = self.core_state(world, v, true)?;
        self.derive(world, &mut s)?;
        let back = self.of_state(world, &s)?;
        for ((slot, want), got) in self.slots.iter().zip(&v.values).zip(&back.values) {
            let (Some(want), Some(got)) = (want, got) else {
                continue;
            };
            let class = self.class(slot.class)?;
            for ((a, w), g) in class.attributes.iter().zip(want).zip(got) {
                if w != g && tokens(w) != tokens(g) {
                    return Err(PddlError::BadState {
                        field: format!("{}.{a}", slot.key),
                        message: format!(
                            "`{}` does not hold together with the other values (they make it `{}`)",
                            short(w),
                            short(g)
                        ),
                    });
                }
            }
        }
        Ok(s)
    }

    /// The case atoms of the given slots (all of them required if `all`), no derivation.
    fn core_state(&self, world: &World, v: &ViewState, all: bool) -> Result<State, PddlError> {
        let mut s = world.empty_state();
        for (slot, values) in self.slots.iter().zip(&v.values) {
            let Some(values) = values else {
                if all {
                    return Err(PddlError::BadState {
                        field: slot.key.clone(),
                        message: "missing".into(),
                    });
                }
                continue;
            };
            for f in self.slot_atoms(world, slot, values)? {
                s.insert(Self::intern(world, &slot.key, &f)?);
            }
        }
        Ok(s)
    }

    /// Add the derived atoms to `s`, stratum by stratum.
    pub fn derive(&self, world: &World, s: &mut State) -> Result<(), PddlError> {
        for stratum in &self.strata {
            // A stratum whose rules do not read its own predicate needs one pass.
            let recursive = stratum
                .iter()
                .any(|r| r.when.iter().any(|l| l.pred == r.head.pred));
            loop {
                let mut new: Vec<AtomId> = Vec::new();
                let mut error = None;
                for rule in stratum {
                    let mut b: Binding = vec![None; rule.vars.names.len()];
                    let snapshot = s.clone();
                    solve(world, &snapshot, &rule.when, &mut b, &mut |sol| {
                        let mut full = sol.clone();
                        if let Err(e) = self.heads(world, &snapshot, rule, &mut full, 0, &mut new) {
                            error = Some(e);
                            return false;
                        }
                        true
                    });
                    if let Some(e) = error.take() {
                        return Err(e);
                    }
                }
                let mut changed = false;
                for a in new {
                    if !s.contains(a) {
                        s.insert(a);
                        changed = true;
                    }
                }
                if !changed || !recursive {
                    break;
                }
            }
        }
        Ok(())
    }

    /// The heads of `rule` under `b`, ranging its free head variables over their types.
    fn heads(
        &self,
        world: &World,
        s: &State,
        rule: &Rule,
        b: &mut Binding,
        i: usize,
        out: &mut Vec<AtomId>,
    ) -> Result<(), PddlError> {
        if let Some(&v) = rule.free.get(i) {
            let ty = rule.vars.types.get(v).copied().flatten().unwrap_or(0);
            for &o in world.objects_of_type(ty) {
                if let Some(slot) = b.get_mut(v) {
                    *slot = Some(o);
                }
                self.heads(world, s, rule, b, i + 1, out)?;
            }
            if let Some(slot) = b.get_mut(v) {
                *slot = None;
            }
            return Ok(());
        }
        for conj in &rule.unless {
            let mut hit = false;
            let mut eb = b.clone();
            solve(world, s, conj, &mut eb, &mut |_| {
                hit = true;
                false
            });
            if hit {
                return Ok(());
            }
        }
        if let Some(f) = pattern::fact(&rule.head, b) {
            let a = Self::intern(world, "derived", &f)?;
            if !s.contains(a) {
                out.push(a);
            }
        }
        Ok(())
    }

    /// Read a JSON object keyed by slot keys into values. Hidden slots are required if
    /// `hidden`, else ignored; visible slots are required. Values are made canonical (read
    /// back through their case), so `Lie  On Face` becomes `lie on face`.
    pub fn read_json(
        &self,
        world: &World,
        json: &Value,
        hidden: bool,
    ) -> Result<ViewState, PddlError> {
        let bad = |field: String, message: String| PddlError::BadState { field, message };
        let obj = json.as_object().ok_or_else(|| {
            bad(
                "-".into(),
                "expected a JSON object keyed by the objects".into(),
            )
        })?;
        let mut values: Vec<Option<Vec<String>>> = vec![None; self.slots.len()];
        for (k, val) in obj {
            let i = match self.slots.iter().position(|s| s.key == *k) {
                Some(i) => Some(i),
                None => {
                    let kt = tokens(k);
                    self.slots.iter().position(|s| s.key_tokens == kt)
                }
            };
            let i = i.ok_or_else(|| {
                bad(
                    k.clone(),
                    format!(
                        "not an object (expected one of {})",
                        self.keys(true).join(", ")
                    ),
                )
            })?;
            let slot = self
                .slots
                .get(i)
                .ok_or_else(|| bad(k.clone(), "no slot".into()))?;
            let class = self.class(slot.class)?;
            if class.hidden && !hidden {
                continue;
            }
            let fields = val
                .as_object()
                .ok_or_else(|| bad(k.clone(), "expected an object of attributes".into()))?;
            let mut vs = Vec::new();
            for a in &class.attributes {
                let text = fields
                    .get(a)
                    .ok_or_else(|| bad(format!("{k}.{a}"), "missing".into()))?
                    .as_str()
                    .ok_or_else(|| bad(format!("{k}.{a}"), "expected a string".into()))?;
                vs.push(text.to_string());
            }
            if let Some(extra) = fields.keys().find(|f| !class.attributes.contains(f)) {
                return Err(bad(format!("{k}.{extra}"), "not an attribute".into()));
            }
            if let Some(slot_values) = values.get_mut(i) {
                if slot_values.is_some() {
                    return Err(bad(k.clone(), "given twice".into()));
                }
                *slot_values = Some(self.canonical(world, slot, &vs)?);
            }
        }
        for (slot, v) in self.slots.iter().zip(&values) {
            let is_hidden = self.classes.get(slot.class).is_some_and(|c| c.hidden);
            if v.is_none() && (!is_hidden || hidden) {
                return Err(bad(slot.key.clone(), "missing".into()));
            }
        }
        Ok(ViewState { values })
    }

    /// A slot's values as the view would show the atoms they assert.
    fn canonical(
        &self,
        world: &World,
        slot: &Slot,
        values: &[String],
    ) -> Result<Vec<String>, PddlError> {
        let mut s = world.empty_state();
        for f in self.slot_atoms(world, slot, values)? {
            s.insert(Self::intern(world, &slot.key, &f)?);
        }
        self.read_slot(world, &s, slot)
    }

    /// The slots' keys (visible ones only unless `hidden`).
    pub fn keys(&self, hidden: bool) -> Vec<String> {
        self.slots
            .iter()
            .filter(|s| hidden || !self.classes.get(s.class).is_some_and(|c| c.hidden))
            .map(|s| s.key.clone())
            .collect()
    }

    /// The values as a JSON object keyed by slot keys, in slot order (hidden slots only
    /// if `hidden`).
    pub fn to_json(&self, v: &ViewState, hidden: bool) -> Value {
        let mut map = serde_json::Map::new();
        for (slot, values) in self.slots.iter().zip(&v.values) {
            let Some(class) = self.classes.get(slot.class) else {
                continue;
            };
            let (Some(values), true) = (values, hidden || !class.hidden) else {
                continue;
            };
            let fields: serde_json::Map<String, Value> = class
                .attributes
                .iter()
                .zip(values)
                .map(|(a, x)| (a.clone(), Value::String(x.clone())))
                .collect();
            map.insert(slot.key.clone(), Value::Object(fields));
        }
        Value::Object(map)
    }

    /// `d`: how many visible (object, attribute) values differ; a slot missing on either
    /// side counts all its attributes.
    pub fn distance(&self, a: &ViewState, b: &ViewState) -> u32 {
        let mut d = 0;
        for ((slot, x), y) in self.slots.iter().zip(&a.values).zip(&b.values) {
            let Some(class) = self.classes.get(slot.class) else {
                continue;
            };
            if class.hidden {
                continue;
            }
            match (x, y) {
                (Some(x), Some(y)) => d += x.iter().zip(y).filter(|(p, q)| p != q).count() as u32,
                _ => d += class.attributes.len() as u32,
            }
        }
        d
    }

    /// Every value an attribute of a class can show: each case's values over every
    /// binding of its variables whose atoms exist in the world, read back canonically. The
    /// ingredient of a JSON Schema's `enum`.
    pub fn attribute_values(
        &self,
        world: &World,
        class: usize,
        attribute: &str,
    ) -> Result<Vec<String>, PddlError> {
        let c = self.class(class)?;
        let ai = c
            .attributes
            .iter()
            .position(|a| a == attribute)
            .ok_or_else(|| PddlError::BadState {
                field: attribute.to_string(),
                message: "not an attribute".into(),
            })?;
        let mut out = BTreeSet::new();
        for &o in &c.objects {
            let Some(slot) = self
                .slots
                .iter()
                .find(|s| s.object == o && s.class == class)
            else {
                continue;
            };
            for case in &c.cases {
                let vars: Vec<usize> = (1..case.vars.names.len()).collect();
                let mut b: Binding = vec![None; case.vars.names.len()];
                if let Some(x) = b.get_mut(0) {
                    *x = Some(o);
                }
                self.each_binding(world, case, &vars, &mut b, &mut |b| {
                    let mut s = world.empty_state();
                    for lit in &case.atoms {
                        match pattern::fact(lit, b) {
                            Some(f) if world.is_fluent(f.pred) => match world.atom(&f) {
                                Some(a) => s.insert(a),
                                None => return,
                            },
                            Some(f) if world.static_holds_fact(&f) => {}
                            _ => return,
                        }
                    }
                    if let Ok(vals) = self.read_slot(world, &s, slot)
                        && let Some(v) = vals.get(ai)
                    {
                        out.insert(v.clone());
                    }
                });
            }
        }
        Ok(out.into_iter().collect())
    }

    fn each_binding(
        &self,
        world: &World,
        case: &Case,
        vars: &[usize],
        b: &mut Binding,
        f: &mut dyn FnMut(&Binding),
    ) {
        let Some((&v, rest)) = vars.split_first() else {
            f(b);
            return;
        };
        let ty = case.vars.types.get(v).copied().flatten().unwrap_or(0);
        for &o in world.objects_of_type(ty) {
            if let Some(slot) = b.get_mut(v) {
                *slot = Some(o);
            }
            self.each_binding(world, case, rest, b, f);
        }
        if let Some(slot) = b.get_mut(v) {
            *slot = None;
        }
    }

    /// Read a step text: `Name: action | Name: action` with every arm once (any order),
    /// or, with one arm, the action alone.
    pub fn parse_step(&self, world: &World, text: &str) -> Result<Step, PddlError> {
        let bad = |m: String| PddlError::BadStep {
            text: text.to_string(),
            message: m,
        };
        let parts: Vec<&str> = text.split('|').collect();
        let mut arms: Vec<Option<ArmStep>> = vec![None; self.arms.len()];
        if self.arms.len() == 1 && parts.len() == 1 {
            let part = parts.first().copied().unwrap_or("");
            let action = match part.split_once(':') {
                Some((name, rest))
                    if self
                        .arms
                        .first()
                        .is_some_and(|a| tokens(&a.name) == tokens(name)) =>
                {
                    rest
                }
                _ => part,
            };
            let a = self.parse_arm_action(world, action).map_err(bad)?;
            return Ok(Step { arms: vec![a] });
        }
        if parts.len() != self.arms.len() {
            return Err(bad(format!(
                "expected {} parts `Name: action` separated by `|`, found {}",
                self.arms.len(),
                parts.len()
            )));
        }
        for part in parts {
            let (name, action) = part.split_once(':').ok_or_else(|| {
                bad(format!(
                    "expected `Name: action`, found `{}`",
                    short(part.trim())
                ))
            })?;
            let i = self
                .arms
                .iter()
                .position(|a| tokens(&a.name) == tokens(name))
                .ok_or_else(|| {
                    bad(format!(
                        "`{}` is not an arm (expected {})",
                        short(name.trim()),
                        self.arm_names()
                    ))
                })?;
            let a = self.parse_arm_action(world, action).map_err(bad)?;
            match arms.get_mut(i) {
                Some(slot @ None) => *slot = Some(a),
                _ => return Err(bad(format!("arm `{}` is given twice", name.trim()))),
            }
        }
        Ok(Step {
            arms: arms.into_iter().flatten().collect(),
        })
    }

    fn arm_names(&self) -> String {
        self.arms
            .iter()
            .map(|a| a.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Read one arm's action text.
    pub fn parse_arm_action(&self, world: &World, text: &str) -> Result<ArmStep, String> {
        let input = tokens(text);
        for (e, a) in self.actions.iter().enumerate() {
            let mut b: Binding = vec![None; a.vars.names.len()];
            let objs = |v: usize| {
                world.objects_of_type(a.vars.types.get(v).copied().flatten().unwrap_or(0))
            };
            let label = |o: ObjectId| {
                self.label_tokens
                    .get(o.0 as usize)
                    .map(Vec::as_slice)
                    .unwrap_or(&[])
            };
            let mut got = None;
            if a.template.matches(&input, &mut b, &objs, &label, &mut |b| {
                got = Some(b.clone());
                true
            }) && let Some(b) = got
            {
                return Ok(ArmStep {
                    action: e,
                    args: b.into_iter().flatten().collect(),
                });
            }
        }
        let known: Vec<&str> = self.actions.iter().map(|a| a.text.as_str()).collect();
        Err(format!(
            "`{}` is not an action (expected one of: {})",
            short(text.trim()),
            known.join(", ")
        ))
    }

    /// The step's text: `Left: Pick block 2 | Right: Idle`, or the action alone for one arm.
    pub fn step_text(&self, step: &Step) -> String {
        let texts: Vec<String> = step.arms.iter().map(|a| self.arm_action_text(a)).collect();
        if self.arms.len() == 1 {
            return texts.into_iter().next().unwrap_or_default();
        }
        self.arms
            .iter()
            .zip(texts)
            .map(|(arm, t)| format!("{}: {t}", arm.name))
            .collect::<Vec<_>>()
            .join(" | ")
    }

    /// One arm action's text.
    pub fn arm_action_text(&self, a: &ArmStep) -> String {
        let Some(at) = self.actions.get(a.action) else {
            return "?".into();
        };
        let b: Binding = a.args.iter().map(|o| Some(*o)).collect();
        at.template.render(&b, &|o| self.label(o))
    }

    /// Every (action text, arm, text objects) with the ground actions it stands for.
    pub fn index_entries(
        &self,
    ) -> impl Iterator<Item = ((usize, usize, &Vec<ObjectId>), &Vec<ActionId>)> {
        self.index
            .iter()
            .map(|((e, a, args), v)| ((*e, *a, args), &v.all))
    }

    /// The ground actions an arm's action text stands for (empty for a noop).
    pub fn candidates(&self, arm: usize, a: &ArmStep) -> &[ActionId] {
        self.index
            .get(&(a.action, arm, a.args.clone()))
            .map(|c| c.all.as_slice())
            .unwrap_or(&[])
    }

    fn is_noop(&self, a: &ArmStep) -> bool {
        self.actions.get(a.action).is_some_and(|x| x.noop)
    }

    /// Per arm, the ground actions of its text that apply in `s` (`[None]` for a noop),
    /// or why none does.
    fn options(
        &self,
        world: &World,
        s: &State,
        step: &Step,
    ) -> Result<Vec<Vec<Option<ActionId>>>, StepRefusal> {
        let mut out = Vec::with_capacity(step.arms.len());
        for (arm, a) in step.arms.iter().enumerate() {
            if self.is_noop(a) {
                out.push(vec![None]);
                continue;
            }
            let cands = self.candidates(arm, a);
            let ok: Vec<Option<ActionId>> = match self.index.get(&(a.action, arm, a.args.clone())) {
                Some(c) => c.applicable(world, s).into_iter().map(Some).collect(),
                None => Vec::new(),
            };
            if ok.is_empty() {
                let closest = cands
                    .iter()
                    .map(|g| (world.unmet(s, *g), *g))
                    .min_by_key(|(u, g)| (u.len(), *g));
                return Err(match closest {
                    Some((unmet, action)) => StepRefusal::Arm { arm, action, unmet },
                    None => StepRefusal::NoAction { arm },
                });
            }
            out.push(ok);
        }
        Ok(out)
    }

    /// Every distinct outcome of `step` in `s`, in the order of the arms' ground actions
    /// (the first choice reaching each next state is kept). Empty: the step does not apply.
    pub fn outcomes(&self, world: &World, s: &State, step: &Step) -> Vec<Outcome> {
        let Ok(options) = self.options(world, s, step) else {
            return Vec::new();
        };
        let mut out: Vec<Outcome> = Vec::new();
        let mut seen: BTreeSet<State> = BTreeSet::new();
        let mut choice: Vec<Option<ActionId>> = Vec::with_capacity(options.len());
        let mut visit = |choice: &[Option<ActionId>]| {
            let acts: Vec<ActionId> = choice.iter().flatten().copied().collect();
            if let Ok(next) = world.apply_together(s, &acts)
                && seen.insert(next.clone())
            {
                out.push(Outcome {
                    actions: choice.to_vec(),
                    next,
                });
            }
        };
        product(&options, &mut choice, &mut visit);
        out
    }

    /// Why `step` has no outcome in `s` (`None`: it has one).
    pub fn explain(&self, world: &World, s: &State, step: &Step) -> Option<StepRefusal> {
        let options = match self.options(world, s, step) {
            Ok(o) => o,
            Err(r) => return Some(r),
        };
        let mut first: Option<StepRefusal> = None;
        let mut applies = false;
        let mut choice = Vec::new();
        product(&options, &mut choice, &mut |choice| {
            if applies {
                return;
            }
            let acts: Vec<(usize, ActionId)> = choice
                .iter()
                .enumerate()
                .filter_map(|(i, a)| a.map(|a| (i, a)))
                .collect();
            for (k, &(i, a)) in acts.iter().enumerate() {
                for &(j, b) in acts.iter().skip(k + 1) {
                    if let Some(atom) = world.interference(a, b) {
                        first.get_or_insert(StepRefusal::Interfere {
                            arms: (i, j),
                            actions: (a, b),
                            atom,
                        });
                        return;
                    }
                }
            }
            applies = true;
        });
        if applies { None } else { first }
    }

    /// `s` after `step` with the given ground action per arm (`None` for a noop).
    pub fn apply(
        &self,
        world: &World,
        s: &State,
        step: &Step,
        actions: &[Option<ActionId>],
    ) -> Result<State, StepRefusal> {
        if actions.len() != step.arms.len() {
            return Err(StepRefusal::NoAction {
                arm: actions.len().min(step.arms.len()),
            });
        }
        for (arm, (a, g)) in step.arms.iter().zip(actions).enumerate() {
            let fits = match g {
                None => self.is_noop(a),
                Some(g) => self.candidates(arm, a).contains(g),
            };
            if !fits {
                return Err(StepRefusal::NoAction { arm });
            }
        }
        let acts: Vec<ActionId> = actions.iter().flatten().copied().collect();
        world.apply_together(s, &acts).map_err(|r| match r {
            Refusal::Unmet(action, unmet) => StepRefusal::Arm {
                arm: actions.iter().position(|g| *g == Some(action)).unwrap_or(0),
                action,
                unmet,
            },
            Refusal::Interfere(a, b, atom) => StepRefusal::Interfere {
                arms: (
                    actions.iter().position(|g| *g == Some(a)).unwrap_or(0),
                    actions.iter().position(|g| *g == Some(b)).unwrap_or(0),
                ),
                actions: (a, b),
                atom,
            },
        })
    }

    /// A refusal in words, naming the arm, its action and the atoms.
    pub fn describe(&self, world: &World, step: &Step, r: &StepRefusal) -> String {
        let arm = |i: usize| {
            let name = self.arms.get(i).map(|a| a.name.as_str()).unwrap_or("?");
            let text = step
                .arms
                .get(i)
                .map(|a| self.arm_action_text(a))
                .unwrap_or_default();
            format!("{name} arm, `{text}`")
        };
        match r {
            StepRefusal::NoAction { arm: i } => {
                format!("{}: no ground action of the domain stands for it", arm(*i))
            }
            StepRefusal::Arm {
                arm: i,
                action,
                unmet,
            } => {
                let lits: Vec<String> = unmet
                    .iter()
                    .map(|(a, want)| {
                        if *want {
                            world.atom_text(*a)
                        } else {
                            format!("(not {})", world.atom_text(*a))
                        }
                    })
                    .collect();
                format!(
                    "{}: {} needs {}",
                    arm(*i),
                    world.action_text(*action),
                    lits.join(" ")
                )
            }
            StepRefusal::Interfere {
                arms: (i, j),
                actions: (a, b),
                atom,
            } => format!(
                "{} and {}: {} and {} interfere over {}",
                arm(*i),
                arm(*j),
                world.action_text(*a),
                world.action_text(*b),
                world.atom_text(*atom)
            ),
        }
    }

    /// Precompute `d_T` to the goal given by `goal`'s visible values (hidden slots are
    /// ignored).
    pub fn goal(&self, world: &World, goal: &ViewState) -> Result<ViewGoal, PddlError> {
        let visible = ViewState {
            values: self
                .slots
                .iter()
                .zip(&goal.values)
                .map(|(s, v)| {
                    if self.classes.get(s.class).is_some_and(|c| c.hidden) {
                        None
                    } else {
                        v.clone()
                    }
                })
                .collect(),
        };
        let core = self.core_state(world, &visible, false)?;
        let perms = self.permutations()?;
        let mut relabeled: BTreeSet<ViewState> = BTreeSet::new();
        let mut list = Vec::new();
        let mut cores = Vec::new();
        for p in &perms {
            let renamed = rename(world, &core, p)?;
            let mut values = Vec::with_capacity(self.slots.len());
            for (slot, given) in self.slots.iter().zip(&visible.values) {
                values.push(match given {
                    Some(_) => Some(self.read_slot(world, &renamed, slot)?),
                    None => None,
                });
            }
            let v = ViewState { values };
            if relabeled.insert(v.clone()) {
                list.push(v);
                cores.push(renamed);
            }
        }
        Ok(ViewGoal {
            relabeled: list,
            cores,
        })
    }

    /// Every permutation of the objects of interchangeable classes (as object maps).
    fn permutations(&self) -> Result<Vec<Vec<ObjectId>>, PddlError> {
        let n = self
            .slots
            .iter()
            .map(|s| s.object.0 as usize + 1)
            .max()
            .unwrap_or(0);
        let identity: Vec<ObjectId> = (0..n as u32).map(ObjectId).collect();
        let mut perms = vec![identity];
        for c in self.classes.iter().filter(|c| c.interchangeable) {
            let mut next = Vec::new();
            let mut objs = c.objects.clone();
            let mut orders = Vec::new();
            permute(&mut objs, 0, &mut orders);
            if perms.len().saturating_mul(orders.len()) > MAX_PERMUTATIONS {
                return Err(PddlError::BadState {
                    field: c.name.clone(),
                    message: format!(
                        "more than {MAX_PERMUTATIONS} permutations of interchangeable objects"
                    ),
                });
            }
            for p in &perms {
                for order in &orders {
                    let mut q = p.clone();
                    for (from, to) in c.objects.iter().zip(order) {
                        if let Some(slot) = q.get_mut(from.0 as usize) {
                            *slot = *to;
                        }
                    }
                    next.push(q);
                }
            }
            perms = next;
        }
        Ok(perms)
    }
}

/// The goal of a task under every permutation of the interchangeable objects.
#[derive(Debug, Clone)]
pub struct ViewGoal {
    relabeled: Vec<ViewState>,
    cores: Vec<State>,
}

impl ViewGoal {
    /// `d_T`: the least `d` to any permutation of the goal.
    pub fn distance(&self, view: &StateView, s: &ViewState) -> u32 {
        let mut best = u32::MAX;
        for g in &self.relabeled {
            let d = view.distance(s, g);
            if d < best {
                best = d;
                if d == 0 {
                    break;
                }
            }
        }
        best
    }

    /// The distinct permuted goals (the goal as given first).
    pub fn relabelings(&self) -> &[ViewState] {
        &self.relabeled
    }

    /// For each permuted goal, the atoms its visible values assert.
    pub fn core_states(&self) -> &[State] {
        &self.cores
    }
}

/// Rename the objects of every atom of `s` by `p` (objects beyond `p` stay).
pub fn rename(world: &World, s: &State, p: &[ObjectId]) -> Result<State, PddlError> {
    let mut out = world.empty_state();
    for a in s.atoms() {
        let Some(f) = world.fact(a) else { continue };
        let g = Fact {
            pred: f.pred,
            args: f
                .args
                .iter()
                .map(|o| p.get(o.0 as usize).copied().unwrap_or(*o))
                .collect(),
        };
        let b = world.atom(&g).ok_or_else(|| PddlError::BadState {
            field: world.fact_text(f),
            message: format!(
                "the objects are declared interchangeable, but its renaming {} is no atom of the world",
                world.fact_text(&g)
            ),
        })?;
        out.insert(b);
    }
    Ok(out)
}

fn permute(v: &mut Vec<ObjectId>, k: usize, out: &mut Vec<Vec<ObjectId>>) {
    if k >= v.len() {
        out.push(v.clone());
        return;
    }
    for i in k..v.len() {
        v.swap(k, i);
        permute(v, k + 1, out);
        v.swap(k, i);
    }
}

fn product(
    options: &[Vec<Option<ActionId>>],
    choice: &mut Vec<Option<ActionId>>,
    f: &mut dyn FnMut(&[Option<ActionId>]),
) {
    let Some((first, rest)) = options.split_first() else {
        f(choice);
        return;
    };
    for a in first {
        choice.push(*a);
        product(rest, choice, f);
        choice.pop();
    }
}

fn match_all<'a>(
    templates: &[Template],
    inputs: &[Vec<String>],
    i: usize,
    b: &mut Binding,
    objs: &dyn Fn(usize) -> &'a [ObjectId],
    label: &dyn Fn(ObjectId) -> &'a [String],
) -> bool {
    let (Some(t), Some(input)) = (templates.get(i), inputs.get(i)) else {
        return i >= templates.len();
    };
    t.matches(input, b, objs, label, &mut |b| {
        match_all(templates, inputs, i + 1, b, objs, label)
    })
}

fn lit_vars(l: &Lit) -> impl Iterator<Item = usize> + '_ {
    l.args.iter().filter_map(|t| match t {
        PTerm::Var(v) => Some(*v),
        PTerm::Obj(_) => None,
    })
}

/// A negated literal may only test variables bound before it.
fn check_negations(lits: &[Lit], given: &[usize]) -> Result<(), String> {
    let mut bound: BTreeSet<usize> = given.iter().copied().collect();
    for (i, l) in lits.iter().enumerate() {
        if l.positive {
            bound.extend(lit_vars(l));
        } else if lit_vars(l).any(|v| !bound.contains(&v)) {
            return Err(format!(
                "literal {i} is negated, so its variables must be bound by literals before it"
            ));
        }
    }
    Ok(())
}

fn pred_name(world: &World, p: usize) -> String {
    world
        .domain()
        .predicates
        .get(p)
        .map(|x| x.name.clone())
        .unwrap_or_default()
}
