//! Blocks and the four attributes that describe one block (SPEC §2.1, Fig. 3 of the paper).
//!
//! Every attribute has exactly one text form, the one used in the JSON state, in prompts and
//! in docs. Parsing is tolerant of case and spacing (`"Lie  On Face"`), strict about
//! everything else, and an error always names the offending text.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::error::WorldError;

/// Number of blocks on the workstation.
pub const BLOCK_COUNT: usize = 5;

/// One of the five identical blocks, numbered `1..=5` as in the paper's images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct BlockId(u8);

impl BlockId {
    /// All five blocks in order.
    pub const ALL: [BlockId; BLOCK_COUNT] =
        [BlockId(1), BlockId(2), BlockId(3), BlockId(4), BlockId(5)];

    /// The block numbered `n`; anything outside `1..=5` is an error.
    pub fn new(n: u32) -> Result<Self, WorldError> {
        if (1..=BLOCK_COUNT as u32).contains(&n) {
            Ok(BlockId(n as u8))
        } else {
            Err(WorldError::BadBlock {
                text: n.to_string(),
            })
        }
    }

    /// The block at zero-based position `i` (`0..5`); `None` outside.
    pub fn from_index(i: usize) -> Option<Self> {
        Self::ALL.get(i).copied()
    }

    /// The block's number, `1..=5`.
    pub fn number(self) -> u8 {
        self.0
    }

    /// Zero-based position, `0..5`.
    pub fn index(self) -> usize {
        usize::from(self.0 - 1)
    }
}

impl fmt::Display for BlockId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl FromStr for BlockId {
    type Err = WorldError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        match t.parse::<u32>() {
            Ok(n) => BlockId::new(n),
            Err(_) => Err(WorldError::BadBlock {
                text: s.to_string(),
            }),
        }
    }
}

/// Which of the two arms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The arm at the left edge of the table, seen from the camera.
    Left,
    /// The arm at the right edge of the table, seen from the camera.
    Right,
}

impl Side {
    /// Both sides, left first.
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// The other arm.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    /// `"left"` or `"right"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

impl fmt::Display for Side {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a placed block rests on: one block, or two blocks it spans **\[ext\]**.
///
/// A span is stored with its two blocks in increasing order, so `blocks 2,1` and
/// `blocks 1,2` are the same location.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Base {
    /// Rests on one block.
    One(BlockId),
    /// Spans two different blocks (a lintel); the first is the lower number.
    Two(BlockId, BlockId),
}

impl Base {
    /// A span over `a` and `b` in canonical order; `None` if `a == b`.
    pub fn span(a: BlockId, b: BlockId) -> Option<Base> {
        match a.cmp(&b) {
            std::cmp::Ordering::Less => Some(Base::Two(a, b)),
            std::cmp::Ordering::Greater => Some(Base::Two(b, a)),
            std::cmp::Ordering::Equal => None,
        }
    }

    /// Does this base include block `b`?
    pub fn contains(self, b: BlockId) -> bool {
        match self {
            Base::One(x) => x == b,
            Base::Two(x, y) => x == b || y == b,
        }
    }

    /// The one or two blocks of the base.
    pub fn blocks(self) -> impl Iterator<Item = BlockId> {
        let (a, b) = match self {
            Base::One(x) => (x, None),
            Base::Two(x, y) => (x, Some(y)),
        };
        std::iter::once(a).chain(b)
    }

    /// The base with its blocks renamed by `f`, kept canonical.
    pub fn rename(self, f: impl Fn(BlockId) -> BlockId) -> Base {
        match self {
            Base::One(x) => Base::One(f(x)),
            Base::Two(x, y) => Base::span(f(x), f(y)).unwrap_or(Base::One(f(x))),
        }
    }
}

/// Where a block is (`location` in the JSON state).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Location {
    /// On the table (`table`).
    Table,
    /// On one or two blocks (`block N`, `blocks N,M`).
    On(Base),
    /// Held by an arm (`left gripper`, `right gripper`).
    Gripper(Side),
}

impl Location {
    /// Every location in a fixed order: table, `block 1..5`, the ten spans, both grippers.
    pub fn all() -> Vec<Location> {
        let mut v = vec![Location::Table];
        v.extend(BlockId::ALL.iter().map(|&b| Location::On(Base::One(b))));
        for (i, &a) in BlockId::ALL.iter().enumerate() {
            for &b in BlockId::ALL.iter().skip(i + 1) {
                v.push(Location::On(Base::Two(a, b)));
            }
        }
        v.push(Location::Gripper(Side::Left));
        v.push(Location::Gripper(Side::Right));
        v
    }

