//! # Geometry: where the five planks physically are
//!
//! The abstract state of SPEC §2.1 says *what rests on what*; the renderer and the
//! simulated operators also need *where*. This module holds the exact geometric layer and
//! the two translations between it and the abstract state:
//!
//! * [`to_abstract`] reads a [`Layout`] (one [`Pose`] per block) and derives every
//!   attribute exactly, from contacts and angles, never from bookkeeping;
//! * [`canonical_layout`] builds a deterministic layout for any (geometrically possible)
//!   abstract state, e.g. a state predicted by a model, so that it can be drawn;
//! * [`random_start`] and [`after_step`] are what a simulated operator uses: a random flat
//!   start, then one layout per step where untouched blocks stay exactly where they were.
//!
//! ## Units and axes
//!
//! A block is a plank of length [`BLOCK_LENGTH`] = 3, width [`BLOCK_WIDTH`] = 1 and height
//! [`BLOCK_HEIGHT`] = 0.5 world units (the paper's 3 : 1 : 0.5 planks, and the half-width
//! heights of `step_world`: stand 6, side 2, face 1 half-widths). World axes: `x` to the
//! right as the camera sees it, `y` away from the camera, `z` up; the table top is `z = 0`,
//! [`TABLE`] is 14 × 9 centred at the origin, and the two arm bases stand at its left and
//! right edges (`x = ∓7`, see [`arm_base`]).
//!
//! ## Pose conventions
//!
//! A [`Pose`] is the centre of the block's footprint (`x`, `y`), the height of its bottom
//! (`z`), its `yaw` and which face is down ([`DownFace`]). In the block's own frame the top
//! face's long side runs along the yaw direction: `yaw = 0` puts it along `x`. The top face
//! is `parallel` when that long side is within 45° of `x` (exactly 45° counts as parallel),
//! `perpendicular` otherwise. Blocks are symmetric, so yaws are kept in `[-π/2, π/2)`.
//!
//! A block rests on every non-held block whose top is at its bottom height (within
//! 10⁻³) and whose footprint overlaps its own with positive area: one such block gives
//! `block N`, two give the span `blocks N,M`, none (above the table) is an error. Its
//! `specific_location` is the offset of its centre along the base's long axis, measured
//! towards the base's *right* end: for a `parallel` base the end on the image's right
//! (`+x`), for a `perpendicular` base its near end (`-y`) — the convention documented on
//! `step_world::SpecificLocation`. An offset within ±0.5 is `center`; the left and right
//! spots sit at ∓1. A span always reads `center`. Held blocks are decided by the arms'
//! modes; their pose is only where they are drawn ([`held_pose`]).
//!
//! Some abstractly legal states have no layout: a span whose two bases are already fixed
//! relative to each other (e.g. both on one lying block) in a direction its `top_face`
//! contradicts, or upper blocks of one structure that would have to interpenetrate.
//! [`canonical_layout`] and [`after_step`] then return [`GeometryError::NoLayout`] naming
//! the block.

use std::f32::consts::{FRAC_PI_2, PI};

use serde::{Deserialize, Serialize, Serializer};
use step_world::block::BLOCK_COUNT;
use step_world::{
    ArmMode, Arms, Base, BlockId, BlockState, Location, Orientation, Side, SpecificLocation, State,
    TopFace, WorldError,
};

/// Length of a block (world units).
pub const BLOCK_LENGTH: f32 = 3.0;
/// Width of a block.
pub const BLOCK_WIDTH: f32 = 1.0;
/// Height (thickness) of a block.
pub const BLOCK_HEIGHT: f32 = 0.5;

/// The table top: a `width` × `depth` rectangle centred at the origin, at `z = 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Table {
    /// Extent along `x`.
    pub width: f32,
    /// Extent along `y`.
    pub depth: f32,
}

impl Table {
    /// Half the width: the arm bases stand at `x = ±half_width()`.
    pub fn half_width(&self) -> f32 {
        self.width / 2.0
    }

    /// Half the depth.
    pub fn half_depth(&self) -> f32 {
        self.depth / 2.0
    }
}

/// The workstation's table.
pub const TABLE: Table = Table {
    width: 14.0,
    depth: 9.0,
};

/// Blocks on the table keep this far from the arm bases (in `x`).
pub const ARM_CLEARANCE: f32 = 1.2;
/// Blocks on the table keep this far from the front and back edges.
pub const EDGE_MARGIN: f32 = 0.3;
/// Offset of the `left` / `right` spots from a base's centre along its long axis.
pub const SPOT_OFFSET: f32 = 1.0;
/// Height of a held block's bottom above the table.
pub const HELD_LIFT: f32 = 4.0;

/// Distance along the base's axis beyond which a block is off `center`.
const CENTER_TOLERANCE: f32 = 0.5;
/// Height tolerance for a contact.
const EPS_Z: f32 = 1e-3;
/// Minimum footprint overlap (on every separating axis) for a contact or a collision.
const EPS_AREA: f32 = 1e-2;
/// Largest |x| of a table block's footprint.
const X_LIMIT: f32 = 7.0 - ARM_CLEARANCE;
/// Largest |y| of a table block's footprint.
const Y_LIMIT: f32 = 4.5 - EDGE_MARGIN;

/// Where the arm on `side` stands: `(x, y)` of its base at the table's edge.
pub fn arm_base(side: Side) -> (f32, f32) {
    match side {
        Side::Left => (-TABLE.half_width(), 0.0),
        Side::Right => (TABLE.half_width(), 0.0),
    }
}

