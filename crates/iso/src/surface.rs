//! Isosurfaces of a store level: the active bricks from the index alone, each brick's cells in
//! parallel through the cache, one mesh with shared vertices.

use std::time::Instant;

use brickvol_store::{Accessor, BrickKey, BrickRecord, Store, StoreError, Visit};
use brickvol_volume::{Grid, Scalar, with_scalar};
use rayon::prelude::*;

use crate::cell::Method;
use crate::extract::{
    Block, BlockMesh, CellCounts, Frame, MergeError, Merger, MeshSink, Scratch, extract_block,
};
use crate::mesh::Mesh;

/// Errors of isosurface extraction.
#[derive(Debug, thiserror::Error)]
pub enum IsoError {
    /// Reading the store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The isovalue is NaN or infinite.
    #[error("the isovalue {0} is not a finite number")]
    BadIso(f32),
    /// The level has more lattice points than global edge keys can number.
    #[error(
        "level {level} has {dims:?} voxels: more than 2^60 lattice points, which edge keys cannot number"
    )]
    TooLarge {
        /// The level.
        level: usize,
        /// Its voxels.
        dims: [usize; 3],
    },
    /// The mesh sink (a file being written) failed.
    #[error("cannot write the mesh: {0}")]
    Sink(std::io::Error),
    /// The mesh has more vertices than u32 indices reach.
    #[error(
        "the surface has {0} vertices, more than 32-bit indices reach; raise the level or the tolerance"
    )]
    TooManyVertices(usize),
    /// Mixed-level surfaces are polygonised by MC33 only.
    #[error(
        "mixed-level surfaces use the method mc33 (transition cells are derived for it), not {0}"
    )]
    LodMethod(&'static str),
    /// The values do not fill the grid.
    #[error("{values} values for a grid of {dims:?} voxels")]
    WrongLength {
        /// Values given.
        values: usize,
        /// The grid's voxels.
        dims: [usize; 3],
    },
}

/// What to extract.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IsoOptions {
    /// The isovalue; inside is `value ≥ iso`.
    pub iso: f32,
    /// How cells are polygonised.
    pub method: Method,
    /// The level (0 = finest).
    pub level: usize,
    /// Whether to compute vertex normals (central differences interpolated along the edge).
    pub normals: bool,
    /// Active-cell culling: bricks from the index and macro-cell trimming. Off, every brick of
    /// the level is decoded and every cell classified (the brute-force full scan benchmarks
    /// compare against); the mesh is the same.
    pub cull: bool,
}

impl Default for IsoOptions {
    fn default() -> Self {
        IsoOptions {
            iso: 0.0,
            method: Method::Mc33,
            level: 0,
            normals: true,
            cull: true,
        }
    }
}

/// Time per phase, seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct IsoPhases {
    /// Finding the active bricks in the index.
    pub cut: f64,
    /// Decoding and polygonising the active bricks (wall time, all threads).
    pub extract: f64,
    /// Sharing border vertices and joining the bricks' meshes.
    pub merge: f64,
}

/// What an extraction did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct IsoStats {
    /// The isovalue.
    pub iso: f32,
    /// The method's name.
    pub method: &'static str,
    /// The level.
    pub level: usize,
    /// Triangles of the mesh.
    pub triangles: usize,
    /// Vertices of the mesh.
    pub vertices: usize,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Per phase.
    pub phases: IsoPhases,
    /// Bricks of the level.
    pub bricks_total: u64,
    /// Bricks decoded and polygonised: those whose footprint range may cross the isovalue.
    pub bricks_visited: u64,
    /// Bricks of the level never decoded or read: the index showed they cannot cross.
    pub bricks_skipped: u64,
    /// Visited bricks that produced no triangle.
    pub bricks_empty: u64,
    /// Index records the cut looked at (coarser levels included).
    pub records_read: u64,
    /// Cell counters.
    #[serde(flatten)]
    pub cells: CellCounts,
    /// Voxels of the level (what a full scan classifies).
    pub level_voxels: u64,
    /// Bytes of stored payload under the visited bricks (what a cold run reads).
    pub bytes_stored: u64,
    /// Surface area, world units² (summed in f64 as the triangles are made).
    pub area: f64,
    /// Signed enclosed volume, world units³ (positive when the region `value ≥ iso` is
    /// enclosed; exact for a closed surface).
    pub volume: f64,
    /// Border-vertex keys the merge remembered (its memory beside the batches).
    pub border_keys: u64,
    /// Mixed-level surfaces: the bricks polygonised per level (index = level); empty for one level.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub lod_leaves: Vec<u64>,
}

