//! `build`: one streaming pass over a volume into a bricked multiresolution store.
//!
//! Slices arrive front to back into level 0. Each level keeps a ring of the `B + 2A (+1)` slices its
//! current brick row needs; pairs of slices are averaged into the next level as they arrive, so
//! every level streams at once and memory is bounded by a few slabs per level, never a whole level.
//! A finished brick row is gathered (apron clamped at the volume border); tasks on the worker
//! threads check each brick for uniformity and encode it while the next slices stream in, and the
//! results go, in gathering order, to a writer thread that appends to `data.bin` and hashes it.
//! A level whose ring would take over an eighth of the memory budget keeps it in a scratch file.
//!
//! Modules: `level` (rings, spilling, the push of a slice, downsampling), `stats` (histogram, value
//! range, the coarse levels' footprint statistics and error bounds), `encode` (gathering and
//! encoding brick rows).
//!
//! ## Error bound
//! Each coarse voxel j of level l ≥ 1 carries `m_j`, `M_j`: the min and max of the level-0 voxels it
//! covers (its footprint). For a point p of the payload region, the trilinear value T_l(p) is a convex
//! combination of the 8 coarse nodes of p's cell, and T_0(p) a convex combination of level-0 voxels
//! that lie in the union of those nodes' footprints (the fine cell around p never leaves it, also at
//! the clamped borders). Hence `|T_l(p) − T_0(p)| ≤ max(max c − min m, max M − min c)` over the cell,
//! and the brick's `error_max` is the maximum of that over every cell and node of its payload, and
//! of the cells that start in its core (with apron 0, the cell that reaches into the next brick).
//! It is a guarantee, not an estimate, and it is 0 wherever the data are flat.

use std::collections::VecDeque;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use brickvol_volume::{Orientation, Scalar, ScalarType, VolumeReader, with_scalar};
use rayon::prelude::*;

mod encode;
mod hist;
mod level;
mod output;
pub use output::resolve_path;
mod stats;

use encode::*;
use hist::*;
use level::*;
use stats::*;

use crate::brick::BrickPlace;
use crate::error::{Result, StoreError};
use crate::format::{
    self, BrickRecord, CODEC_LZ4, DATA_FILE, DATA_HEADER_BYTES, FORMAT_MAJOR, FORMAT_MINOR,
    FileInfo, Filter, Histogram, INDEX_FILE, LevelInfo, MANIFEST_FILE, Manifest, codec, flags,
    hex64,
};
use crate::layout::{
    BrickKey, Layout, LevelShape, cell_range, payload_edge, payload_range, row_slices,
    rows_containing,
};
use bytemuck::{Pod, Zeroable};

/// Options of [`build`]. `Default` gives the documented defaults.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    /// Brick edge B in voxels: a power of two, 4..=256. Default 64.
    pub brick: usize,
    /// Apron A: voxels of the neighbours on every side, 0..=B/2. Default 1 (trilinear samples,
    /// central-difference gradients need 1 on the far side, marching-cubes cells 1).
    pub apron: usize,
    /// Stop after this many levels (default: down to one brick).
    pub max_levels: Option<usize>,
    /// Memory budget in bytes for the build's buffers; the build refuses to start if its estimate
    /// exceeds it. The optional look-ahead is sized to leave 8 MiB of it to the program itself,
    /// so the whole process stays under the budget. Default 512 MiB.
    pub memory: u64,
    /// Worker threads (default: all cores).
    pub threads: Option<usize>,
    /// How a coarse voxel is made from its 2×2×2 children. Default [`Filter::Mean`].
    pub filter: Filter,
    /// Byte-shuffle payloads of multi-byte types before LZ4 (default on).
    pub shuffle: bool,
    /// Replace an existing store at the output path.
    pub overwrite: bool,
    /// Keep the slab rings of levels with large slices in scratch files instead of memory: `None`
    /// decides per level by size (a ring over an eighth of `memory`), `Some` forces every level.
    pub spill: Option<bool>,
    /// The voxel axes' anatomical orientation, recorded in the manifest. `None` keeps what the
    /// input says (NIfTI, NRRD); raw, VTK and slice stacks say nothing.
    pub orientation: Option<Orientation>,
}

impl Default for BuildOptions {
    fn default() -> Self {
        BuildOptions {
            brick: 64,
            apron: 1,
            max_levels: None,
            memory: 512 << 20,
            threads: None,
            filter: Filter::Mean,
            shuffle: true,
            overwrite: false,
            spill: None,
            orientation: None,
        }
    }
}