    /// The base this location rests on, if any.
    pub fn base(self) -> Option<Base> {
        match self {
            Location::On(b) => Some(b),
            _ => None,
        }
    }

    /// The location with block numbers renamed by `f`.
    pub fn rename(self, f: impl Fn(BlockId) -> BlockId) -> Location {
        match self {
            Location::On(b) => Location::On(b.rename(f)),
            other => other,
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Table => f.write_str("table"),
            Location::On(Base::One(b)) => write!(f, "block {b}"),
            Location::On(Base::Two(a, b)) => write!(f, "blocks {a},{b}"),
            Location::Gripper(s) => write!(f, "{s} gripper"),
        }
    }
}

/// Lower-case `s` and collapse runs of whitespace to one space.
pub(crate) fn normalise(s: &str) -> String {
    s.split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
        .to_ascii_lowercase()
}

impl FromStr for Location {
    type Err = WorldError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let n = normalise(s);
        let bad = || WorldError::BadAttribute {
            attribute: "location",
            text: s.to_string(),
        };
        match n.as_str() {
            "table" => return Ok(Location::Table),
            "left gripper" => return Ok(Location::Gripper(Side::Left)),
            "right gripper" => return Ok(Location::Gripper(Side::Right)),
            _ => {}
        }
        if let Some(rest) = n.strip_prefix("blocks ") {
            let mut parts = rest.split(',').map(str::trim);
            let (Some(a), Some(b), None) = (parts.next(), parts.next(), parts.next()) else {
                return Err(bad());
            };
            let a: BlockId = a.parse().map_err(|_| bad())?;
            let b: BlockId = b.parse().map_err(|_| bad())?;
            return Base::span(a, b).map(Location::On).ok_or_else(bad);
        }
        if let Some(rest) = n.strip_prefix("block ") {
            let b: BlockId = rest.parse().map_err(|_| bad())?;
            return Ok(Location::On(Base::One(b)));
        }
        Err(bad())
    }
}