/// Which face of the plank rests down.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DownFace {
    /// The largest face (`lie on face`): 0.5 high.
    Face,
    /// The long narrow face (`lie on side`): 1 high.
    Side,
    /// The small end face (`stand`): 3 high.
    End,
}

impl DownFace {
    /// Extents `[along yaw, across, height]` of a block resting on this face.
    pub fn dims(self) -> [f32; 3] {
        match self {
            DownFace::Face => [BLOCK_LENGTH, BLOCK_WIDTH, BLOCK_HEIGHT],
            DownFace::Side => [BLOCK_LENGTH, BLOCK_HEIGHT, BLOCK_WIDTH],
            DownFace::End => [BLOCK_WIDTH, BLOCK_HEIGHT, BLOCK_LENGTH],
        }
    }

    /// The abstract orientation.
    pub fn orientation(self) -> Orientation {
        match self {
            DownFace::Face => Orientation::LieOnFace,
            DownFace::Side => Orientation::LieOnSide,
            DownFace::End => Orientation::Stand,
        }
    }

    /// The face down for an abstract orientation (`None` for `NA`).
    pub fn from_orientation(o: Orientation) -> Option<DownFace> {
        match o {
            Orientation::LieOnFace => Some(DownFace::Face),
            Orientation::LieOnSide => Some(DownFace::Side),
            Orientation::Stand => Some(DownFace::End),
            Orientation::Na => None,
        }
    }
}

fn ser_round<S: Serializer>(v: &f32, s: S) -> Result<S::Ok, S::Error> {
    let r = (f64::from(*v) * 1e4).round() / 1e4;
    // `-0.0` and `0.0` must print the same.
    s.serialize_f64(if r == 0.0 { 0.0 } else { r })
}

/// The nearest `f32` to `v` rounded to 4 decimals: what a JSON round trip gives back.
fn quantize(v: f32) -> f32 {
    let k = (f64::from(v) * 1e4).round();
    let q = (k as f32) / 1e4;
    if q == 0.0 { 0.0 } else { q }
}

/// Where one block is: footprint centre, bottom height, yaw and the face down.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Footprint centre, `x` (right).
    #[serde(serialize_with = "ser_round")]
    pub x: f32,
    /// Footprint centre, `y` (away from the camera).
    #[serde(serialize_with = "ser_round")]
    pub y: f32,
    /// Height of the block's bottom.
    #[serde(serialize_with = "ser_round")]
    pub z: f32,
    /// Radians; 0 = the top face's long side along `x`.
    #[serde(serialize_with = "ser_round")]
    pub yaw: f32,
    /// Which face rests down.
    pub down: DownFace,
}

impl Pose {
    /// Extents `[along yaw, across, height]`.
    pub fn dims(&self) -> [f32; 3] {
        self.down.dims()
    }

    /// Height of the top face.
    pub fn top(&self) -> f32 {
        self.z + self.dims()[2]
    }

    /// Unit vector of the yaw direction (the top face's long side).
    pub fn axis(&self) -> (f32, f32) {
        (self.yaw.cos(), self.yaw.sin())
    }

    /// The footprint's four corners, counter-clockwise seen from above.
    pub fn corners(&self) -> [(f32, f32); 4] {
        let [l, w, _] = self.dims();
        let (c, s) = self.axis();
        let (hx, hy) = (l / 2.0, w / 2.0);
        let at = |a: f32, b: f32| (self.x + a * c - b * s, self.y + a * s + b * c);
        [at(-hx, -hy), at(hx, -hy), at(hx, hy), at(-hx, hy)]
    }

    /// `parallel` or `perpendicular`, from the yaw.
    pub fn top_face(&self) -> TopFace {
        top_face_of_yaw(self.yaw)
    }

    /// The unit vector pointing to this block's `right` end (see the module docs).
    pub fn right_dir(&self) -> (f32, f32) {
        let (c, s) = self.axis();
        let flip = match self.top_face() {
            TopFace::Perpendicular => s > 0.0,
            _ => c < 0.0,
        };
        if flip { (-c, -s) } else { (c, s) }
    }

    /// The pose as it reads back from JSON (4 decimals).
    pub fn quantized(self) -> Pose {
        Pose {
            x: quantize(self.x),
            y: quantize(self.y),
            z: quantize(self.z),
            yaw: quantize(self.yaw),
            down: self.down,
        }
    }
}

/// `parallel` iff the direction `yaw` is within 45° of `x`.
pub fn top_face_of_yaw(yaw: f32) -> TopFace {
    let (c, s) = (yaw.cos().abs(), yaw.sin().abs());
    if c + 1e-6 >= s {
        TopFace::Parallel
    } else {
        TopFace::Perpendicular
    }
}

/// `yaw` folded into `[-π/2, π/2)` (a plank looks the same turned by π).
fn fold_yaw(yaw: f32) -> f32 {
    let mut y = yaw % PI;
    if y >= FRAC_PI_2 {
        y -= PI;
    }
    if y < -FRAC_PI_2 {
        y += PI;
    }
    y
}

/// The yaw closest to `reference` (same or turned a quarter) whose top face is `top_face`.
fn yaw_for(top_face: TopFace, reference: f32) -> f32 {
    if top_face_of_yaw(reference) == top_face || top_face == TopFace::Na {
        fold_yaw(reference)
    } else {
        fold_yaw(reference + FRAC_PI_2)
    }
}

/// Where a block is drawn while the arm on `side` holds it: lifted over its side of the
/// table, long side along `x`.
pub fn held_pose(side: Side) -> Pose {
    let x = TABLE.half_width() - 2.2;
    Pose {
        x: match side {
            Side::Left => -x,
            Side::Right => x,
        },
        y: 0.0,
        z: HELD_LIFT,
        yaw: 0.0,
        down: DownFace::Face,
    }
}