/// How a build reports progress. The CLI draws bars; libraries never do.
pub trait Progress: Sync {
    /// Called once with the number of input slices.
    fn start(&self, _total_slices: u64, _total_bytes: u64) {}
    /// `slices` more input slices (of `bytes` input bytes) have been consumed.
    fn advance(&self, _slices: u64, _bytes: u64) {}
    /// Return true to stop the build; it then fails with [`StoreError::Cancelled`] and leaves nothing.
    fn cancelled(&self) -> bool {
        false
    }
}

/// A [`Progress`] that reports nothing.
pub struct NoProgress;
impl Progress for NoProgress {}

/// One level of a finished build.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LevelSummary {
    /// The level, 0 = finest.
    pub level: u32,
    /// Voxels along x, y, z.
    pub dims: [usize; 3],
    /// Bricks of the level.
    pub bricks: u64,
    /// Bricks without payload (every voxel equal).
    pub uniform_bricks: u64,
    /// Stored payload bytes.
    pub payload_bytes: u64,
    /// Time spent gathering and encoding this level's bricks, summed over the threads that did it
    /// (encoding runs in tasks on every worker thread).
    pub encode_seconds: f64,
    /// Largest finite per-brick error bound.
    pub error_max: f64,
    /// Bricks whose bound is infinite (±Inf voxels in the footprint).
    pub unbounded_bricks: u64,
}

/// What [`build`] reports at the end.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BuildSummary {
    /// The store built.
    pub path: PathBuf,
    /// Wall time of the whole build.
    pub seconds: f64,
    /// Bytes of the input in its stored type (dims · type size).
    pub input_bytes: u64,
    /// Bytes of index.bin + data.bin.
    pub store_bytes: u64,
    /// input_bytes / data payload bytes of level 0.
    pub level0_ratio: f64,
    /// Per level, finest first.
    pub levels: Vec<LevelSummary>,
    /// Estimated peak of the build's own buffers.
    pub estimated_buffer_bytes: u64,
    /// Where the time went.
    pub phases: Phases,
    /// What the reader warned about (e.g. values rounded converting u32 to f32).
    pub warnings: Vec<String>,
}

impl BuildSummary {
    /// Input throughput, MB (10⁶ bytes) per second.
    pub fn mb_per_s(&self) -> f64 {
        self.input_bytes as f64 / 1e6 / self.seconds.max(1e-9)
    }
}

/// Validates options against a volume's dims; returns the level shapes.
fn check_options(opts: &BuildOptions, dims: [usize; 3]) -> Result<Vec<LevelShape>> {
    let invalid = |option, what, value: String, reason: String| StoreError::InvalidOption {
        option,
        what,
        value,
        reason,
    };
    let b = opts.brick;
    if !(4..=256).contains(&b) || !b.is_power_of_two() {
        return Err(invalid(
            "brick",
            "brick edge",
            b.to_string(),
            "must be a power of two from 4 to 256 (64 is a good default)".into(),
        ));
    }
    if opts.apron > b / 2 {
        return Err(invalid(
            "apron",
            "apron",
            opts.apron.to_string(),
            format!("must be at most half the brick edge ({})", b / 2),
        ));
    }
    if opts.max_levels == Some(0) {
        return Err(invalid(
            "max_levels",
            "levels",
            "0".into(),
            "a store needs at least one level".into(),
        ));
    }
    if let Some(t) = opts.threads {
        crate::check_threads(t, "threads")?;
    }
    Ok(crate::layout::level_shapes(dims, b, opts.max_levels))
}

/// Estimates the bytes of the build's own buffers (slab rings, statistics planes, encoding,
/// records, and at the end the index and histograms): an upper bound of what the build allocates,
/// not counting the program itself, its libraries and thread stacks, the input reader's own
/// buffers beyond one batch of slices, or the page cache (which holds spilled rings and the
/// input).
///
/// Fails if the options are invalid, or if the estimate exceeds `opts.memory`: the message then
/// says what the buffers are and what would fit.
pub fn estimate_memory(dims: [usize; 3], scalar: ScalarType, opts: &BuildOptions) -> Result<u64> {
    let plan = memory_plan(dims, scalar, opts)?;
    let total = plan.total();
    if total > opts.memory {
        return Err(StoreError::InvalidOption {
            option: "memory",
            what: "memory budget",
            value: format!("{} MiB", opts.memory >> 20),
            reason: plan.refusal(dims, scalar, opts),
        });
    }
    Ok(total)
}