impl From<MergeError> for IsoError {
    fn from(e: MergeError) -> Self {
        match e {
            MergeError::Sink(e) => IsoError::Sink(e),
            MergeError::TooManyVertices(n) => IsoError::TooManyVertices(n as usize),
        }
    }
}

impl IsoStats {
    /// Mixed-level surfaces: (level, bricks polygonised) for every level used.
    pub fn bricks_by_level(&self) -> impl Iterator<Item = (usize, u64)> + '_ {
        self.lod_leaves
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(l, &n)| (l, n))
    }
}

fn check_iso(iso: f32) -> Result<(), IsoError> {
    if iso.is_finite() {
        Ok(())
    } else {
        Err(IsoError::BadIso(iso))
    }
}

fn check_keys(level: usize, dims: [usize; 3]) -> Result<(), IsoError> {
    let points = dims
        .iter()
        .try_fold(1u64, |a, &d| a.checked_mul(d as u64 + 1));
    match points {
        Some(p) if p <= 1 << 60 => Ok(()),
        _ => Err(IsoError::TooLarge { level, dims }),
    }
}

/// The bricks of `level` whose cells can cross `iso`, from the index alone: a brick whose
/// footprint range cannot cross is left out with its subtree. Without an apron a brick's cells
/// also reach the first voxels of its upper neighbours, so their ranges count too.
pub fn active_bricks(store: &Store, level: usize, iso: f32) -> (Vec<BrickKey>, u64) {
    let layout = store.layout();
    let apron0 = layout.apron() == 0;
    let crosses = |key: BrickKey, rec: &BrickRecord| -> bool {
        if !apron0 {
            return rec.may_cross(iso);
        }
        let (mut lo, mut hi, mut any) = (f32::INFINITY, f32::NEG_INFINITY, false);
        for n in 0..8u32 {
            let c = [
                key.coord[0] + (n & 1),
                key.coord[1] + (n >> 1 & 1),
                key.coord[2] + (n >> 2 & 1),
            ];
            if let Some(r) = store.record(BrickKey::new(key.level, c))
                && !r.is_all_nan()
            {
                lo = lo.min(r.min);
                hi = hi.max(r.max);
                any = true;
            }
        }
        any && lo < iso && iso <= hi
    };
    let cut = store.cut(|key, rec| {
        if (key.level as usize) < level || !crosses(key, rec) {
            Visit::Skip
        } else if key.level as usize > level {
            Visit::Descend
        } else {
            Visit::Accept
        }
    });
    (cut.bricks, cut.visited)
}

/// The isosurface of store level `options.level` at `options.iso`.
///
/// Only the bricks [`active_bricks`] finds are decoded, through the store's cache (its byte
/// budget bounds what is resident), in parallel on rayon's threads; the mesh is the same, vertex
/// for vertex and triangle for triangle, as [`isosurface_grid`] on the unbricked level (up to the
/// order of vertices and triangles, which is fixed: bricks in cut order).
pub fn isosurface(store: &Store, options: &IsoOptions) -> Result<(Mesh, IsoStats), IsoError> {
    Extractor::default().isosurface(store, options)
}

/// [`isosurface`], [`isosurface_into`] and [`crate::isosurface_lod_into`] with the per-thread
/// buffers kept from call to call: what repeated extractions (a viewer's isovalue slider or
/// moving focus, a benchmark's runs) use so that only the output is allocated anew. Dropping it
/// frees them.
#[derive(Default)]
pub struct Extractor {
    pool: std::sync::Mutex<Vec<Scratch>>,
    lod: crate::lod::LodPools,
}

impl Extractor {
    /// See [`isosurface`].
    pub fn isosurface(
        &self,
        store: &Store,
        options: &IsoOptions,
    ) -> Result<(Mesh, IsoStats), IsoError> {
        let mut mesh = Mesh::default();
        let stats = self.isosurface_into(store, options, &mut mesh, &|_, _| {})?;
        Ok((mesh, stats))
    }