/// The five blocks' poses: block `i + 1` at index `i`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    /// One pose per block.
    pub poses: [Pose; BLOCK_COUNT],
}

impl Layout {
    /// The pose of block `b`.
    pub fn pose(&self, b: BlockId) -> &Pose {
        &self.poses[b.index()]
    }

    /// Every pose rounded as JSON would round it.
    pub fn quantized(&self) -> Layout {
        Layout {
            poses: self.poses.map(Pose::quantized),
        }
    }
}

/// Why a layout cannot be read, or a state cannot be laid out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// A block above the table with nothing under it.
    #[error("block {block} floats at height {z}: no block top under it")]
    Floating {
        /// The block.
        block: BlockId,
        /// Its bottom height.
        z: f32,
    },
    /// A block resting on more than two blocks.
    #[error("block {block} rests on {count} blocks (at most two)")]
    TooManySupports {
        /// The block.
        block: BlockId,
        /// How many tops it touches.
        count: usize,
    },
    /// Two blocks interpenetrate.
    #[error("blocks {a} and {b} overlap")]
    Overlap {
        /// One block.
        a: BlockId,
        /// The other.
        b: BlockId,
    },
    /// A block on the table outside the usable area (off the edge or at an arm base).
    #[error("block {block} is off the usable table area at ({x}, {y})")]
    OffTable {
        /// The block.
        block: BlockId,
        /// Footprint centre x.
        x: f32,
        /// Footprint centre y.
        y: f32,
    },
    /// The geometry reads as an abstract state the rules reject.
    #[error("block {block}: the layout reads as an illegal state: {reason}")]
    Illegal {
        /// The block at fault.
        block: BlockId,
        /// Why.
        reason: String,
    },
    /// A state that cannot be checked (the world layer's error).
    #[error("{0}")]
    World(String),
    /// No position satisfies the abstract state for this block.
    #[error("block {block}: cannot place it {what}")]
    NoLayout {
        /// The block that could not be placed.
        block: BlockId,
        /// What was asked, e.g. `on block 2 at left`.
        what: String,
    },
    /// The layout built does not read back as the requested state (a bug guard).
    #[error("block {block}: laid out as {got} instead of {expected}")]
    Mismatch {
        /// The first differing block.
        block: BlockId,
        /// The requested attributes.
        expected: String,
        /// What the layout reads as.
        got: String,
    },
}

impl From<WorldError> for GeometryError {
    fn from(e: WorldError) -> Self {
        match e {
            WorldError::IllegalState { block, reason } => GeometryError::Illegal { block, reason },
            other => GeometryError::World(other.to_string()),
        }
    }
}

/// Separation of two footprints along the best separating axis: positive when they are
/// apart (a lower bound of their distance), negative when they overlap (minus the
/// penetration depth).
fn footprint_gap(a: &Pose, b: &Pose) -> f32 {
    let (ca, cb) = (a.corners(), b.corners());
    let axes = [
        a.axis(),
        (-a.axis().1, a.axis().0),
        b.axis(),
        (-b.axis().1, b.axis().0),
    ];
    let mut best = f32::NEG_INFINITY;
    for (nx, ny) in axes {
        let proj = |cs: &[(f32, f32); 4]| {
            let mut lo = f32::INFINITY;
            let mut hi = f32::NEG_INFINITY;
            for &(x, y) in cs {
                let p = x * nx + y * ny;
                lo = lo.min(p);
                hi = hi.max(p);
            }
            (lo, hi)
        };
        let (alo, ahi) = proj(&ca);
        let (blo, bhi) = proj(&cb);
        best = best.max((blo - ahi).max(alo - bhi));
    }
    best
}

/// Do two blocks interpenetrate (not just touch)?
fn collide(a: &Pose, b: &Pose) -> bool {
    let zgap = (a.z - b.top()).max(b.z - a.top());
    zgap < -EPS_Z && footprint_gap(a, b) < -EPS_AREA
}

/// Is a table block's footprint inside the usable area?
fn in_bounds(p: &Pose) -> bool {
    p.corners()
        .iter()
        .all(|&(x, y)| x.abs() <= X_LIMIT + 1e-3 && y.abs() <= Y_LIMIT + 1e-3)
}

/// Which arm holds block `b`, by the arms' modes.
fn holder(arms: &Arms, b: BlockId) -> Option<Side> {
    Side::BOTH
        .into_iter()
        .find(|&s| arms.get(s) == ArmMode::Holding(b))
}

