//! Mixed-level isosurfaces: each part of the volume at the coarsest level its error allows, joined
//! without cracks.
//!
//! **The cut.** [`lod_cut`] covers the volume with bricks of the octree (*leaves*): a brick is a
//! leaf when its footprint range cannot cross the isovalue, when it is at level 0, or when the
//! caller's test says it is fine enough (for [`LodSelect::Tolerance`], its `error_max` is within
//! the tolerance). The cut is then *balanced*: leaves that touch (by a face, an edge or a corner)
//! differ by at most one level, splitting coarser ones as needed.
//!
//! **One lattice.** The store's levels are cell-centred (a level-`l` voxel sits at level-0
//! coordinate `2^l·i + (2^l − 1)/2`), so their samples are not nested. Here a leaf of level `l`
//! is polygonised on the *vertex-nested* lattice of level-0 points whose coordinates are multiples
//! of `2^l` (and the last voxel of each axis), each valued by the level's trilinear interpolant
//! `T_l` there. The store guarantees `|T_l(p) − T_0(p)| ≤ error_max` over the brick, so a leaf's
//! samples are within its bound of the level-0 voxels at the same points. A point several leaves
//! share takes the value of the finest of them, computed by one function, so every leaf sees the
//! same value there.
//!
//! **Transition cells.** Where a leaf touches a finer one, its boundary cells become polyhedra: a
//! face on the finer leaf is split into that leaf's cells' faces, and an edge a finer leaf touches
//! gains its midpoint. Such a cell is polygonised as the tables of [`crate::cell`] are derived:
//! on every face polygon the inside points are cut off by segments oriented with the inside on
//! the left, ambiguous squares decided by the asymptotic decider exactly as the finer leaf's cells
//! decide them, and the segments close into loops around the cell, each a polygon of the surface.
//! Every face is cut the same way by the two cells that share it, so the surface has no crack
//! between levels (the method of Transvoxel, Lengyel 2010, derived for any face split rather than
//! tabulated). Cells that are not transition cells are ordinary MC33 cells; a leaf's interior
//! ones are made by the level-0 extractor run on its lattice.
//!
//! **Limits.** Without an apron, the samples of a leaf's first half voxel lie in the cell that
//! starts in the brick before it, whose bound is that brick's, not this one's: the tolerance
//! then holds for every cell but those. A NaN drops a whole transition cell, so next to NaN
//! voxels on a seam between levels the surface's open edge sits a coarse cell away from them.

// Axes and faces are numbered: loops over their indices read as the geometry does.
#![allow(clippy::needless_range_loop)]

use std::collections::{HashMap, HashSet};
use std::sync::Mutex;
use std::time::Instant;

use brickvol_store::{Accessor, BrickKey, Layout, Store, StoreError, refine};
use brickvol_volume::{Grid, Scalar, with_scalar};
use rayon::prelude::*;

use crate::cell::{self, EDGE_LO, FACE_CCW, Method, Tables, edge_hi};
use crate::extract::{BlockMesh, BlockRange, Frame, Merger, MeshSink, Scratch};
use crate::surface::{IsoError, IsoOptions, IsoPhases, IsoStats};

/// How [`lod_cut`] picks each brick's level.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LodSelect {
    /// The coarsest brick whose stored error bound (`error_max`, in data units) is at most this.
    Tolerance(f64),
    /// Every brick at this level or finer (the uniform cut of one level, balanced: a test of the
    /// machinery against single-level extraction).
    Level(usize),
    /// By distance from a point of interest (world units), as a viewer refines near the eye: a
    /// brick of level `l ≥ 1` is fine enough when its box is at least `radius · 2^(l−1)` away.
    Focus {
        /// The point.
        point: [f64; 3],
        /// The distance within which level 0 is used.
        radius: f64,
    },
}

/// A balanced cover of the volume by bricks of mixed levels.
#[derive(Clone, Debug)]
pub struct LodCut {
    /// The leaves, in a fixed order (depth first from the coarsest level).
    leaves: Vec<BrickKey>,
    set: HashSet<BrickKey>,
    /// Index records the selection read.
    pub records_read: u64,
}

impl LodCut {
    /// The leaves, in a fixed order (depth first from the coarsest level); they cover the
    /// volume, and touching ones differ by one level at most.
    pub fn leaves(&self) -> &[BrickKey] {
        &self.leaves
    }

    /// Whether `key` is a leaf.
    pub fn contains(&self, key: BrickKey) -> bool {
        self.set.contains(&key)
    }
}

/// Whether a brick's cells can cross `iso`: its footprint range, with the apron; without one,
/// the ranges of its same-level neighbours too (its boundary cells reach into them).
fn active(store: &Store, key: BrickKey, iso: f32) -> bool {
    let Some(rec) = store.record(key) else {
        return false;
    };
    let layout = store.layout();
    if layout.apron() > 0 {
        return rec.may_cross(iso);
    }
    let (mut lo, mut hi, mut any) = (f32::INFINITY, f32::NEG_INFINITY, false);
    for d in Layout::NEIGHBOURS.iter().chain(std::iter::once(&[0, 0, 0])) {
        if let Some(n) = layout.neighbor(key, *d)
            && let Some(r) = store.record(n)
            && !r.is_all_nan()
        {
            lo = lo.min(r.min);
            hi = hi.max(r.max);
            any = true;
        }
    }
    any && lo < iso && iso <= hi
}

/// The leaf of `leaves` that covers `key` (`key` itself or an ancestor), if any.
fn leaf_over(layout: &Layout, leaves: &HashSet<BrickKey>, key: BrickKey) -> Option<BrickKey> {
    (key.level as usize..layout.level_count())
        .filter_map(|m| layout.ancestor(key, m))
        .find(|k| leaves.contains(k))
}

/// The balanced cut for `iso` under `select` (see the module's documentation).
pub fn lod_cut(store: &Store, iso: f32, select: LodSelect) -> LodCut {
    let layout = store.layout();
    let fine = |key: BrickKey| {
        let l = key.level as usize;
        !active(store, key, iso)
            || match select {
                LodSelect::Tolerance(e) => store
                    .record(key)
                    .is_some_and(|r| f64::from(r.error_max) <= e),
                LodSelect::Level(level) => l <= level,
                LodSelect::Focus { point, radius } => {
                    let (lo, hi) = layout.lattice_box(key);
                    let d = layout.distance(point, lo.map(|v| v as f64), hi.map(|v| v as f64));
                    d >= radius * (1u64 << (l - 1)) as f64
                }
            }
    };
    let tree = refine(
        layout,
        |_| (),
        |k, _| (!fine(k)).then_some(()),
        |_| 0,
        u64::MAX,
    );
    let records_read = tree.made();
    let leaves: Vec<BrickKey> = tree.depth_first().map(|(k, _)| k).collect();
    let mut set: HashSet<BrickKey> = leaves.iter().copied().collect();
    // Balance: no leaf may touch one two or more levels finer. Splitting a leaf can unbalance
    // its own neighbours, so the children go back on the work list.
    let mut work = leaves;
    while let Some(f) = work.pop() {
        if !set.contains(&f) {
            continue;
        }
        for d in Layout::NEIGHBOURS {
            let Some(n) = layout.neighbor(f, d) else {
                continue;
            };
            while let Some(a) = leaf_over(layout, &set, n) {
                if a.level < f.level + 2 {
                    break;
                }
                set.remove(&a);
                for k in layout.children(a) {
                    set.insert(k);
                    work.push(k);
                }
            }
        }
    }
    // The leaves in depth-first order from the top (a fixed order for the merge).
    let ordered = refine(
        layout,
        |_| (),
        |k, _| (!set.contains(&k)).then_some(()),
        |_| 0,
        u64::MAX,
    );
    LodCut {
        leaves: ordered
            .depth_first()
            .map(|(k, _)| k)
            .filter(|k| set.contains(k))
            .collect(),
        set,
        records_read,
    }
}

/// Edge keys: the level-0 linear index of a segment's lower end, its axis and its length, packed
/// (see [`LeafCtx::vertex`]).
const KEY_LINEAR_BITS: u32 = 46;
const KEY_MAX_LENGTH: i64 = 1 << 15;

