//! Geometry ↔ abstract state: exact reading of hand-made layouts, the canonical layout's
//! round trip, random starts and the operator's step-by-step layouts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::f32::consts::FRAC_PI_2;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use step_sim::geometry::{
    DownFace, GeometryError, Layout, Pose, after_step, canonical_layout, random_start, to_abstract,
};
use step_world::task::build_order;
use step_world::{
    ArmAction, ArmMode, Arms, Base, BlockId, Location, Orientation, Side, SpecificLocation, State,
    StepAction, TaskSet, TopFace, apply, outcomes,
};

fn b(n: u32) -> BlockId {
    BlockId::new(n).unwrap()
}

fn pose(x: f32, y: f32, z: f32, yaw: f32, down: DownFace) -> Pose {
    Pose { x, y, z, yaw, down }
}

/// Five blocks lying apart near the front; tests overwrite the ones they need.
fn spread() -> [Pose; 5] {
    std::array::from_fn(|i| pose(-4.0 + 2.0 * i as f32, -2.5, 0.0, FRAC_PI_2, DownFace::Face))
}

fn read(poses: [Pose; 5]) -> Result<State, GeometryError> {
    to_abstract(&Layout { poses }, Arms::default())
}

#[test]
fn table_blocks_read_orientation_and_top_face() {
    let mut p = spread();
    p[0] = pose(-4.0, 2.0, 0.0, 0.3, DownFace::Face);
    p[1] = pose(0.0, 2.0, 0.0, 1.2, DownFace::Side);
    p[2] = pose(3.0, 2.0, 0.0, -0.7, DownFace::End);
    p[3] = pose(2.0, -2.5, 0.0, 0.8, DownFace::Face);
    let s = read(p).unwrap();
    let b1 = s.block(b(1));
    assert_eq!(
        (b1.location, b1.orientation, b1.top_face),
        (Location::Table, Orientation::LieOnFace, TopFace::Parallel)
    );
    let b2 = s.block(b(2));
    assert_eq!(
        (b2.orientation, b2.top_face),
        (Orientation::LieOnSide, TopFace::Perpendicular)
    );
    let b3 = s.block(b(3));
    assert_eq!(
        (b3.orientation, b3.top_face, b3.specific_location),
        (Orientation::Stand, TopFace::Parallel, SpecificLocation::Na)
    );
    // Just past 45° the top face turns perpendicular.
    assert_eq!(s.block(b(4)).top_face, TopFace::Perpendicular);
}

#[test]
fn spots_on_a_parallel_base_follow_the_image() {
    for (dx, spot) in [
        (-1.0, SpecificLocation::Left),
        (0.2, SpecificLocation::Center),
        (1.0, SpecificLocation::Right),
    ] {
        let mut p = spread();
        p[0] = pose(0.0, 1.0, 0.0, 0.0, DownFace::Face);
        p[1] = pose(dx, 1.0, 0.5, 0.0, DownFace::End);
        let s = read(p).unwrap();
        let b2 = s.block(b(2));
        assert_eq!(b2.location, Location::On(Base::One(b(1))));
        assert_eq!(b2.specific_location, spot, "offset {dx}");
        assert_eq!(b2.orientation, Orientation::Stand);
    }
    // A base turned by π is the same base: left is still the image's left.
    let mut p = spread();
    p[0] = pose(0.0, 1.0, 0.0, 3.0, DownFace::Side);
    p[1] = pose(-1.0, 1.0, 1.0, 0.0, DownFace::End);
    assert_eq!(
        read(p).unwrap().block(b(2)).specific_location,
        SpecificLocation::Left
    );
}

#[test]
fn spots_on_a_perpendicular_base_left_is_far() {
    for (dy, spot) in [
        (1.0, SpecificLocation::Left),
        (-1.0, SpecificLocation::Right),
        (0.0, SpecificLocation::Center),
    ] {
        let mut p = spread();
        p[0] = pose(0.0, 1.0, 0.0, FRAC_PI_2, DownFace::Face);
        // A lying block at left/right must cross the base: parallel on a perpendicular base.
        let down = if spot == SpecificLocation::Center {
            DownFace::Face
        } else {
            DownFace::Side
        };
        p[1] = pose(0.0, 1.0 + dy, 0.5, 0.0, down);
        let s = read(p).unwrap();
        let b2 = s.block(b(2));
        assert_eq!(b2.specific_location, spot, "offset {dy}");
        assert_eq!(b2.top_face, TopFace::Parallel);
    }
}

#[test]
fn spans_read_as_two_bases_at_center() {
    let mut p = spread();
    p[0] = pose(-1.0, 1.0, 0.0, 0.0, DownFace::End);
    p[1] = pose(1.0, 1.0, 0.0, 0.0, DownFace::End);
    p[2] = pose(0.0, 1.0, 3.0, 0.0, DownFace::Face);
    let s = read(p).unwrap();
    let b3 = s.block(b(3));
    assert_eq!(b3.location, Location::On(Base::Two(b(1), b(2))));
    assert_eq!(b3.specific_location, SpecificLocation::Center);
    // One base a little lower: the plank rests on one block only, off its centre… which
    // a standing base cannot offer, so the layout is illegal.
    p[1] = pose(1.0, 1.0, 0.0, 0.0, DownFace::Side);
    assert!(matches!(
        read(p),
        Err(GeometryError::Floating { .. }) | Err(GeometryError::Illegal { .. })
    ));
}