/// The exact abstract state of a layout.
///
/// Held blocks come from `arms` (an arm `Holding(N)` holds block N wherever its pose is);
/// every other attribute is read from the geometry as the module docs describe. The result
/// is checked with `State::validate`, and blocks must neither interpenetrate nor stand off
/// the usable table area.
pub fn to_abstract(layout: &Layout, arms: Arms) -> Result<State, GeometryError> {
    let mut blocks = [BlockState::held(Side::Left); BLOCK_COUNT];
    for b in BlockId::ALL {
        let p = layout.pose(b);
        if let Some(side) = holder(&arms, b) {
            blocks[b.index()] = BlockState::held(side);
            continue;
        }
        let supports: Vec<BlockId> = BlockId::ALL
            .into_iter()
            .filter(|&o| o != b && holder(&arms, o).is_none())
            .filter(|&o| {
                let q = layout.pose(o);
                (q.top() - p.z).abs() < EPS_Z && footprint_gap(p, q) < -EPS_AREA
            })
            .collect();
        let (location, spot) = if p.z.abs() < EPS_Z {
            if !in_bounds(p) {
                return Err(GeometryError::OffTable {
                    block: b,
                    x: p.x,
                    y: p.y,
                });
            }
            (Location::Table, SpecificLocation::Na)
        } else {
            match supports.as_slice() {
                [] => return Err(GeometryError::Floating { block: b, z: p.z }),
                [one] => {
                    let q = layout.pose(*one);
                    let (ux, uy) = q.right_dir();
                    let off = (p.x - q.x) * ux + (p.y - q.y) * uy;
                    let spot = if off.abs() <= CENTER_TOLERANCE {
                        SpecificLocation::Center
                    } else if off < 0.0 {
                        SpecificLocation::Left
                    } else {
                        SpecificLocation::Right
                    };
                    (Location::On(Base::One(*one)), spot)
                }
                [x, y] => match Base::span(*x, *y) {
                    Some(base) => (Location::On(base), SpecificLocation::Center),
                    None => return Err(GeometryError::TooManySupports { block: b, count: 2 }),
                },
                more => {
                    return Err(GeometryError::TooManySupports {
                        block: b,
                        count: more.len(),
                    });
                }
            }
        };
        blocks[b.index()] = BlockState {
            location,
            orientation: p.down.orientation(),
            top_face: p.top_face(),
            specific_location: spot,
        };
    }
    for (i, a) in BlockId::ALL.iter().enumerate() {
        for b in BlockId::ALL.iter().skip(i + 1) {
            if holder(&arms, *a).is_none()
                && holder(&arms, *b).is_none()
                && collide(layout.pose(*a), layout.pose(*b))
            {
                return Err(GeometryError::Overlap { a: *a, b: *b });
            }
        }
    }
    let state = State { blocks, arms };
    state.validate()?;
    Ok(state)
}

/// Candidate poses for a block resting at `spot` of a single base, best first: the exact
/// spot, then small shifts along and across the base (to clear neighbours).
fn on_base_candidates(base: &Pose, spot: SpecificLocation, bs: &BlockState) -> Vec<Pose> {
    let Some(down) = DownFace::from_orientation(bs.orientation) else {
        return Vec::new();
    };
    let (ux, uy) = base.right_dir();
    let (wx, wy) = (-uy, ux);
    let along: &[f32] = match spot {
        SpecificLocation::Left => &[-1.0, -1.15, -0.85, -1.3],
        SpecificLocation::Right => &[1.0, 1.15, 0.85, 1.3],
        _ => &[0.0, 0.2, -0.2],
    };
    let half_across = base.dims()[1] / 2.0;
    let across = [0.0, 0.4, -0.4, 0.7, -0.7].map(|f| f * half_across);
    let yaw = yaw_for(bs.top_face, base.yaw);
    let mut out = Vec::new();
    for &a in along {
        for &c in &across {
            out.push(Pose {
                x: base.x + a * ux + c * wx,
                y: base.y + a * uy + c * wy,
                z: base.top(),
                yaw,
                down,
            });
        }
    }
    out
}

/// The pose of a block spanning bases `a` and `b` (tops at equal height), if its
/// `top_face` agrees with the direction from one base to the other and the plank reaches.
fn span_pose(a: &Pose, b: &Pose, bs: &BlockState) -> Option<Pose> {
    let down = DownFace::from_orientation(bs.orientation)?;
    let (vx, vy) = (b.x - a.x, b.y - a.y);
    let len = (vx * vx + vy * vy).sqrt();
    if !(1.2..=BLOCK_LENGTH - 0.4).contains(&len) || (a.top() - b.top()).abs() > EPS_Z {
        return None;
    }
    let yaw = fold_yaw(vy.atan2(vx));
    if top_face_of_yaw(yaw) != bs.top_face {
        return None;
    }
    Some(Pose {
        x: (a.x + b.x) / 2.0,
        y: (a.y + b.y) / 2.0,
        z: a.top(),
        yaw,
        down,
    })
}

/// Base-to-base vectors tried when a span joins two separate structures.
fn span_vectors(top_face: TopFace) -> Vec<(f32, f32)> {
    let par = [
        (2.0, 0.0),
        (-2.0, 0.0),
        (2.0, 1.1),
        (2.0, -1.1),
        (-2.0, 1.1),
        (-2.0, -1.1),
        (2.4, 0.0),
        (-2.4, 0.0),
        (2.2, 1.4),
        (2.2, -1.4),
        (-2.2, 1.4),
        (-2.2, -1.4),
    ];
    match top_face {
        TopFace::Perpendicular => par.iter().map(|&(x, y)| (y, x)).collect(),
        _ => par.to_vec(),
    }
}

fn describe(bs: &BlockState) -> String {
    match bs.location {
        Location::On(Base::One(_)) => format!(
            "{} at {} ({}, top face {})",
            bs.location, bs.specific_location, bs.orientation, bs.top_face
        ),
        _ => format!(
            "on {} ({}, top face {})",
            bs.location, bs.orientation, bs.top_face
        ),
    }
}

/// Blocks sorted by support level (table first), then by number.
fn by_level(state: &State, blocks: impl Iterator<Item = BlockId>) -> Vec<BlockId> {
    let mut v: Vec<(usize, BlockId)> = blocks
        .filter_map(|b| state.level(b).map(|l| (l, b)))
        .collect();
    v.sort();
    v.into_iter().map(|(_, b)| b).collect()
}