/// Defines a fieldless attribute enum with its one text form per value.
macro_rules! text_enum {
    ($(#[$m:meta])* $name:ident, $attr:literal, { $($(#[$vm:meta])* $var:ident => $text:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
        pub enum $name { $($(#[$vm])* $var),+ }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$var),+];

            /// The value's text form.
            pub fn as_str(self) -> &'static str {
                match self { $($name::$var => $text),+ }
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $name {
            type Err = WorldError;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                let n = normalise(s);
                $(if n == normalise($text) { return Ok($name::$var); })+
                Err(WorldError::BadAttribute { attribute: $attr, text: s.to_string() })
            }
        }

        impl Serialize for $name {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.as_str())
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}

text_enum!(
    /// How a block is turned (`orientation`).
    Orientation, "orientation", {
        /// Long axis vertical.
        Stand => "stand",
        /// Largest face down.
        LieOnFace => "lie on face",
        /// Long narrow face down.
        LieOnSide => "lie on side",
        /// Held by a gripper.
        Na => "NA",
    }
);

text_enum!(
    /// Long side of the block's top face relative to the camera's image plane (`top_face`).
    TopFace, "top_face", {
        /// Long side parallel to the image plane (runs left–right in the image).
        Parallel => "parallel",
        /// Long side perpendicular to the image plane (points away from the camera).
        Perpendicular => "perpendicular",
        /// Held by a gripper.
        Na => "NA",
    }
);

text_enum!(
    /// Where on its base a block rests (`specific_location`).
    ///
    /// Along the base's long axis: for a base whose top face is `parallel`, `left` is the
    /// end on the image's left; for a `perpendicular` base, `left` is its far end and `right`
    /// its near end (the base turned a quarter clockwise seen from above).
    SpecificLocation, "specific_location", {
        /// The left end of the base's top face.
        Left => "left",
        /// The right end of the base's top face.
        Right => "right",
        /// The middle of the base's top face; takes the whole face.
        Center => "center",
        /// Not on a block.
        Na => "NA",
    }
);

impl Orientation {
    /// Height of a block in this orientation, in half-widths (length 6 : width 2 : height 1,
    /// the paper's planks of about 3 : 1 : 0.5). Held blocks have no height.
    pub fn height(self) -> u8 {
        match self {
            Orientation::Stand => 6,
            Orientation::LieOnSide => 2,
            Orientation::LieOnFace => 1,
            Orientation::Na => 0,
        }
    }

    /// Is the block lying (on its face or its side)?
    pub fn is_lying(self) -> bool {
        matches!(self, Orientation::LieOnFace | Orientation::LieOnSide)
    }
}

impl SpecificLocation {
    /// Do two blocks at these spots of the same base collide? `center` takes the whole top.
    pub fn conflicts(self, other: SpecificLocation) -> bool {
        use SpecificLocation::*;
        match (self, other) {
            (Na, _) | (_, Na) => false,
            (Center, _) | (_, Center) => true,
            (a, b) => a == b,
        }
    }

    /// The three spots on a block, left to right.
    pub const SPOTS: [SpecificLocation; 3] = [
        SpecificLocation::Left,
        SpecificLocation::Center,
        SpecificLocation::Right,
    ];
}

impl TopFace {
    /// The two real values (not `NA`).
    pub const BOTH: [TopFace; 2] = [TopFace::Parallel, TopFace::Perpendicular];
}

/// One block's four attributes: an entry `"block N": {...}` of the JSON state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlockState {
    /// Where the block is.
    #[serde(
        serialize_with = "ser_display",
        deserialize_with = "de_from_str::<_, Location>"
    )]
    pub location: Location,
    /// How it is turned.
    pub orientation: Orientation,
    /// Which way its top face's long side points.
    pub top_face: TopFace,
    /// Where on its base, when on a block.
    pub specific_location: SpecificLocation,
}

impl BlockState {
    /// A block held by the arm on `side`.
    pub fn held(side: Side) -> Self {
        BlockState {
            location: Location::Gripper(side),
            orientation: Orientation::Na,
            top_face: TopFace::Na,
            specific_location: SpecificLocation::Na,
        }
    }

    /// A block on the table.
    pub fn on_table(orientation: Orientation, top_face: TopFace) -> Self {
        BlockState {
            location: Location::Table,
            orientation,
            top_face,
            specific_location: SpecificLocation::Na,
        }
    }

    /// Number of the four attributes that differ (0..=4).
    pub fn distance(&self, other: &BlockState) -> u32 {
        u32::from(self.location != other.location)
            + u32::from(self.orientation != other.orientation)
            + u32::from(self.top_face != other.top_face)
            + u32::from(self.specific_location != other.specific_location)
    }

    /// A neutral block is held, or lying (on face or side) on the table: the start poses
    /// (SPEC §2.6).
    pub fn is_neutral(&self) -> bool {
        match self.location {
            Location::Gripper(_) => true,
            Location::Table => self.orientation.is_lying(),
            Location::On(_) => false,
        }
    }
}

fn ser_display<T: fmt::Display, S: Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

fn de_from_str<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: FromStr,
    T::Err: fmt::Display,
{
    let s = String::deserialize(d)?;
    s.parse().map_err(serde::de::Error::custom)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_ids_outside_one_to_five_are_errors() {
        assert!(BlockId::new(0).is_err());
        assert!(BlockId::new(6).is_err());
        assert_eq!(BlockId::new(5).map(BlockId::number).ok(), Some(5));
        assert!("7".parse::<BlockId>().is_err());
        assert!("x".parse::<BlockId>().is_err());
    }

    #[test]
    fn every_location_round_trips_through_text() {
        let all = Location::all();
        assert_eq!(all.len(), 18);
        for l in all {
            assert_eq!(l.to_string().parse::<Location>().ok(), Some(l), "{l}");
        }
    }

    #[test]
    fn location_parsing_is_tolerant_of_case_and_spacing_only() {
        assert_eq!(
            " Blocks 2 ,1 ".parse::<Location>().ok(),
            Some(Location::On(Base::Two(BlockId(1), BlockId(2))))
        );
        assert_eq!(
            "LEFT   Gripper".parse::<Location>().ok(),
            Some(Location::Gripper(Side::Left))
        );
        for bad in [
            "block 7",
            "blocks 1,1",
            "blocks 1",
            "on block 2",
            "shelf",
            "block",
        ] {
            let e = bad.parse::<Location>().unwrap_err();
            assert!(e.to_string().contains(bad), "{e}");
        }
    }

    #[test]
    fn attribute_text_forms() {
        assert_eq!(
            "Lie  On Face".parse::<Orientation>().ok(),
            Some(Orientation::LieOnFace)
        );
        assert_eq!("na".parse::<TopFace>().ok(), Some(TopFace::Na));
        assert!("lying".parse::<Orientation>().is_err());
        assert!("middle".parse::<SpecificLocation>().is_err());
    }

    #[test]
    fn spot_conflicts() {
        use SpecificLocation::*;
        assert!(Center.conflicts(Left));
        assert!(Left.conflicts(Left));
        assert!(!Left.conflicts(Right));
        assert!(!Na.conflicts(Center));
    }
}
