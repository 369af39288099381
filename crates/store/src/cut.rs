//! Octree cuts: the working set of a query, found from the index alone.
//!
//! Every cut of the implicit octree is one use of [`refine`]: starting from the bricks of the
//! coarsest level, a node is made for each brick reached (`make`), asked whether and how urgently
//! it wants to split (`split`: `None` keeps it a leaf, `Some(p)` queues it, largest `p` first),
//! and split only if its children's cost keeps the leaves within a budget. The leaves cover the
//! volume exactly once. Where every split is admitted (no budget) the order of splits cannot
//! change the tree, and the leaves are read depth first ([`Refinement::depth_first`]).
//!
//! - [`Store::cut`] is the depth-first cut under a [`Visit`] predicate: isosurfaces accept level-0
//!   bricks that [`BrickRecord::may_cross`] the isovalue and skip the rest; a GPU page table is
//!   built from the accepted set.
//! - A renderer's frame plan refines largest projected voxel first within a cache budget.
//! - Mixed-level isosurfaces refine by an error or distance test, then balance the cut.
//!
//! Nothing is decoded.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::format::BrickRecord;
use crate::layout::{BrickKey, Layout};
use crate::store::Store;

/// What a cut does with a brick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Visit {
    /// Leave out the brick and everything under it.
    Skip,
    /// Take the brick into the cut; its children are not visited.
    Accept,
    /// Visit the children instead (at level 0, the same as `Accept`).
    Descend,
}

/// The bricks a cut accepted, in traversal order (depth first from the coarsest level, children
/// in Morton order), with counts for statistics.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Cut {
    /// The accepted bricks.
    pub bricks: Vec<BrickKey>,
    /// Bricks the predicate was asked about.
    pub visited: u64,
    /// Bricks the predicate skipped (each with its whole subtree).
    pub skipped: u64,
}

impl Store {
    /// The cut of the octree under `visit`, asked once of each brick reached (every brick of the
    /// coarsest level, and the children of each brick it descends into, coarser bricks before
    /// their children). Decodes nothing.
    pub fn cut(&self, mut visit: impl FnMut(BrickKey, &BrickRecord) -> Visit) -> Cut {
        let tree = refine(
            self.layout(),
            |key| visit(key, self.record(key).expect("keys come from the layout")),
            |_, v| (*v == Visit::Descend).then_some(()),
            |_| 0,
            u64::MAX,
        );
        let mut cut = Cut {
            visited: tree.made(),
            ..Cut::default()
        };
        for (key, v) in tree.depth_first() {
            match v {
                Visit::Skip => cut.skipped += 1,
                Visit::Accept | Visit::Descend => cut.bricks.push(key),
            }
        }
        cut
    }
}

/// A refinement of the octree (see [`refine`]): every node kept, which were split, and how many
/// splits the budget refused.
#[derive(Clone, Debug)]
pub struct Refinement<N> {
    keys: Vec<BrickKey>,
    nodes: Vec<N>,
    /// Per node, the range of its children in `nodes` (empty for a leaf): a family is kept
    /// together, in Morton order.
    kids: Vec<(usize, usize)>,
    /// The first `roots` nodes are the coarsest level's bricks, in dense order.
    roots: usize,
    made: u64,
    refused: u64,
}

impl<N> Refinement<N> {
    /// Nodes made, refused families included (for a cut without budget: the bricks visited).
    pub fn made(&self) -> u64 {
        self.made
    }

    /// Splits the budget refused (those nodes stayed leaves).
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// The leaves in the order they were made: the coarsest level's unsplit bricks in dense
    /// order, then each admitted family's unsplit children in the order of the splits.
    pub fn leaves(&self) -> impl Iterator<Item = (BrickKey, &N)> {
        (0..self.nodes.len())
            .filter(|&i| self.is_leaf(i))
            .map(|i| (self.keys[i], &self.nodes[i]))
    }

    /// [`Refinement::leaves`], owned.
    pub fn into_leaves(self) -> impl Iterator<Item = (BrickKey, N)> {
        let kids = self.kids;
        self.keys
            .into_iter()
            .zip(self.nodes)
            .zip(kids)
            .filter(|(_, (a, b))| a == b)
            .map(|(kn, _)| kn)
    }

    /// The leaves depth first: the coarsest level in dense order, each split brick replaced by
    /// its children's leaves in Morton order.
    pub fn depth_first(&self) -> impl Iterator<Item = (BrickKey, &N)> {
        let mut stack: Vec<usize> = (0..self.roots).rev().collect();
        std::iter::from_fn(move || {
            while let Some(i) = stack.pop() {
                let (a, b) = self.kids[i];
                if a == b {
                    return Some((self.keys[i], &self.nodes[i]));
                }
                stack.extend((a..b).rev());
            }
            None
        })
    }

    fn is_leaf(&self, i: usize) -> bool {
        let (a, b) = self.kids[i];
        a == b
    }

    fn push(&mut self, key: BrickKey, node: N) {
        self.keys.push(key);
        self.nodes.push(node);
        self.kids.push((0, 0));
    }
}