/// Axis-aligned bounding box `(min x, min y, max x, max y)` of some poses' footprints.
fn bbox<'a>(poses: impl Iterator<Item = &'a Pose>) -> (f32, f32, f32, f32) {
    let mut bb = (
        f32::INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    );
    for p in poses {
        for (x, y) in p.corners() {
            bb = (bb.0.min(x), bb.1.min(y), bb.2.max(x), bb.3.max(y));
        }
    }
    bb
}

fn translate(p: &mut Pose, dx: f32, dy: f32) {
    p.x += dx;
    p.y += dy;
}

/// Do the blocks of `group` stay clear (in plan view, by `margin`) of `others`, and inside
/// the usable table area?
fn group_fits(poses: &[Pose; BLOCK_COUNT], group: &[usize], others: &[usize], margin: f32) -> bool {
    group.iter().all(|&i| {
        poses.get(i).is_some_and(|p| {
            in_bounds(p)
                && others
                    .iter()
                    .filter_map(|&j| poses.get(j))
                    .all(|q| footprint_gap(p, q) >= margin)
        })
    })
}

/// Gap between structures (and loose blocks) on the table, in plan view.
const GROUP_GAP: f32 = 0.6;

/// A deterministic layout of any legal, geometrically possible abstract state.
///
/// Each structure (a connected set of blocks resting on one another) is built bottom-up
/// from its table-level blocks, with table blocks at yaw 0 or π/2 and every other block
/// aligned with its base; a span joining two structures places them 2 apart in the
/// direction its top face asks for. Loose lying blocks (neutral, alone) go in centred rows
/// along the front edge; structures stand in one centred row just behind them, in
/// block-number order; held blocks are lifted at their arm's side ([`held_pose`]). When a
/// row does not fit, groups are placed first-fit on a grid instead. The layout reads back
/// exactly: `to_abstract(&canonical_layout(s)?, s.arms) == s`.
pub fn canonical_layout(state: &State) -> Result<Layout, GeometryError> {
    state.validate()?;
    let mut poses = [held_pose(Side::Left); BLOCK_COUNT];
    // group[i]: index of the structure block i belongs to (local coordinates per group).
    let mut group: [Option<usize>; BLOCK_COUNT] = [None; BLOCK_COUNT];
    let mut next_group = 0usize;
    for (b, bs) in state.iter() {
        if let Location::Gripper(side) = bs.location {
            poses[b.index()] = held_pose(side);
        }
    }
    for b in by_level(state, BlockId::ALL.into_iter()) {
        let bs = *state.block(b);
        let no_layout = || GeometryError::NoLayout {
            block: b,
            what: describe(&bs),
        };
        let members = |group: &[Option<usize>; BLOCK_COUNT], g: usize| -> Vec<usize> {
            (0..BLOCK_COUNT).filter(|&i| group[i] == Some(g)).collect()
        };
        match bs.location {
            Location::Gripper(_) => {}
            Location::Table => {
                let down = DownFace::from_orientation(bs.orientation).ok_or_else(no_layout)?;
                poses[b.index()] = Pose {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    yaw: yaw_for(bs.top_face, 0.0),
                    down,
                };
                group[b.index()] = Some(next_group);
                next_group += 1;
            }
            Location::On(Base::One(base)) => {
                let g = group[base.index()].ok_or_else(no_layout)?;
                let mates: Vec<Pose> = members(&group, g).iter().map(|&j| poses[j]).collect();
                let bases = [poses[base.index()]];
                let found = on_base_candidates(&poses[base.index()], bs.specific_location, &bs)
                    .into_iter()
                    .find(|c| fits_on_structure(c, &bases, &mates))
                    .ok_or_else(no_layout)?;
                poses[b.index()] = found;
                group[b.index()] = Some(g);
            }
            Location::On(Base::Two(x, y)) => {
                let gx = group[x.index()].ok_or_else(no_layout)?;
                let gy = group[y.index()].ok_or_else(no_layout)?;
                let mx = members(&group, gx);
                if gx == gy {
                    let mates: Vec<Pose> = mx.iter().map(|&j| poses[j]).collect();
                    let bases = [poses[x.index()], poses[y.index()]];
                    let p = span_pose(&bases[0], &bases[1], &bs)
                        .filter(|p| fits_on_structure(p, &bases, &mates))
                        .ok_or_else(no_layout)?;
                    poses[b.index()] = p;
                    group[b.index()] = Some(gx);
                    continue;
                }
                let my = members(&group, gy);
                let (px, py) = (poses[x.index()], poses[y.index()]);
                let mut done = false;
                for (vx, vy) in span_vectors(bs.top_face) {
                    let (dx, dy) = (px.x + vx - py.x, px.y + vy - py.y);
                    let mut trial = poses;
                    for &j in &my {
                        translate(&mut trial[j], dx, dy);
                    }
                    let Some(span) = span_pose(&trial[x.index()], &trial[y.index()], &bs) else {
                        continue;
                    };
                    let clear = my.iter().all(|&j| {
                        mx.iter()
                            .all(|&k| footprint_gap(&trial[j], &trial[k]) >= 0.05)
                    }) && {
                        let mates: Vec<Pose> = mx.iter().chain(&my).map(|&j| trial[j]).collect();
                        let bases = [trial[x.index()], trial[y.index()]];
                        fits_on_structure(&span, &bases, &mates)
                    };
                    if clear {
                        trial[b.index()] = span;
                        poses = trial;
                        for gi in group.iter_mut() {
                            if *gi == Some(gy) {
                                *gi = Some(gx);
                            }
                        }
                        group[b.index()] = Some(gx);
                        done = true;
                        break;
                    }
                }
                if !done {
                    return Err(no_layout());
                }
            }
        }
    }
    arrange_groups(state, &mut poses, &group)?;
    let layout = Layout { poses }.quantized();
    check_reads_as(&layout, state)?;
    Ok(layout)
}