#[test]
fn bad_layouts_are_errors_naming_the_block() {
    let mut p = spread();
    p[4] = pose(0.0, 2.0, 1.7, 0.0, DownFace::Face);
    assert_eq!(
        read(p),
        Err(GeometryError::Floating {
            block: b(5),
            z: 1.7
        })
    );

    let mut p = spread();
    p[1] = pose(-3.5, -2.5, 0.0, FRAC_PI_2, DownFace::Face);
    assert_eq!(read(p), Err(GeometryError::Overlap { a: b(1), b: b(2) }));

    let mut p = spread();
    p[2] = pose(6.8, 0.0, 0.0, 0.0, DownFace::Face);
    assert!(matches!(read(p), Err(GeometryError::OffTable { block, .. }) if block == b(3)));

    // A standing base offers only center.
    let mut p = spread();
    p[0] = pose(0.0, 1.0, 0.0, 0.0, DownFace::Face);
    p[1] = pose(1.0, 1.0, 0.5, 0.0, DownFace::Face);
    assert!(matches!(read(p), Err(GeometryError::Illegal { block, .. }) if block == b(2)));
}

#[test]
fn held_blocks_come_from_the_arms() {
    let mut p = spread();
    p[3] = pose(0.0, 0.0, 4.0, 0.0, DownFace::Face);
    let arms = Arms {
        left: ArmMode::Free,
        right: ArmMode::Holding(b(4)),
    };
    let s = to_abstract(&Layout { poses: p }, arms).unwrap();
    assert_eq!(s.block(b(4)).location, Location::Gripper(Side::Right));
    assert_eq!(s.block(b(4)).orientation, Orientation::Na);
    // Without the arm, the lifted block floats.
    assert!(to_abstract(&Layout { poses: p }, Arms::default()).is_err());
}

/// One random legal step from `s`, or `None` if none was found quickly.
fn random_step(s: &State, rng: &mut ChaCha8Rng) -> Option<(StepAction, State)> {
    let actions = ArmAction::all();
    for _ in 0..200 {
        let pick = |rng: &mut ChaCha8Rng| {
            if rng.random_bool(0.3) {
                ArmAction::Idle
            } else {
                actions[rng.random_range(0..actions.len())]
            }
        };
        let step = StepAction::new(pick(rng), pick(rng));
        if step == StepAction::IDLE {
            continue;
        }
        let outs = outcomes(s, &step);
        if !outs.is_empty() {
            let (_, next) = outs[rng.random_range(0..outs.len())];
            return Some((step, next));
        }
    }
    None
}

#[test]
fn canonical_layout_reads_back_for_every_goal_and_its_build_states() {
    let tasks = TaskSet::builtin().unwrap();
    for t in &tasks.tasks {
        let l = canonical_layout(&t.goal).unwrap_or_else(|e| panic!("{}: {e}", t.name));
        assert_eq!(to_abstract(&l, t.goal.arms).unwrap(), t.goal, "{}", t.name);
        let mut s = step_world::task::flat_start();
        for (step, params) in build_order(&t.goal).unwrap() {
            s = apply(&s, &step, &params).unwrap();
            let l = canonical_layout(&s).unwrap_or_else(|e| panic!("{}: {e}", t.name));
            assert_eq!(to_abstract(&l, s.arms).unwrap(), s, "{}", t.name);
        }
    }
}

#[test]
fn canonical_layout_round_trips_random_legal_states() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut ok, mut no_layout) = (0, 0);
    for _ in 0..60 {
        let start = random_start(&mut rng);
        let mut s = to_abstract(&start, Arms::default()).unwrap();
        for _ in 0..40 {
            let Some((_, next)) = random_step(&s, &mut rng) else {
                break;
            };
            s = next;
            match canonical_layout(&s) {
                Ok(l) => {
                    assert_eq!(to_abstract(&l, s.arms).unwrap(), s);
                    // Deterministic, and stable through JSON.
                    assert_eq!(canonical_layout(&s).unwrap(), l);
                    let j = serde_json::to_string(&l).unwrap();
                    let back: Layout = serde_json::from_str(&j).unwrap();
                    assert_eq!(back, l);
                    assert_eq!(serde_json::to_string(&back).unwrap(), j);
                    ok += 1;
                }
                Err(GeometryError::NoLayout { .. }) => no_layout += 1,
                Err(e) => panic!("{e}\n{}", s.to_json_pretty()),
            }
        }
    }
    eprintln!("canonical: {ok} ok, {no_layout} without a layout");
    // Only geometrically impossible states may fail (see the module docs); they are rare.
    assert!(ok > 1000, "{ok}");
    assert!(
        no_layout * 50 <= ok,
        "{no_layout} states without a layout out of {}",
        ok + no_layout
    );
}