    /// See [`isosurface_into`].
    pub fn isosurface_into(
        &self,
        store: &Store,
        options: &IsoOptions,
        sink: &mut dyn MeshSink,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<IsoStats, IsoError> {
        extract_into(&self.pool, store, options, sink, progress)
    }

    /// See [`crate::isosurface_lod_into`].
    pub fn isosurface_lod_into(
        &self,
        store: &Store,
        cut: &crate::LodCut,
        options: &IsoOptions,
        sink: &mut dyn MeshSink,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<IsoStats, IsoError> {
        crate::lod::lod_into(&self.lod, store, cut, options, sink, progress)
    }
}

/// Bricks extracted between two merges, per thread: what bounds the memory of a streamed
/// surface beside the cache (each batch's triangles are in memory until they go to the sink).
const BATCH_PER_THREAD: usize = 16;

/// What one piece of a parallel batch keeps: its output, and buffers reused from batch to batch.
pub(crate) trait Part: Default + Send {
    fn out(&self) -> &BlockMesh;
    fn out_mut(&mut self) -> &mut BlockMesh;
}

impl Part for Scratch {
    fn out(&self) -> &BlockMesh {
        &self.out
    }
    fn out_mut(&mut self) -> &mut BlockMesh {
        &mut self.out
    }
}

/// What [`in_batches`] measured.
pub(crate) struct Batched {
    /// Wall time of the parallel extraction, seconds.
    pub extract: f64,
    /// Triangles made.
    pub triangles: usize,
}

/// Extracts `keys` in batches in their order (one batch when the sink holds everything): each
/// batch in parallel on rayon, `make(part, index, key)` appending key number `index`'s blocks to
/// a part taken from `pool`, then `seen(outputs, the batch's indices)` and the merge into `sink`; the
/// parts go back to the pool. `progress(done, total)` after each batch.
pub(crate) fn in_batches<P: Part>(
    keys: &[BrickKey],
    sink: &mut dyn MeshSink,
    merger: &mut Merger,
    pool: &std::sync::Mutex<Vec<P>>,
    make: &(dyn Fn(&mut P, usize, BrickKey) -> Result<(), StoreError> + Sync),
    seen: &mut dyn FnMut(&[&BlockMesh], std::ops::Range<usize>),
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Batched, IsoError> {
    // Per-thread buffers kept from batch to batch (no allocation once they have grown).
    let take = || {
        let mut s = pool.lock().expect("not poisoned").pop().unwrap_or_default();
        s.out_mut().clear();
        s
    };
    let batch = if sink.holds_everything() {
        keys.len().max(1)
    } else {
        BATCH_PER_THREAD * rayon::current_num_threads()
    };
    let mut made = Batched {
        extract: 0.0,
        triangles: 0,
    };
    for (n, chunk) in keys.chunks(batch.max(1)).enumerate() {
        let t1 = Instant::now();
        let base = n * batch;
        let parts: Vec<Result<P, StoreError>> = chunk
            .par_iter()
            .enumerate()
            .fold(
                || Ok(take()),
                |part, (i, &key)| {
                    let mut part = part?;
                    make(&mut part, base + i, key)?;
                    Ok(part)
                },
            )
            .collect();
        let parts: Vec<P> = parts.into_iter().collect::<Result<_, _>>()?;
        made.extract += t1.elapsed().as_secs_f64();
        let outs: Vec<&BlockMesh> = parts.iter().map(|s| s.out()).collect();
        made.triangles += outs.iter().map(|o| o.mesh.triangles.len()).sum::<usize>();
        seen(&outs, base..base + chunk.len());
        merger.merge(&outs, sink)?;
        pool.lock().expect("not poisoned").extend(parts);
        progress(((n + 1) * batch).min(keys.len()) as u64, keys.len() as u64);
    }
    Ok(made)
}

/// [`isosurface`] into any [`MeshSink`], batch after batch of bricks in cut order: a surface
/// written to files as it is made is never held whole. `progress(done, total)` is called after
/// each batch with the bricks done. The sink receives the same vertices and triangles, in the
/// same order, as the [`Mesh`] of [`isosurface`].
pub fn isosurface_into(
    store: &Store,
    options: &IsoOptions,
    sink: &mut dyn MeshSink,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<IsoStats, IsoError> {
    Extractor::default().isosurface_into(store, options, sink, progress)
}

fn extract_into(
    pool: &std::sync::Mutex<Vec<Scratch>>,
    store: &Store,
    options: &IsoOptions,
    sink: &mut dyn MeshSink,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<IsoStats, IsoError> {
    check_iso(options.iso)?;
    let t0 = Instant::now();
    let level = options.level;
    let info = store.level(level)?;
    let dims = info.dims;
    check_keys(level, dims)?;
    let layout = store.layout();
    let grid = layout.level_grid(level).expect("the level exists");
    let (bricks, records_read) = if options.cull {
        active_bricks(store, level, options.iso)
    } else {
        (layout.bricks(level).collect(), 0)
    };
    let t_cut = t0.elapsed().as_secs_f64();

    let frame = Frame {
        iso: options.iso,
        method: options.method,
        level_dims: dims,
        grid: &grid,
        normals: options.normals,
    };
    let mut merger = Merger::new(grid.origin);
    let made = in_batches(
        &bricks,
        sink,
        &mut merger,
        pool,
        &|scratch: &mut Scratch, index, key| {
            with_scalar!(store.scalar(), T => {
                brick_mesh::<T>(store, key, index, &frame, options.cull, scratch)
            })
        },
        &mut |_, _| {},
        progress,
    )?;
    let (extract_s, triangles) = (made.extract, made.triangles);
    let seconds = t0.elapsed().as_secs_f64();
    let shape = layout.level(level).expect("the level exists");
    let bytes_stored = bricks
        .iter()
        .filter_map(|&k| store.record(k))
        .map(|r| u64::from(r.length))
        .sum();
    Ok(IsoStats {
        iso: options.iso,
        method: options.method.name(),
        level,
        triangles,
        vertices: merger.vertices() as usize,
        seconds,
        phases: IsoPhases {
            cut: t_cut,
            extract: extract_s,
            // Everything else (the merges, the sink, the bookkeeping between batches), so that
            // the phases add up to the whole.
            merge: seconds - t_cut - extract_s,
        },
        bricks_total: shape.brick_count() as u64,
        bricks_visited: bricks.len() as u64,
        bricks_skipped: shape.brick_count() as u64 - bricks.len() as u64,
        bricks_empty: merger.empty_blocks,
        records_read,
        cells: merger.counts,
        level_voxels: dims.iter().map(|&d| d as u64).product(),
        bytes_stored,
        area: merger.area,
        volume: merger.volume,
        border_keys: merger.keys() as u64,
        lod_leaves: Vec::new(),
    })
}

/// One brick's part of the surface.
pub(crate) fn brick_mesh<T: Scalar>(
    store: &Store,
    key: BrickKey,
    index: usize,
    frame: &Frame<'_>,
    trim: bool,
    scratch: &mut Scratch,
) -> Result<(), StoreError> {
    let brick = store.brick(key)?;
    let view = brick.view::<T>().ok_or(StoreError::WrongType {
        store: store.scalar(),
        requested: T::TYPE,
    })?;
    let place = *view.place();
    let dims = frame.level_dims;
    let hi: [usize; 3] = std::array::from_fn(|a| {
        // Lower corners up to dims − 2 in the level.
        let last = dims[a] as i64 - 1 - place.origin[a];
        (place.core_hi[a] as i64)
            .min(last)
            .max(place.core_lo[a] as i64) as usize
    });
    let block = Block {
        voxels: view.voxels(),
        uniform: view.uniform_value().map_or(0.0, |v| v.to_f32()),
        dims: [place.edge; 3],
        origin: place.origin,
        lo: place.core_lo,
        hi,
        macro_cells: trim.then(|| brick.macro_cells()),
    };
    let mut acc: Option<Accessor<'_, T>> = None;
    let mut failed: Option<StoreError> = None;
    let mut outside = |q: [i64; 3]| -> f32 {
        if acc.is_none() {
            match Accessor::<T>::new(store, key.level as usize) {
                Ok(a) => acc = Some(a),
                Err(e) => {
                    failed.get_or_insert(e);
                    return f32::NAN;
                }
            }
        }
        match acc.as_mut().expect("made above").voxel(q) {
            Ok(v) => v.to_f32(),
            Err(e) => {
                failed.get_or_insert(e);
                f32::NAN
            }
        }
    };
    extract_block(&block, index, frame, &mut outside, scratch);
    match failed {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// The isosurface of an unbricked volume `values` (x fastest) on `grid` at `options.iso`
/// (`options.level` is ignored: the grid is the level). The reference the store's surface is
/// tested against, and the brute-force full scan of the benchmarks.
pub fn isosurface_grid<T: Scalar>(
    values: &[T],
    grid: &Grid,
    options: &IsoOptions,
) -> Result<(Mesh, CellCounts), IsoError> {
    check_iso(options.iso)?;
    let dims = grid.dims;
    if Some(values.len()) != dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d)) {
        return Err(IsoError::WrongLength {
            values: values.len(),
            dims,
        });
    }
    check_keys(0, dims)?;
    let frame = Frame {
        iso: options.iso,
        method: options.method,
        level_dims: dims,
        grid,
        normals: options.normals,
    };
    let block = Block {
        voxels: Some(values),
        uniform: 0.0,
        dims,
        origin: [0; 3],
        lo: [0; 3],
        hi: dims.map(|d| d.saturating_sub(1)),
        macro_cells: None,
    };
    let mut scratch = Scratch::default();
    extract_block(&block, 0, &frame, &mut |_| f32::NAN, &mut scratch);
    let mut mesh = Mesh::default();
    let mut merger = Merger::new(grid.origin);
    merger.merge(&[&scratch.out], &mut mesh)?;
    Ok((mesh, merger.counts))
}