/// Translate each group (in local coordinates) to its place on the table.
fn arrange_groups(
    state: &State,
    poses: &mut [Pose; BLOCK_COUNT],
    group: &[Option<usize>; BLOCK_COUNT],
) -> Result<(), GeometryError> {
    // Groups in order of their lowest block number.
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut seen: Vec<usize> = Vec::new();
    for g in group.iter().flatten() {
        if !seen.contains(g) {
            seen.push(*g);
            groups.push((0..BLOCK_COUNT).filter(|&i| group[i] == Some(*g)).collect());
        }
    }
    let is_loose = |g: &Vec<usize>| {
        g.len() == 1
            && g.first()
                .and_then(|&i| BlockId::from_index(i))
                .is_some_and(|b| state.block(b).is_neutral())
    };
    let (loose, structures): (Vec<Vec<usize>>, Vec<Vec<usize>>) =
        groups.into_iter().partition(is_loose);
    let local = *poses;
    if arrange_rows(poses, &structures, &loose) {
        return Ok(());
    }
    *poses = local;
    arrange_grid(poses, &structures, &loose)
}

/// Structures in one centred row around `y = 1`, loose blocks in centred rows from the
/// front edge. False when something does not fit.
fn arrange_rows(
    poses: &mut [Pose; BLOCK_COUNT],
    structures: &[Vec<usize>],
    loose: &[Vec<usize>],
) -> bool {
    let width_of = |poses: &[Pose; BLOCK_COUNT], g: &[usize]| {
        let bb = bbox(g.iter().filter_map(|&i| poses.get(i)));
        (bb, bb.2 - bb.0, bb.3 - bb.1)
    };
    // Loose blocks: rows from the front edge.
    let mut rows: Vec<Vec<&Vec<usize>>> = vec![Vec::new()];
    let mut row_w = 0.0f32;
    for g in loose {
        let w = width_of(poses, g).1;
        let need = if row_w == 0.0 {
            w
        } else {
            row_w + GROUP_GAP + w
        };
        if need > 2.0 * X_LIMIT && row_w > 0.0 {
            rows.push(vec![g]);
            row_w = w;
        } else if let Some(r) = rows.last_mut() {
            r.push(g);
            row_w = need;
        }
    }
    let mut y0 = -Y_LIMIT;
    for row in rows {
        let dims: Vec<_> = row.iter().map(|g| width_of(poses, g)).collect();
        let total: f32 = dims.iter().map(|d| d.1 + GROUP_GAP).sum::<f32>() - GROUP_GAP;
        let height = dims.iter().map(|d| d.2).fold(0.0f32, f32::max);
        let mut x = -total / 2.0;
        for (g, (bb, w, _)) in row.iter().zip(dims) {
            let (dx, dy) = (x - bb.0, y0 - bb.1);
            for &i in g.iter() {
                if let Some(p) = poses.get_mut(i) {
                    translate(p, dx, dy);
                }
            }
            x += w + GROUP_GAP;
        }
        y0 += height + GROUP_GAP;
    }
    // Structures: one row behind the loose blocks, as near the camera as they allow.
    let total: f32 = structures
        .iter()
        .map(|g| width_of(poses, g).1 + GROUP_GAP)
        .sum::<f32>()
        - GROUP_GAP;
    if total > 2.0 * X_LIMIT {
        return false;
    }
    let mut x = -total / 2.0;
    for g in structures {
        let (bb, w, h) = width_of(poses, g);
        let cy = (y0 + h / 2.0).max(-0.3).min(Y_LIMIT - h / 2.0);
        let (dx, dy) = (x - bb.0, cy - h / 2.0 - bb.1);
        for &i in g {
            if let Some(p) = poses.get_mut(i) {
                translate(p, dx, dy);
            }
        }
        x += w + GROUP_GAP;
    }
    let all: Vec<&Vec<usize>> = structures.iter().chain(loose).collect();
    all.iter().enumerate().all(|(k, g)| {
        let others: Vec<usize> = all
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != k)
            .flat_map(|(_, h)| h.iter().copied())
            .collect();
        group_fits(poses, g, &others, GROUP_GAP - 0.05)
    })
}

/// First-fit placement on a grid: the fallback when the rows do not fit.
fn arrange_grid(
    poses: &mut [Pose; BLOCK_COUNT],
    structures: &[Vec<usize>],
    loose: &[Vec<usize>],
) -> Result<(), GeometryError> {
    let mut placed: Vec<usize> = Vec::new();
    let xs: Vec<f32> = (0..=46).map(|k| -X_LIMIT + 0.25 * k as f32).collect();
    let ys: Vec<f32> = (0..=34).map(|k| -Y_LIMIT + 0.25 * k as f32).collect();
    for (g, front) in structures
        .iter()
        .map(|g| (g, false))
        .chain(loose.iter().map(|g| (g, true)))
    {
        let bb = bbox(g.iter().filter_map(|&i| poses.get(i)));
        let (cx, cy) = ((bb.0 + bb.2) / 2.0, (bb.1 + bb.3) / 2.0);
        let mut order: Vec<f32> = ys.clone();
        if !front {
            order.reverse();
        }
        let mut found = false;
        'search: for &y in &order {
            for &x in &xs {
                let mut trial = *poses;
                for &i in g {
                    if let Some(p) = trial.get_mut(i) {
                        translate(p, x - cx, y - cy);
                    }
                }
                if group_fits(&trial, g, &placed, 0.3) {
                    *poses = trial;
                    found = true;
                    break 'search;
                }
            }
        }
        let first = g.first().and_then(|&i| BlockId::from_index(i));
        match (found, first) {
            (true, _) => placed.extend(g.iter().copied()),
            (false, Some(block)) => {
                return Err(GeometryError::NoLayout {
                    block,
                    what: "on the table: no free room".into(),
                });
            }
            (false, None) => {}
        }
    }
    Ok(())
}

