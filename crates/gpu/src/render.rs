//! The GPU renderer: the WGSL ray caster (`wgsl/raycast.wgsl`) over the brick pool and page
//! table, with the CPU ray caster's semantics (`brickvol_render::render`), fed by GPU feedback.
//!
//! # A frame
//! 1. The options are checked as the CPU renderer checks them ([`RenderOptions::check`]: the
//!    same errors, word for word, as [`GpuError::Render`]).
//! 2. The cut is the frame layer's [`FramePlan`], made exactly as the CPU renderer makes it (the
//!    same relevance, slopes, tolerance and budget: 3/4 of the store's cache), so both renderers
//!    draw the same bricks at the same levels with the same seam bands. It is kept while the
//!    camera, transfer function and options stay the same.
//! 3. Classification tables are [`FrameTables`], uploaded as they are: the 1D table of every
//!    ray stride ([`brickvol_frame::Classifier::table`], indexed as `Classifier::classify`
//!    does, or the exact function where the domain is a single value), the 2D tables, the
//!    pre-integrated tables, and the transfer function's points (projections and isosurfaces
//!    colour through the exact function, as on the CPU).
//! 4. The cut goes to the GPU as plain words: per cell of the finest level drawn its node and
//!    seam band, per node its flags and chain of bricks (payload origin and page-table word),
//!    per band its neighbours. A brick is found through the page table: resident in a pool
//!    slot, uniform (value inline), or not resident.
//!
//! # Feedback
//! Each ray keeps its state in a buffer (opacity, colour, projection, pre-integration's open
//! segment, the isosurface bracket, the next lattice index). A ray that needs a brick that is
//! not resident marks its node in the request buffer (`atomicStore`), saves its state at that
//! sample and stops. The host reads the requests back, loads the bricks of the marked nodes
//! through the store's cache (decoded in parallel), uploads them within
//! [`GpuRenderOptions::upload_bytes_per_frame`] and the pool's slots, and the next pass
//! resumes every waiting ray where it stopped. Since no sample is composited before all of its
//! bricks were found, a ray cast over many passes takes exactly the samples of a ray cast in
//! one: a pool far smaller than the cut renders the same image, in more passes.
//!
//! - `until_complete: true`: the chains are the cut's own bricks (and the ancestors its seams
//!   blend with); passes run until no ray waits. [`GpuFrameStats::frames`] counts them.
//! - `until_complete: false`: one pass over what is resident after this frame's uploads: every
//!   node is drawn from its nearest resident ancestor where its brick is missing (as the CPU's
//!   progressive frames), and the shader asks for the bricks it stood in for, which the next
//!   frame uploads.
//!
//! # What differs from the CPU renderer
//! - Positions and lattice indices are f32 on the GPU (f64 on the CPU): a sample that falls on a
//!   cell face may be taken from the neighbouring brick, and a ray's first or last lattice
//!   sample may differ where the box clip is within f32 rounding of a lattice point.
//! - Trilinear samples come from the texture unit (see [`crate::pool`] for each format's
//!   error).
//! - Empty-space skipping is by node only (the plan's per-node visibility); the CPU also
//!   leaps invisible 8³ macro-cells inside a brick. Skipping changes no pixel in either, except
//!   for pre-integration, whose CPU segments that touch an invisible macro-cell are classified
//!   as point samples: there the images differ by the pre-integrated part of such segments.
//! - Stores without an apron (`--apron 0`) sample across brick faces on the CPU; here a sample
//!   clamps into its brick's payload.
//! - Non-finite voxels: the store kernel's rule (a non-finite trilinear value takes the nearest
//!   voxel's) is not applied; what the texture unit returns is used.
//! - The frame's error estimate (`error_estimate`, `error_estimate_max`) is not computed (0).

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use brickvol_frame::{
    Aabb, Camera, FramePlan, FrameStats, Image, Mode, PlannedFrame, Projection, Relevance,
    RenderOptions, TABLE, TransferFunction, finest_voxel, load_priority,
};
use brickvol_store::{Brick, BrickKey, Store};
use rayon::prelude::*;

use crate::device::Gpu;
use crate::error::{GpuError, Result};
use crate::page::PageTable;
use crate::pool::{BrickPool, TexelFormat, Upload};
use crate::shader::{POOL_WGSL, PoolBindings};
use crate::skip::SlotCells;

/// The WGSL of the ray caster (appended to [`POOL_WGSL`]).
pub const RAYCAST_WGSL: &str = include_str!("wgsl/raycast.wgsl");

/// The most store levels the shader's uniform block describes.
pub const MAX_LEVELS: usize = 16;

/// Pixels per workgroup edge.
const WORKGROUP: u32 = 8;

/// Words of a chain entry, a neighbour and a node in the plan buffer (see the WGSL).
const CHAIN_WORDS: usize = 5;
const NB_WORDS: usize = 7;
const NODE_WORDS: usize = 4;
const NONE: u32 = u32::MAX;

const N_VISIBLE: u32 = 1;
const N_STANDIN: u32 = 2;

/// How much of the GPU the renderer may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GpuRenderOptions {
    /// Texture bytes of the brick pool (`--gpu-budget`); [`crate::BrickPool::pool_bytes`] never
    /// exceeds it.
    pub budget_bytes: u64,
    /// Brick bytes uploaded per frame (per pass of a complete frame); at least one brick is
    /// uploaded whatever this says, so every frame makes progress.
    pub upload_bytes_per_frame: u64,
}