/// The build's buffers by kind, in bytes, and how many bricks the encoder may keep in flight
/// under the budget.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct MemoryPlan {
    /// Slab rings of every level (or, spilled, their newest slices and one brick-row strip) and
    /// the slices on their way from the reader.
    rings: u64,
    /// Footprint statistics planes and the coarse statistics' scratch of levels ≥ 1.
    aux: u64,
    /// Bricks between gathering and the writer, per-thread encode scratch, the writer's queue
    /// and output buffer.
    encode: u64,
    /// Level-0 histogram table, the records of every brick (they grow with the volume).
    fixed: u64,
    /// What the end adds once the rings are freed: the sorted index, the histogram tables.
    finish: u64,
    /// Bricks the encoder may hold (gathered, encoding or waiting for an earlier one).
    pub(crate) in_flight: usize,
    /// Encoded payloads queued for the data writer.
    pub(crate) write_queue: usize,
}

/// Memory the budget keeps for the program beyond the build's buffers when it sizes the
/// optional look-ahead (bricks in flight, the writer's queue).
const PROCESS_ALLOWANCE: u64 = 8 << 20;

/// The data writer's output buffer (`DataSink`: an 8 MiB chunk and a block of alignment slack).
const SINK_BYTES: u64 = (8 << 20) + 4096;

impl MemoryPlan {
    pub(crate) fn total(&self) -> u64 {
        let streaming = self.rings + self.aux + self.encode;
        // The rings and aux planes are freed before the index and histograms are finished.
        self.fixed + streaming.max(self.finish)
    }

    fn refusal(&self, dims: [usize; 3], scalar: ScalarType, opts: &BuildOptions) -> String {
        let mib = |b: u64| b.div_ceil(1 << 20);
        let mut msg = format!(
            "building {dims:?} {scalar} with {}³ bricks needs about {} MiB of buffers ({} MiB \
             slab rings, {} MiB footprint statistics of the coarse levels, {} MiB encoding, {} \
             MiB brick records; at the end {} MiB index and histograms in place of the \
             streaming buffers); raise the memory budget to at least {} MiB",
            opts.brick,
            mib(self.total()),
            mib(self.rings),
            mib(self.aux),
            mib(self.encode),
            mib(self.fixed),
            mib(self.finish),
            mib(self.total()),
        );
        // Would keeping every ring in a scratch file fit?
        if opts.spill != Some(true) {
            let all = BuildOptions {
                spill: Some(true),
                ..opts.clone()
            };
            if let Ok(p) = memory_plan(dims, scalar, &all)
                && p.rings < self.rings
            {
                if p.total() <= opts.memory {
                    msg.push_str(
                        ", or keep the slab rings in scratch files (spilling), which fits",
                    );
                } else {
                    msg.push_str(&format!(
                        " (keeping the slab rings in scratch files would still need {} MiB)",
                        mib(p.total())
                    ));
                }
            }
        }
        msg
    }
}

/// Slices a level's ring holds at most: the `B + 2A + 1` (with apron 0, `B + 2`) a brick row and
/// its cells need, and never more than the level has.
fn ring_slices(opts: &BuildOptions, level_slices: usize) -> usize {
    (payload_edge(opts.brick, opts.apron) + 2).min(level_slices)
}

/// Slices of a spilled ring in memory: the two newest and the one being produced.
fn spilled_slices(level_slices: usize) -> usize {
    3.min(level_slices)
}