/// Guard: the layout must read back as `state`.
fn check_reads_as(layout: &Layout, state: &State) -> Result<(), GeometryError> {
    let got = to_abstract(layout, state.arms)?;
    for b in BlockId::ALL {
        if got.block(b) != state.block(b) {
            return Err(GeometryError::Mismatch {
                block: b,
                expected: describe(state.block(b)),
                got: describe(got.block(b)),
            });
        }
    }
    Ok(())
}

/// A random yaw for a table block with this top face: within ±`spread` of 0 or π/2.
fn random_yaw(rng: &mut impl rand::Rng, top_face: TopFace, spread: f32) -> f32 {
    let base = if top_face == TopFace::Perpendicular {
        FRAC_PI_2
    } else {
        0.0
    };
    fold_yaw(base + rng.random_range(-spread..=spread))
}

/// Clearance kept between a newly put-down table block and everything else, in plan view.
const TABLE_CLEARANCE: f32 = 0.25;

/// A random free table pose for a block, or `None` after many tries.
///
/// With `roomy`, the pose is the roomiest of a few random free candidates (the first with
/// 2 units of clearance all round): a block put down may become the foot of a structure,
/// which needs room to grow.
fn random_table_pose(
    rng: &mut impl rand::Rng,
    down: DownFace,
    top_face: TopFace,
    spread: f32,
    others: &[Pose],
    roomy: bool,
) -> Option<Pose> {
    let mut best: Option<(f32, Pose)> = None;
    let mut found = 0;
    for _ in 0..2000 {
        let p = Pose {
            x: rng.random_range(-X_LIMIT..=X_LIMIT),
            y: rng.random_range(-Y_LIMIT..=Y_LIMIT),
            z: 0.0,
            yaw: random_yaw(rng, top_face, spread),
            down,
        }
        .quantized();
        if top_face_of_yaw(p.yaw) != top_face || !in_bounds(&p) {
            continue;
        }
        let room = others
            .iter()
            .map(|q| footprint_gap(&p, q))
            .fold(f32::INFINITY, f32::min);
        if room < TABLE_CLEARANCE {
            continue;
        }
        if !roomy || room >= 2.0 {
            return Some(p);
        }
        if best.is_none_or(|(r, _)| room > r) {
            best = Some((room, p));
        }
        found += 1;
        if found >= 40 {
            break;
        }
    }
    best.map(|(_, p)| p)
}

/// A random start: all five blocks lying (on face or side, at random) on the table at
/// random positions, yaws within ±35° of 0 or π/2, footprints at least 0.25 apart, inside
/// the table away from its edges and the arm bases. Same RNG state, same layout.
pub fn random_start(rng: &mut impl rand::Rng) -> Layout {
    for _ in 0..100 {
        let mut poses: Vec<Pose> = Vec::with_capacity(BLOCK_COUNT);
        for _ in 0..BLOCK_COUNT {
            let down = if rng.random_bool(0.5) {
                DownFace::Face
            } else {
                DownFace::Side
            };
            let top_face = if rng.random_bool(0.5) {
                TopFace::Parallel
            } else {
                TopFace::Perpendicular
            };
            match random_table_pose(rng, down, top_face, 35f32.to_radians(), &poses, false) {
                Some(p) => poses.push(p),
                None => break,
            }
        }
        if let Ok(poses) = <[Pose; BLOCK_COUNT]>::try_from(poses) {
            return Layout { poses };
        }
    }
    // Five planks always fit on a 14 × 9 table; this is a deterministic safety net.
    let poses = std::array::from_fn(|i| Pose {
        x: -4.0 + 2.0 * i as f32,
        y: -2.0,
        z: 0.0,
        yaw: FRAC_PI_2,
        down: DownFace::Face,
    });
    Layout { poses }
}