/// Refines the octree of `layout` from its coarsest level.
///
/// Each brick reached is made a node by `make` (the coarsest level's in dense order, then each
/// family, in Morton order, as its parent is split). `split(key, node)`, asked of every node above
/// level 0 when it is made, says whether it wants to split: `None` keeps it a leaf, `Some(p)`
/// queues it. Splits are taken largest `p` first, ties in the order made. A split is admitted
/// when the leaves' total `cost`, with the node replaced by its children, stays within `budget`;
/// a refused one leaves the node a leaf (its children are dropped, counted in
/// [`Refinement::refused`]), and refinement goes on with the next. The coarsest level is kept
/// whatever it costs.
///
/// The leaves cover the volume exactly once. With no budget (`u64::MAX` and costs that cannot
/// overflow it) every split is admitted, so the tree is the same in any split order and `P` may
/// be `()`.
pub fn refine<N, P: Ord>(
    layout: &Layout,
    mut make: impl FnMut(BrickKey) -> N,
    mut split: impl FnMut(BrickKey, &N) -> Option<P>,
    mut cost: impl FnMut(&N) -> u64,
    budget: u64,
) -> Refinement<N> {
    let top = layout.level_count() - 1;
    let mut tree = Refinement {
        keys: Vec::new(),
        nodes: Vec::new(),
        kids: Vec::new(),
        roots: 0,
        made: 0,
        refused: 0,
    };
    for key in layout.bricks(top) {
        let node = make(key);
        tree.push(key, node);
    }
    tree.roots = tree.nodes.len();
    tree.made = tree.roots as u64;
    let mut used: u64 = tree.nodes.iter().map(&mut cost).sum();
    let mut queue = BinaryHeap::new();
    let mut offer =
        |tree: &Refinement<N>, i: usize, queue: &mut BinaryHeap<(P, Reverse<usize>)>| {
            let key = tree.keys[i];
            if key.level > 0
                && let Some(p) = split(key, &tree.nodes[i])
            {
                queue.push((p, Reverse(i)));
            }
        };
    for i in 0..tree.roots {
        offer(&tree, i, &mut queue);
    }
    let mut family: Vec<(BrickKey, N)> = Vec::with_capacity(8);
    while let Some((_, Reverse(i))) = queue.pop() {
        family.clear();
        family.extend(layout.children(tree.keys[i]).map(|k| (k, make(k))));
        tree.made += family.len() as u64;
        let grown: u64 = family.iter().map(|(_, n)| cost(n)).sum();
        let after = used - cost(&tree.nodes[i]) + grown;
        if after > budget {
            tree.refused += 1;
            continue;
        }
        used = after;
        let start = tree.nodes.len();
        for (k, n) in family.drain(..) {
            tree.push(k, n);
        }
        tree.kids[i] = (start, tree.nodes.len());
        for j in start..tree.nodes.len() {
            offer(&tree, j, &mut queue);
        }
    }
    tree
}

#[cfg(test)]
mod tests {
    use super::*;
    use brickvol_volume::Grid;
    use std::collections::HashMap;

    fn layouts() -> Vec<Layout> {
        [
            ([20, 13, 9], 4, None),
            ([33, 8, 17], 4, None),
            ([1, 1, 1], 4, None),
            ([40, 40, 40], 4, Some(2)), // several bricks at the top
        ]
        .into_iter()
        .map(|(d, b, m)| Layout::new(Grid::new(d), b, 1, m))
        .collect()
    }

    /// A deterministic pseudo-random number of a key and a seed.
    fn hash(key: BrickKey, seed: u64) -> u64 {
        let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
        for v in [key.level, key.coord[0], key.coord[1], key.coord[2]] {
            h = (h ^ u64::from(v)).wrapping_mul(0x100_0000_01b3);
            h ^= h >> 29;
        }
        h
    }

    /// How often each level-0 voxel lies under one of `leaves`.
    fn coverage(lay: &Layout, leaves: impl Iterator<Item = BrickKey>) -> Vec<u32> {
        let d = lay.grid().dims;
        let mut n = vec![0u32; d.iter().product()];
        for k in leaves {
            let r = lay.footprint(k.level as usize, lay.core(k));
            for z in r.lo[2]..r.hi[2] {
                for y in r.lo[1]..r.hi[1] {
                    for x in r.lo[0]..r.hi[0] {
                        n[(z * d[1] + y) * d[0] + x] += 1;
                    }
                }
            }
        }
        n
    }

    /// The depth-first cut as `Store::cut` walked it before `refine`: a stack of keys.
    fn stack_cut(lay: &Layout, descend: impl Fn(BrickKey) -> bool) -> (Vec<BrickKey>, u64) {
        let mut stack: Vec<BrickKey> = lay.bricks(lay.level_count() - 1).collect();
        stack.reverse();
        let (mut out, mut visited) = (Vec::new(), 0);
        while let Some(k) = stack.pop() {
            visited += 1;
            if k.level > 0 && descend(k) {
                let mut kids: Vec<BrickKey> = lay.children(k).collect();
                kids.reverse();
                stack.extend(kids);
            } else {
                out.push(k);
            }
        }
        (out, visited)
    }