impl Default for GpuRenderOptions {
    fn default() -> Self {
        GpuRenderOptions {
            budget_bytes: 256 << 20,
            upload_bytes_per_frame: 64 << 20,
        }
    }
}

/// What a GPU frame cost and drew.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GpuFrameStats {
    /// The keys the CPU renderer reports (the error estimate is not computed on the GPU: 0).
    pub frame: FrameStats,
    /// GPU time of the frame's passes from timestamp queries, where the adapter has them.
    pub gpu_seconds: Option<f64>,
    /// Passes drawn: 1 for a progressive frame, until no ray waits for a complete one.
    pub frames: u32,
    /// Bricks the shader asked for (distinct, over all passes).
    pub bricks_requested: u64,
    /// Bricks written into pool slots.
    pub bricks_uploaded: u64,
    /// Texel bytes written into pool slots.
    pub bytes_uploaded: u64,
    /// Texture bytes of the pool.
    pub pool_bytes: u64,
    /// Slots of the pool.
    pub pool_slots: u32,
    /// The adapter's label.
    pub adapter: String,
}

/// The uniform block of the shader (`Params` in `raycast.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    eye: [f32; 4],
    fwd: [f32; 4],
    right: [f32; 4],
    up: [f32; 4],
    bmin: [f32; 4],
    bmax: [f32; 4],
    gorigin: [f32; 4],
    spacing: [f32; 4],
    background: [f32; 4],
    shading: [f32; 4],
    top: [f32; 4],
    size: [u32; 4],
    grid: [u32; 4],
    counts: [u32; 4],
    offs: [u32; 4],
    offs2: [u32; 4],
    offs3: [u32; 4],
    levels: [[f32; 4]; MAX_LEVELS],
    strides: [[f32; 4]; MAX_LEVELS],
    stride_off: [[u32; 4]; MAX_LEVELS],
    t2d: [[f32; 4]; MAX_LEVELS],
    preint: [[f32; 4]; MAX_LEVELS],
}

const _: () = assert!(size_of::<Params>() == 17 * 16 + 5 * 16 * MAX_LEVELS);

/// Bytes of one ray's state (`RayState` in `raycast.wgsl`).
const RAY_STATE_BYTES: u64 = 96;

/// Timestamp queries around each pass.
struct Timestamps {
    set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    period_ns: f32,
}

/// The ray caster's code for one frame: its mode and options, as the shader's override
/// constants. Each is its own pipeline, so that a frame runs only its own code: on a software
/// adapter (SIMD lanes under a mask) the branches of other modes cost as much as taken ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
struct Variant {
    mode: Mode,
    shade: bool,
    preint: bool,
    t2d: bool,
    /// Every stride has its 1D table.
    tables: bool,
}

impl Variant {
    fn constants(&self) -> [(&'static str, f64); 5] {
        let mode = match self.mode {
            Mode::Dvr => 0,
            Mode::Mip => 1,
            Mode::MinIp => 2,
            Mode::Average => 3,
            Mode::Iso => 4,
        };
        let b = |x: bool| if x { 1.0 } else { 0.0 };
        [
            ("MODE", f64::from(mode)),
            ("SHADE", b(self.shade)),
            ("PREINT", b(self.preint)),
            ("T2D", b(self.t2d)),
            ("TABLES", b(self.tables)),
        ]
    }
}

/// A frame's GPU resources (bind group 1) and what the host reads back.
struct FrameGpu {
    pipeline: wgpu::ComputePipeline,
    params: wgpu::Buffer,
    group: wgpu::BindGroup,
    out: wgpu::Buffer,
    req: wgpu::Buffer,
    nodes: usize,
    size: [u32; 2],
}

/// What the uploads of one pass did.
#[derive(Default)]
struct Uploaded {
    bricks: u64,
    decoded: u64,
    bytes_read: u64,
    full: bool,
    /// Bricks found damaged (and noted) by this upload.
    damaged: u64,
}

/// The wgpu ray caster over one store: a brick pool and page table on the GPU, the shader, and
/// the last frame's cut.
pub struct GpuRenderer {
    gpu: Gpu,
    store: Arc<Store>,
    opts: GpuRenderOptions,
    pool: BrickPool,
    page: PageTable,
    bindings: PoolBindings,
    layout1: wgpu::BindGroupLayout,
    module: wgpu::ShaderModule,
    pipeline_layout: wgpu::PipelineLayout,
    /// The macro-cells of the pool's bricks, for empty-space skipping inside them.
    cells: SlotCells,
    /// One pipeline per [`Variant`] drawn so far.
    pipelines: Mutex<HashMap<Variant, wgpu::ComputePipeline>>,
    timestamps: Option<Timestamps>,
    kept: Option<PlannedFrame>,
    /// What the last progressive frame's shader asked for, with priorities.
    requested: Vec<(BrickKey, u64)>,
    /// Bricks that failed their checks, with their errors, drawn as missing since
    /// ([`RenderOptions::damaged_as_missing`]): a store does not heal, so they are not read again.
    damaged: HashMap<BrickKey, String>,
}

impl std::fmt::Debug for GpuRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuRenderer")
            .field("adapter", &self.gpu.summary().label())
            .field("pool_slots", &self.pool.slot_count())
            .finish()
    }
}