/// The build's buffers for `dims` (see [`MemoryPlan`]), with the encoder's in-flight bricks
/// sized to what the budget leaves (at most enough to keep every thread busy, at least one).
pub(crate) fn memory_plan(
    dims: [usize; 3],
    scalar: ScalarType,
    opts: &BuildOptions,
) -> Result<MemoryPlan> {
    let shapes = check_options(opts, dims)?;
    let size = scalar.size() as u64;
    let pe = payload_edge(opts.brick, opts.apron) as u64;
    let threads = opts
        .threads
        .unwrap_or_else(rayon::current_num_threads)
        .max(1) as u64;
    let mut plan = MemoryPlan::default();
    let mut bricks = 0u64;
    for (l, shape) in shapes.iter().enumerate() {
        let [dx, dy, dz] = shape.dims.map(|d| d as u64);
        let [nbx, nby, nbz] = shape.bricks.map(|b| b as u64);
        bricks += nbx * nby * nbz;
        let slice = dx * dy * size;
        let mut slices = if spills(shape.dims, scalar, opts) {
            // And one brick-row strip read back from the scratch file.
            plan.rings += pe.min(dz) * pe.min(dy) * dx * size;
            spilled_slices(shape.dims[2]) as u64
        } else {
            ring_slices(opts, shape.dims[2]) as u64
        };
        if l == 0 {
            // Slices queued by the reader, one batch being read and one being pushed; never more
            // than the volume has. The reader's batch scratch, and a stream reader's decode
            // buffer, hold one batch more each.
            let batch = reader_batch(slice as usize) as u64;
            let queue = (reader_queue(slice as usize) as u64).div_ceil(batch).max(2);
            slices = (slices + (queue + 2) * batch).min(dz);
            if batch > 1 {
                plan.rings += 2 * batch * slice;
            } else {
                plan.rings += slice;
            }
        } else {
            // Up to three aux planes (the previous slice's, this one's, one recycled): min and
            // max in T, count, sum and sum of squares in f64. Scratch of the coarse statistics:
            // node partials per row and brick column (an `Acc` each), four hull planes in T,
            // cell bounds per cell row and brick column, the accumulators of up to three brick
            // rows.
            let acc = std::mem::size_of::<Acc>() as u64;
            plan.aux += 3.min(dz) * dx * dy * (2 * size + 24);
            plan.aux += dy * nbx * acc + 4 * dx * dy * size + dy * nbx * 8 + 3 * nbx * nby * acc;
            // Per thread: the hull pass's z-pair rows.
            plan.aux += threads * 4 * dx * size;
        }
        // Per thread, the downsampling rows into the next level (sums in f64 and integer
        // lanes, extremes in T).
        if l + 1 < shapes.len() {
            plan.aux += threads * dx * (3 * 8 + 2 * size + 4 + 8);
        }
        plan.rings += slices * slice;
    }
    // Records of every brick (and per level-0 brick its fine histogram in flight, counted with
    // the bricks below); the level-0 histogram table.
    let record = format::RECORD_BYTES as u64;
    plan.fixed = bricks * record + 2 * 65536 * 8;
    // The end: the sorted index (a second copy of the records), the histogram table's positions
    // and two levels of coarse histogram rows at a time, and a 4 MiB hashing buffer.
    let hist_row = (format::HIST_BINS * 4) as u64;
    let per_level: Vec<u64> = shapes.iter().map(|s| s.brick_count() as u64).collect();
    let two_levels = per_level
        .windows(2)
        .map(|w| w[0] + w[1])
        .skip(1)
        .chain(per_level.get(1).copied())
        .max()
        .unwrap_or(0);
    plan.finish = bricks * record + bricks * 8 + two_levels * hist_row + (4 << 20);

    // Encoding: per thread, the shuffle scratch and LZ4's hash table; per brick in flight, its
    // gathered payload, its encoded buffer and (level 0) its fine histogram; the writer's queue
    // of encoded payloads, the one being written, and its output buffer.
    let payload = (pe * pe * pe * size).next_multiple_of(8);
    let encoded = lz4_flex::block::get_maximum_output_size(payload as usize) as u64;
    let per_brick = payload + encoded + 1024;
    // The payload being written and one queued are always there.
    let fixed_encode = threads * (payload + (64 << 10)) + 2 * encoded + SINK_BYTES;
    let others = plan.rings + plan.aux + plan.fixed + fixed_encode;
    // Up to a whole level-0 brick row more than the threads need: the row is gathered at once,
    // and its bricks keep the other threads encoding while this one streams the next row's
    // slices (981 MB phantom: 2.66 → 2.18 s with the longer writer queue, same run).
    // At most a quarter of the budget goes to this look-ahead.
    let row = shapes.first().map_or(0, |s| s.bricks[0] * s.bricks[1]) as u64;
    let ahead = row.min(opts.memory / 4 / per_brick);
    let most = in_flight_bricks(threads as usize, payload as usize) as u64 + ahead;
    // What is left after the buffers every build needs, less an allowance for the program
    // itself (binary, libraries, thread stacks, allocator arenas: 6.7 MiB for the CLI's empty
    // build), so that filling the budget with look-ahead never pushes the whole process over it.
    // The look-ahead is optional; the minimum plan is refused or accepted as before.
    let room = opts.memory.saturating_sub(others + PROCESS_ALLOWANCE);
    plan.in_flight = (room / per_brick).clamp(1, most) as usize;
    // The writer's queue takes what is left, up to WRITE_QUEUE: the writer blocks on the disk
    // (O_DIRECT), and a short queue stalls the thread that hands it bricks.
    let left = room.saturating_sub(plan.in_flight as u64 * per_brick);
    plan.write_queue = (1 + left / encoded).min(WRITE_QUEUE as u64) as usize;
    plan.encode =
        fixed_encode + plan.in_flight as u64 * per_brick + (plan.write_queue as u64 - 1) * encoded;
    Ok(plan)
}

