//! Octree cuts: the working set of a query, found from the index alone.
//!
//! [`Store::cut`] walks the implicit octree from the coarsest level down and asks a predicate of
//! every brick it reaches whether to skip its subtree, accept it, or descend into its children.
//! Nothing is decoded. Each user is one predicate: isosurfaces accept level-0 bricks that
//! [`BrickRecord::may_cross`] the isovalue and skip the rest; a renderer skips bricks outside the
//! frustum or invisible under the transfer function and accepts the coarsest brick whose error is
//! within tolerance; a GPU page table is built from the accepted set.

use crate::format::BrickRecord;
use crate::layout::BrickKey;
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
    /// The cut of the octree under `visit`: traversal from every brick of the coarsest level down,
    /// asking `visit(key, record)` of each brick reached. Decodes nothing.
    pub fn cut(&self, mut visit: impl FnMut(BrickKey, &BrickRecord) -> Visit) -> Cut {
        let layout = self.layout();
        let top = layout.level_count() - 1;
        let mut cut = Cut::default();
        // Reversed onto the stack, so bricks pop in dense order at the top and Morton order below.
        let mut stack: Vec<BrickKey> = layout.bricks(top).collect();
        stack.reverse();
        let mut kids = Vec::with_capacity(8);
        while let Some(key) = stack.pop() {
            let rec = self.record(key).expect("keys come from the layout");
            cut.visited += 1;
            match visit(key, rec) {
                Visit::Skip => cut.skipped += 1,
                Visit::Descend if key.level > 0 => {
                    kids.clear();
                    kids.extend(layout.children(key));
                    stack.extend(kids.iter().rev());
                }
                Visit::Accept | Visit::Descend => cut.bricks.push(key),
            }
        }
        cut
    }
}
