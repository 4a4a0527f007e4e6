//! Actions: the nine per-arm actions of the paper and the two-arm step.
//!
//! Arm actions have exactly the paper's texts: `Pick block 3`, `Stand block 1`,
//! `Lie block 2`, `Side-lie block 4`, `Stand-on-block block 5`, `Lie-on-block block 1`,
//! `Side-lie-on-block block 2`, `Idle`, `Withdraw`. Parsing ignores case and extra spaces
//! and nothing else.
//!
//! A step is written `Left: <action> | Right: <action>`, e.g.
//! `Left: Pick block 2 | Right: Idle`. The paper's tuple form `<Pick block 2, Idle>` is
//! also read (left first); the step is always printed in the first form.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::block::{BlockId, Orientation, Side, normalise};
use crate::error::WorldError;

/// One arm's action (the paper's nine verb–noun actions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ArmAction {
    /// Grasp block N.
    Pick(BlockId),
    /// Place the held block N standing on the table.
    Stand(BlockId),
    /// Place the held block N lying on its face on the table.
    Lie(BlockId),
    /// Place the held block N lying on its side on the table.
    SideLie(BlockId),
    /// Place the held block N standing on a block.
    StandOnBlock(BlockId),
    /// Place the held block N lying on its face on a block (or across two).
    LieOnBlock(BlockId),
    /// Place the held block N lying on its side on a block (or across two).
    SideLieOnBlock(BlockId),
    /// Do nothing this step.
    Idle,
    /// Move the gripper away from the block it just released.
    Withdraw,
}

/// Where a place action puts its block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlaceTarget {
    /// On the table.
    Table,
    /// On one block, or across two.
    OnBlock,
}

/// A verb and the action it makes for a block.
type Verb = (&'static str, fn(BlockId) -> ArmAction);

const VERBS: [Verb; 7] = [
    ("Pick", ArmAction::Pick),
    ("Stand", ArmAction::Stand),
    ("Lie", ArmAction::Lie),
    ("Side-lie", ArmAction::SideLie),
    ("Stand-on-block", ArmAction::StandOnBlock),
    ("Lie-on-block", ArmAction::LieOnBlock),
    ("Side-lie-on-block", ArmAction::SideLieOnBlock),
];

impl ArmAction {
    /// The block the action names, if any.
    pub fn block(self) -> Option<BlockId> {
        use ArmAction::*;
        match self {
            Pick(b) | Stand(b) | Lie(b) | SideLie(b) | StandOnBlock(b) | LieOnBlock(b)
            | SideLieOnBlock(b) => Some(b),
            Idle | Withdraw => None,
        }
    }

    /// For a place action: the orientation it gives the block and where it puts it.
    pub fn placement(self) -> Option<(BlockId, Orientation, PlaceTarget)> {
        use ArmAction::*;
        use Orientation as O;
        match self {
            Stand(b) => Some((b, O::Stand, PlaceTarget::Table)),
            Lie(b) => Some((b, O::LieOnFace, PlaceTarget::Table)),
            SideLie(b) => Some((b, O::LieOnSide, PlaceTarget::Table)),
            StandOnBlock(b) => Some((b, O::Stand, PlaceTarget::OnBlock)),
            LieOnBlock(b) => Some((b, O::LieOnFace, PlaceTarget::OnBlock)),
            SideLieOnBlock(b) => Some((b, O::LieOnSide, PlaceTarget::OnBlock)),
            Pick(_) | Idle | Withdraw => None,
        }
    }

    /// The six place actions for block `b`: table placements first, then on-block ones.
    pub fn placements(b: BlockId) -> [ArmAction; 6] {
        use ArmAction::*;
        [
            Stand(b),
            Lie(b),
            SideLie(b),
            StandOnBlock(b),
            LieOnBlock(b),
            SideLieOnBlock(b),
        ]
    }

    /// Is this anything but `Idle`?
    pub fn is_active(self) -> bool {
        self != ArmAction::Idle
    }

    /// The verb as the paper writes it.
    pub fn verb(self) -> &'static str {
        use ArmAction::*;
        match self {
            Pick(_) => "Pick",
            Stand(_) => "Stand",
            Lie(_) => "Lie",
            SideLie(_) => "Side-lie",
            StandOnBlock(_) => "Stand-on-block",
            LieOnBlock(_) => "Lie-on-block",
            SideLieOnBlock(_) => "Side-lie-on-block",
            Idle => "Idle",
            Withdraw => "Withdraw",
        }
    }

    /// Every arm action, for enumeration: the seven block actions for each block, then
    /// `Idle` and `Withdraw`.
    pub fn all() -> Vec<ArmAction> {
        let mut v: Vec<ArmAction> = VERBS
            .iter()
            .flat_map(|(_, f)| BlockId::ALL.iter().map(move |&b| f(b)))
            .collect();
        v.push(ArmAction::Idle);
        v.push(ArmAction::Withdraw);
        v
    }
}

impl fmt::Display for ArmAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.block() {
            Some(b) => write!(f, "{} block {b}", self.verb()),
            None => f.write_str(self.verb()),
        }
    }
}

impl FromStr for ArmAction {
    type Err = WorldError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let n = normalise(s);
        let bad = || WorldError::BadAction {
            text: s.to_string(),
        };
        match n.as_str() {
            "idle" => return Ok(ArmAction::Idle),
            "withdraw" => return Ok(ArmAction::Withdraw),
            _ => {}
        }
        let (verb, rest) = n.split_once(' ').ok_or_else(bad)?;
        let number = rest.strip_prefix("block ").ok_or_else(bad)?;
        let b: BlockId = number.parse().map_err(|_| bad())?;
        VERBS
            .iter()
            .find(|(v, _)| v.eq_ignore_ascii_case(verb))
            .map(|(_, f)| f(b))
            .ok_or_else(bad)
    }
}