    #[test]
    fn every_cut_covers_the_volume_once() {
        for lay in layouts() {
            for seed in 0..8 {
                for budget in [u64::MAX, 0, 3, 10, 40] {
                    let tree = refine(
                        &lay,
                        |k| k,
                        |k, _| (!hash(k, seed).is_multiple_of(3)).then(|| hash(k, seed + 99)),
                        |_| 1,
                        budget,
                    );
                    let once = |c: Vec<u32>| c.iter().all(|&n| n == 1);
                    assert!(once(coverage(&lay, tree.leaves().map(|l| l.0))));
                    assert!(once(coverage(&lay, tree.depth_first().map(|l| l.0))));
                    assert_eq!(tree.leaves().count(), tree.depth_first().count());
                    assert!(tree.leaves().all(|(k, n)| k == *n));
                }
            }
        }
    }

    #[test]
    fn depth_first_is_the_stack_walk() {
        for lay in layouts() {
            for seed in 0..8 {
                let descend = |k: BrickKey| !hash(k, seed).is_multiple_of(4);
                let tree = refine(
                    &lay,
                    |k| k,
                    |k, _| descend(k).then_some(()),
                    |_| 0,
                    u64::MAX,
                );
                let (want, visited) = stack_cut(&lay, descend);
                let got: Vec<BrickKey> = tree.depth_first().map(|l| l.0).collect();
                assert_eq!(got, want);
                assert_eq!(tree.made(), visited);
                assert_eq!(tree.refused(), 0);
            }
        }
    }

    #[test]
    fn splits_go_largest_first_and_leaves_in_the_order_made() {
        for lay in layouts() {
            let mut made = Vec::new();
            let prio = |k: BrickKey| hash(k, 7) % 5;
            let tree = refine(
                &lay,
                |k| {
                    made.push(k);
                    k
                },
                |k, _| Some(prio(k)),
                |_| 0,
                u64::MAX,
            );
            // Families are made as their parents split: the parents' order is the split order,
            // which must take the largest priority available, the earliest made among equals.
            let parents: Vec<BrickKey> =
                made.iter()
                    .filter_map(|k| lay.parent(*k))
                    .fold(Vec::new(), |mut v, p| {
                        if v.last() != Some(&p) {
                            v.push(p);
                        }
                        v
                    });
            let pos: HashMap<BrickKey, usize> =
                made.iter().enumerate().map(|(i, k)| (*k, i)).collect();
            let mut open: Vec<BrickKey> = made[..lay.bricks(lay.level_count() - 1).count()]
                .iter()
                .copied()
                .filter(|k| k.level > 0)
                .collect();
            for p in parents {
                let best = open
                    .iter()
                    .copied()
                    .max_by_key(|k| (prio(*k), Reverse(pos[k])))
                    .unwrap();
                assert_eq!(p, best);
                open.retain(|k| *k != p);
                open.extend(lay.children(p).filter(|k| k.level > 0));
            }
            assert!(open.is_empty());
            // Leaves in the order made.
            let leaves: Vec<BrickKey> = tree.leaves().map(|l| l.0).collect();
            let mut sorted = leaves.clone();
            sorted.sort_by_key(|k| pos[k]);
            assert_eq!(leaves, sorted);
            assert!(leaves.iter().all(|k| k.level == 0));
        }
    }

    #[test]
    fn the_budget_is_respected() {
        for lay in layouts() {
            let roots = lay.bricks(lay.level_count() - 1).count() as u64;
            for budget in [0, 1, roots, roots + 5, roots + 30, 500, u64::MAX] {
                // Cost: 1 per brick, 0 for bricks a predicate calls empty.
                let cost = |k: &BrickKey| u64::from(!hash(*k, 3).is_multiple_of(4));
                let tree = refine(&lay, |k| k, |k, _| Some(hash(k, 5)), cost, budget);
                let used: u64 = tree.leaves().map(|(k, _)| cost(&k)).sum();
                let root_cost: u64 = lay.bricks(lay.level_count() - 1).map(|k| cost(&k)).sum();
                assert!(used <= budget.max(root_cost), "budget {budget}: {used}");
                if budget == u64::MAX {
                    assert_eq!(tree.refused(), 0);
                    assert!(tree.leaves().all(|(k, _)| k.level == 0));
                }
                // A refused split made its family but kept none of it.
                let kept = tree.leaves().count() as u64;
                assert!(tree.made() >= kept);
                if tree.refused() == 0 {
                    assert!(tree.leaves().all(|(k, _)| k.level == 0));
                }
            }
        }
    }

    #[test]
    fn level_zero_is_never_asked() {
        for lay in layouts() {
            let tree = refine(
                &lay,
                |k| k,
                |k, _| {
                    assert!(k.level > 0);
                    Some(())
                },
                |_| 0,
                u64::MAX,
            );
            assert_eq!(
                tree.depth_first().count(),
                lay.level(0).unwrap().brick_count()
            );
        }
    }
}
