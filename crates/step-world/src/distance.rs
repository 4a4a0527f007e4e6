//! Distances between states (SPEC §2.2) and the relabelings behind them.
//!
//! `d(S, S')` counts the attributes (of 20) that differ. The blocks are identical, so a
//! goal is met by any numbering of its roles: `d_T(S, T)` is the minimum of `d` over the
//! 120 relabelings of the goal, with block numbers inside `location` renamed too. A
//! [`Goal`] computes the distinct relabelings once, so `d_T` is a scan of at most 120 small
//! arrays.

use crate::block::{BLOCK_COUNT, BlockId, BlockState};
use crate::state::State;

/// A bijection of the five blocks: block `i + 1` becomes `self.0[i]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Relabeling(pub [BlockId; BLOCK_COUNT]);

impl Relabeling {
    /// The identity.
    pub const IDENTITY: Relabeling = Relabeling(BlockId::ALL);

    /// All 120 bijections, in lexicographic order (identity first).
    pub fn all() -> Vec<Relabeling> {
        let mut out = Vec::with_capacity(120);
        let mut cur = BlockId::ALL;
        permute(&mut cur, 0, &mut out);
        out.sort_by_key(|r| r.0);
        out
    }

    /// Where block `b` goes.
    pub fn map(&self, b: BlockId) -> BlockId {
        self.0[b.index()]
    }

    /// Rename the blocks of `blocks`: the block numbered `b` becomes `self.map(b)`, and so
    /// does every mention of `b` in a location.
    pub fn apply(&self, blocks: &[BlockState; BLOCK_COUNT]) -> [BlockState; BLOCK_COUNT] {
        let mut out = *blocks;
        for (b, bs) in BlockId::ALL.iter().zip(blocks.iter()) {
            let mut renamed = *bs;
            renamed.location = bs.location.rename(|x| self.map(x));
            out[self.map(*b).index()] = renamed;
        }
        out
    }
}

fn permute(cur: &mut [BlockId; BLOCK_COUNT], k: usize, out: &mut Vec<Relabeling>) {
    if k == BLOCK_COUNT {
        out.push(Relabeling(*cur));
        return;
    }
    for i in k..BLOCK_COUNT {
        cur.swap(k, i);
        permute(cur, k + 1, out);
        cur.swap(k, i);
    }
}

/// `d(S, S')`: how many of the 20 attributes differ (0..=20). Arms are not compared.
pub fn distance(a: &State, b: &State) -> u32 {
    block_distance(&a.blocks, &b.blocks)
}

/// `d` over bare block arrays.
pub fn block_distance(a: &[BlockState; BLOCK_COUNT], b: &[BlockState; BLOCK_COUNT]) -> u32 {
    a.iter().zip(b.iter()).map(|(x, y)| x.distance(y)).sum()
}

/// A goal state with its distinct relabelings, for fast `d_T` and `Tp`.
#[derive(Debug, Clone)]
pub struct Goal {
    goal: [BlockState; BLOCK_COUNT],
    relabeled: Vec<([BlockState; BLOCK_COUNT], Relabeling)>,
}

impl Goal {
    /// Precompute the distinct relabelings of `goal`.
    pub fn new(goal: &State) -> Self {
        let mut relabeled: Vec<([BlockState; BLOCK_COUNT], Relabeling)> = Vec::new();
        for r in Relabeling::all() {
            let g = r.apply(&goal.blocks);
            if !relabeled.iter().any(|(x, _)| *x == g) {
                relabeled.push((g, r));
            }
        }
        Goal {
            goal: goal.blocks,
            relabeled,
        }
    }

    /// The goal as written in the task file.
    pub fn blocks(&self) -> &[BlockState; BLOCK_COUNT] {
        &self.goal
    }

    /// The distinct relabeled goals (the written one first).
    pub fn relabelings(&self) -> impl Iterator<Item = &[BlockState; BLOCK_COUNT]> {
        self.relabeled.iter().map(|(g, _)| g)
    }

    /// `d_T(S, T)`: the minimum `d` over relabelings (0..=20).
    pub fn distance(&self, s: &State) -> u32 {
        self.distance_blocks(&s.blocks)
    }

    /// `d_T` over a bare block array.
    pub fn distance_blocks(&self, s: &[BlockState; BLOCK_COUNT]) -> u32 {
        let mut best = u32::MAX;
        for (g, _) in &self.relabeled {
            let d = block_distance(s, g);
            if d < best {
                best = d;
                if d == 0 {
                    break;
                }
            }
        }
        best
    }

    /// The relabeling that attains `d_T` (the first in lexicographic order among ties),
    /// with the relabeled goal.
    pub fn closest(&self, s: &State) -> (Relabeling, [BlockState; BLOCK_COUNT], u32) {
        let mut best = (Relabeling::IDENTITY, self.goal, u32::MAX);
        for (g, r) in &self.relabeled {
            let d = block_distance(&s.blocks, g);
            if d < best.2 {
                best = (*r, *g, d);
            }
        }
        best
    }

    /// Is the state an intermediate state of this goal (SPEC §2.6)? True iff some relabeling
    /// makes every non-neutral block of `s` equal, in all four attributes, to its role.
    pub fn consistent(&self, s: &State) -> bool {
        self.relabeled.iter().any(|(g, _)| {
            s.blocks
                .iter()
                .zip(g.iter())
                .all(|(x, y)| x.is_neutral() || x == y)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::block::{Base, Location, Orientation, SpecificLocation, TopFace};

    #[test]
    fn there_are_120_distinct_bijections() {
        let all = Relabeling::all();
        assert_eq!(all.len(), 120);
        assert_eq!(all[0], Relabeling::IDENTITY);
        let mut sorted: Vec<_> = all.iter().map(|r| r.0).collect();
        sorted.dedup();
        assert_eq!(sorted.len(), 120);
    }

    #[test]
    fn relabeling_renames_locations() {
        let b = |n| BlockId::new(n).unwrap();
        let mut s = [BlockState::on_table(Orientation::LieOnFace, TopFace::Parallel); 5];
        s[1] = BlockState {
            location: Location::On(Base::One(b(1))),
            orientation: Orientation::Stand,
            top_face: TopFace::Parallel,
            specific_location: SpecificLocation::Center,
        };
        // Swap blocks 1 and 2: now block 1 stands on block 2.
        let r = Relabeling([b(2), b(1), b(3), b(4), b(5)]);
        let t = r.apply(&s);
        assert_eq!(t[0].location, Location::On(Base::One(b(2))));
        assert_eq!(t[1].location, Location::Table);
        let g = Goal::new(&State::from_blocks(s));
        assert_eq!(g.distance(&State::from_blocks(t)), 0);
        assert_eq!(block_distance(&s, &t), 3 + 3);
    }
}