/// Whether a level's slab ring goes to a scratch file (see [`BuildOptions::spill`]): when it would
/// take more than an eighth of the memory budget, and keeping only its newest slices in memory
/// saves something.
fn spills(level_dims: [usize; 3], scalar: ScalarType, opts: &BuildOptions) -> bool {
    opts.spill.unwrap_or_else(|| {
        let slice = level_dims[0] as u64 * level_dims[1] as u64 * scalar.size() as u64;
        let ring = ring_slices(opts, level_dims[2]) as u64 * slice;
        ring > opts.memory / 8 && ring_slices(opts, level_dims[2]) > spilled_slices(level_dims[2])
    })
}

/// Slices the reader thread may queue ahead: 2 to 8, about 16 MiB (batches of small slices count
/// as one).
fn reader_queue(slice_bytes: usize) -> usize {
    ((16 << 20) / slice_bytes.max(1)).clamp(2, 8)
}

/// Slices the reader hands over at once: about 64 KiB, up to 4096 slices.
fn reader_batch(slice_bytes: usize) -> usize {
    ((64 << 10) / slice_bytes.max(1)).clamp(1, 4096)
}

const CHUNK_BRICKS: usize = 4;
/// The most encoded payloads queued for the data writer (fewer under a small memory budget).
const WRITE_QUEUE: usize = 64;

/// Builds a store at `out` (a directory, conventionally `NAME.bvol`) from `reader`.
///
/// Writes into `out.partial/` and moves it into place only after every file is complete and
/// synced; on any error (or cancellation) the partial directory is removed, so a failed build never
/// leaves something that opens as a store. `out` is normalized (trailing `/` and `.` dropped);
/// names ending in `.partial` or `.old`, an output that is or contains the input, and (with
/// [`BuildOptions::overwrite`]) anything at `out` that is not a store are refused. Replacing a
/// store leaves a store at `out` at every instant on Linux; see the `output` module for the
/// details and the fallback elsewhere.
pub fn build(
    reader: &mut dyn VolumeReader,
    out: &Path,
    opts: &BuildOptions,
    progress: &dyn Progress,
) -> Result<BuildSummary> {
    let info = reader.info().clone();
    let shapes = check_options(opts, info.grid.dims)?;
    let estimate = estimate_memory(info.grid.dims, info.scalar, opts)?;
    let out = &output::normalize(out)?;
    let replace = output::check(out, &info.path, opts.overwrite)?;
    let partial = partial_path(out);
    output::clear_leftover(&partial)?;
    if replace {
        // Only in the way where the directories cannot be exchanged, but a user's OUT.old is
        // refused (not deleted) up front rather than after the whole build.
        output::clear_leftover(&output::old_path(out))?;
    }
    output::create_work_dir(&partial)?;

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads.unwrap_or(0))
        .build()
        .map_err(|e| StoreError::Invalid(format!("cannot start worker threads: {e}")));
    let result = pool.and_then(|pool| {
        pool.install(|| {
            with_scalar!(info.scalar, T => build_typed::<T>(reader, &partial, opts, &shapes, progress, estimate))
        })
    });
    match result.and_then(|summary| {
        let warnings = finish_rename(&partial, out, replace)?;
        Ok((summary, warnings))
    }) {
        Ok((mut summary, warnings)) => {
            summary.path = out.to_path_buf();
            summary.warnings.extend(warnings);
            Ok(summary)
        }
        Err(e) => {
            // On every error path `partial` still holds this build's own work, never the store
            // being replaced (see finish_rename).
            let _ = output::remove_marked(&partial);
            Err(e)
        }
    }
}

/// The working directory of a build of `out`: `out` + `.partial`.
pub fn partial_path(out: &Path) -> PathBuf {
    let mut p = out.as_os_str().to_owned();
    p.push(".partial");
    PathBuf::from(p)
}

/// Moves the finished build in `partial` to `out`, replacing the store there when `replace`
/// (see [`output::install`]). Returns warnings for what could not be cleaned up after the new
/// store was in place; on error `partial` holds the new build and `out` what it held before.
fn finish_rename(partial: &Path, out: &Path, replace: bool) -> Result<Vec<String>> {
    output::install(partial, out, replace, output::exchange)
}

/// Shared build state: options, records, writer channel, level-0 facts.
struct Ctx<'a> {
    opts: &'a BuildOptions,
    /// The store's geometry.
    layout: Layout,
    records: Vec<BrickRecord>,
    data_offset: u64,
    tx: Option<crossbeam_channel::Sender<Payload>>,
    phases: Phases,
    /// Gathered bricks being encoded, and their way to the writer.
    enc: Encoder,
    /// Level-0 fine histograms, in a scratch file until the value range is known (held by the
    /// encoder during the build).
    hists: Option<LocalHists>,
}