impl GpuRenderer {
    /// A renderer of `store` on `gpu` with a pool of at most `opts.budget_bytes`.
    pub fn new(gpu: Gpu, store: Arc<Store>, opts: GpuRenderOptions) -> Result<GpuRenderer> {
        let layout = store.layout();
        if layout.level_count() > MAX_LEVELS {
            return Err(GpuError::Unsupported {
                adapter: gpu.summary().label(),
                message: format!(
                    "the store has {} levels; the GPU renderer handles at most {MAX_LEVELS} \
                     (build the store with larger bricks)",
                    layout.level_count()
                ),
            });
        }
        // u8 voxels in 16-bit texels where the adapter has them: an R8Unorm sample comes back
        // rounded to 8 bits, where the CPU kernel blends in f32.
        let format =
            TexelFormat::choose_precise(&gpu, store.scalar(), store.manifest().value_range)?;
        // No more slots than the store has bricks with a payload: a small store on a large
        // budget takes what it can use, not the budget (on a software adapter that is RAM).
        let payload_bricks = (0..layout.level_count())
            .flat_map(|l| layout.bricks(l))
            .filter(|&k| store.record(k).is_some_and(|r| !r.is_uniform()))
            .count() as u64;
        let slot_bytes = (layout.payload_edge() as u64)
            .saturating_pow(3)
            .saturating_mul(format.texel_bytes() as u64);
        let budget = opts
            .budget_bytes
            .min(payload_bricks.max(1).saturating_mul(slot_bytes));
        let pool = BrickPool::new(&gpu, layout, format, budget)?;
        let mut page = PageTable::from_store(&store)?;
        let bindings = PoolBindings::new(&gpu, &pool, &mut page)?;
        let layout1 = frame_layout(&gpu)?;
        let cells = SlotCells::new(&gpu, pool.slot_count(), pool.edge())?;
        let source = format!("{POOL_WGSL}\n{RAYCAST_WGSL}");
        let (module, pipeline_layout) = gpu.scoped("compiling the ray caster", |d| {
            let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("raycast"),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
            let pl = d.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("raycast"),
                bind_group_layouts: &[Some(&bindings.layout), Some(&layout1)],
                immediate_size: 0,
            });
            (module, pl)
        })?;
        let timestamps = if gpu.summary().has_timestamps() {
            let period_ns = gpu.queue().get_timestamp_period();
            Some(gpu.scoped("creating timestamp queries", |d| Timestamps {
                set: d.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("raycast"),
                    ty: wgpu::QueryType::Timestamp,
                    count: 2,
                }),
                resolve: d.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamps"),
                    size: 16,
                    usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                period_ns,
            })?)
        } else {
            None
        };
        Ok(GpuRenderer {
            gpu,
            store,
            opts,
            pool,
            page,
            bindings,
            layout1,
            module,
            pipeline_layout,
            pipelines: Mutex::new(HashMap::new()),
            cells,
            timestamps,
            kept: None,
            requested: Vec::new(),
            damaged: HashMap::new(),
        })
    }

    /// The device.
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The brick pool.
    pub fn pool(&self) -> &BrickPool {
        &self.pool
    }

    /// One frame. `until_complete`: passes until no ray waits for a brick (a complete frame,
    /// equal to the CPU renderer's complete frame within the differences in the module
    /// documentation); else one pass over what is resident plus this frame's uploads, drawing
    /// missing bricks from their nearest resident ancestors.
    pub fn frame(
        &mut self,
        cam: &Camera,
        tf: &TransferFunction,
        opts: &RenderOptions,
        until_complete: bool,
    ) -> Result<(Image, GpuFrameStats)> {
        opts.check(&self.store)?;
        let started = Instant::now();
        let reused = self.plan(cam, tf, opts);
        let mut kept = self.kept.take().expect("planned");
        let result = self.draw(&mut kept, tf, opts, until_complete, reused, started);
        self.kept = Some(kept);
        result
    }

    /// Makes (or keeps) the cut and tables for this camera, function and options; whether the
    /// last frame's were kept.
    fn plan(&mut self, cam: &Camera, tf: &TransferFunction, opts: &RenderOptions) -> bool {
        // The CPU renderer's cut, within the same budget, so that both draw the same frame (the
        // pool need not hold it: rays resume across passes).
        let reused = PlannedFrame::keep(&mut self.kept, &self.store, cam, tf, opts);
        if !reused {
            self.requested.clear();
        }
        reused
    }

    fn draw(
        &mut self,
        k: &mut PlannedFrame,
        tf: &TransferFunction,
        opts: &RenderOptions,
        until_complete: bool,
        reused: bool,
        started: Instant,
    ) -> Result<(Image, GpuFrameStats)> {
        let store = Arc::clone(&self.store);
        let layout = store.layout();
        if !opts.damaged_as_missing {
            // Damage fails this frame: bricks found damaged before are read (and fail) again.
            self.damaged.clear();
        }
        let seconds_plan = if reused {
            started.elapsed().as_secs_f64()
        } else {
            k.seconds_plan
        };
        let pool_before = self.pool.stats();
        let mut stats = GpuFrameStats {
            pool_bytes: self.pool.pool_bytes(),
            pool_slots: self.pool.slot_count(),
            adapter: self.gpu.summary().label(),
            ..Default::default()
        };
        let mut requested_all: HashSet<BrickKey> = HashSet::new();
        let (mut seconds_load, mut seconds_render) = (0.0, 0.0);
        let mut gpu_ns = self.timestamps.as_ref().map(|_| 0f64);
        let mut decoded = 0u64;
        let mut bytes_read = 0u64;
        let mut samples = 0u64;
        let mut rays = 0u64;
        let mut missing;
        let image;

        if until_complete {
            // Chains of the cut's own bricks (damaged ones: their nearest sound ancestor): a ray
            // waits where one is not resident.
            let sound = |damaged: &HashMap<BrickKey, String>| {
                let d = damaged.clone();
                move |key: BrickKey| !d.contains_key(&key)
            };
            missing = k.plan.resolve(&store, &sound(&self.damaged));
            k.tables.prepare(&store, &k.plan, tf, opts);
            let mut fg = self.frame_gpu(k, tf, opts, &|_| false)?;
            let mut wanted = non_uniform(&store, k.load.needed.iter().copied());
            wanted.sort_by_key(|&(_, p)| p);
            let mut idle = 0u32;
            loop {
                let loading = Instant::now();
                self.pool.begin_frame();
                let up = self.upload(&wanted, opts.damaged_as_missing)?;
                if up.damaged > 0 {
                    // Draw those from their ancestors: the frame starts over on the new chains.
                    missing = k.plan.resolve(&store, &sound(&self.damaged));
                    k.tables.prepare(&store, &k.plan, tf, opts);
                    fg = self.frame_gpu(k, tf, opts, &|_| false)?;
                    wanted = self.wanted_of(&k.plan, &vec![1; k.plan.nodes.len()], layout);
                    continue;
                }
                decoded += up.decoded;
                bytes_read += up.bytes_read;
                self.page.sync(&self.gpu)?;
                self.sync_cells(k, tf, opts);
                seconds_load += loading.elapsed().as_secs_f64();
                let rendering = Instant::now();
                let (req, ns) = self.dispatch(&fg)?;
                seconds_render += rendering.elapsed().as_secs_f64();
                if let (Some(total), Some(ns)) = (gpu_ns.as_mut(), ns) {
                    *total += ns;
                }
                stats.frames += 1;
                let waiting = req[fg.nodes];
                samples += u64::from(req[fg.nodes + 1]);
                rays += u64::from(req[fg.nodes + 2]);
                if waiting == 0 {
                    break;
                }
                wanted = self.wanted_of(&k.plan, &req[..fg.nodes], layout);
                requested_all.extend(wanted.iter().map(|w| w.0));
                if wanted.is_empty() {
                    return Err(GpuError::Stalled {
                        rays: waiting,
                        detail: "rays wait, but none asked for a brick (a bug)".into(),
                    });
                }
                // Rays only move forward, so passes that take samples end; passes that take
                // none while the pool churns would not.
                idle = if req[fg.nodes + 1] == 0 { idle + 1 } else { 0 };
                if idle > 8 || (idle > 1 && up.bricks == 0) {
                    return Err(GpuError::Stalled {
                        rays: waiting,
                        detail: format!(
                            "the pool's {} slots cannot hold the bricks one sample needs at \
                             once: raise --gpu-budget",
                            self.pool.slot_count()
                        ),
                    });
                }
            }
            image = self.read_image(&fg)?;
        } else {
            // This frame's uploads: what the last frame's shader asked for (or, for a new cut,
            // its load order: coarsest first, then front to back), then draw what is resident.
            let loading = Instant::now();
            let mut wanted = non_uniform(&store, k.load.coarse.iter().copied());
            if self.requested.is_empty() {
                wanted.extend(non_uniform(&store, k.load.needed.iter().copied()));
            } else {
                wanted.append(&mut self.requested);
            }
            wanted.sort_by_key(|&(_, p)| p);
            wanted.dedup_by_key(|w| w.0);
            self.pool.begin_frame();
            let up = self.upload(&wanted, opts.damaged_as_missing)?;
            decoded += up.decoded;
            bytes_read += up.bytes_read;
            let pool = &self.pool;
            let resident = |key: BrickKey| {
                pool.slot_of(key).is_some() || store.record(key).is_some_and(|r| r.is_uniform())
            };
            missing = k.plan.resolve(&store, &resident);
            k.tables.prepare(&store, &k.plan, tf, opts);
            self.page.sync(&self.gpu)?;
            self.sync_cells(k, tf, opts);
            seconds_load += loading.elapsed().as_secs_f64();
            let rendering = Instant::now();
            let plan = &k.plan;
            let standin = |n: usize| {
                let node = &plan.nodes[n];
                let mut key = Some(node.key);
                node.chain.iter().any(|&c| {
                    let differs = key != Some(c);
                    key = key.and_then(|x| layout.parent(x));
                    differs
                })
            };
            let fg = self.frame_gpu(k, tf, opts, &standin)?;
            let (req, ns) = self.dispatch(&fg)?;
            gpu_ns = ns;
            stats.frames = 1;
            samples += u64::from(req[fg.nodes + 1]);
            rays += u64::from(req[fg.nodes + 2]);
            self.requested = self.wanted_of(&k.plan, &req[..fg.nodes], layout);
            requested_all.extend(self.requested.iter().map(|w| w.0));
            image = self.read_image(&fg)?;
            seconds_render += rendering.elapsed().as_secs_f64();
        }

        let plan = &k.plan;
        // Damaged bricks never arrive: missing only those, the frame is as complete as it gets.
        let lost = plan
            .nodes
            .iter()
            .filter(|n| n.drawn(opts.ess) && self.damaged.contains_key(&n.key))
            .count() as u64;
        let mut f = FrameStats {
            samples,
            rays_in_volume: rays,
            bricks_in_cut: plan.nodes.len() as u64,
            bricks_missing: missing,
            bricks_damaged: lost,
            damage: self
                .damaged
                .iter()
                .min_by_key(|(k, _)| (k.level, k.coord))
                .map(|(_, e)| e.clone()),
            bricks_decoded: decoded,
            bytes_read,
            ert_bound: opts.ert,
            progressive: missing > lost,
            budget_limited: plan.budget_limited,
            seconds_plan,
            seconds_load,
            seconds_render,
            cache_hit_rate: 1.0,
            ..Default::default()
        };
        let slot_bytes =
            u64::from(self.pool.edge()).pow(3) * self.pool.format().texel_bytes() as u64;
        f.count_bricks(plan, opts.ess, layout.level_count(), |_, n| {
            // A uniform brick takes no slot.
            let uniform = n
                .chain
                .first()
                .and_then(|c| store.record(*c))
                .is_some_and(|r| r.is_uniform());
            if uniform { 0 } else { slot_bytes }
        });
        stats.frame = f;
        let pool_after = self.pool.stats();
        stats.bricks_uploaded = pool_after.uploads - pool_before.uploads;
        stats.bytes_uploaded = pool_after.bytes_uploaded - pool_before.bytes_uploaded;
        stats.bricks_requested = requested_all.len() as u64;
        stats.gpu_seconds = gpu_ns.map(|ns| ns * 1e-9);
        Ok((image, stats))
    }

    /// The bricks the marked nodes (`marks[n] != 0`) need and the pool does not hold: each
    /// node's own brick and the ancestors its chain blends with, in load order.
    fn wanted_of(
        &self,
        plan: &FramePlan,
        marks: &[u32],
        layout: &brickvol_store::Layout,
    ) -> Vec<(BrickKey, u64)> {
        let mut seen = HashSet::new();
        let mut out = Vec::new();
        for (n, &m) in marks.iter().enumerate() {
            if m == 0 {
                continue;
            }
            let node = &plan.nodes[n];
            // A damaged brick is drawn from its nearest sound ancestor: ask for that one.
            let mut key = Some(node.key);
            while let Some(k) = key.filter(|k| self.damaged.contains_key(k)) {
                key = layout.parent(k);
            }
            for _ in 0..node.chain.len().max(1) {
                let Some(k) = key else { break };
                let uniform = self.store.record(k).is_some_and(|r| r.is_uniform());
                if !uniform
                    && !self.damaged.contains_key(&k)
                    && self.pool.slot_of(k).is_none()
                    && seen.insert(k)
                {
                    out.push((k, load_priority(layout, k, node.distance)));
                }
                key = layout.parent(k);
            }
        }
        out.sort_by_key(|&(_, p)| p);
        out
    }

    /// Pins the resident bricks of `wanted` and uploads the others, in order, until the frame's
    /// upload budget is spent or every slot is pinned.
    fn upload(&mut self, wanted: &[(BrickKey, u64)], tolerate: bool) -> Result<Uploaded> {
        let slot_bytes =
            u64::from(self.pool.edge()).pow(3) * self.pool.format().texel_bytes() as u64;
        let max = (self.opts.upload_bytes_per_frame / slot_bytes.max(1)).max(1) as usize;
        let mut todo = Vec::new();
        for &(key, _) in wanted {
            if self.damaged.contains_key(&key) {
                continue;
            }
            if self.pool.pin(key).is_none() {
                if todo.len() >= max.min(self.pool.slot_count() as usize) {
                    continue;
                }
                todo.push(key);
            }
        }
        let mut up = Uploaded::default();
        if todo.is_empty() {
            return Ok(up);
        }
        let store = &*self.store;
        let fresh: HashSet<BrickKey> = todo
            .iter()
            .filter(|k| !store.cache().contains(k))
            .copied()
            .collect();
        let decoded: Vec<(BrickKey, std::result::Result<Arc<Brick>, _>)> =
            todo.par_iter().map(|k| (*k, store.brick(*k))).collect();
        let mut bricks = Vec::with_capacity(decoded.len());
        for (key, b) in decoded {
            match b {
                Ok(b) => bricks.push(b),
                Err(e) if tolerate => {
                    self.damaged.entry(key).or_insert_with(|| e.to_string());
                    up.damaged += 1;
                }
                Err(e) => return Err(brickvol_frame::RenderError::from(e).into()),
            }
        }
        for b in &bricks {
            let u = self.pool.upload(&self.gpu, b)?;
            if u == Upload::Full {
                up.full = true;
                break;
            }
            self.page.apply(b.key(), u)?;
            if let Upload::Uploaded { slot, .. } = u {
                self.cells.set(slot, b.macro_cells());
                up.bricks += 1;
            }
            if fresh.contains(&b.key()) {
                up.decoded += 1;
                up.bytes_read += store.record(b.key()).map_or(0, |r| u64::from(r.length));
            }
        }
        Ok(up)
    }

    /// The slots' skip distances for this frame's relevance.
    fn sync_cells(&mut self, k: &PlannedFrame, tf: &TransferFunction, opts: &RenderOptions) {
        // What the relevance depends on (the 1D classification is the transfer function's at
        // the step).
        let key = format!(
            "{:?}|{:?}|{}|{}|{:?}",
            opts.mode, tf, opts.step, opts.iso, opts.tf2d
        );
        let range = self.store.manifest().value_range;
        let relevance = || Relevance::of_frame(opts, tf, k.tables.classify(), range);
        self.cells.sync(&self.gpu, &key, relevance, opts.ess);
    }

    /// The pipeline of `variant`, compiled on its first frame.
    fn pipeline(&self, variant: Variant) -> Result<wgpu::ComputePipeline> {
        let mut cache = self.pipelines.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = cache.get(&variant) {
            return Ok(p.clone());
        }
        let atlases = if self.pool.atlases().len() == 1 {
            1.0
        } else {
            4.0
        };
        let mut constants = variant.constants().to_vec();
        constants.push(("POOL_ATLASES", atlases));
        let p = self.gpu.scoped("compiling the ray caster", |d| {
            d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some("raycast"),
                layout: Some(&self.pipeline_layout),
                module: &self.module,
                entry_point: Some("main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &constants,
                    ..Default::default()
                },
                cache: None,
            })
        })?;
        cache.insert(variant, p.clone());
        Ok(p)
    }

    /// The frame's buffers and bind group 1: parameters, tables, the cut, ray states, image and
    /// requests. `standin(n)`: node `n` is drawn from other bricks than its own.
    fn frame_gpu(
        &self,
        k: &PlannedFrame,
        tf: &TransferFunction,
        opts: &RenderOptions,
        standin: &dyn Fn(usize) -> bool,
    ) -> Result<FrameGpu> {
        let store = &*self.store;
        let layout = store.layout();
        let plan = &k.plan;
        let t = &k.tables;
        let cam = &k.cam;
        let mut p: Params = bytemuck::Zeroable::zeroed();
        let ([eye, fwd, right, up], half_h) = cam.frame();
        let dt = opts.step * finest_voxel(store);
        let bounds = Aabb::of_grid(layout.grid());
        let grid = layout.grid();
        p.eye = [eye.x, eye.y, eye.z, half_h];
        p.fwd = [fwd.x, fwd.y, fwd.z, dt];
        p.right = [right.x, right.y, right.z, opts.ert];
        p.up = [up.x, up.y, up.z, opts.iso];
        p.bmin = [bounds.min.x, bounds.min.y, bounds.min.z, t.min_gradient];
        p.bmax = [
            bounds.max.x,
            bounds.max.y,
            bounds.max.z,
            plan.band_width as f32,
        ];
        p.gorigin = [
            grid.origin[0] as f32,
            grid.origin[1] as f32,
            grid.origin[2] as f32,
            layout.brick() as f32,
        ];
        let ortho = matches!(cam.projection(), Projection::Orthographic { .. });
        p.spacing = [
            grid.spacing[0] as f32,
            grid.spacing[1] as f32,
            grid.spacing[2] as f32,
            if ortho { 1.0 } else { 0.0 },
        ];
        p.background = [
            opts.background[0],
            opts.background[1],
            opts.background[2],
            0.0,
        ];
        if let Some(s) = &opts.shading {
            p.shading = [s.ambient, s.diffuse, s.specular, s.shininess];
        }
        let variant = Variant {
            mode: opts.mode,
            shade: opts.shading.is_some(),
            preint: t.preint.is_some(),
            t2d: t.table2d.is_some(),
            tables: t
                .strides
                .iter()
                .take(MAX_LEVELS)
                .all(|c| c.table().len() == TABLE),
        };
        let pipeline = self.pipeline(variant)?;
        p.top = [
            plan.top[0] as f32,
            plan.top[1] as f32,
            plan.top[2] as f32,
            // The first pass: no ray state to read ([`GpuRenderer::dispatch`] clears it).
            1.0,
        ];
        let [w, h] = cam.size();
        p.size = [w, h, self.cells.cells(), self.cells.words()];
        p.grid = [
            plan.grid[0] as u32,
            plan.grid[1] as u32,
            plan.grid[2] as u32,
            plan.min_level as u32,
        ];
        let levels = layout.level_count();
        for l in 0..levels {
            let d = layout.level(l).expect("level").dims;
            p.levels[l] = [
                d[0].saturating_sub(1) as f32,
                d[1].saturating_sub(1) as f32,
                d[2].saturating_sub(1) as f32,
                (1u64 << l) as f32,
            ];
        }

        // Tables: 1D per stride, the function's points, 2D and pre-integrated per stride.
        let mut tabs: Vec<[f32; 4]> = Vec::new();
        let strides = t.strides.len().min(MAX_LEVELS);
        for (j, c) in t.strides.iter().take(strides).enumerate() {
            let table = c.table();
            let (lo, scale) = c.table_map();
            let ratio = opts.step * (1u64 << j) as f32;
            p.stride_off[j] = [tabs.len() as u32, NONE, NONE, 0];
            let has = table.len() == TABLE;
            if has {
                tabs.extend_from_slice(table);
            }
            p.strides[j] = [lo as f32, scale as f32, ratio, if has { 1.0 } else { 0.0 }];
        }
        let tf_off = tabs.len() as u32;
        for pt in tf.points() {
            tabs.push([pt.value, 0.0, 0.0, 0.0]);
            tabs.push(pt.rgba);
        }
        let (mut nv, mut ng) = (2u32, 2u32);
        if let Some(c2) = &t.table2d {
            for j in 0..strides {
                if let Some(tb) = c2.table(j) {
                    p.stride_off[j][1] = tabs.len() as u32;
                    tabs.extend_from_slice(&tb.entries);
                    p.t2d[j] = [
                        tb.value_range[0],
                        tb.value_range[1],
                        tb.gradient_range[0],
                        tb.gradient_range[1],
                    ];
                    (nv, ng) = (tb.nv as u32, tb.ng as u32);
                }
            }
        }
        let mut preint_n = 2u32;
        if let Some(pre) = &t.preint {
            for (j, e) in pre.iter().take(strides).enumerate() {
                if let Some(pt) = e {
                    p.stride_off[j][2] = tabs.len() as u32;
                    tabs.extend_from_slice(pt.table());
                    let r = pt.range();
                    p.preint[j] = [r[0], r[1], 0.0, 0.0];
                    preint_n = pt.n() as u32;
                }
            }
        }
        p.counts = [
            levels as u32,
            strides as u32,
            tf.points().len() as u32,
            plan.nodes.len() as u32,
        ];

        // The cut as words: cells, nodes, chain entries, bands, neighbours.
        let mut words: Vec<u32> = Vec::new();
        let cells_off = 0u32;
        for (c, &n) in plan.cells.iter().enumerate() {
            words.push(n);
            words.push(plan.band_of.get(c).copied().unwrap_or(NONE));
        }
        let nodes_off = words.len() as u32;
        let mut chain: Vec<u32> = Vec::new();
        let (b, a) = (layout.brick() as f32, layout.apron() as f32);
        let mut entries = 0u32;
        for (i, n) in plan.nodes.iter().enumerate() {
            let mut flags = 0;
            if n.visible {
                flags |= N_VISIBLE;
            }
            if !n.chain.is_empty() && standin(i) {
                flags |= N_STANDIN;
            }
            words.extend_from_slice(&[flags, entries, n.chain.len() as u32, 0]);
            for key in &n.chain {
                let word = self
                    .page
                    .word_of(*key)
                    .ok_or(GpuError::NoSuchBrick { key: *key, levels })?
                    as u32;
                chain.push(key.level);
                chain.push(word);
                for axis in 0..3 {
                    chain.push((key.coord[axis] as f32 * b - a).to_bits());
                }
                entries += 1;
            }
        }
        debug_assert_eq!(
            words.len() - nodes_off as usize,
            NODE_WORDS * plan.nodes.len()
        );
        let chain_off = words.len() as u32;
        words.extend_from_slice(&chain);
        debug_assert_eq!(chain.len(), CHAIN_WORDS * entries as usize);
        let bands_off = words.len() as u32;
        let mut nbs: Vec<u32> = Vec::new();
        let mut nb_count = 0u32;
        for band in &plan.bands {
            words.extend_from_slice(&[
                band.own.to_bits(),
                band.max.to_bits(),
                nb_count,
                band.neighbours.len() as u32,
            ]);
            for (lo, hi, r) in &band.neighbours {
                for v in lo.iter().chain(hi) {
                    nbs.push((*v as f32).to_bits());
                }
                nbs.push(r.to_bits());
                nb_count += 1;
            }
        }
        let nb_off = words.len() as u32;
        words.extend_from_slice(&nbs);
        debug_assert_eq!(nbs.len(), NB_WORDS * nb_count as usize);
        words.push(0);
        tabs.push([0.0; 4]);
        p.offs = [cells_off, nodes_off, chain_off, bands_off];
        p.offs2 = [nb_off, tf_off, preint_n, nv];
        // 3 and 2: the gradient's loop bounds, from the uniform so that the compiler keeps the
        // loops (unrolled, every sample site is inlined again and llvmpipe compiles for minutes).
        p.offs3 = [ng, 3, 2, u32::from(opts.ess)];

        let pixels = u64::from(w) * u64::from(h);
        let nodes = plan.nodes.len();
        let check = |what: &'static str, bytes: Option<u64>| -> Result<u64> {
            let max = self.gpu.limits().max_storage_buffer_binding_size;
            let b = bytes.ok_or_else(|| GpuError::Overflow {
                what,
                detail: format!("{w}×{h} pixels, {nodes} bricks in the cut"),
            })?;
            if b > max {
                return Err(GpuError::Unsupported {
                    adapter: self.gpu.summary().label(),
                    message: format!(
                        "the {what} takes {b} bytes, above the adapter's largest storage buffer \
                         ({max} bytes): render a smaller image or a coarser cut"
                    ),
                });
            }
            Ok(b)
        };
        let state_bytes = check("ray state buffer", pixels.checked_mul(RAY_STATE_BYTES))?;
        let out_bytes = check("image buffer", pixels.checked_mul(16))?;
        let req_bytes = check("request buffer", (nodes as u64 + 4).checked_mul(4))?;
        check("table buffer", (tabs.len() as u64).checked_mul(16))?;
        check("cut buffer", (words.len() as u64).checked_mul(4))?;

        self.gpu.scoped("creating the frame's buffers", |d| {
            let make = |label: &str, size: u64, usage: wgpu::BufferUsages| {
                d.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size,
                    usage,
                    mapped_at_creation: false,
                })
            };
            use wgpu::BufferUsages as U;
            let params = make(
                "raycast params",
                size_of::<Params>() as u64,
                U::UNIFORM | U::COPY_DST,
            );
            let q = self.gpu.queue();
            q.write_buffer(&params, 0, bytemuck::bytes_of(&p));
            let tabs_b = make(
                "raycast tables",
                tabs.len() as u64 * 16,
                U::STORAGE | U::COPY_DST,
            );
            q.write_buffer(&tabs_b, 0, bytemuck::cast_slice(&tabs));
            let plan_b = make(
                "raycast cut",
                words.len() as u64 * 4,
                U::STORAGE | U::COPY_DST,
            );
            q.write_buffer(&plan_b, 0, bytemuck::cast_slice(&words));
            // wgpu zero-initializes buffers: every ray starts unstarted.
            let state = make("ray states", state_bytes, U::STORAGE);
            let out = make("raycast image", out_bytes, U::STORAGE | U::COPY_SRC);
            let req = make(
                "raycast requests",
                req_bytes,
                U::STORAGE | U::COPY_SRC | U::COPY_DST,
            );
            let entries: Vec<wgpu::BindGroupEntry> = [
                &params,
                &tabs_b,
                &plan_b,
                &state,
                &out,
                &req,
                self.cells.buffer(),
            ]
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
            let group = d.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("raycast frame"),
                layout: &self.layout1,
                entries: &entries,
            });
            FrameGpu {
                pipeline,
                params: params.clone(),
                group,
                out,
                req,
                nodes,
                size: [w, h],
            }
        })
    }

    /// One pass of the ray caster; returns the request words (per node, then waiting rays,
    /// samples taken, rays started) and the pass's GPU time in ns where timed. The request
    /// buffer is cleared for the next pass.
    fn dispatch(&self, fg: &FrameGpu) -> Result<(Vec<u32>, Option<f64>)> {
        let [w, h] = fg.size;
        self.gpu.scoped("casting rays", |d| {
            let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("raycast"),
            });
            enc.clear_buffer(&fg.req, 0, None);
            {
                let tw = self
                    .timestamps
                    .as_ref()
                    .map(|t| wgpu::ComputePassTimestampWrites {
                        query_set: &t.set,
                        beginning_of_pass_write_index: Some(0),
                        end_of_pass_write_index: Some(1),
                    });
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("raycast"),
                    timestamp_writes: tw,
                });
                pass.set_pipeline(&fg.pipeline);
                pass.set_bind_group(0, &self.bindings.bind_group, &[]);
                pass.set_bind_group(1, &fg.group, &[]);
                pass.dispatch_workgroups(w.div_ceil(WORKGROUP), h.div_ceil(WORKGROUP), 1);
            }
            if let Some(t) = &self.timestamps {
                enc.resolve_query_set(&t.set, 0..2, &t.resolve, 0);
            }
            self.gpu.queue().submit([enc.finish()]);
            // Later passes read the ray states this one wrote.
            let first = std::mem::offset_of!(Params, top) as u64 + 12;
            self.gpu
                .queue()
                .write_buffer(&fg.params, first, bytemuck::bytes_of(&0f32));
        })?;
        let req: Vec<u32> =
            bytemuck::pod_collect_to_vec(&self.gpu.read_buffer(&fg.req, "reading requests")?);
        let ns = match &self.timestamps {
            Some(t) => {
                let ts: Vec<u64> = bytemuck::pod_collect_to_vec(
                    &self.gpu.read_buffer(&t.resolve, "reading timestamps")?,
                );
                Some(ts[1].saturating_sub(ts[0]) as f64 * f64::from(t.period_ns))
            }
            None => None,
        };
        Ok((req, ns))
    }

    fn read_image(&self, fg: &FrameGpu) -> Result<Image> {
        let [w, h] = fg.size;
        let px: Vec<[f32; 4]> =
            bytemuck::pod_collect_to_vec(&self.gpu.read_buffer(&fg.out, "reading the image")?);
        Ok(Image {
            width: w,
            height: h,
            pixels: px,
        })
    }
}

/// The bricks of `keys` that need a slot (uniform ones live in the page table).
fn non_uniform(store: &Store, keys: impl Iterator<Item = (BrickKey, u64)>) -> Vec<(BrickKey, u64)> {
    let mut seen = HashMap::new();
    for (k, p) in keys {
        if store.record(k).is_some_and(|r| !r.is_uniform()) {
            let e = seen.entry(k).or_insert(p);
            *e = (*e).min(p);
        }
    }
    seen.into_iter().collect()
}

/// The layout of bind group 1 (see `raycast.wgsl`).
fn frame_layout(gpu: &Gpu) -> Result<wgpu::BindGroupLayout> {
    let entry = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    };
    use wgpu::BufferBindingType as B;
    let entries = [
        entry(0, B::Uniform),
        entry(1, B::Storage { read_only: true }),
        entry(2, B::Storage { read_only: true }),
        entry(3, B::Storage { read_only: false }),
        entry(4, B::Storage { read_only: false }),
        entry(5, B::Storage { read_only: false }),
        entry(6, B::Storage { read_only: true }),
    ];
    gpu.scoped("creating the ray caster's bind group layout", |d| {
        d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("raycast frame"),
            entries: &entries,
        })
    })
}
