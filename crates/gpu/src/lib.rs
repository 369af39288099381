//! brickvol's wgpu renderer: a headless device, a pool of 3D texture atlases holding decoded
//! bricks, the page table a shader finds them through, and the ray caster over them.
//!
//! - [`Gpu`] ([`device`]): a device on a chosen adapter (`WGPU_BACKEND`, `--adapter NAME`;
//!   [`list_adapters`] for `--adapter list`), what the adapter offers ([`AdapterSummary`]), and
//!   every wgpu error as a [`GpuError`], never a panic.
//! - [`BrickPool`] ([`pool`]): slots of `B + 2A` texels in a few 3D textures, filled from
//!   [`brickvol_store::Brick`]s in a [`TexelFormat`] chosen from the store's type and the adapter,
//!   within a byte budget, with CLOCK replacement and per-frame pins.
//! - [`PageTable`] ([`page`]): one u32 per brick of every level (not resident, resident in a
//!   slot, uniform with its value; an empty flag), in one storage buffer updated word by word.
//! - [`GpuRenderer`] ([`render`]): the WGSL compute ray caster with the CPU renderer's semantics
//!   over one store's pool and page table, fed by GPU feedback (rays that miss a brick ask for
//!   it and wait; the host uploads within a per-frame budget; the next pass resumes them).
//! - [`skip`]: per slot, its brick's macro-cells (skip distances under the frame's relevance,
//!   value ranges) for empty-space skipping inside resident bricks, as the CPU renderer skips.
//! - [`shader`]: the WGSL that reads both ([`POOL_WGSL`]: `pool_sample(level, p)` samples the
//!   brick holding `p` or its nearest resident ancestor) and its bind group ([`PoolBindings`]).
//!
//! ```no_run
//! use brickvol_gpu::{BrickPool, Gpu, GpuOptions, PageTable, TexelFormat};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let store = brickvol_store::Store::open("ct.bvol".as_ref())?;
//! let gpu = Gpu::new(&GpuOptions::default())?; // WGPU_BACKEND, else Vulkan and GL
//! let format = TexelFormat::choose(&gpu, store.scalar(), store.manifest().value_range)?;
//! let mut pool = BrickPool::new(&gpu, store.layout(), format, 256 << 20)?;
//! let mut page = PageTable::from_store(&store)?;
//! pool.begin_frame();
//! let key = brickvol_store::BrickKey::new(0, [0, 0, 0]);
//! let brick = store.brick(key)?; // decoded through the store's cache
//! let upload = pool.upload(&gpu, &brick)?;
//! page.apply(key, upload)?;
//! page.sync(&gpu)?; // the changed words reach the GPU
//! # Ok(()) }
//! ```
#![warn(missing_docs)]

pub mod device;
mod error;
pub mod page;
pub mod pool;
pub mod render;
pub mod shader;
pub mod skip;

pub use device::{AdapterSummary, Gpu, GpuOptions, list_adapters};
pub use error::{GpuError, Result};
pub use page::PageTable;
pub use pool::{BrickPool, TexelFormat, Upload};
pub use render::{GpuFrameStats, GpuRenderOptions, GpuRenderer};
pub use shader::{POOL_WGSL, PoolBindings};