/// The layout after one step of a simulated operator.
///
/// Blocks whose abstract state did not change keep their pose exactly. A block put on the
/// table gets a random free position with a yaw within ±30° of its top face's axis — a
/// standing block is preferably put 2 units along `x` from another free standing table
/// block, so that a later span over the two is possible; a block put on a base (or two)
/// sits exactly at its spot; a picked block is lifted at its arm's side. The result reads
/// back as `next_state`, or the call fails with a [`GeometryError`] naming the block.
pub fn after_step(
    prev: &Layout,
    prev_state: &State,
    next_state: &State,
    rng: &mut impl rand::Rng,
) -> Result<Layout, GeometryError> {
    next_state.validate()?;
    let mut poses = prev.poses;
    let mut solid = [false; BLOCK_COUNT];
    let mut changed = Vec::new();
    for (b, bs) in next_state.iter() {
        let same = prev_state.block(b) == bs;
        if let Location::Gripper(side) = bs.location {
            if !same {
                poses[b.index()] = held_pose(side);
            }
        } else if same {
            solid[b.index()] = true;
        } else {
            changed.push(b);
        }
    }
    for b in by_level(next_state, changed.into_iter()) {
        let bs = *next_state.block(b);
        let no_layout = || GeometryError::NoLayout {
            block: b,
            what: describe(&bs),
        };
        let others: Vec<Pose> = (0..BLOCK_COUNT)
            .filter(|&j| solid[j] && j != b.index())
            .map(|j| poses[j])
            .collect();
        let pose = match bs.location {
            Location::Gripper(_) => continue,
            Location::Table => {
                let down = DownFace::from_orientation(bs.orientation).ok_or_else(no_layout)?;
                let near = if down == DownFace::End {
                    span_partner_pose(next_state, &poses, &solid, b, &bs, &others)
                } else {
                    None
                };
                match near {
                    Some(p) => p,
                    None => {
                        random_table_pose(rng, down, bs.top_face, 30f32.to_radians(), &others, true)
                            .ok_or_else(no_layout)?
                    }
                }
            }
            Location::On(Base::One(base)) => {
                let bases = [poses[base.index()]];
                on_base_candidates(&poses[base.index()], bs.specific_location, &bs)
                    .into_iter()
                    .map(Pose::quantized)
                    .find(|c| fits_on_structure(c, &bases, &others))
                    .ok_or_else(no_layout)?
            }
            Location::On(Base::Two(x, y)) => {
                let bases = [poses[x.index()], poses[y.index()]];
                span_pose(&bases[0], &bases[1], &bs)
                    .map(Pose::quantized)
                    .filter(|c| fits_on_structure(c, &bases, &others))
                    .ok_or_else(no_layout)?
            }
        };
        poses[b.index()] = pose;
        solid[b.index()] = true;
    }
    let layout = Layout { poses };
    check_reads_as(&layout, next_state)?;
    Ok(layout)
}

/// A block placed on others must not interpenetrate anything, nor touch any top or bottom
/// other than its bases' tops (that would read as another support); the final read-back
/// check catches anything else.
fn fits_on_structure(c: &Pose, bases: &[Pose], others: &[Pose]) -> bool {
    others.iter().all(|q| {
        if collide(c, q) {
            return false;
        }
        if bases.contains(q) {
            return true;
        }
        let touching = (q.top() - c.z).abs() < EPS_Z || (c.top() - q.z).abs() < EPS_Z;
        !(touching && footprint_gap(c, q) < 0.0)
    })
}

/// For a block stood on the table: a pose 2 units along `x` (or close) from another free
/// standing table block of equal height, so that a span over both fits later.
fn span_partner_pose(
    state: &State,
    poses: &[Pose; BLOCK_COUNT],
    solid: &[bool; BLOCK_COUNT],
    b: BlockId,
    bs: &BlockState,
    others: &[Pose],
) -> Option<Pose> {
    let down = DownFace::from_orientation(bs.orientation)?;
    for partner in BlockId::ALL {
        let ps = state.block(partner);
        let i = partner.index();
        if partner == b
            || !solid[i]
            || ps.location != Location::Table
            || ps.orientation != bs.orientation
            || state.resting_on(partner).next().is_some()
        {
            continue;
        }
        let q = poses[i];
        for (dx, dy) in partner_offsets() {
            let p = Pose {
                x: q.x + dx,
                y: q.y + dy,
                z: 0.0,
                yaw: yaw_for(bs.top_face, q.yaw),
                down,
            }
            .quantized();
            if in_bounds(&p) && others.iter().all(|o| footprint_gap(&p, o) >= 0.1) {
                return Some(p);
            }
        }
    }
    None
}

/// Offsets from a standing partner, best first: 2 along `x`, then nearby distances and
/// small sideways shifts that a parallel span still bridges.
fn partner_offsets() -> Vec<(f32, f32)> {
    let mut v = Vec::new();
    for d in [2.0f32, 1.8, 2.2, 1.6, 2.4] {
        for lat in [0.0f32, 0.3, -0.3, 0.6, -0.6] {
            v.push((d, lat));
            v.push((-d, lat));
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_folding_and_top_face() {
        assert_eq!(top_face_of_yaw(0.0), TopFace::Parallel);
        assert_eq!(top_face_of_yaw(FRAC_PI_2), TopFace::Perpendicular);
        assert_eq!(top_face_of_yaw(PI / 4.0), TopFace::Parallel);
        assert_eq!(top_face_of_yaw(0.8), TopFace::Perpendicular);
        assert!((fold_yaw(PI) - 0.0).abs() < 1e-6);
        assert!((fold_yaw(FRAC_PI_2) + FRAC_PI_2).abs() < 1e-6);
        assert!((yaw_for(TopFace::Perpendicular, 0.3) - (0.3 + FRAC_PI_2 - PI)).abs() < 1e-5);
    }

    #[test]
    fn footprint_gap_measures_distance_and_overlap() {
        let a = Pose {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            yaw: 0.0,
            down: DownFace::Face,
        };
        let b = Pose { x: 4.0, ..a };
        assert!((footprint_gap(&a, &b) - 1.0).abs() < 1e-5);
        let c = Pose { x: 2.0, ..a };
        assert!((footprint_gap(&a, &c) + 1.0).abs() < 1e-5);
    }

    #[test]
    fn rounding_matches_json() {
        let p = Pose {
            x: 1.234_567,
            y: -0.000_01,
            z: 0.5,
            yaw: 0.1,
            down: DownFace::Side,
        };
        let j = serde_json::to_string(&p).unwrap();
        assert_eq!(j, r#"{"x":1.2346,"y":0.0,"z":0.5,"yaw":0.1,"down":"side"}"#);
        let back: Pose = serde_json::from_str(&j).unwrap();
        assert_eq!(back, p.quantized());
    }
}
