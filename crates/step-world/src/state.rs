//! The state of the workstation: five blocks and the two arms' modes.
//!
//! Its JSON form is the paper's structured state (SPEC §2.1): an object keyed `"block 1"` …
//! `"block 5"`, each with `location`, `orientation`, `top_face` and `specific_location`.
//! The arms' modes are not part of that JSON: a block in a gripper tells that the arm holds
//! it, but whether an arm has released a block and must still withdraw is known only from
//! the action history ([`Arms::after`]) or from a simulator record ([`StateRecord`]).
//!
//! A **compact text form** **\[ext\]** carries the same blocks in about a third of the
//! tokens, for prompts and answers where output length is time ([`State::to_compact`]):
//! one line per block, `N: location; orientation; top_face; specific_location`, with the
//! attribute texts of the JSON form, e.g. `2: blocks 1,3; lie on face; parallel; center`.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::action::{ArmAction, StepAction};
use crate::block::{
    BLOCK_COUNT, Base, BlockId, BlockState, Location, Orientation, Side, SpecificLocation, TopFace,
    normalise,
};
use crate::error::WorldError;
use crate::text::echo;

/// What an arm is doing between steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub enum ArmMode {
    /// Nothing in the gripper; may `Pick`.
    #[default]
    Free,
    /// Holding a block; may place it.
    Holding(BlockId),
    /// Has just placed a block at the structure and is still at it; must `Withdraw`.
    Released(BlockId),
}

impl fmt::Display for ArmMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ArmMode::Free => f.write_str("free"),
            ArmMode::Holding(b) => write!(f, "holding {b}"),
            ArmMode::Released(b) => write!(f, "released {b}"),
        }
    }
}

impl FromStr for ArmMode {
    type Err = WorldError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let n = normalise(s);
        let bad = || WorldError::BadAttribute {
            attribute: "arm mode",
            text: s.to_string(),
        };
        if n == "free" {
            return Ok(ArmMode::Free);
        }
        if let Some(b) = n.strip_prefix("holding ") {
            return Ok(ArmMode::Holding(b.parse().map_err(|_| bad())?));
        }
        if let Some(b) = n.strip_prefix("released ") {
            return Ok(ArmMode::Released(b.parse().map_err(|_| bad())?));
        }
        Err(bad())
    }
}

impl Serialize for ArmMode {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ArmMode {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(D::Error::custom)
    }
}

/// Both arms' modes.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
#[serde(deny_unknown_fields)]
pub struct Arms {
    /// The left arm.
    pub left: ArmMode,
    /// The right arm.
    pub right: ArmMode,
}

impl Arms {
    /// The mode of the arm on `side`.
    pub fn get(&self, side: Side) -> ArmMode {
        match side {
            Side::Left => self.left,
            Side::Right => self.right,
        }
    }

    /// Set the mode of the arm on `side`.
    pub fn set(&mut self, side: Side, mode: ArmMode) {
        match side {
            Side::Left => self.left = mode,
            Side::Right => self.right = mode,
        }
    }

    /// The modes after a history of steps from free arms, by the arm cycle alone
    /// (free → `Pick` → holding → place → released → `Withdraw` → free). Used to recover the
    /// modes that a JSON state cannot carry, e.g. for a state estimated by a model.
    pub fn after(history: &[StepAction]) -> Arms {
        let mut arms = Arms::default();
        for step in history {
            for side in Side::BOTH {
                let mode = match step.get(side) {
                    ArmAction::Idle => continue,
                    ArmAction::Pick(b) => ArmMode::Holding(b),
                    ArmAction::Withdraw => ArmMode::Free,
                    place => match place.block() {
                        Some(b) => ArmMode::Released(b),
                        None => continue,
                    },
                };
                arms.set(side, mode);
            }
        }
        arms
    }
}

/// The workstation: five blocks and both arms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct State {
    /// Block `i + 1` at position `i`.
    pub blocks: [BlockState; BLOCK_COUNT],
    /// The arms' modes (not part of the JSON form).
    pub arms: Arms,
}