#[test]
fn random_start_is_flat_apart_and_deterministic() {
    for seed in 0..200u64 {
        let l = random_start(&mut ChaCha8Rng::seed_from_u64(seed));
        let s = to_abstract(&l, Arms::default()).unwrap();
        for (_, bs) in s.iter() {
            assert_eq!(bs.location, Location::Table);
            assert!(bs.orientation.is_lying());
        }
        assert_eq!(l, random_start(&mut ChaCha8Rng::seed_from_u64(seed)));
        assert_ne!(l, random_start(&mut ChaCha8Rng::seed_from_u64(seed + 1000)));
        // Footprints keep apart from each other (to_abstract only rules out overlaps).
        for i in 0..5 {
            for j in i + 1..5 {
                let (p, q) = (l.poses[i], l.poses[j]);
                let d = ((p.x - q.x).powi(2) + (p.y - q.y).powi(2)).sqrt();
                assert!(
                    d > 0.7,
                    "seed {seed}: blocks {} and {} at {d}",
                    i + 1,
                    j + 1
                );
            }
        }
    }
}

#[test]
fn after_step_builds_every_goal_from_random_starts() {
    let tasks = TaskSet::builtin().unwrap();
    for seed in 0..100u64 {
        for t in &tasks.tasks {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut layout = random_start(&mut rng);
            let mut s = to_abstract(&layout, Arms::default()).unwrap();
            for (step, params) in build_order(&t.goal).unwrap() {
                let next = apply(&s, &step, &params).unwrap();
                let nl = after_step(&layout, &s, &next, &mut rng)
                    .unwrap_or_else(|e| panic!("seed {seed}, {}: {step}: {e}", t.name));
                assert_eq!(to_abstract(&nl, next.arms).unwrap(), next);
                for i in 0..5 {
                    if s.blocks[i] == next.blocks[i] {
                        assert_eq!(nl.poses[i], layout.poses[i], "block {} moved", i + 1);
                    }
                }
                layout = nl;
                s = next;
            }
            assert_eq!(s.blocks, t.goal.blocks);
        }
    }
}

#[test]
fn after_step_holds_its_postcondition_on_random_walks() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut ok, mut no_layout) = (0, 0);
    for _ in 0..60 {
        let mut layout = random_start(&mut rng);
        let mut s = to_abstract(&layout, Arms::default()).unwrap();
        for _ in 0..40 {
            let Some((_, next)) = random_step(&s, &mut rng) else {
                break;
            };
            match after_step(&layout, &s, &next, &mut rng) {
                Ok(nl) => {
                    assert_eq!(to_abstract(&nl, next.arms).unwrap(), next);
                    for i in 0..5 {
                        if s.blocks[i] == next.blocks[i] {
                            assert_eq!(nl.poses[i], layout.poses[i]);
                        }
                    }
                    layout = nl;
                    s = next;
                    ok += 1;
                }
                // The random walk asked for a placement the current positions cannot take
                // (e.g. a span over two blocks placed far apart): stay and try another step.
                Err(GeometryError::NoLayout { .. }) => no_layout += 1,
                Err(e) => panic!("{e}"),
            }
        }
    }
    assert!(ok > 1000, "{ok}");
    eprintln!("after_step: {ok} ok, {no_layout} without a layout");
    assert!(no_layout * 5 <= ok, "{no_layout} / {ok}");
}

#[test]
fn a_span_against_its_fixed_bases_has_no_layout() {
    // Frame, but the lintel turned perpendicular: legal for the rules, yet its two posts
    // stand left and right on one parallel foot, so no plank can join them that way.
    let tasks = TaskSet::builtin().unwrap();
    let mut s = tasks.get("Frame").unwrap().goal;
    s.block_mut(b(4)).top_face = TopFace::Perpendicular;
    s.block_mut(b(5)).top_face = TopFace::Perpendicular;
    assert!(s.validate().is_ok());
    assert!(
        matches!(canonical_layout(&s), Err(GeometryError::NoLayout { block, .. }) if block == b(4))
    );
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

    /// Any state reached by legal steps from a random start reads back from its canonical
    /// layout (or is one of the rare states with no layout at all).
    #[test]
    fn canonical_layout_round_trips(seed in 0u64..1_000_000, steps in 1usize..40) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut s = to_abstract(&random_start(&mut rng), Arms::default()).unwrap();
        for _ in 0..steps {
            let Some((_, next)) = random_step(&s, &mut rng) else { break };
            s = next;
        }
        match canonical_layout(&s) {
            Ok(l) => proptest::prop_assert_eq!(to_abstract(&l, s.arms).unwrap(), s),
            Err(e) => proptest::prop_assert!(matches!(e, GeometryError::NoLayout { .. }), "{}", e),
        }
    }
}