/// One step: what the left and the right arm do at the same time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct StepAction {
    /// The left arm's action.
    pub left: ArmAction,
    /// The right arm's action.
    pub right: ArmAction,
}

impl StepAction {
    /// Both arms idle.
    pub const IDLE: StepAction = StepAction {
        left: ArmAction::Idle,
        right: ArmAction::Idle,
    };

    /// A step from its two arm actions.
    pub fn new(left: ArmAction, right: ArmAction) -> Self {
        StepAction { left, right }
    }

    /// The action of the arm on `side`.
    pub fn get(&self, side: Side) -> ArmAction {
        match side {
            Side::Left => self.left,
            Side::Right => self.right,
        }
    }

    /// Number of arms not idle (0..=2).
    pub fn active_arms(&self) -> u32 {
        u32::from(self.left.is_active()) + u32::from(self.right.is_active())
    }

    /// Parse one step per non-empty line; `#` starts a comment line. A leading
    /// byte-order mark is ignored. Errors name the line.
    pub fn parse_lines(text: &str) -> Result<Vec<StepAction>, WorldError> {
        let mut out = Vec::new();
        for (i, line) in step_io::strip_bom(text).lines().enumerate() {
            let t = line.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            let step = t.parse().map_err(|e: WorldError| WorldError::AtLine {
                line: i + 1,
                error: Box::new(e),
            })?;
            out.push(step);
        }
        Ok(out)
    }
}

impl fmt::Display for StepAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Left: {} | Right: {}", self.left, self.right)
    }
}

impl FromStr for StepAction {
    type Err = WorldError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || WorldError::BadStep {
            text: s.to_string(),
        };
        let t = s.trim();
        if let Some(inner) = t.strip_prefix('<').and_then(|x| x.strip_suffix('>')) {
            let (l, r) = inner.split_once(',').ok_or_else(bad)?;
            return Ok(StepAction::new(l.trim().parse()?, r.trim().parse()?));
        }
        let (l, r) = t.split_once('|').ok_or_else(bad)?;
        let arm = |part: &str, side: &str| -> Result<ArmAction, WorldError> {
            let (name, action) = part.split_once(':').ok_or_else(bad)?;
            if normalise(name) != side {
                return Err(bad());
            }
            action.trim().parse()
        };
        Ok(StepAction::new(arm(l, "left")?, arm(r, "right")?))
    }
}

macro_rules! serde_via_text {
    ($t:ty) => {
        impl Serialize for $t {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_str(self)
            }
        }
        impl<'de> Deserialize<'de> for $t {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}
serde_via_text!(ArmAction);
serde_via_text!(StepAction);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_megabyte_step_is_echoed_short() {
        let big = "Pick block 1".repeat(100_000);
        let e = format!("Left: {big} | Right: Idle\n")
            .parse::<StepAction>()
            .unwrap_err()
            .to_string();
        assert!(e.len() < 300 && e.contains("not an arm action"), "{e}");
        let e = StepAction::parse_lines(&format!("Left: Idle | Right: Idle\n{big}"))
            .unwrap_err()
            .to_string();
        assert!(
            e.len() < 300 && e.starts_with("line 2: ") && e.contains("…"),
            "{e}"
        );
        let e = format!("block {big}")
            .parse::<crate::BlockId>()
            .unwrap_err();
        assert!(e.to_string().len() < 300, "{e}");
    }

    #[test]
    fn every_arm_action_round_trips() {
        let all = ArmAction::all();
        assert_eq!(all.len(), 7 * 5 + 2);
        for a in all {
            assert_eq!(a.to_string().parse::<ArmAction>().ok(), Some(a), "{a}");
        }
    }

    #[test]
    fn paper_texts_exactly() {
        let b2 = BlockId::new(2).unwrap();
        assert_eq!(
            ArmAction::SideLieOnBlock(b2).to_string(),
            "Side-lie-on-block block 2"
        );
        assert_eq!(
            ArmAction::Pick(BlockId::new(3).unwrap()).to_string(),
            "Pick block 3"
        );
        assert_eq!(ArmAction::Withdraw.to_string(), "Withdraw");
        assert_eq!(
            "  side-LIE-on-block   Block 2 ".parse::<ArmAction>().ok(),
            Some(ArmAction::SideLieOnBlock(b2))
        );
    }

    #[test]
    fn strict_about_everything_but_case_and_spacing() {
        for bad in [
            "Pick block 7",
            "Pick 3",
            "Grab block 3",
            "Pick block",
            "Pick block 3 now",
            "Side lie block 2",
            "",
        ] {
            let e = bad.parse::<ArmAction>().unwrap_err();
            assert!(e.to_string().contains(bad), "{e}");
        }
    }

    #[test]
    fn step_forms() {
        let s: StepAction = "Left: Pick block 2 | Right: Idle".parse().unwrap();
        assert_eq!(s.to_string(), "Left: Pick block 2 | Right: Idle");
        let t: StepAction = "<Pick block 2, Idle>".parse().unwrap();
        assert_eq!(s, t);
        let u: StepAction = "left : pick block 2|right:idle".parse().unwrap();
        assert_eq!(s, u);
        for bad in [
            "Right: Idle | Left: Pick block 2",
            "Pick block 2 | Idle",
            "Left: Pick block 2",
            "<Pick block 2>",
        ] {
            assert!(bad.parse::<StepAction>().is_err(), "{bad}");
        }
    }

    #[test]
    fn lines_name_the_bad_line() {
        let e = StepAction::parse_lines("Left: Idle | Right: Idle\n\nLeft: Jump | Right: Idle\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("Jump"), "{e}");
    }
}