impl State {
    /// The attributes of block `b`.
    pub fn block(&self, b: BlockId) -> &BlockState {
        // `BlockId` is always in 1..=5, so the index is in range.
        &self.blocks[b.index()]
    }

    /// Mutable attributes of block `b`.
    pub fn block_mut(&mut self, b: BlockId) -> &mut BlockState {
        &mut self.blocks[b.index()]
    }

    /// Blocks with their attributes, in block order.
    pub fn iter(&self) -> impl Iterator<Item = (BlockId, &BlockState)> {
        BlockId::ALL.iter().map(move |&b| (b, self.block(b)))
    }

    /// Arms as the JSON state implies them: an arm holding a block is `Holding`, others free.
    pub fn implied_arms(blocks: &[BlockState; BLOCK_COUNT]) -> Arms {
        let mut arms = Arms::default();
        for (i, bs) in blocks.iter().enumerate() {
            if let (Location::Gripper(side), Some(b)) = (bs.location, BlockId::from_index(i)) {
                arms.set(side, ArmMode::Holding(b));
            }
        }
        arms
    }

    /// A state from blocks alone, with the arms implied by the grippers.
    pub fn from_blocks(blocks: [BlockState; BLOCK_COUNT]) -> Self {
        State {
            arms: Self::implied_arms(&blocks),
            blocks,
        }
    }

    /// The same blocks with other arm modes.
    pub fn with_arms(mut self, arms: Arms) -> Self {
        self.arms = arms;
        self
    }