/// Wall time of the build's phases on the main thread; `level0_stats` is counted on the reader
/// thread, which overlaps them (as does the writer).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Phases {
    /// Waiting for the reader thread's next slice.
    pub wait_input: f64,
    /// Level-0 histogram and value range (on the reader thread).
    pub level0_stats: f64,
    /// Averaging slices into the next level.
    pub downsample: f64,
    /// Footprint statistics and error bounds of the coarse levels.
    pub coarse_stats: f64,
    /// Gathering brick rows and handing them to the encode tasks, including running pending
    /// tasks while too many bricks are in flight.
    pub encode: f64,
    /// Index, manifest, syncs and the rename.
    pub finish: f64,
}

fn build_typed<T: Scalar>(
    reader: &mut dyn VolumeReader,
    dir: &Path,
    opts: &BuildOptions,
    shapes: &[LevelShape],
    progress: &dyn Progress,
    estimate: u64,
) -> Result<BuildSummary> {
    let start = Instant::now();
    let info = reader.info().clone();
    let dims0 = info.grid.dims;
    let slice_bytes = info.slice_bytes();
    let input_bytes = info
        .grid
        .checked_bytes(info.scalar, &info.path.display().to_string())?;
    progress.start(dims0[2] as u64, input_bytes);
    let plan = memory_plan(dims0, info.scalar, opts)?;

    // The writer thread appends payloads to data.bin in the order records were assigned offsets.
    let data_path = dir.join(DATA_FILE);
    let mut sink = crate::sink::DataSink::create(&data_path)?;
    let (tx, rx) = crossbeam_channel::bounded::<Payload>(plan.write_queue);
    // Written payload buffers come back for reuse, so encoding allocates only while the pipeline
    // fills (bounded by the queue and the bricks in flight).
    let (pool_tx, pool_rx) = crossbeam_channel::unbounded::<Vec<u8>>();
    let writer = std::thread::spawn(move || -> Result<(u64, u64)> {
        let mut hasher = xxhash_rust::xxh3::Xxh3::new();
        let header = format::data_header();
        let mut bytes = 0u64;
        let mut put = |buf: &[u8], w: &mut crate::sink::DataSink| -> Result<()> {
            hasher.update(buf);
            bytes += buf.len() as u64;
            w.write_all(buf)
        };
        put(&header, &mut sink)?;
        for payload in rx {
            put(payload.bytes(), &mut sink)?;
            let _ = pool_tx.send(payload.into_buffer());
        }
        let len = sink.finish()?;
        debug_assert_eq!(len, bytes);
        Ok((bytes, hasher.digest()))
    });

    let layout = Layout::new(info.grid, opts.brick, opts.apron, Some(shapes.len()));
    let payload_bytes = layout.payload_voxels() * info.scalar.size();
    let shared = Shared {
        layout: layout.clone(),
        hists: LocalHists::create(dir)?,
        shuffle: opts.shuffle,
        pool: pool_rx,
    };
    let threads = rayon::current_num_threads();
    let mut ctx = Ctx {
        opts,
        layout,
        records: Vec::with_capacity(shapes.iter().map(|s| s.brick_count()).sum()),
        data_offset: DATA_HEADER_BYTES,
        tx: Some(tx),
        phases: Phases::default(),
        enc: Encoder::new(shared, shapes.len(), threads, payload_bytes, plan.in_flight),
        hists: None,
    };
    let mut levels: Vec<Level<T>> = shapes
        .iter()
        .enumerate()
        .map(|(l, &LevelShape { dims, bricks })| Level {
            l: l as u32,
            dims,
            bricks,
            ring: VecDeque::new(),
            ring_z0: 0,
            next_row: 0,
            aux_prev: None,
            acc: VecDeque::new(),
            foot: std::array::from_fn(|a| {
                (0..dims[a])
                    .map(|j| ctx.layout.footprint_count(l, a, j) as f64)
                    .collect()
            }),
            dz0: dims0[2],
            free: Vec::new(),
            aux_free: Vec::new(),
            spill: None,
            scratch: Scratch::default(),
            summary: LevelSummary {
                level: l as u32,
                dims,
                bricks: (bricks[0] * bricks[1] * bricks[2]) as u64,
                uniform_bricks: 0,
                payload_bytes: 0,
                encode_seconds: 0.0,
                error_max: 0.0,
                unbounded_bricks: 0,
            },
        })
        .collect();

    for lv in levels
        .iter_mut()
        .filter(|lv| spills(lv.dims, info.scalar, opts))
    {
        let path = dir.join(format!("ring{}.tmp", lv.l));
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)
            .map_err(|e| StoreError::io(&path, e))?;
        lv.spill = Some(Spill {
            file,
            path,
            slots: ctx.layout.payload_edge() + 1,
            slice_bytes: lv.dims[0] * lv.dims[1] * info.scalar.size(),
            strip: Vec::new(),
        });
    }

    // A reader thread fills slice buffers and counts the level-0 statistics while the workers
    // downsample and encode; the bounded channel keeps at most a few slices in flight, and buffers
    // come back for reuse.
    let sv = dims0[0] * dims0[1];
    let source: &mut dyn VolumeReader = &mut *reader;
    let (run, stats0) = std::thread::scope(|scope| {
        // Small slices travel in batches, so a volume of a million tiny slices does not pay a
        // channel hand-off (and a thread wake-up) per slice.
        let batch = reader_batch(slice_bytes);
        let (full_tx, full_rx) = crossbeam_channel::bounded::<Result<Vec<Vec<T>>>>(
            reader_queue(slice_bytes).div_ceil(batch).max(2),
        );
        let (free_tx, free_rx) = crossbeam_channel::unbounded::<Vec<T>>();
        let nz = dims0[2];
        let reader_thread = scope.spawn(move || {
            let mut stats = Level0Stats::new();
            let mut scratch: Vec<T> = Vec::new();
            let mut z = 0;
            while z < nz {
                let n = batch.min(nz - z);
                let mut slices: Vec<Vec<T>> = (0..n)
                    .map(|_| {
                        let mut s = free_rx.try_recv().unwrap_or_default();
                        s.resize(sv, T::from_f64(0.0));
                        s
                    })
                    .collect();
                let r = if n == 1 {
                    source.read_slices(z, bytemuck::cast_slice_mut(&mut slices[0]))
                } else {
                    scratch.resize(n * sv, T::from_f64(0.0));
                    let r = source.read_slices(z, bytemuck::cast_slice_mut(&mut scratch));
                    for (s, src) in slices.iter_mut().zip(scratch.chunks_exact(sv)) {
                        s.copy_from_slice(src);
                    }
                    r
                };
                let r = r.map(|_| slices).map_err(StoreError::from);
                if let Ok(b) = &r {
                    let t = Instant::now();
                    for s in b {
                        stats.add(s.as_slice());
                    }
                    stats.seconds += t.elapsed().as_secs_f64();
                }
                let failed = r.is_err();
                if full_tx.send(r).is_err() || failed {
                    break;
                }
                z += n;
            }
            stats
        });
        let run = (|| -> Result<()> {
            let mut z = 0;
            while z < nz {
                if progress.cancelled() {
                    return Err(StoreError::Cancelled);
                }
                let t = Instant::now();
                let slices = full_rx
                    .recv()
                    .map_err(|_| StoreError::Invalid("reader thread stopped".into()))??;
                ctx.phases.wait_input += t.elapsed().as_secs_f64();
                let n = slices.len();
                for slice in slices {
                    push_slice(&mut levels, 0, z, slice, None, &mut ctx)?;
                    z += 1;
                }
                for s in levels[0].free.drain(..) {
                    let _ = free_tx.send(s);
                }
                progress.advance(n as u64, (n * slice_bytes) as u64);
            }
            ctx.finish_encoding(&mut levels)?;
            // The streaming buffers go before the index and histograms are finished (the
            // estimate counts the larger of the two phases, not their sum).
            for lv in &mut levels {
                lv.release_buffers();
            }
            Ok(())
        })();
        // Unblock the reader if the loop stopped early.
        drop(full_rx);
        let stats = reader_thread.join();
        (run, stats)
    });
    let finish_start = Instant::now();
    // Close the channel so the writer ends, whether the build succeeded or not, and wait for it
    // before any return, so nothing writes into the directory a failed build removes.
    ctx.tx = None;
    let written = writer
        .join()
        .map_err(|_| StoreError::Invalid("data writer thread panicked".into()))?;
    let stats0 = stats0.map_err(|_| StoreError::Invalid("reader thread panicked".into()))?;
    ctx.phases.level0_stats = stats0.seconds;
    // A writer stopped by an I/O error (a full disk) makes the loop above fail with "data writer
    // stopped"; its own error, which names the file and the cause, is the one to report.
    let (data_bytes, data_hash) = match (run, written) {
        (_, Err(e)) | (Err(e), Ok(_)) => return Err(e),
        (Ok(()), Ok(w)) => w,
    };
    if data_bytes != ctx.data_offset {
        return Err(StoreError::Invalid(format!(
            "data.bin has {data_bytes} bytes but {} were assigned; this is a bug",
            ctx.data_offset
        )));
    }

    for sp in levels.iter_mut().filter_map(|lv| lv.spill.take()) {
        drop(sp.file);
        std::fs::remove_file(&sp.path).map_err(|e| StoreError::io(&sp.path, e))?;
    }

    let records = std::mem::take(&mut ctx.records);
    let mut level_infos: Vec<LevelInfo> = Vec::new();
    let mut first = 0u64;
    for lv in levels.iter().rev() {
        let count = lv.summary.bricks;
        level_infos.push(LevelInfo {
            level: lv.l,
            dims: lv.dims,
            bricks: lv.bricks,
            first_record: first,
            records: count,
            uniform_bricks: lv.summary.uniform_bricks,
            payload_bytes: lv.summary.payload_bytes,
            error_max: lv.summary.error_max,
            unbounded_bricks: lv.summary.unbounded_bricks,
        });
        first += count;
    }
    level_infos.sort_by_key(|l| l.level);
    if first != records.len() as u64 {
        return Err(StoreError::Invalid(format!(
            "{} records written for {first} bricks; this is a bug",
            records.len()
        )));
    }
    // Index: coarsest level first, Morton order inside a level.
    let index_path = dir.join(INDEX_FILE);
    let index_bytes = format::index_bytes(levels.len(), records);
    write_synced(&index_path, &index_bytes)?;

    let hist = stats0.histogram();
    let (mut vmin, mut vmax) = (stats0.vmin, stats0.vmax);
    if T::TYPE != ScalarType::F32 {
        vmin = hist
            .iter()
            .position(|&c| c > 0)
            .map_or(f64::INFINITY, key_value::<T>);
        vmax = hist
            .iter()
            .rposition(|&c| c > 0)
            .map_or(f64::NEG_INFINITY, key_value::<T>);
    }
    let value_range = (vmin <= vmax).then_some([vmin, vmax]);
    let histogram = rebin_histogram::<T>(&hist, vmin, vmax);
    let hists = ctx.hists.take().expect("histograms are written once");
    hists.finish(
        dir,
        &ctx.layout,
        &index_bytes,
        T::TYPE != ScalarType::F32,
        value_range,
    )?;
    let mut warnings = reader.warnings();
    warnings.extend(clamped_payload_warning(&ctx.layout));
    let manifest = Manifest {
        format: "brickvol".into(),
        format_major: FORMAT_MAJOR,
        format_minor: FORMAT_MINOR,
        tool_version: env!("CARGO_PKG_VERSION").into(),
        dims: dims0,
        spacing: info.grid.spacing,
        origin: info.grid.origin,
        orientation: opts.orientation.or(info.orientation),
        scalar: info.scalar,
        source_type: info.source_type.name().into(),
        source: info.path.display().to_string(),
        value_range,
        nan_voxels: stats0.nan,
        inf_voxels: stats0.inf,
        brick: opts.brick,
        apron: opts.apron,
        filter: opts.filter,
        codec: CODEC_LZ4.into(),
        shuffle: opts.shuffle,
        levels: level_infos,
        histogram,
        index: FileInfo {
            bytes: index_bytes.len() as u64,
            xxh3: hex64(xxhash_rust::xxh3::xxh3_64(&index_bytes)),
        },
        data: FileInfo {
            bytes: data_bytes,
            xxh3: hex64(data_hash),
        },
        manifest_xxh3: String::new(),
    };
    // The manifest goes last: until it exists the directory is not a store.
    write_synced(
        &dir.join(MANIFEST_FILE),
        manifest.to_json_sealed().as_bytes(),
    )?;
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }

    ctx.phases.finish = finish_start.elapsed().as_secs_f64();
    let l0_payload = levels[0].summary.payload_bytes.max(1);
    Ok(BuildSummary {
        path: dir.to_path_buf(),
        seconds: start.elapsed().as_secs_f64(),
        input_bytes,
        store_bytes: index_bytes.len() as u64 + data_bytes,
        level0_ratio: input_bytes as f64 / l0_payload as f64,
        levels: levels.into_iter().map(|l| l.summary).collect(),
        estimated_buffer_bytes: estimate,
        phases: ctx.phases,
        warnings,
    })
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = File::create(path).map_err(|e| StoreError::io(path, e))?;
    f.write_all(bytes).map_err(|e| StoreError::io(path, e))?;
    f.sync_all().map_err(|e| StoreError::io(path, e))
}
