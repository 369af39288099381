//! Bricked multiresolution store: streaming build, memory-mapped format, brick cache, typed brick
//! views, octree cuts, prioritized streaming and sampling.
//!
//! - [`build`] streams a [`brickvol_volume::VolumeReader`] once into `NAME.bvol/`: bricks of
//!   `B³` voxels plus an apron, LOD levels down to one brick, per-brick footprint min/max and a
//!   guaranteed error bound ([`BrickRecord`]), LZ4 payloads, a fixed-layout index and a sealed
//!   JSON [`Manifest`] written last (format v1.1, specified in [`format`](mod@format)).
//! - [`Store`] opens and validates a store and maps it read-only. [`Layout`] owns its geometry:
//!   level ↔ level-0 ↔ world transforms, the core and payload of a brick ([`BrickKey`]), parents,
//!   children and neighbours. [`Store::brick`] decodes through a concurrent [`BrickCache`] with a
//!   strict byte budget; [`Store::decode_into`] into a caller's buffer.
//! - [`Brick::view`] gives a typed [`BrickView`] for kernels: infallible f32 trilinear samples
//!   (one point, or a batch four per SIMD instruction), gradients and marching-cubes cells inside
//!   one payload. [`Accessor`] is the per-thread cursor
//!   that samples a whole level across bricks, equal to the unbricked level bit for bit.
//! - [`Store::cut`] finds the working set of a query from the index alone (a [`Visit`] predicate
//!   over records: skip, accept, descend); [`Store::level_table`] is a level's dense record table;
//!   [`Prefetcher`] serves prioritized, frame-stamped brick requests on decode threads.
//! - [`verify`] is the validator behind `brickvol verify`.
//!
//! ```
//! use brickvol_store::{Accessor, BuildOptions, NoProgress, Store, Visit, build};
//! use brickvol_volume::{Grid, MemoryReader, Region};
//! # let dir = tempfile::tempdir().unwrap();
//! let values: Vec<u16> = (0..20 * 20 * 20).map(|i| (i % 20) as u16 * 100).collect(); // 100·x
//! let mut reader = MemoryReader::new(Grid::new([20, 20, 20]), &values);
//! let out = dir.path().join("ramp.bvol");
//! let summary = build(&mut reader, &out, &BuildOptions { brick: 8, ..Default::default() }, &NoProgress).unwrap();
//! assert_eq!(summary.levels.len(), 3); // 20³ → 10³ → 5³ voxels: 3×3×3, 2×2×2, 1 brick
//!
//! let store = Store::open(&out).unwrap();
//! let mut acc = Accessor::<u16>::new(&store, 0).unwrap();
//! assert_eq!(acc.sample([7.5, 3.0, 11.0]).unwrap(), 750.0); // across a brick face
//! let level1: Vec<u16> = store.read_region(1, Region::whole([10, 10, 10])).unwrap();
//! assert_eq!(level1[3], 650); // mean of x = 6 and 7
//!
//! // The level-0 bricks an isosurface at 1234.5 can cross, from the index alone.
//! let cut = store.cut(|key, rec| {
//!     if !rec.may_cross(1234.5) { Visit::Skip } else if key.level > 0 { Visit::Descend } else { Visit::Accept }
//! });
//! assert_eq!(cut.bricks.len(), 9); // the x = 12..15 column of bricks (with apron: x = 7..16)
//! let brick = store.brick(cut.bricks[0]).unwrap();
//! let view = brick.view::<u16>().unwrap();
//! assert_eq!(view.sample([1.0, 1.0, 1.0]), 800.0); // payload-local: level x = 8 − apron + 1
//! ```
//!
//! ## The public API
//! | item | what it is |
//! |---|---|
//! | [`build`], [`BuildOptions`], [`Progress`], [`NoProgress`], [`BuildSummary`], [`LevelSummary`], [`Phases`], [`estimate_memory`], [`partial_path`], [`resolve_path`] | the streaming build, what it reports, the paths it works with |
//! | [`Store`], [`StoreOptions`] | an opened store: manifest, layout, records, bricks, regions, cuts |
//! | [`Layout`], [`LevelShape`], [`BrickKey`] | geometry: levels, bricks, transforms, octree links |
//! | [`Brick`], [`BrickPlace`], [`BrickView`], [`MacroCells`], [`MACRO_CELL`], [`lerp`] | decoded bricks, the typed views kernels use, the ranges of their macro-cells |
//! | [`Accessor`] | sampling a level across bricks |
//! | [`BrickCache`], [`CacheStats`] | the cache behind [`Store::brick`] |
//! | [`Prefetcher`], [`Prepare`], [`priority_key`], [`MAX_THREADS`] | prioritized, frame-stamped decoding on threads, with work on each brick decoded |
//! | [`Cut`], [`Visit`], [`LevelTable`] | working sets from the index; dense per-level records |
//! | [`BrickHistograms`] | per-brick value histograms (format 1.1) |
//! | [`BrickRecord`], [`Manifest`], [`LevelInfo`], [`Histogram`], [`Filter`], [`format`](mod@format) | format v1.1, read in place |
//! | [`verify`], [`VerifyReport`], [`Problem`] | the validator |
//! | [`StoreError`], [`Result`] | typed, cloneable errors |
#![warn(missing_docs)]

mod accessor;
mod brick;
mod buf;
mod build;
mod cache;
mod cut;
mod error;
pub mod format;
mod kernel;
mod layout;
mod mmap;
mod prefetch;
mod sink;
mod store;
mod verify;

pub use accessor::Accessor;
pub use brick::{Brick, BrickPlace, BrickView, MACRO_CELL, MacroCells};
pub use build::{
    BuildOptions, BuildSummary, LevelSummary, NoProgress, Phases, Progress, build, estimate_memory,
    partial_path, resolve_path,
};
pub use cache::{BrickCache, CacheStats};
pub use cut::{Cut, Refinement, Visit, refine};
pub use error::{Result, StoreError};
pub use format::{BrickRecord, Filter, Histogram, LevelInfo, Manifest};
pub use kernel::lerp;
pub use layout::{BrickKey, Layout, LevelShape, Real, box_distance};
pub use prefetch::{Prefetcher, Prepare, priority_key};
pub use store::{BrickHistograms, LevelTable, Store, StoreOptions};
pub use verify::{Problem, VerifyReport, verify};

/// The most threads any pool of this crate (build workers, decode threads) or of the crates above
/// it starts. More threads than cores only adds memory and switching; beyond a thousand the
/// system refuses threads or the work stalls in scheduling, so a larger count is refused with
/// this limit named.
pub const MAX_THREADS: usize = 1024;

/// Checks a thread count against `1..=MAX_THREADS`; `what` names the pool ("decode threads").
pub fn check_threads(threads: usize, what: &'static str) -> Result<()> {
    if threads == 0 || threads > MAX_THREADS {
        return Err(StoreError::InvalidOption {
            option: "threads",
            what,
            value: threads.to_string(),
            reason: format!(
                "give 1 to {MAX_THREADS} threads (this machine has {} cores)",
                std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
            ),
        });
    }
    Ok(())
}