    /// Blocks resting on `b` (directly, alone or as part of a span), with their spots.
    pub fn resting_on(&self, b: BlockId) -> impl Iterator<Item = (BlockId, SpecificLocation)> + '_ {
        self.iter().filter_map(move |(x, bs)| match bs.location {
            Location::On(Base::One(y)) if y == b => Some((x, bs.specific_location)),
            Location::On(base @ Base::Two(..)) if base.contains(b) => {
                Some((x, SpecificLocation::Center))
            }
            _ => None,
        })
    }

    /// Height of the top face of `b` above the table, in half-widths; `None` for a held
    /// block, a support cycle, or a span over bases of different heights.
    pub fn top_height(&self, b: BlockId) -> Option<u8> {
        self.top_height_depth(b, 0)
    }

    fn top_height_depth(&self, b: BlockId, depth: usize) -> Option<u8> {
        if depth > BLOCK_COUNT {
            return None;
        }
        let bs = self.block(b);
        let bottom = match bs.location {
            Location::Table => 0,
            Location::Gripper(_) => return None,
            Location::On(Base::One(x)) => self.top_height_depth(x, depth + 1)?,
            Location::On(Base::Two(x, y)) => {
                let hx = self.top_height_depth(x, depth + 1)?;
                let hy = self.top_height_depth(y, depth + 1)?;
                if hx != hy {
                    return None;
                }
                hx
            }
        };
        Some(bottom + bs.orientation.height())
    }

    /// Support level of `b`: 0 on the table, 1 + the highest base level when on blocks.
    /// `None` when held or in a cycle.
    pub fn level(&self, b: BlockId) -> Option<usize> {
        self.level_depth(b, 0)
    }

    fn level_depth(&self, b: BlockId, depth: usize) -> Option<usize> {
        if depth > BLOCK_COUNT {
            return None;
        }
        match self.block(b).location {
            Location::Table => Some(0),
            Location::Gripper(_) => None,
            Location::On(base) => {
                let mut lvl = 0;
                for x in base.blocks() {
                    lvl = lvl.max(self.level_depth(x, depth + 1)? + 1);
                }
                Some(lvl)
            }
        }
    }

    /// Check that the state is physically possible: every attribute consistent with the
    /// location, no block on itself or in a cycle, spots free of collisions, standing bases
    /// offering only `center`, spans over lying-free equal-height bases, grippers holding at
    /// most one block, and arm modes that agree with the grippers.
    pub fn validate(&self) -> Result<(), WorldError> {
        let illegal = |block: BlockId, reason: String| WorldError::IllegalState { block, reason };
        let mut held: BTreeMap<Side, BlockId> = BTreeMap::new();
        for (b, bs) in self.iter() {
            match bs.location {
                Location::Gripper(side) => {
                    if bs.orientation != Orientation::Na
                        || bs.top_face != TopFace::Na
                        || bs.specific_location != SpecificLocation::Na
                    {
                        return Err(illegal(
                            b,
                            "a held block has NA for every other attribute".into(),
                        ));
                    }
                    if let Some(other) = held.insert(side, b) {
                        return Err(illegal(
                            b,
                            format!("the {side} gripper also holds block {other}"),
                        ));
                    }
                    if self.arms.get(side) != ArmMode::Holding(b) {
                        return Err(illegal(
                            b,
                            format!(
                                "in the {side} gripper but the {side} arm is {}",
                                self.arms.get(side)
                            ),
                        ));
                    }
                }
                Location::Table | Location::On(_) => {
                    if bs.orientation == Orientation::Na || bs.top_face == TopFace::Na {
                        return Err(illegal(
                            b,
                            "a placed block needs an orientation and a top face".into(),
                        ));
                    }
                }
            }
            match bs.location {
                Location::Table | Location::Gripper(_) => {
                    if bs.specific_location != SpecificLocation::Na {
                        return Err(illegal(
                            b,
                            "specific_location is NA unless on a block".into(),
                        ));
                    }
                }
                Location::On(base) => {
                    if base.contains(b) {
                        return Err(illegal(b, "rests on itself".into()));
                    }
                    if bs.specific_location == SpecificLocation::Na {
                        return Err(illegal(
                            b,
                            "on a block, specific_location must be left, right or center".into(),
                        ));
                    }
                    if matches!(base, Base::Two(..)) {
                        if bs.specific_location != SpecificLocation::Center {
                            return Err(illegal(
                                b,
                                "a span rests at the center of both bases".into(),
                            ));
                        }
                        if !bs.orientation.is_lying() {
                            return Err(illegal(
                                b,
                                "only a lying block can span two blocks".into(),
                            ));
                        }
                    }
                    for x in base.blocks() {
                        if matches!(self.block(x).location, Location::Gripper(_)) {
                            return Err(illegal(b, format!("rests on block {x}, which is held")));
                        }
                    }
                    if self.level(b).is_none() {
                        return Err(illegal(b, "its supports form a cycle".into()));
                    }
                    if self.top_height(b).is_none() {
                        return Err(illegal(b, "spans two blocks of different heights".into()));
                    }
                }
            }
        }
        for side in Side::BOTH {
            match self.arms.get(side) {
                ArmMode::Holding(b) if self.block(b).location != Location::Gripper(side) => {
                    return Err(illegal(
                        b,
                        format!("the {side} arm holds it but it is not in the {side} gripper"),
                    ));
                }
                ArmMode::Released(b) if matches!(self.block(b).location, Location::Gripper(_)) => {
                    return Err(illegal(
                        b,
                        format!("the {side} arm released it but it is held"),
                    ));
                }
                _ => {}
            }
        }
        // Spots on each base.
        for base in BlockId::ALL {
            let on: Vec<_> = self.resting_on(base).collect();
            let standing = self.block(base).orientation == Orientation::Stand;
            for (i, &(x, sx)) in on.iter().enumerate() {
                if standing && sx != SpecificLocation::Center {
                    return Err(illegal(
                        x,
                        format!("block {base} stands: its small top offers only center"),
                    ));
                }
                if !standing && sx != SpecificLocation::Center {
                    let xs = self.block(x);
                    let crossing = xs.top_face != self.block(base).top_face;
                    if xs.orientation.is_lying() && !crossing {
                        return Err(illegal(
                            x,
                            format!(
                                "a lying block at the {sx} of block {base} must cross it (other top face)"
                            ),
                        ));
                    }
                }
                for &(y, sy) in on.iter().skip(i + 1) {
                    if sx.conflicts(sy) {
                        return Err(illegal(
                            y,
                            format!("collides with block {x} on block {base}"),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

/// The blocks as the JSON object of SPEC §2.1, keyed `"block 1"`…`"block 5"`.
fn block_key(b: BlockId) -> String {
    format!("block {b}")
}

impl Serialize for State {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(BLOCK_COUNT))?;
        for (b, bs) in self.iter() {
            m.serialize_entry(&block_key(b), bs)?;
        }
        m.end()
    }
}

impl<'de> Deserialize<'de> for State {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw: BTreeMap<String, serde_json::Value> = BTreeMap::deserialize(d)?;
        let mut blocks: [Option<BlockState>; BLOCK_COUNT] = [None; BLOCK_COUNT];
        for (key, value) in raw {
            let n = normalise(&key);
            let id = n
                .strip_prefix("block ")
                .and_then(|x| x.parse::<BlockId>().ok())
                .ok_or_else(|| {
                    D::Error::custom(format!(
                        "unknown key `{}` (expected \"block 1\" … \"block 5\")",
                        echo(&key)
                    ))
                })?;
            let bs: BlockState = serde_json::from_value(value)
                .map_err(|e| D::Error::custom(format!("{}: {e}", block_key(id))))?;
            if let Some(slot) = blocks.get_mut(id.index())
                && slot.replace(bs).is_some()
            {
                return Err(D::Error::custom(format!("{} appears twice", block_key(id))));
            }
        }
        let mut out =
            [BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel); BLOCK_COUNT];
        for (i, slot) in blocks.iter().enumerate() {
            match (slot, out.get_mut(i)) {
                (Some(bs), Some(o)) => *o = *bs,
                _ => return Err(D::Error::custom(format!("missing \"block {}\"", i + 1))),
            }
        }
        Ok(State::from_blocks(out))
    }
}

/// A simulator's full record of a state: the JSON blocks plus the arms' modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateRecord {
    /// The blocks in the JSON form of SPEC §2.1.
    pub blocks: State,
    /// The arms' modes.
    pub arms: Arms,
}

impl From<State> for StateRecord {
    fn from(s: State) -> Self {
        StateRecord {
            blocks: s,
            arms: s.arms,
        }
    }
}

impl From<StateRecord> for State {
    fn from(r: StateRecord) -> Self {
        r.blocks.with_arms(r.arms)
    }
}

impl State {
    /// Parse the JSON form (blocks only; arms implied by the grippers). A leading
    /// byte-order mark is ignored.
    pub fn from_json(text: &str) -> Result<State, WorldError> {
        serde_json::from_str(step_io::strip_bom(text)).map_err(|e| WorldError::BadStateJson {
            message: e.to_string(),
        })
    }

    /// The JSON form, pretty-printed.
    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The compact text form (see the module docs): five lines, block 1 first.
    pub fn to_compact(&self) -> String {
        self.iter()
            .map(|(b, bs)| {
                format!(
                    "{b}: {}; {}; {}; {}",
                    bs.location, bs.orientation, bs.top_face, bs.specific_location
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Parses the compact text form (blocks only; arms implied by the grippers). Each
    /// non-blank line is `N: location; orientation; top_face; specific_location`, with an
    /// optional `block ` before `N`, blocks in any order, each exactly once; code-fence
    /// lines are skipped. An error names the line, the block and the field.
    pub fn from_compact(text: &str) -> Result<State, WorldError> {
        let bad = |line: usize, message: String| WorldError::BadStateText {
            message: format!("line {line}: {message}"),
        };
        let mut blocks: [Option<BlockState>; BLOCK_COUNT] = [None; BLOCK_COUNT];
        for (i, raw) in step_io::strip_bom(text).lines().enumerate() {
            let line = i + 1;
            let t = raw.trim();
            if t.is_empty() || t.starts_with("```") {
                continue;
            }
            let Some((head, rest)) = t.split_once(':') else {
                return Err(bad(
                    line,
                    format!(
                        "`{}` is not `N: location; orientation; top_face; specific_location`",
                        echo(t)
                    ),
                ));
            };
            let head = normalise(head);
            let id: BlockId = head
                .strip_prefix("block ")
                .unwrap_or(&head)
                .parse()
                .map_err(|e: WorldError| bad(line, e.to_string()))?;
            let fields: Vec<&str> = rest.split(';').map(str::trim).collect();
            let [loc, ori, top, spot] = fields.as_slice() else {
                return Err(bad(
                    line,
                    format!(
                        "block {id} has {} fields, expected 4 separated by `;` \
                         (location; orientation; top_face; specific_location)",
                        fields.len()
                    ),
                ));
            };
            let field = |e: WorldError| bad(line, format!("block {id}: {e}"));
            let bs = BlockState {
                location: loc.parse().map_err(field)?,
                orientation: ori.parse().map_err(field)?,
                top_face: top.parse().map_err(field)?,
                specific_location: spot.parse().map_err(field)?,
            };
            if let Some(slot) = blocks.get_mut(id.index())
                && slot.replace(bs).is_some()
            {
                return Err(bad(line, format!("block {id} appears twice")));
            }
        }
        let mut out =
            [BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel); BLOCK_COUNT];
        for (i, slot) in blocks.iter().enumerate() {
            match (slot, out.get_mut(i)) {
                (Some(bs), Some(o)) => *o = *bs,
                _ => {
                    return Err(WorldError::BadStateText {
                        message: format!("block {} is missing", i + 1),
                    });
                }
            }
        }
        Ok(State::from_blocks(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(n: u32) -> BlockId {
        BlockId::new(n).unwrap()
    }

    pub(crate) fn start() -> State {
        State::from_blocks([BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel); 5])
    }

    #[test]
    fn json_round_trip_and_form() {
        let mut s = start();
        *s.block_mut(b(2)) = BlockState {
            location: Location::On(Base::One(b(1))),
            orientation: Orientation::Stand,
            top_face: TopFace::Perpendicular,
            specific_location: SpecificLocation::Center,
        };
        let j = serde_json::to_value(s).unwrap();
        assert_eq!(j["block 2"]["location"], "block 1");
        assert_eq!(j["block 2"]["orientation"], "stand");
        assert_eq!(j["block 1"]["specific_location"], "NA");
        let back: State = serde_json::from_value(j).unwrap();
        assert_eq!(back, s);
        assert!(s.validate().is_ok());
    }

    #[test]
    fn compact_round_trip_form_and_errors() {
        let mut s = start();
        *s.block_mut(b(2)) = BlockState {
            location: Location::On(Base::span(b(1), b(3)).unwrap()),
            orientation: Orientation::LieOnFace,
            top_face: TopFace::Parallel,
            specific_location: SpecificLocation::Center,
        };
        *s.block_mut(b(4)) = BlockState::held(Side::Left);
        let s = State::from_blocks(s.blocks);
        let text = s.to_compact();
        assert_eq!(
            text.lines().nth(1),
            Some("2: blocks 1,3; lie on face; parallel; center")
        );
        assert_eq!(text.lines().nth(3), Some("4: left gripper; NA; NA; NA"));
        assert_eq!(State::from_compact(&text).unwrap(), s);
        // fenced, reordered, `block N:` prefix, surrounding blanks
        let mut lines: Vec<String> = text.lines().map(|l| format!("block {l}")).collect();
        lines.reverse();
        let fenced = format!("```\n\n{}\n```", lines.join("\n"));
        assert_eq!(State::from_compact(&fenced).unwrap(), s);

        let e = State::from_compact(
            &text.replace("1,3; lie on face; parallel", "1,3; lie on face; sideways"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 2") && e.contains("block 2") && e.contains("sideways"),
            "{e}"
        );
        let e =
            State::from_compact(&text.replace("4: left gripper; NA; NA; NA", "4: table; stand"))
                .unwrap_err()
                .to_string();
        assert!(e.contains("line 4") && e.contains("2 fields"), "{e}");
        let e = State::from_compact(&text.replace("5:", "3:"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 5") && e.contains("block 3 appears twice"),
            "{e}"
        );
        let first_four: Vec<&str> = text.lines().take(4).collect();
        let e = State::from_compact(&first_four.join("\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("block 5 is missing"), "{e}");
        let e = State::from_compact("1 table").unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
    }

    #[test]
    fn json_errors_name_the_field() {
        let mut j = serde_json::to_value(start()).unwrap();
        j["block 3"]["orientation"] = "sideways".into();
        let e = State::from_json(&j.to_string()).unwrap_err().to_string();
        assert!(e.contains("block 3") && e.contains("sideways"), "{e}");

        let mut j = serde_json::to_value(start()).unwrap();
        j.as_object_mut().unwrap().remove("block 5");
        let e = State::from_json(&j.to_string()).unwrap_err().to_string();
        assert!(e.contains("block 5"), "{e}");

        let mut j = serde_json::to_value(start()).unwrap();
        j["block 7"] = j["block 1"].clone();
        let e = State::from_json(&j.to_string()).unwrap_err().to_string();
        assert!(e.contains("block 7"), "{e}");
    }

    #[test]
    fn a_megabyte_value_is_echoed_short_and_the_field_still_named() {
        let big = "x".repeat(1 << 20);
        let mut j = serde_json::to_value(start()).unwrap();
        j["block 3"]["orientation"] = big.clone().into();
        let e = State::from_json(&j.to_string()).unwrap_err().to_string();
        assert!(e.len() < 500, "{} bytes", e.len());
        assert!(
            e.contains("block 3") && e.contains("orientation") && e.contains("xxx…"),
            "{e}"
        );
        // A whole block replaced by a string: serde's own message quotes it.
        let mut j = serde_json::to_value(start()).unwrap();
        j["block 2"] = big.clone().into();
        let e = State::from_json(&j.to_string()).unwrap_err().to_string();
        assert!(e.len() < 500 && e.contains("block 2"), "{e}");
        let mut j = serde_json::to_value(start()).unwrap();
        j[big.as_str()] = j["block 1"].clone();
        let e = State::from_json(&j.to_string()).unwrap_err().to_string();
        assert!(e.len() < 500 && e.contains("unknown key"), "{e}");
        let text = start()
            .to_compact()
            .replace("1: table; lie on face", &format!("1: table; {big}"));
        let e = State::from_compact(&text).unwrap_err().to_string();
        assert!(
            e.len() < 500 && e.contains("line 1") && e.contains("orientation"),
            "{e}"
        );
        let e = State::from_compact(&big).unwrap_err().to_string();
        assert!(e.len() < 500 && e.contains("line 1"), "{e}");
    }

    #[test]
    fn arms_follow_the_history() {
        let h: Vec<StepAction> = [
            "Left: Pick block 1 | Right: Pick block 2",
            "Left: Lie block 1 | Right: Idle",
        ]
        .iter()
        .map(|t| t.parse().unwrap())
        .collect();
        let a = Arms::after(&h);
        assert_eq!(a.left, ArmMode::Released(b(1)));
        assert_eq!(a.right, ArmMode::Holding(b(2)));
    }

    #[test]
    fn validate_rejects_impossible_states() {
        let mut s = start();
        *s.block_mut(b(2)) = BlockState {
            location: Location::On(Base::One(b(2))),
            orientation: Orientation::Stand,
            top_face: TopFace::Parallel,
            specific_location: SpecificLocation::Center,
        };
        assert!(s.validate().is_err());

        let mut s = start();
        s.block_mut(b(1)).orientation = Orientation::Stand;
        *s.block_mut(b(2)) = BlockState {
            location: Location::On(Base::One(b(1))),
            orientation: Orientation::Stand,
            top_face: TopFace::Parallel,
            specific_location: SpecificLocation::Left,
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("only center"), "{e}");
    }
}