/// The mixed-level isosurface over `cut` (from [`lod_cut`]) into `sink`: see the module's
/// documentation. `options.level` is ignored, and `options.method` must be [`Method::Mc33`].
/// Leaves that cannot cross the isovalue are never read. Culling is always on
/// (`options.cull` is not looked at).
pub fn isosurface_lod_into(
    store: &Store,
    cut: &LodCut,
    options: &IsoOptions,
    sink: &mut dyn MeshSink,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<IsoStats, IsoError> {
    crate::Extractor::default().isosurface_lod_into(store, cut, options, sink, progress)
}

/// The buffers of mixed-level extraction an [`crate::Extractor`] keeps from call to call:
/// per-thread parts, and coarse leaves' work buffers (at most one per thread in use).
#[derive(Default)]
pub(crate) struct LodPools {
    parts: Mutex<Vec<LeafScratch>>,
    works: Mutex<Vec<Work>>,
}

/// [`isosurface_lod_into`] with the buffers of `pools`.
pub(crate) fn lod_into(
    pools: &LodPools,
    store: &Store,
    cut: &LodCut,
    options: &IsoOptions,
    sink: &mut dyn MeshSink,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<IsoStats, IsoError> {
    if !options.iso.is_finite() {
        return Err(IsoError::BadIso(options.iso));
    }
    if options.method != Method::Mc33 {
        return Err(IsoError::LodMethod(options.method.name()));
    }
    let t0 = Instant::now();
    let layout = store.layout();
    let grid = *layout.grid();
    let d0 = grid.dims;
    let points = d0.iter().try_fold(1u64, |a, &d| a.checked_mul(d as u64));
    if points.is_none_or(|p| p >= 1 << KEY_LINEAR_BITS) || layout.level_count() > 16 {
        return Err(IsoError::TooLarge { level: 0, dims: d0 });
    }
    // The leaves to polygonise: those that can cross. Any other leaf has no surface: its own
    // level's values are inside its footprint range, and so are a finer neighbour's values on
    // its boundary (they interpolate voxels within the apron's footprint; without an apron,
    // `active` takes the neighbours' ranges too), all on one side of the isovalue.
    let work: Vec<BrickKey> = cut
        .leaves
        .par_iter()
        .copied()
        .filter(|&k| active(store, k, options.iso))
        .collect();
    let t_cut = t0.elapsed().as_secs_f64();

    let mut merger = Merger::new(grid.origin);
    let frame = Frame {
        iso: options.iso,
        method: Method::Mc33,
        level_dims: d0,
        grid: &grid,
        normals: options.normals,
    };
    let mut per_level = vec![0u64; layout.level_count()];
    for k in &work {
        per_level[k.level as usize] += 1;
    }
    let (pool, works) = (&pools.parts, &pools.works);
    let mut empty = 0u64;
    let made = crate::surface::in_batches(
        &work,
        sink,
        &mut merger,
        pool,
        &|scratch: &mut LeafScratch, i, key| {
            with_scalar!(store.scalar(), T => {
                if key.level == 0 {
                    // Level 0 touches nothing finer: its own voxels everywhere, every cell an
                    // ordinary one, as the level-0 extractor makes them.
                    crate::surface::brick_mesh::<T>(store, key, 2 * i, &frame, true, &mut scratch.fast)
                } else {
                    scratch.work = works.lock().expect("not poisoned").pop().unwrap_or_default();
                    let made = leaf_mesh::<T>(store, cut, key, 2 * i, options, &grid, scratch);
                    works
                        .lock()
                        .expect("not poisoned")
                        .push(std::mem::take(&mut scratch.work));
                    made
                }
            })
        },
        // A coarse leaf is two blocks of the merge (its interior and the rest): count leaves.
        &mut |outs, batch| {
            let mut made = vec![false; batch.len()];
            for r in outs.iter().flat_map(|o| &o.blocks) {
                made[r.index / 2 - batch.start] |= !r.triangles.is_empty();
            }
            empty += made.iter().filter(|&&m| !m).count() as u64;
        },
        progress,
    )?;
    let (extract_s, triangles) = (made.extract, made.triangles);
    let seconds = t0.elapsed().as_secs_f64();
    let bytes_stored = work
        .iter()
        .filter_map(|&k| store.record(k))
        .map(|r| u64::from(r.length))
        .sum();
    Ok(IsoStats {
        iso: options.iso,
        method: options.method.name(),
        level: work.iter().map(|k| k.level as usize).min().unwrap_or(0),
        triangles,
        vertices: merger.vertices() as usize,
        seconds,
        phases: IsoPhases {
            cut: t_cut,
            extract: extract_s,
            merge: seconds - t_cut - extract_s,
        },
        bricks_total: cut.leaves.len() as u64,
        bricks_visited: work.len() as u64,
        bricks_skipped: (cut.leaves.len() - work.len()) as u64,
        bricks_empty: empty,
        records_read: cut.records_read,
        cells: merger.counts,
        level_voxels: d0.iter().map(|&d| d as u64).product(),
        bytes_stored,
        area: merger.area,
        volume: merger.volume,
        border_keys: merger.keys() as u64,
        lod_leaves: per_level,
    })
}

/// Per-thread buffers.
#[derive(Default)]
struct LeafScratch {
    /// The level-0 extractor's buffers; its `out` holds every leaf's part.
    fast: Scratch,
    /// A coarse leaf's buffers while it is made (from the pool, back after).
    work: Work,
}

impl crate::surface::Part for LeafScratch {
    fn out(&self) -> &BlockMesh {
        &self.fast.out
    }
    fn out_mut(&mut self) -> &mut BlockMesh {
        &mut self.fast.out
    }
}

/// The buffers of one coarse leaf, pooled: at most one per thread is in use, where every
/// piece of a parallel batch keeps its own output until the merge.
#[derive(Default)]
struct Work {
    values: Vec<f32>,
    bits: Vec<u8>,
    /// The separable passes of the lattice's values: one payload plane's x lerps, two planes'
    /// y lerps.
    xs: Vec<f32>,
    ys: Vec<f32>,
    ids: HashMap<u64, u32, crate::extract::KeyHash>,
    /// Gradients made, by level-0 linear index.
    grads: HashMap<u64, [f64; 3], crate::extract::KeyHash>,
    /// The finer level's values on the leaf's sides next to finer leaves (moved into the
    /// leaf's context while it is made).
    planes: Vec<FinePlane>,
    tube: Vec<[u8; 3]>,
}

/// The finer level's values over one side of a leaf (a plane of its boundary a finer leaf
/// touches), at half the leaf's step: sampled in one tight pass before the cells are made.
/// (Sampled one at a time between the work of transition cells, each read waited on memory:
/// 450 ns a point, most of a coarse leaf's time.)
#[derive(Default)]
struct FinePlane {
    axis: usize,
    /// The leaf's high side (else its low side) along `axis`.
    high: bool,
    /// The plane's level-0 coordinate along `axis`.
    at: i64,
    /// Level-0 coordinates of the grid along the other two axes (`axis + 1`, `axis + 2`, mod 3):
    /// the leaf's range at half its step, and its far end.
    coords: [Vec<i64>; 2],
    /// Per grid point (the first of `coords` fastest): the finer leaf's value, NaN where no finer
    /// leaf has the point.
    values: Vec<f32>,
    fine: Vec<bool>,
    /// Per lattice cell of the face (the first other axis fastest): whether a finer leaf has
    /// the midpoint of one of its edges, making the leaf's cell there a transition cell.
    cells: Vec<bool>,
}

impl FinePlane {
    /// The index of level-0 coordinate `c` in `coords[i]`, when it is one of them.
    /// (`half` is a power of two.)
    #[inline]
    fn index(&self, i: usize, c: i64, half: i64) -> Option<usize> {
        let cs = &self.coords[i];
        let (lo, hi) = (cs[0], *cs.last().expect("a point"));
        if c == hi {
            Some(cs.len() - 1)
        } else if c >= lo && c < hi && (c - lo) & (half - 1) == 0 {
            Some(((c - lo) >> half.trailing_zeros()) as usize)
        } else {
            None
        }
    }

    /// The value at grid point `(u, w)` when a finer leaf has it.
    #[inline]
    fn fine_at(&self, u: usize, w: usize) -> Option<f32> {
        let at = w * self.coords[0].len() + u;
        self.fine[at].then(|| self.values[at])
    }

    /// Whether this plane is the face of the leaf's cell `idx` (lattice indices; `n` lattice
    /// points per axis), and the face's cell index then.
    #[inline]
    fn face_of(&self, idx: [usize; 3], n: [usize; 3]) -> Option<usize> {
        let a = self.axis;
        let on = if self.high {
            idx[a] + 2 == n[a]
        } else {
            idx[a] == 0
        };
        let (u, w) = ((a + 1) % 3, (a + 2) % 3);
        on.then(|| idx[w] * (n[u] - 1) + idx[u])
    }
}

/// What a leaf needs to value points and name edges.
struct LeafCtx<'s, 'g, T> {
    level: usize,
    step: i64,
    /// Closed region in level-0 coordinates.
    lo: [i64; 3],
    hi: [i64; 3],
    /// Lattice coordinates per axis.
    coords: [Vec<i64>; 3],
    /// Level-0 extent of a brick of this level.
    extent: i64,
    key: BrickKey,
    /// Same-level neighbour slots (index `(dz+1)·9 + (dy+1)·3 + dx+1`) subdivided into finer
    /// leaves.
    split: [bool; 27],
    d0: [usize; 3],
    grid: &'g Grid,
    iso: f32,
    normals: bool,
    acc: Accessor<'s, T>,
    fine: Option<Accessor<'s, T>>,
    dims: [usize; 3],
    fine_dims: [usize; 3],
    failed: Option<StoreError>,
    /// The planes (level-0 coordinates, low and high) bounding the interior cells when the
    /// level-0 extractor made them.
    inner: Option<([i64; 3], [i64; 3])>,
    /// The finer level's values on the sides finer leaves touch ([`LeafCtx::fine_planes`]).
    planes: Vec<FinePlane>,
}

impl<T: Scalar> LeafCtx<'_, '_, T> {
    /// `T_m` at level-0 point `p` (clamped into the volume), through `acc` of level `m`.
    fn sample(
        acc: &mut Accessor<'_, T>,
        m: usize,
        dims: [usize; 3],
        p: [i64; 3],
        d0: [usize; 3],
        failed: &mut Option<StoreError>,
    ) -> f32 {
        let w: [(i64, f32); 3] = std::array::from_fn(|a| axis_weight(p[a], m, dims[a], d0[a]));
        Self::sample_at(acc, w, failed)
    }

    /// `T_m` from the lower voxels and weights of [`axis_weight`] per axis, through `acc`.
    #[inline]
    fn sample_at(
        acc: &mut Accessor<'_, T>,
        w: [(i64, f32); 3],
        failed: &mut Option<StoreError>,
    ) -> f32 {
        trilerp(w, |q| match acc.voxel(q) {
            Ok(x) => x.to_f32(),
            Err(e) => {
                failed.get_or_insert(e);
                f32::NAN
            }
        })
    }

    /// Whether a finer leaf contains level-0 point `p` (on or in this leaf).
    fn fine_at(&self, p: [i64; 3]) -> bool {
        if self.level == 0 || !self.split.iter().any(|&s| s) {
            return false;
        }
        // The neighbour slots containing p along each axis.
        let mut opts = [[0i32; 2]; 3];
        let mut n = [0usize; 3];
        for a in 0..3 {
            let start = i64::from(self.key.coord[a]) * self.extent;
            opts[a][0] = 0;
            n[a] = 1;
            if p[a] == start && p[a] > 0 {
                opts[a][1] = -1;
                n[a] = 2;
            } else if p[a] == start + self.extent && p[a] < self.d0[a] as i64 - 1 {
                opts[a][1] = 1;
                n[a] = 2;
            }
        }
        for i in 0..n[0] {
            for j in 0..n[1] {
                for k in 0..n[2] {
                    let d = [opts[0][i], opts[1][j], opts[2][k]];
                    if self.split[((d[2] + 1) * 9 + (d[1] + 1) * 3 + d[0] + 1) as usize] {
                        return true;
                    }
                }
            }
        }
        false
    }

    /// Half the leaf's step: the finer level's spacing (level-0 voxels), a power of two.
    #[inline]
    fn half(&self) -> i64 {
        (self.step / 2).max(1)
    }

    /// Samples the finer level on the planes of the sides in `fine_side` (per axis, low and
    /// high) at half the leaf's step, where a finer leaf has the point ([`LeafCtx::fine_at`]).
    fn fine_planes(&mut self, fine_side: [[bool; 2]; 3], pool: &mut Vec<FinePlane>) {
        let half = self.half();
        let mut planes = std::mem::take(&mut self.planes);
        planes.clear();
        for (axis, sides) in fine_side.iter().enumerate() {
            for side in (0..2).filter(|&s| sides[s]) {
                let mut plane = pool.pop().unwrap_or_default();
                plane.axis = axis;
                plane.high = side == 1;
                plane.at = if side == 0 {
                    self.lo[axis]
                } else {
                    self.hi[axis]
                };
                for (i, c) in plane.coords.iter_mut().enumerate() {
                    let b = (axis + 1 + i) % 3;
                    c.clear();
                    c.extend((self.lo[b]..self.hi[b]).step_by(half as usize));
                    c.push(self.hi[b]);
                }
                let [nu, nw] = plane.coords.each_ref().map(|c| c.len());
                plane.values.clear();
                plane.fine.clear();
                // The finer level's weights, per axis once (not per point).
                let m = self.level - 1;
                let (bu, bw) = ((axis + 1) % 3, (axis + 2) % 3);
                let weight = |b: usize, c: i64| axis_weight(c, m, self.fine_dims[b], self.d0[b]);
                let wa = weight(axis, plane.at);
                let wu: Vec<(i64, f32)> = plane.coords[0].iter().map(|&c| weight(bu, c)).collect();
                let ww: Vec<(i64, f32)> = plane.coords[1].iter().map(|&c| weight(bw, c)).collect();
                // Inside the face only the face's neighbour can hold a point: one answer for all.
                let mut interior: Option<bool> = None;
                for iw in 0..nw {
                    for iu in 0..nu {
                        let mut p = [0i64; 3];
                        p[axis] = plane.at;
                        p[(axis + 1) % 3] = plane.coords[0][iu];
                        p[(axis + 2) % 3] = plane.coords[1][iw];
                        let edge = iu == 0 || iw == 0 || iu + 1 == nu || iw + 1 == nw;
                        let fine = if edge {
                            self.fine_at(p)
                        } else {
                            *interior.get_or_insert_with(|| self.fine_at(p))
                        };
                        plane.fine.push(fine);
                        plane.values.push(if fine {
                            let acc = self.fine.as_mut().expect("a finer level exists");
                            let mut w = [wa; 3];
                            (w[bu], w[bw]) = (wu[iu], ww[iw]);
                            Self::sample_at(acc, w, &mut self.failed)
                        } else {
                            f32::NAN
                        });
                    }
                }
                // The face's lattice cells with a finer midpoint on an edge (as `is_transition`
                // asks: such an edge lies in a plane a finer leaf touches).
                // Finer leaves across the whole face (`face_across`): its every cell is one.
                let mut slot = [1usize; 3];
                slot[axis] = 2 * side;
                let across = self.step > 1
                    && self.split[slot[2] * 9 + slot[1] * 3 + slot[0]]
                    && (side == 0 || plane.at < self.d0[axis] as i64 - 1);
                let mut cells = std::mem::take(&mut plane.cells);
                let (lu, lw) = (&self.coords[(axis + 1) % 3], &self.coords[(axis + 2) % 3]);
                let fine = |u: i64, w: i64| {
                    let at = (plane.index(0, u, half), plane.index(1, w, half));
                    matches!(at, (Some(u), Some(w)) if plane.fine_at(u, w).is_some())
                };
                cells.clear();
                for ws in lw.windows(2) {
                    for us in lu.windows(2) {
                        let ([u0, u1], [w0, w1]) = ([us[0], us[1]], [ws[0], ws[1]]);
                        let along_u =
                            u0 + half < u1 && (fine(u0 + half, w0) || fine(u0 + half, w1));
                        let along_w =
                            w0 + half < w1 && (fine(u0, w0 + half) || fine(u1, w0 + half));
                        cells.push(across || (self.step > 1 && (along_u || along_w)));
                    }
                }
                plane.cells = cells;
                planes.push(plane);
            }
        }
        self.planes = planes;
    }

    /// Whether the leaf's cell `idx` (lattice indices; `n` lattice points per axis) is a
    /// transition cell ([`is_transition`], from the planes).
    fn is_transition_cell(&self, idx: [usize; 3], n: [usize; 3]) -> bool {
        self.planes
            .iter()
            .any(|p| p.face_of(idx, n).is_some_and(|c| p.cells[c]))
    }

    /// Whether every point a finer leaf has on the faces of cell `idx` is finite and inside
    /// (`inside`) or outside: a cell whose corners are too has no surface (what [`transition`]
    /// finds after making its polygons).
    fn fine_points_on(&self, idx: [usize; 3], n: [usize; 3], inside: bool) -> bool {
        let half = self.half();
        self.planes.iter().all(|p| {
            if p.face_of(idx, n).is_none() {
                return true;
            }
            let range = |i: usize| {
                let b = (p.axis + 1 + i) % 3;
                let (c0, c1) = (self.coords[b][idx[b]], self.coords[b][idx[b] + 1]);
                p.index(i, c0, half).expect("a lattice point")
                    ..=p.index(i, c1, half).expect("a lattice point")
            };
            range(1).all(|w| {
                range(0).all(|u| {
                    p.fine_at(u, w)
                        .is_none_or(|v| v.is_finite() && (v >= self.iso) == inside)
                })
            })
        })
    }

    /// The finer leaf's value at level-0 point `p` (on the leaf's boundary, at half its step)
    /// when a finer leaf has it: [`LeafCtx::fine_at`] and its value, from the planes.
    #[inline]
    fn fine_value(&self, p: [i64; 3]) -> Option<f32> {
        let half = self.half();
        for plane in &self.planes {
            if p[plane.axis] != plane.at {
                continue;
            }
            let u = plane.index(0, p[(plane.axis + 1) % 3], half);
            let w = plane.index(1, p[(plane.axis + 2) % 3], half);
            if let (Some(u), Some(w)) = (u, w) {
                return plane.fine_at(u, w);
            }
        }
        None
    }

    /// The value at a level-0 point of this leaf: the finest leaf's interpolant there.
    fn value(&mut self, p: [i64; 3]) -> f32 {
        match self.fine_value(p) {
            Some(v) => v,
            None => Self::sample(
                &mut self.acc,
                self.level,
                self.dims,
                p,
                self.d0,
                &mut self.failed,
            ),
        }
    }

    /// Central-difference gradient (world units) of this level's interpolant at `p`: from the
    /// lattice's values `values` where `p` and its neighbours are lattice points, else sampled.
    fn gradient(&mut self, p: [i64; 3], values: &[f32]) -> [f64; 3] {
        let s = self.step;
        let n: [usize; 3] = std::array::from_fn(|a| self.coords[a].len());
        // The lattice index of p per axis, when p is a lattice point; whether it has lattice
        // neighbours a full step away on both sides along the axis.
        let idx: [Option<(usize, bool)>; 3] = std::array::from_fn(|a| {
            let off = p[a] - self.lo[a];
            let i = (off / s) as usize;
            (off >= 0 && off % s == 0 && i < n[a]).then(|| {
                let inner = i >= 1 && i + 1 < n[a] && self.coords[a][i + 1] == p[a] + s;
                (i, inner)
            })
        });
        let at = match idx {
            [Some(i), Some(j), Some(k)] => Some((k.0 * n[1] + j.0) * n[0] + i.0),
            _ => None,
        };
        let st = [1, n[0], n[0] * n[1]];
        std::array::from_fn(|a| {
            // The lattice's neighbours along the axis when both were computed (trimmed points
            // were not): on a face of the leaf, the two axes along it.
            if let Some(at) = at.filter(|_| idx[a].is_some_and(|(_, inner)| inner)) {
                let (vl, vh) = (values[at - st[a]], values[at + st[a]]);
                if vl.is_finite() && vh.is_finite() {
                    return (f64::from(vh) - f64::from(vl)) * 0.5
                        / (s as f64 * self.grid.spacing[a]);
                }
            }
            let (mut lo, mut hi) = (p, p);
            lo[a] = (p[a] - s).max(0);
            hi[a] = (p[a] + s).min(self.d0[a] as i64 - 1);
            let (vl, vh) = (
                Self::sample(
                    &mut self.acc,
                    self.level,
                    self.dims,
                    lo,
                    self.d0,
                    &mut self.failed,
                ),
                Self::sample(
                    &mut self.acc,
                    self.level,
                    self.dims,
                    hi,
                    self.d0,
                    &mut self.failed,
                ),
            );
            (f64::from(vh) - f64::from(vl)) * 0.5 / (s as f64 * self.grid.spacing[a])
        })
    }

    /// Whether the segment from `p` to `q` lies on this leaf's boundary (its vertex may be
    /// another leaf's too).
    fn on_border(&self, p: [i64; 3], q: [i64; 3]) -> bool {
        (0..3).any(|a| p[a] == q[a] && (p[a] == self.lo[a] || p[a] == self.hi[a]))
    }

    /// Whether the vertex of the segment from `p` to `q` is shared beyond this leaf's own cells:
    /// on the leaf's boundary, or on the planes where its interior cells (made by the level-0
    /// extractor on the lattice) meet its boundary layer.
    fn is_shared(&self, p: [i64; 3], q: [i64; 3]) -> bool {
        self.on_border(p, q)
            || self.inner.is_some_and(|(lo, hi)| {
                (0..3).any(|a| p[a] == q[a] && (p[a] == lo[a] || p[a] == hi[a]))
            })
    }

    /// The vertex on the elementary segment from `p` to `q` (one axis apart, either order) with
    /// values `va`, `vb`: made once per leaf, named by the segment.
    fn vertex(
        &mut self,
        (p, va): ([i64; 3], f32),
        (q, vb): ([i64; 3], f32),
        scratch: &mut LeafScratch,
    ) -> u32 {
        let ((p, va), (q, vb)) = if p <= q {
            ((p, va), (q, vb))
        } else {
            ((q, vb), (p, va))
        };
        let axis = (0..3).find(|&a| p[a] != q[a]).expect("a segment");
        let len = q[axis] - p[axis];
        let key = segment_key(p, axis, len, self.d0);
        if let Some(&id) = scratch.work.ids.get(&key) {
            return id;
        }
        let t = cell::crossing(va, vb, self.iso);
        let mut at = p.map(|x| x as f64);
        at[axis] += t * len as f64;
        let g = if self.normals {
            // Each point's gradient once per leaf (most are the ends of several crossed edges,
            // and on the leaf's sides a gradient is sampled off the lattice).
            let mut grad = |p: [i64; 3]| {
                let d = self.d0.map(|c| c as u64);
                let lin = (p[2] as u64 * d[1] + p[1] as u64) * d[0] + p[0] as u64;
                match scratch.work.grads.get(&lin) {
                    Some(&g) => g,
                    None => {
                        let g = self.gradient(p, &scratch.work.values);
                        scratch.work.grads.insert(lin, g);
                        g
                    }
                }
            };
            let (ga, gb) = (grad(p), grad(q));
            std::array::from_fn(|a| ga[a] + t * (gb[a] - ga[a]))
        } else {
            [0.0; 3]
        };
        let out = &mut scratch.fast.out;
        let id = self.free_vertex(at, g, out);
        if self.is_shared(p, q) {
            out.shared.push((id, key));
        }
        scratch.work.ids.insert(key, id);
        id
    }

    /// A new vertex at level-0 coordinates `at` with the normal down `g` (world-unit gradient):
    /// one of this cell alone (loop centres, tube rings), or the body of [`LeafCtx::vertex`].
    fn free_vertex(&self, at: [f64; 3], g: [f64; 3], out: &mut BlockMesh) -> u32 {
        let base = out.blocks.last().map_or(0, |b| b.vertices.start);
        let id = (out.mesh.positions.len() - base) as u32;
        out.mesh
            .positions
            .push(self.grid.world(at).map(|x| x as f32));
        if self.normals {
            out.mesh.normals.push(crate::mesh::unit_down(g));
        }
        id
    }
}

/// Where level-0 coordinate `p` (clamped into the volume) falls in level `m` (of `dim` voxels
/// along the axis): the lower voxel and the weight of the upper one, `(2p − 2^m + 1) / 2^(m+1)`
/// exactly; clamped to the level's first or last voxel (weight 0) beyond its centres.
#[inline]
fn axis_weight(p: i64, m: usize, dim: usize, d0: usize) -> (i64, f32) {
    let p = p.clamp(0, d0 as i64 - 1);
    if m == 0 {
        return (p.min(dim as i64 - 1), 0.0);
    }
    let s = 1i64 << m;
    let (num, den) = (2 * p - s + 1, 2 * s);
    let f = num.div_euclid(den);
    if f < 0 {
        (0, 0.0)
    } else if f >= dim as i64 - 1 {
        (dim as i64 - 1, 0.0)
    } else {
        // Exact: a small integer over a power of two.
        (f, (num - f * den) as f32 / den as f32)
    }
}

/// The trilinear value from the lower voxels and weights of [`axis_weight`], reading voxels
/// through `read`: the one formula every leaf uses, so a point shared by leaves has one value.
/// A zero weight reads nothing (a NaN beyond the border must not leak in).
#[inline]
fn trilerp(w: [(i64, f32); 3], mut read: impl FnMut([i64; 3]) -> f32) -> f32 {
    let mut v = [0f32; 8];
    for (n, x) in v.iter_mut().enumerate() {
        if (0..3).any(|a| n >> a & 1 == 1 && w[a].1 == 0.0) {
            continue;
        }
        *x = read(std::array::from_fn(|a| w[a].0 + (n >> a & 1) as i64));
    }
    let x: [f32; 4] = std::array::from_fn(|k| lerp(v[2 * k], v[2 * k + 1], w[0].1));
    let y = [lerp(x[0], x[1], w[1].1), lerp(x[2], x[3], w[1].1)];
    lerp(y[0], y[1], w[2].1)
}

/// The one linear interpolation of the lattice's values (in f32: the voxels' precision; the
/// weights are exact), `a` itself at a zero weight.
#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    if t == 0.0 { a } else { (1.0 - t) * a + t * b }
}

/// The global key of the lattice segment from level-0 point `p` along `axis` over `len` voxels.
/// A unit segment has the level-0 extractor's key (level-0 leaves are polygonised by it); a
/// longer one a key in a space of its own (top bit set).
#[inline]
fn segment_key(p: [i64; 3], axis: usize, len: i64, d0: [usize; 3]) -> u64 {
    debug_assert!(len > 0 && len <= KEY_MAX_LENGTH);
    let d = d0.map(|x| x as u64);
    let lin = (p[2] as u64 * d[1] + p[1] as u64) * d[0] + p[0] as u64;
    if len == 1 {
        lin << 3 | axis as u64
    } else {
        1 << 63 | lin << 17 | (axis as u64) << 15 | (len - 1) as u64
    }
}

fn leaf_mesh<T: Scalar>(
    store: &Store,
    cut: &LodCut,
    key: BrickKey,
    index: usize,
    options: &IsoOptions,
    grid: &Grid,
    scratch: &mut LeafScratch,
) -> Result<(), StoreError> {
    let layout = store.layout();
    let level = key.level as usize;
    let step = 1i64 << level;
    let extent = layout.brick() as i64 * step;
    let d0 = grid.dims;
    let (lo, hi) = layout.lattice_box(key);
    if (0..3).any(|a| lo[a] >= hi[a]) {
        return Ok(());
    }
    // Per neighbour slot (z slowest, the centre unused), whether finer leaves lie across it.
    let mut split = [false; 27];
    for d in Layout::NEIGHBOURS {
        if let Some(n) = layout.neighbor(key, d) {
            let slot = ((d[2] + 1) * 9 + (d[1] + 1) * 3 + d[0] + 1) as usize;
            split[slot] = leaf_over(layout, &cut.set, n).is_none();
        }
    }
    let coords: [Vec<i64>; 3] = std::array::from_fn(|a| {
        let mut c: Vec<i64> = (lo[a]..hi[a]).step_by(step as usize).collect();
        c.push(hi[a]);
        c
    });
    let mut ctx = LeafCtx::<T> {
        level,
        step,
        lo,
        hi,
        coords,
        extent,
        key,
        split,
        d0,
        grid,
        iso: options.iso,
        normals: options.normals,
        acc: Accessor::new(store, level)?,
        fine: if level > 0 && split.iter().any(|&s| s) {
            Some(Accessor::new(store, level - 1)?)
        } else {
            None
        },
        dims: store.level(level)?.dims,
        fine_dims: if level > 0 {
            store.level(level - 1)?.dims
        } else {
            [0; 3]
        },
        failed: None,
        inner: None,
        planes: Vec::new(),
    };
    scratch.work.ids.clear();
    scratch.work.grads.clear();
    let n: [usize; 3] = std::array::from_fn(|a| ctx.coords[a].len());
    // The lattice's values: from the brick's payload where the interpolant's voxels are in it
    // (the same formula as through the accessor), else through the accessor or the finer level.
    let brick = store.brick(key)?;
    let view = brick.view::<T>().ok_or(StoreError::WrongType {
        store: store.scalar(),
        requested: T::TYPE,
    })?;
    let place = *view.place();
    let edge = place.edge as i64;
    let w: [Vec<((i64, f32), bool)>; 3] = std::array::from_fn(|a| {
        ctx.coords[a]
            .iter()
            .map(|&p| {
                let (i0, t) = axis_weight(p, level, ctx.dims[a], d0[a]);
                let lo = i0 - place.origin[a];
                let ok = lo >= 0 && lo + i64::from(t != 0.0) < edge;
                ((lo, t), ok)
            })
            .collect()
    });
    scratch.work.values.clear();
    let e = place.edge;
    let iso = options.iso;
    // The sides (per axis, low and high) a finer leaf touches, on a face, an edge or a corner:
    // only their points may be valued by it, only their layer of cells needs transition cells
    // (a leaf next to finer ones on one face makes the other five through the fast pass).
    let mut fine_side = [[false; 2]; 3];
    for (i, _) in split.iter().enumerate().filter(|(_, s)| **s) {
        let d = [i as i32 % 3 - 1, i as i32 / 3 % 3 - 1, i as i32 / 9 - 1];
        for a in 0..3 {
            match d[a] {
                -1 => fine_side[a][0] = true,
                1 => fine_side[a][1] = true,
                _ => {}
            }
        }
    }
    let uniform = view.uniform_value().map_or(f32::NAN, |u| u.to_f32());
    // The lattice from the payload, separably: lerps along x for the rows of a payload plane,
    // then along y into one of two planes kept (the two a z lerp reads; lattice z steps one
    // voxel of the level at a time, so each plane is made once), then z. Operation for
    // operation this is `trilerp` (the x lerps of the four corner rows, then y, then z, a zero
    // weight reading nothing), so every value equals the accessor's.
    match view.voxels() {
        Some(vox) => {
            let (nx, ny) = (n[0], n[1]);
            let Work { xs, ys, values, .. } = &mut scratch.work;
            xs.clear();
            xs.resize(e * nx, f32::NAN);
            ys.clear();
            ys.resize(2 * ny * nx, f32::NAN);
            let mut held = [usize::MAX; 2];
            let mut plane = |vz: usize, xs: &mut [f32], ys: &mut [f32]| {
                let slot = vz & 1;
                if held[slot] == vz {
                    return;
                }
                held[slot] = vz;
                for vy in 0..e {
                    let row = &vox[(vz * e + vy) * e..(vz * e + vy + 1) * e];
                    for (o, &((lo, t), ok)) in xs[vy * nx..(vy + 1) * nx].iter_mut().zip(&w[0]) {
                        *o = if !ok {
                            f32::NAN
                        } else if t == 0.0 {
                            row[lo as usize].to_f32()
                        } else {
                            lerp(row[lo as usize].to_f32(), row[lo as usize + 1].to_f32(), t)
                        };
                    }
                }
                for (j, &((lo, t), ok)) in w[1].iter().enumerate() {
                    let out = &mut ys[(slot * ny + j) * nx..(slot * ny + j + 1) * nx];
                    if !ok {
                        out.fill(f32::NAN);
                        continue;
                    }
                    let r0 = lo as usize * nx;
                    let r1 = r0 + if t == 0.0 { 0 } else { nx };
                    for (i, o) in out.iter_mut().enumerate() {
                        *o = lerp(xs[r0 + i], xs[r1 + i], t);
                    }
                }
            };
            for &((lo, t), ok) in &w[2] {
                if ok {
                    plane(lo as usize, xs, ys);
                    if t != 0.0 {
                        plane(lo as usize + 1, xs, ys);
                    }
                }
                // (A point off the payload, `ok` false, reads neither.)
                let lo = lo.max(0) as usize;
                let (s0, s1) = (lo & 1, (lo + usize::from(t != 0.0)) & 1);
                for (j, yj) in w[1].iter().enumerate() {
                    for (i, xi) in w[0].iter().enumerate() {
                        values.push(if ok && xi.1 && yj.1 {
                            lerp(ys[(s0 * ny + j) * nx + i], ys[(s1 * ny + j) * nx + i], t)
                        } else {
                            f32::NAN
                        });
                    }
                }
            }
        }
        // A uniform brick: the formula gives its value exactly.
        None => scratch.work.values.resize(n[0] * n[1] * n[2], uniform),
    }
    // Points the payload cannot serve, and points finer leaves value.
    let all_x = w[0].iter().all(|x| x.1);
    ctx.fine_planes(fine_side, &mut scratch.work.planes);
    let fine_x = |i: usize| (fine_side[0][0] && i == 0) || (fine_side[0][1] && i + 1 == n[0]);
    for k in 0..n[2] {
        for j in 0..n[1] {
            let row_ok = w[1][j].1 && w[2][k].1 && all_x;
            let row_fine = (fine_side[1][0] && j == 0)
                || (fine_side[1][1] && j + 1 == n[1])
                || (fine_side[2][0] && k == 0)
                || (fine_side[2][1] && k + 1 == n[2]);
            // A row inside the payload and off the fine sides: at most its two ends change.
            let ends = [0, n[0] - 1];
            let mut all = 0..n[0];
            let mut few = ends.iter().copied().take(if n[0] > 1 { 2 } else { 1 });
            let points: &mut dyn Iterator<Item = usize> = if row_ok && !row_fine {
                &mut few
            } else {
                &mut all
            };
            for i in points {
                let inside = row_ok || (w[0][i].1 && w[1][j].1 && w[2][k].1);
                let border = row_fine || fine_x(i);
                if inside && !border {
                    continue;
                }
                let p = [ctx.coords[0][i], ctx.coords[1][j], ctx.coords[2][k]];
                let at = (k * n[1] + j) * n[0] + i;
                match ctx.fine_value(p) {
                    Some(v) => scratch.work.values[at] = v,
                    None if !inside => scratch.work.values[at] = ctx.value(p),
                    None => {}
                }
            }
        }
    }
    let tables = Tables::get();
    // Per point: inside (bit 0), not finite (bit 1). A cell whose corners are all on one side
    // and finite is passed at a glance, unless a finer leaf may split its faces.
    scratch.work.bits.clear();
    scratch.work.bits.extend(
        scratch
            .work
            .values
            .iter()
            .map(|&x| (x >= iso) as u8 | ((!x.is_finite()) as u8) << 1),
    );
    // The interior cells through the level-0 extractor, run on the lattice as if it were a
    // level of its own (the same MC33 cells, far faster than one cell at a time): all of them
    // when no finer leaf touches, else all but the boundary layer. Its border vertices' keys are
    // made global. (A shorter last cell, at the volume's far end, is not on the uniform lattice
    // and is left to the general path, as is the boundary layer next to finer leaves.)
    let full: [usize; 3] = std::array::from_fn(|a| {
        // Cells a whole step long (a shorter last one at the volume's far end is not).
        if (ctx.hi[a] - ctx.lo[a]) % step == 0 {
            n[a] - 1
        } else {
            n[a] - 2
        }
    });
    let clo: [usize; 3] = fine_side.map(|s| usize::from(s[0]));
    let chi: [usize; 3] = std::array::from_fn(|a| {
        if fine_side[a][1] {
            full[a].min(n[a].saturating_sub(2))
        } else {
            full[a]
        }
    });
    let fast = (0..3).all(|a| clo[a] < chi[a]);
    let everything = fast && (0..3).all(|a| clo[a] == 0 && chi[a] == n[a] - 1);
    if fast {
        let lattice = Grid {
            dims: n,
            spacing: grid.spacing.map(|x| x * step as f64),
            origin: grid.world(lo.map(|x| x as f64)),
        };
        let frame = Frame {
            iso,
            method: Method::Mc33,
            level_dims: n,
            grid: &lattice,
            normals: options.normals,
        };
        let block = crate::extract::Block {
            voxels: Some(&scratch.work.values[..]),
            uniform: 0.0,
            dims: n,
            origin: [0; 3],
            lo: clo,
            hi: chi,
            macro_cells: None,
        };
        let from = scratch.fast.out.shared.len();
        crate::extract::extract_block(&block, index, &frame, &mut |_| f32::NAN, &mut scratch.fast);
        for (_, key) in &mut scratch.fast.out.shared[from..] {
            let (kind, lin) = ((*key & 7) as usize, (*key >> 3) as usize);
            let idx = [lin % n[0], lin / n[0] % n[1], lin / (n[0] * n[1])];
            let p: [i64; 3] = std::array::from_fn(|a| ctx.coords[a][idx[a]]);
            *key = segment_key(p, kind, step, d0);
        }
        if !everything {
            ctx.inner = Some((
                std::array::from_fn(|a| ctx.coords[a][clo[a]]),
                std::array::from_fn(|a| ctx.coords[a][chi[a]]),
            ));
        }
    }
    if everything {
        scratch.work.planes.append(&mut ctx.planes);
        return match ctx.failed {
            Some(e) => Err(e),
            None => Ok(()),
        };
    }
    // The rest, one cell at a time, in a range of its own (vertex ids are local to it).
    let out_start = (
        scratch.fast.out.mesh.positions.len(),
        scratch.fast.out.mesh.triangles.len(),
        scratch.fast.out.shared.len(),
    );
    scratch.fast.out.blocks.push(BlockRange {
        index: index + 1,
        vertices: out_start.0..out_start.0,
        triangles: out_start.1..out_start.1,
        shared: out_start.2..out_start.2,
    });
    let close = |scratch: &mut LeafScratch| {
        let b = scratch.fast.out.blocks.last_mut().expect("opened");
        b.vertices = out_start.0..scratch.fast.out.mesh.positions.len();
        b.triangles = out_start.1..scratch.fast.out.mesh.triangles.len();
        b.shared = out_start.2..scratch.fast.out.shared.len();
    };
    let (sx, sy) = (1, n[0]);
    let sz = n[0] * n[1];
    let offsets: [usize; 8] =
        std::array::from_fn(|c| (c & 1) * sx + (c >> 1 & 1) * sy + (c >> 2 & 1) * sz);
    for k in 0..n[2] - 1 {
        for j in 0..n[1] - 1 {
            // The cells of this row the interior pass did not make: all of them, or those
            // before and after its range.
            let row_inside = fast && (clo[1]..chi[1]).contains(&j) && (clo[2]..chi[2]).contains(&k);
            let (skip_lo, skip_hi) = if row_inside { (clo[0], chi[0]) } else { (0, 0) };
            for i in (0..skip_lo).chain(skip_hi.max(skip_lo)..n[0] - 1) {
                let at = k * sz + j * sy + i;
                let mut case = 0u8;
                let mut bad = 0u8;
                for (c, &o) in offsets.iter().enumerate() {
                    let b = scratch.work.bits[at + o];
                    case |= (b & 1) << c;
                    bad |= b;
                }
                let idx = [i, j, k];
                let corners = |ctx: &LeafCtx<'_, '_, T>| -> [[i64; 3]; 8] {
                    std::array::from_fn(|c| {
                        std::array::from_fn(|a| ctx.coords[a][idx[a] + (c >> a & 1)])
                    })
                };
                let is_transition = ctx.is_transition_cell(idx, n);
                debug_assert_eq!(is_transition, self::is_transition(&ctx, &corners(&ctx)));
                scratch.fast.out.counts.cells_classified += 1;
                // Corners on one side (and finite), and so are the finer points if any.
                if bad & 2 == 0
                    && (case == 0 || case == 255)
                    && (!is_transition || ctx.fine_points_on(idx, n, case == 255))
                {
                    #[cfg(debug_assertions)]
                    if is_transition {
                        // What the shortcut skips, the transition cell makes nothing of.
                        let v: [f32; 8] =
                            std::array::from_fn(|c| scratch.work.values[at + offsets[c]]);
                        let made = scratch.fast.out.mesh.positions.len();
                        let pts = corners(&ctx);
                        assert!(transition(&mut ctx, &pts, &v, scratch)?);
                        assert_eq!(scratch.fast.out.mesh.positions.len(), made);
                    }
                    continue;
                }
                let v: [f32; 8] = std::array::from_fn(|c| scratch.work.values[at + offsets[c]]);
                if bad & 2 != 0 {
                    scratch.fast.out.counts.cells_non_finite += 1;
                    continue;
                }
                let pts = corners(&ctx);
                if is_transition && transition(&mut ctx, &pts, &v, scratch)? {
                    continue;
                }
                if case == 0 || case == 255 {
                    continue;
                }
                regular(&mut ctx, tables, &pts, &v, case, scratch);
            }
        }
    }
    close(scratch);
    scratch.work.planes.append(&mut ctx.planes);
    match ctx.failed {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// An ordinary MC33 cell with corners `pts` (level-0 coordinates) and values `v`.
fn regular<T: Scalar>(
    ctx: &mut LeafCtx<'_, '_, T>,
    tables: &Tables,
    pts: &[[i64; 3]; 8],
    v: &[f32; 8],
    case: u8,
    scratch: &mut LeafScratch,
) {
    let iso = ctx.iso;
    scratch.fast.out.counts.cells_active += 1;
    let joined = tables.joined(case, v, iso, Method::Mc33);
    let entry = tables.entry(case, joined);
    let tunnel = if entry.loops.len() >= 2 {
        let a: [f64; 8] = v.map(|x| f64::from(x) - f64::from(iso));
        cell::interior_join(&a, joined, &entry.loops)
    } else {
        None
    };
    let mut tube = std::mem::take(&mut scratch.work.tube);
    let mut ring = Vec::new();
    let tris: &[[u8; 3]] = if let Some(t) = &tunnel {
        tube.clear();
        cell::tube(&entry.loops, t, v, iso, &mut tube, &mut ring);
        scratch.fast.out.counts.tunnels += 1;
        &tube
    } else {
        &entry.tris
    };
    let size: [f64; 3] = std::array::from_fn(|a| (pts[7][a] - pts[0][a]) as f64);
    let local =
        |r: [f64; 3]| -> [f64; 3] { std::array::from_fn(|a| pts[0][a] as f64 + r[a] * size[a]) };
    let mut ids = [u32::MAX; 32];
    for tri in tris {
        let t = tri.map(|e| {
            let e = e as usize;
            if ids[e] == u32::MAX {
                ids[e] = if e < cell::RING_BASE as usize {
                    let (a, b) = (EDGE_LO[e] as usize, edge_hi(e) as usize);
                    ctx.vertex((pts[a], v[a]), (pts[b], v[b]), scratch)
                } else {
                    let r = if e < cell::CENTRE_BASE as usize {
                        ring[e - cell::RING_BASE as usize]
                    } else {
                        let l = &entry.loops[e - cell::CENTRE_BASE as usize];
                        let mut c = [0.0; 3];
                        for &x in l.iter() {
                            let p = cell::edge_point(x as usize, v, iso);
                            (0..3).for_each(|a| c[a] += p[a] / l.len() as f64);
                        }
                        c
                    };
                    let g = cell::cell_gradient(v, r);
                    let g: [f64; 3] =
                        std::array::from_fn(|a| g[a] / (size[a] * ctx.grid.spacing[a]));
                    ctx.free_vertex(local(r), g, &mut scratch.fast.out)
                };
            }
            ids[e]
        });
        scratch.fast.out.mesh.triangles.push(t);
    }
    scratch.work.tube = tube;
}

/// Whether face `f` of the cell with corners `pts` lies on the leaf's boundary with finer leaves
/// across it (not at the volume's far end, where a slot beyond holds no cell).
fn face_across<T>(ctx: &LeafCtx<'_, '_, T>, pts: &[[i64; 3]; 8], f: usize) -> bool {
    let axis = f / 2;
    let q0 = pts[FACE_CCW[f][0] as usize];
    let on = if f.is_multiple_of(2) {
        q0[axis] == ctx.lo[axis]
    } else {
        q0[axis] == ctx.hi[axis] && ctx.hi[axis] < ctx.d0[axis] as i64 - 1
    };
    let mut d = [1usize; 3];
    d[axis] = if f.is_multiple_of(2) { 0 } else { 2 };
    on && ctx.step > 1 && ctx.split[d[2] * 9 + d[1] * 3 + d[0]]
}

/// Whether the cell with corners `pts` is a transition cell: a face with finer leaves across it,
/// or an edge on the leaf's boundary whose midpoint a finer leaf has. (No allocation: asked of
/// every boundary cell.)
fn is_transition<T: Scalar>(ctx: &LeafCtx<'_, '_, T>, pts: &[[i64; 3]; 8]) -> bool {
    if ctx.step == 1 {
        return false;
    }
    if (0..6).any(|f| face_across(ctx, pts, f)) {
        return true;
    }
    let half = ctx.step / 2;
    (0..12).any(|e| {
        let (a, b) = (pts[EDGE_LO[e] as usize], pts[edge_hi(e) as usize]);
        let axis = e / 4;
        let mut m = a;
        m[axis] += half;
        m[axis] < b[axis] && ctx.on_border(a, b) && ctx.fine_value(m).is_some()
    })
}

/// Polygonises the cell with corners `pts` as a transition cell when one of its faces or edges
/// is split by a finer leaf; returns whether it was one.
fn transition<T: Scalar>(
    ctx: &mut LeafCtx<'_, '_, T>,
    pts: &[[i64; 3]; 8],
    v: &[f32; 8],
    scratch: &mut LeafScratch,
) -> Result<bool, StoreError> {
    let half = ctx.step / 2;
    // The midpoint of the segment from a to b (one axis apart) when a finer leaf has it.
    let mid = |ctx: &LeafCtx<'_, '_, T>, a: [i64; 3], b: [i64; 3]| -> Option<[i64; 3]> {
        let axis = (0..3).find(|&x| a[x] != b[x])?;
        let (l, h) = (a[axis].min(b[axis]), a[axis].max(b[axis]));
        let mut m = a;
        m[axis] = l + half;
        (half > 0 && m[axis] < h && ctx.on_border(a, b) && ctx.fine_value(m).is_some()).then_some(m)
    };
    // Face polygons, counter-clockwise seen from outside the cell: at most 24 (four faces of
    // the finer leaf on each face) of at most 8 points, on the stack (asked of every cell of
    // the boundary layer).
    let mut polys = [[[0i64; 3]; 8]; 24];
    let mut plen = [0usize; 24];
    let mut np = 0;
    let mut special = false;
    for f in 0..6 {
        let q = FACE_CCW[f].map(|c| pts[c as usize]);
        let across = face_across(ctx, pts, f);
        if across && half > 0 {
            special = true;
            // Split into the finer leaf's faces: the in-plane coordinates with the midpoints.
            let (u, nu) = chain(q[0], q[1], half);
            let (w, nw) = chain(q[0], q[3], half);
            for bi in 0..nw - 1 {
                for ai in 0..nu - 1 {
                    let at = |x: usize, y: usize| -> [i64; 3] {
                        std::array::from_fn(|c| u[x][c] + w[y][c] - q[0][c])
                    };
                    polys[np][..4].copy_from_slice(&[
                        at(ai, bi),
                        at(ai + 1, bi),
                        at(ai + 1, bi + 1),
                        at(ai, bi + 1),
                    ]);
                    plen[np] = 4;
                    np += 1;
                }
            }
        } else {
            let mut k = 0;
            for e in 0..4 {
                let (a, b) = (q[e], q[(e + 1) % 4]);
                polys[np][k] = a;
                k += 1;
                if let Some(m) = mid(ctx, a, b) {
                    polys[np][k] = m;
                    k += 1;
                    special = true;
                }
            }
            plen[np] = k;
            np += 1;
        }
    }
    if !special {
        return Ok(false);
    }
    // Values: corners from the cell, the rest (finer points) from the finer level's planes.
    let iso = ctx.iso;
    let (mut any_in, mut any_out) = (false, false);
    let mut vals = [[0f32; 8]; 24];
    for pi in 0..np {
        for (xi, &x) in polys[pi][..plen[pi]].iter().enumerate() {
            let corner = (0..3).all(|a| x[a] == pts[0][a] || x[a] == pts[7][a]);
            let y = if corner {
                v[(0..3)
                    .map(|a| usize::from(x[a] == pts[7][a]) << a)
                    .sum::<usize>()]
            } else {
                ctx.value(x)
            };
            if !y.is_finite() {
                scratch.fast.out.counts.cells_non_finite += 1;
                return Ok(true);
            }
            any_in |= y >= iso;
            any_out |= y < iso;
            vals[pi][xi] = y;
        }
    }
    if !(any_in && any_out) {
        // Every point on one side: no surface here.
        return Ok(true);
    }
    // Segments: from each exit crossing (inside → outside, walking counter-clockwise) to an
    // entry crossing of the same polygon. Crossings are named by their segment's ends.
    type Crossing = ([i64; 3], [i64; 3]);
    type End = ([i64; 3], f32);
    let name = |a: [i64; 3], b: [i64; 3]| -> Crossing { if a <= b { (a, b) } else { (b, a) } };
    let mut succ: HashMap<Crossing, Crossing> = HashMap::new();
    let mut ends: HashMap<Crossing, (End, End)> = HashMap::new();
    for pi in 0..np {
        let (p, vs) = (&polys[pi][..plen[pi]], &vals[pi][..plen[pi]]);
        let k = p.len();
        let ins: Vec<bool> = vs.iter().map(|&x| x >= iso).collect();
        let exits: Vec<usize> = (0..k).filter(|&i| ins[i] && !ins[(i + 1) % k]).collect();
        let entries: Vec<usize> = (0..k).filter(|&i| !ins[i] && ins[(i + 1) % k]).collect();
        if exits.is_empty() {
            continue;
        }
        let joined = exits.len() > 1 && face_joined_any(p, vs, pts, iso);
        for &i in &exits {
            // Joined: the next entry walking on (each outside run cut off); separated: the
            // entry before (each inside run cut off).
            let to = if joined {
                (1..k).map(|s| (i + s) % k).find(|j| entries.contains(j))
            } else {
                (1..k)
                    .map(|s| (i + k - s) % k)
                    .find(|j| entries.contains(j))
            }
            .expect("an entry for every exit");
            let a = name(p[i], p[(i + 1) % k]);
            let b = name(p[to], p[(to + 1) % k]);
            succ.insert(a, b);
            ends.insert(a, ((p[i], vs[i]), (p[(i + 1) % k], vs[(i + 1) % k])));
            ends.insert(b, ((p[to], vs[to]), (p[(to + 1) % k], vs[(to + 1) % k])));
        }
    }
    if succ.is_empty() {
        return Ok(true);
    }
    scratch.fast.out.counts.cells_active += 1;
    let mut keys: Vec<Crossing> = succ.keys().copied().collect();
    keys.sort_unstable();
    let mut seen: HashSet<Crossing> = HashSet::new();
    for start in keys {
        if seen.contains(&start) {
            continue;
        }
        let mut l = Vec::new();
        let mut x = start;
        while seen.insert(x) {
            l.push(x);
            match succ.get(&x) {
                Some(&y) => x = y,
                None => break,
            }
        }
        debug_assert_eq!(x, start, "a transition cell's loop closes");
        // Two crossings on one split edge with only its midpoint between them inside: the loop
        // runs there and back along the edge, where the cells on either side of its two faces
        // already meet. It bounds nothing.
        if l.len() < 3 {
            continue;
        }
        // Inside on the left on the faces winds the polygon clockwise seen from outside.
        l.reverse();
        let ids: Vec<u32> = l
            .iter()
            .map(|c| {
                let (a, b) = ends[c];
                ctx.vertex(a, b, scratch)
            })
            .collect();
        if ids.len() == 3 {
            scratch
                .fast
                .out
                .mesh
                .triangles
                .push([ids[0], ids[1], ids[2]]);
            continue;
        }
        // A fan from the loop's centroid (its normal the mean of the loop's).
        let base = scratch
            .fast
            .out
            .blocks
            .last()
            .map_or(0, |b| b.vertices.start);
        let mut c = [0f64; 3];
        let mut g = [0f64; 3];
        for &id in &ids {
            let w = scratch.fast.out.mesh.positions[base + id as usize];
            let n = scratch
                .fast
                .out
                .mesh
                .normals
                .get(base + id as usize)
                .copied()
                .unwrap_or([0.0; 3]);
            for a in 0..3 {
                c[a] += (f64::from(w[a]) - ctx.grid.origin[a]) / ctx.grid.spacing[a];
                g[a] -= f64::from(n[a]);
            }
        }
        let c = c.map(|x| x / ids.len() as f64);
        let centre = ctx.free_vertex(c, g, &mut scratch.fast.out);
        for i in 0..ids.len() {
            scratch
                .fast
                .out
                .mesh
                .triangles
                .push([centre, ids[i], ids[(i + 1) % ids.len()]]);
        }
    }
    Ok(true)
}

/// The points from `a` to `b` (one axis apart) with the midpoint of spacing `half` when it is
/// strictly between.
fn chain(a: [i64; 3], b: [i64; 3], half: i64) -> ([[i64; 3]; 3], usize) {
    let axis = (0..3).find(|&x| a[x] != b[x]).unwrap_or(0);
    let (l, h) = (a[axis].min(b[axis]), a[axis].max(b[axis]));
    let mut m = a;
    m[axis] = l + half;
    if m[axis] < h {
        ([a, m, b], 3)
    } else {
        ([a, b, b], 2)
    }
}

/// Whether the inside points of a face polygon with several inside runs are joined through it:
/// the asymptotic decider on a square (as the finer leaf's cells decide it) and on the four
/// corners of a polygon whose corners are ambiguous; otherwise whether the mean of its values is
/// inside. Every rule reads the polygon's values without regard to where it starts or which way
/// it runs, so the two cells that share it decide alike.
fn face_joined_any(p: &[[i64; 3]], vs: &[f32], cell: &[[i64; 3]; 8], iso: f32) -> bool {
    let a = |x: f32| f64::from(x) - f64::from(iso);
    if p.len() == 4 {
        return cell::face_joined([a(vs[0]), a(vs[1]), a(vs[2]), a(vs[3])]);
    }
    let corners: Vec<f64> = p
        .iter()
        .zip(vs)
        .filter(|(x, _)| cell.contains(x))
        .map(|(_, &v)| a(v))
        .collect();
    if corners.len() == 4 {
        let ins: Vec<bool> = corners.iter().map(|&x| x >= 0.0).collect();
        if ins[0] == ins[2] && ins[1] == ins[3] && ins[0] != ins[1] {
            return cell::face_joined([corners[0], corners[1], corners[2], corners[3]]);
        }
    }
    let mut sorted: Vec<f64> = vs.iter().map(|&x| f64::from(x)).collect();
    sorted.sort_by(f64::total_cmp);
    sorted.iter().sum::<f64>() / sorted.len() as f64 >= f64::from(iso)
}
