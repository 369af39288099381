//! The CPU ray caster: direct volume rendering, projections and isosurfaces through the bricked
//! store, touching only the bricks the frame's cut ([`crate::plan`]) draws.
//!
//! Every pixel's ray is clipped to the volume's voxel-centre box and sampled on its global lattice
//! `t = i·Δt`. The ray walks the cells of the cut (bricks of the finest allowed level) brick to
//! brick: inside a cell drawn by one brick with no coarser neighbour the samples of the whole run
//! are taken from that brick's typed view in batches ([`BrickView::sample_many`]); in a seam band
//! (see [`crate::plan`]) each sample interpolates between the two levels around its `λ`.
//!
//! - **Empty-space skipping** leaves out cells whose brick the transfer function maps to zero
//!   opacity over its `[min, max]` (as the renderer classifies, through its table): every sample
//!   it skips would have added nothing, so images are bit for bit the same (`ess: false` samples
//!   and loads them).
//! - **Early ray termination** stops at accumulated opacity `≥ 1 − ε`: each colour channel is then
//!   within `ε` of the full ray's.
//! - **Level of detail** per brick from the pixel tolerance and the transfer-function-space
//!   estimate; each frame reports an estimate of its error against level 0, per ray `E` in
//!   [0, 1] (a colour channel is never off by more), the frame's the RMS of `E` over the pixels:
//!   - DVR, first order: `E = Σ T_i · s(v_i) · σ_i`, with `T_i` the transmittance before sample
//!     `i`, `s` the slope of the premultiplied step classification at its value and `σ_i` the RMS
//!     data error of the level it came from (0 at level 0; where `σ_i` is not finite, data with
//!     NaN or ±Inf at a coarse level, the ray's `E` is 1);
//!   - MIP, MinIP and the average, a bound: every sample is within `e` (the largest guaranteed
//!     error bound, `error_max`, of the bricks the ray sampled) of level 0's at the same position,
//!     so the projected value `v` is too, and `E` is the largest per-channel spread of the
//!     projection's colour over `[v − e, v + e]` ([`TransferFunction::colour_range`]);
//!   - isosurfaces, a bound: `E = 1` where the ray crossed the surface or came within `e` of the
//!     isovalue (level 0 may cross there, or elsewhere), else 0.
//!
//!   All are 0 where every brick drawn is level 0 and never NaN.
//! - **Non-finite voxels**: samples follow the store kernel's rule (a trilinear value that is not
//!   finite becomes the nearest voxel's, so ±Inf voxels are cubes of ±Inf and NaN stays "no
//!   data"), and so does the seam blend of two levels; ±Inf classifies as the transfer function's
//!   end values, a gradient that is not finite shades nothing (the unshaded colour).
//! - **Streaming**: with a [`Renderer`], the frame's bricks are requested front to back, coarse
//!   first; what is not resident yet is drawn from its nearest resident ancestor and the frame is
//!   marked progressive.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;
use std::time::{Duration, Instant};

use brickvol_frame::{
    Aabb, Accumulator, Camera, Cancel, FramePlan, FrameStats, FrameTables, Image, Mode,
    PlannedFrame, Relevance, RenderError, RenderOptions, Residency, TransferFunction, Wait,
    lattice_range,
};
use brickvol_store::{Accessor, Brick, BrickKey, Layout, Prefetcher, Store, StoreError};
use brickvol_volume::Scalar;
use rayon::prelude::*;

/// Renders `store` under `tf` from `cam`, loading every brick the frame's cut needs first (in
/// parallel, through the store's cache): a complete frame. Rays run in parallel on the current
/// rayon pool; the image does not depend on the number of threads.
pub fn render(
    store: &Store,
    cam: &Camera,
    tf: &TransferFunction,
    opts: &RenderOptions,
) -> Result<(Image, FrameStats), RenderError> {
    let mut image = Image::default();
    let stats = frame(
        store,
        None,
        &mut None,
        cam,
        tf,
        opts,
        Wait::Complete,
        &Cancel::new(),
        &mut image,
    )?;
    Ok((image, stats))
}

/// A renderer that streams, for batch frames and for a viewer: its frames request their bricks
/// from decode threads, front to back and coarse first, and draw what is resident, on the
/// renderer's own thread pool. A frame with the camera, transfer function and options of the
/// last one re-uses its cut; a frame can be cancelled ([`Cancel`]) and drawn into the caller's
/// image buffer ([`Renderer::frame_into`]); [`Renderer::wait_for_bricks`] says when bricks
/// arrive, so a progressive view knows when to draw again.
pub struct Renderer {
    store: Arc<Store>,
    prefetcher: Prefetcher,
    pool: rayon::ThreadPool,
    kept: std::sync::Mutex<Option<PlannedFrame>>,
}

impl Renderer {
    /// A renderer over `store` with `threads` decode threads (1 to
    /// [`brickvol_store::MAX_THREADS`]) and a ray-casting pool of one thread per core; fails if
    /// the threads cannot be started.
    pub fn new(store: Arc<Store>, threads: usize) -> Result<Renderer, RenderError> {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        Renderer::with_threads(store, threads, cores)
    }

    /// [`Renderer::new`] with `render_threads` ray-casting threads (1 to
    /// [`brickvol_store::MAX_THREADS`]).
    pub fn with_threads(
        store: Arc<Store>,
        threads: usize,
        render_threads: usize,
    ) -> Result<Renderer, RenderError> {
        brickvol_store::check_threads(render_threads, "render threads")?;
        // Decode threads also compute the macro-cell ranges the rays skip by.
        let prepare: brickvol_store::Prepare = Arc::new(|b: &Brick| {
            b.macro_cells();
        });
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(render_threads)
            .thread_name(|i| format!("brickvol-render-{i}"))
            .build()
            .map_err(|e| {
                RenderError::Invalid(format!(
                    "cannot start {render_threads} render threads: {e}; ask for fewer threads"
                ))
            })?;
        Ok(Renderer {
            prefetcher: Prefetcher::with_prepare(store.clone(), threads, Some(prepare))?,
            store,
            pool,
            kept: std::sync::Mutex::new(None),
        })
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// One frame: requests the cut's bricks, waits as `wait` says, draws.
    pub fn frame(
        &self,
        cam: &Camera,
        tf: &TransferFunction,
        opts: &RenderOptions,
        wait: Wait,
    ) -> Result<(Image, FrameStats), RenderError> {
        let mut image = Image::default();
        let stats = self.frame_into(&mut image, cam, tf, opts, wait, &Cancel::new())?;
        Ok((image, stats))
    }

    /// One frame into `image` (its buffer re-used; resized to the camera's size), stopping with
    /// [`RenderError::Cancelled`] as soon as `cancel` is (then `image` holds no complete frame).
    /// One frame at a time: a second caller waits for the first.
    pub fn frame_into(
        &self,
        image: &mut Image,
        cam: &Camera,
        tf: &TransferFunction,
        opts: &RenderOptions,
        wait: Wait,
        cancel: &Cancel,
    ) -> Result<FrameStats, RenderError> {
        let mut guard = self.kept.lock().unwrap_or_else(|p| p.into_inner());
        let kept: &mut Option<PlannedFrame> = &mut guard;
        self.pool.install(|| {
            frame(
                &self.store,
                Some(&self.prefetcher),
                kept,
                cam,
                tf,
                opts,
                wait,
                cancel,
                image,
            )
        })
    }

    /// Waits up to `timeout` for requested bricks to arrive (become resident) and returns those
    /// that did since the last frame or call (empty when the time ran out or nothing is pending):
    /// a progressive view draws again when this is not empty.
    pub fn wait_for_bricks(&self, timeout: Duration) -> Vec<BrickKey> {
        let p = &self.prefetcher;
        let got = p.completed();
        if !got.is_empty() {
            return got;
        }
        p.wait_progress(p.progress(), timeout);
        p.completed()
    }

    /// Requests queued or being decoded.
    pub fn pending(&self) -> usize {
        self.prefetcher.pending()
    }
}

/// The running max, min and mean of a ray's sample values (NaN excluded).
#[derive(Default)]
struct Projected {
    n: u64,
    max: f32,
    min: f32,
    sum: f64,
}

impl Projected {
    #[inline]
    fn add(&mut self, v: f32) {
        if self.n == 0 {
            (self.max, self.min) = (v, v);
        } else {
            self.max = self.max.max(v);
            self.min = self.min.min(v);
        }
        self.sum += f64::from(v);
        self.n += 1;
    }

    /// Whether samples in `[lo, hi]` cannot change the projection of `mode` (MIP: none above
    /// the maximum so far; MinIP: none below the minimum; an empty or NaN range never).
    #[inline]
    fn cannot_change(&self, mode: Mode, lo: f32, hi: f32) -> bool {
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return matches!(mode, Mode::Mip | Mode::MinIp);
        }
        match mode {
            Mode::Mip => self.n > 0 && hi <= self.max,
            Mode::MinIp => self.n > 0 && lo >= self.min,
            _ => false,
        }
    }

    /// The projection of `mode`; `None` for DVR or a ray without a number.
    fn value(&self, mode: Mode) -> Option<f32> {
        if self.n == 0 {
            return None;
        }
        match mode {
            Mode::Dvr | Mode::Iso => None,
            Mode::Mip => Some(self.max),
            Mode::MinIp => Some(self.min),
            Mode::Average => Some((self.sum / self.n as f64) as f32),
        }
    }
}

/// The bricks that failed their checks in a frame, with their errors, when they are drawn as
/// missing ([`RenderOptions::damaged_as_missing`]).
struct Damaged {
    tolerate: bool,
    bricks: HashMap<BrickKey, String>,
}

impl Damaged {
    /// Notes `key`'s error, or returns it when damaged bricks fail the frame.
    fn note(&mut self, key: BrickKey, e: StoreError) -> Result<(), RenderError> {
        if !self.tolerate {
            return Err(e.into());
        }
        self.bricks.entry(key).or_insert_with(|| e.to_string());
        Ok(())
    }

    /// The first error, by brick order.
    fn first(&self) -> Option<String> {
        self.bricks
            .iter()
            .min_by_key(|(k, _)| (k.level, k.coord))
            .map(|(_, e)| e.clone())
    }

    /// Drawn nodes of `plan` whose own brick is damaged (missing for good).
    fn drawn_nodes(&self, plan: &FramePlan, ess: bool) -> u64 {
        plan.nodes
            .iter()
            .filter(|n| n.drawn(ess) && self.bricks.contains_key(&n.key))
            .count() as u64
    }
}

/// The bricks a frame holds for its duration, by key: the CPU renderer's [`Residency`].
struct Held(HashMap<BrickKey, Arc<Brick>>);

impl Residency for Held {
    fn is_resident(&self, key: BrickKey) -> bool {
        self.0.contains_key(&key)
    }
}

/// One frame into `image` (resized to the camera's size): plan (or re-use `kept`'s plan), load
/// as `wait` says through `prefetcher` (without one, load everything here), resolve what is
/// drawn, cast. Stops with [`RenderError::Cancelled`] once `cancel` is.
#[allow(clippy::too_many_arguments)]
fn frame(
    store: &Store,
    prefetcher: Option<&Prefetcher>,
    kept: &mut Option<PlannedFrame>,
    cam: &Camera,
    tf: &TransferFunction,
    opts: &RenderOptions,
    wait: Wait,
    cancel: &Cancel,
    image: &mut Image,
) -> Result<FrameStats, RenderError> {
    opts.check(store)?;
    let started = Instant::now();
    let layout = store.layout();
    let reused = PlannedFrame::keep(kept, store, cam, tf, opts);
    let k = kept.as_mut().expect("planned");
    let seconds_plan = if reused {
        started.elapsed().as_secs_f64()
    } else {
        k.seconds_plan
    };
    let needed = &k.load.needed;

    let loading = Instant::now();
    let cache_before = store.cache().stats();
    let resident_before: HashSet<BrickKey> = needed
        .iter()
        .filter(|(k, _)| store.cache().contains(k))
        .map(|(k, _)| *k)
        .collect();
    // The bricks this frame may draw, held for its duration.
    let mut held = Held(HashMap::new());
    // Bricks that failed their checks, when they are drawn as missing (else the first fails
    // the frame).
    let mut damaged = Damaged {
        tolerate: opts.damaged_as_missing,
        bricks: HashMap::new(),
    };
    match prefetcher {
        None => {
            let got: Vec<(BrickKey, Result<Arc<Brick>, StoreError>)> = needed
                .par_iter()
                .map(|(k, _)| (*k, store.brick(*k)))
                .collect();
            for (k, b) in got {
                match b {
                    Ok(b) => {
                        held.0.insert(k, b);
                    }
                    Err(e) => damaged.note(k, e)?,
                }
            }
        }
        Some(p) => {
            for k in &resident_before {
                if let Some(b) = store.cache().peek(k) {
                    held.0.insert(*k, b);
                }
            }
            // What arrived since the last frame is resident (or was evicted): this frame looks
            // at the cache itself. Drained, so the list never grows unread.
            p.completed();
            p.begin_frame();
            p.request_batch(k.load.coarse.iter().chain(needed).copied());
            let errors = |p: &Prefetcher, damaged: &mut Damaged| -> Result<(), RenderError> {
                for (key, e) in p.take_errors() {
                    damaged.note(key, e)?;
                }
                Ok(())
            };
            match wait {
                Wait::Nothing => {}
                Wait::Coarse => {
                    for (key, _) in &k.load.coarse {
                        loop {
                            let progress = p.progress();
                            if let Some(b) = store.cache().peek(key) {
                                held.0.insert(*key, b);
                                break;
                            }
                            errors(p, &mut damaged)?;
                            if damaged.bricks.contains_key(key) {
                                break;
                            }
                            cancel.check()?;
                            if p.pending() == 0 {
                                // Evicted or never queued (resident when asked): decode here.
                                match store.brick(*key) {
                                    Ok(b) => {
                                        held.0.insert(*key, b);
                                    }
                                    Err(e) => damaged.note(*key, e)?,
                                }
                                break;
                            }
                            // Woken by the next completion (or error), not by polling.
                            p.wait_progress(progress, Duration::from_millis(50));
                        }
                    }
                }
                Wait::Complete => {
                    // The cut fits the cache, so what is decoded stays; whatever was evicted by
                    // another user of the cache in between is decoded here.
                    while !p.wait_idle_for(Duration::from_millis(50)) {
                        cancel.check()?;
                    }
                    errors(p, &mut damaged)?;
                    for (key, _) in needed {
                        if damaged.bricks.contains_key(key) {
                            continue;
                        }
                        match store
                            .cache()
                            .peek(key)
                            .map_or_else(|| store.brick(*key), Ok)
                        {
                            Ok(b) => {
                                held.0.insert(*key, b);
                            }
                            Err(e) => damaged.note(*key, e)?,
                        }
                    }
                }
            }
            errors(p, &mut damaged)?;
        }
    }
    cancel.check()?;
    let plan = &mut k.plan;
    let missing = plan.resolve(store, &held);
    k.tables.prepare(store, plan, tf, opts);
    // Per node, the bricks of its chain.
    let bricks: Vec<Vec<Arc<Brick>>> = plan
        .nodes
        .iter()
        .map(|n| n.chain.iter().map(|key| held.0[key].clone()).collect())
        .collect();
    if opts.ess || opts.preintegrated {
        // The macro-cell ranges of what is drawn (decoded bricks already have theirs), on every
        // core before the rays need them.
        let drawn: Vec<&Arc<Brick>> = bricks.iter().filter_map(|c| c.first()).collect();
        drawn.par_iter().for_each(|b| {
            b.macro_cells();
        });
    }
    let cache_after = store.cache().stats();
    let decoded: Vec<BrickKey> = held
        .0
        .keys()
        .filter(|k| !resident_before.contains(k))
        .copied()
        .collect();
    let bytes_read = decoded
        .iter()
        .filter_map(|k| store.record(*k))
        .map(|r| u64::from(r.length))
        .sum();
    let seconds_load = loading.elapsed().as_secs_f64();

    let rendering = Instant::now();
    let relevance =
        Relevance::of_frame(opts, tf, k.tables.classify(), store.manifest().value_range);
    let rays = brickvol_volume::with_scalar!(store.scalar(), T => cast_all::<T>(
        store,
        &k.plan,
        &bricks,
        &relevance,
        &k.tables,
        tf,
        cam,
        opts,
        cancel,
        image,
    ))?;
    let plan = &k.plan;
    let seconds_render = rendering.elapsed().as_secs_f64();

    let mut stats = FrameStats {
        samples: rays.samples,
        rays_in_volume: rays.rays,
        samples_skipped: rays.skipped,
        samples_merged: rays.merged,
        bricks_in_cut: plan.nodes.len() as u64,
        bricks_missing: missing,
        bricks_damaged: damaged.bricks.len() as u64,
        damage: damaged.first(),
        bricks_decoded: decoded.len() as u64,
        bytes_read,
        ert_bound: opts.ert,
        // Damaged bricks never arrive: missing only those, the frame is as complete as it gets.
        progressive: missing > damaged.drawn_nodes(plan, opts.ess),
        budget_limited: plan.budget_limited,
        seconds_plan,
        seconds_load,
        seconds_render,
        ..Default::default()
    };
    stats.count_bricks(plan, opts.ess, layout.level_count(), |i, _| {
        bricks[i][0].resident_bytes() as u64
    });
    let lookups = (cache_after.hits + cache_after.misses)
        .saturating_sub(cache_before.hits + cache_before.misses);
    stats.cache_hit_rate = if lookups == 0 {
        1.0
    } else {
        cache_after.hits.saturating_sub(cache_before.hits) as f64 / lookups as f64
    };
    let px = (image.width as u64 * image.height as u64).max(1) as f64;
    stats.error_estimate = (rays.err2 / px).sqrt() as f32;
    stats.error_estimate_max = rays.err_max;
    Ok(stats)
}

/// Per-ray counts, summed over the frame.
#[derive(Default)]
struct RayCounts {
    samples: u64,
    rays: u64,
    skipped: u64,
    merged: u64,
    err2: f64,
    err_max: f32,
}

impl RayCounts {
    fn merge(mut self, o: RayCounts) -> RayCounts {
        self.samples += o.samples;
        self.rays += o.rays;
        self.skipped += o.skipped;
        self.merged += o.merged;
        self.err2 += o.err2;
        self.err_max = self.err_max.max(o.err_max);
        self
    }
}

/// Pixels per tile edge.
const TILE: usize = 8;
/// Samples per batch of the brick-run path.
const BATCH: usize = 32;

/// What every ray of a frame shares.
struct Ctx<'a> {
    plan: &'a FramePlan,
    /// Per node, the bricks of its chain (`bricks[n][j]` for `plan.nodes[n].chain[j]`).
    bricks: &'a [Vec<Arc<Brick>>],
    /// What can show anything (the cut's rule), for macro-cells.
    relevance: &'a Relevance<'a>,
    /// Per node, which of its drawn brick's macro-cells can show anything (made on first use),
    /// and the largest maximum of those that cannot (−∞ if none).
    macro_vis: Vec<std::sync::OnceLock<(Vec<u8>, f32)>>,
    /// The classification tables: 1D per stride, 2D, pre-integrated.
    t: &'a FrameTables,
    tf: &'a TransferFunction,
    opts: &'a RenderOptions,
    layout: &'a Layout,
    bounds: Aabb,
    dt: f32,
    /// Per level, `dims − 1` (where positions clamp) and the world size of its voxel per axis.
    tops: Vec<[f64; 3]>,
    level_voxel: Vec<[f64; 3]>,
    apron0: bool,
}

/// Per-thread scratch: batch buffers, and accessors for stores without an apron.
struct Lane<'s, T> {
    accessors: Vec<Option<Accessor<'s, T>>>,
    pos: [[f32; 3]; BATCH],
    vals: [f32; BATCH],
    /// Lattice index of each point of a batch, and the lattice steps it stands for.
    idx: [u64; BATCH],
    wt: [u32; BATCH],
    /// Points in a brick or macro-cell that cannot show anything (sampled with skipping off).
    empty: [bool; BATCH],
    /// Six gradient points per sample of a batch, and their values.
    gpos: [[f32; 3]; 6 * BATCH],
    gvals: [f32; 6 * BATCH],
}

impl<T> Lane<'_, T> {
    fn new(levels: usize) -> Self {
        Lane {
            accessors: (0..levels).map(|_| None).collect(),
            pos: [[0.0; 3]; BATCH],
            vals: [0.0; BATCH],
            idx: [0; BATCH],
            wt: [1; BATCH],
            empty: [false; BATCH],
            gpos: [[0.0; 3]; 6 * BATCH],
            gvals: [0.0; 6 * BATCH],
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn cast_all<'a, T: Scalar>(
    store: &'a Store,
    plan: &'a FramePlan,
    bricks: &'a [Vec<Arc<Brick>>],
    relevance: &'a Relevance<'a>,
    tables: &'a FrameTables,
    tf: &'a TransferFunction,
    cam: &Camera,
    opts: &'a RenderOptions,
    cancel: &Cancel,
    image: &mut Image,
) -> Result<RayCounts, RenderError> {
    let ctx = Ctx::new(store, plan, bricks, relevance, tables, tf, opts);
    if plan.ess {
        // Classify the drawn bricks' macro-cells on every core before the rays start.
        (0..plan.nodes.len()).into_par_iter().for_each(|n| {
            if let Some(b) = bricks[n].first() {
                ctx.macro_skip(n, b);
            }
        });
    }
    let [w, h] = cam.size().map(|v| v as usize);
    let (tx, ty) = (w.div_ceil(TILE), h.div_ceil(TILE));
    let mut tiles: Vec<(u32, u32)> = (0..ty as u32)
        .flat_map(|y| (0..tx as u32).map(move |x| (x, y)))
        .collect();
    tiles.sort_by_key(|&(x, y)| morton2(x, y));
    let done: Vec<TileResult> = tiles
        .par_iter()
        .map_init(
            || Lane::<T>::new(ctx.tops.len()),
            |lane, &(tx, ty)| -> Result<_, RenderError> {
                cancel.check()?;
                let mut px = Vec::with_capacity(TILE * TILE);
                let mut counts = RayCounts::default();
                for y in ty as usize * TILE..(ty as usize * TILE + TILE).min(h) {
                    for x in tx as usize * TILE..(tx as usize * TILE + TILE).min(w) {
                        let ray = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
                        px.push(ctx.cast(store, lane, &ray, &mut counts)?);
                    }
                }
                Ok(((tx, ty), px, counts))
            },
        )
        .collect::<Result<_, _>>()?;
    // The caller's buffer, re-used when its size is right.
    image.width = w as u32;
    image.height = h as u32;
    image.pixels.resize(w * h, [0.0; 4]);
    let mut counts = RayCounts::default();
    for ((tx, ty), px, c) in done {
        let (x0, y0) = (tx as usize * TILE, ty as usize * TILE);
        let tw = (x0 + TILE).min(w) - x0;
        for (i, p) in px.into_iter().enumerate() {
            image.pixels[(y0 + i / tw) * w + x0 + i % tw] = p;
        }
        counts = counts.merge(c);
    }
    Ok(counts)
}

/// A tile's position, its pixels (row by row) and counts.
type TileResult = ((u32, u32), Vec<[f32; 4]>, RayCounts);

/// What the next sample does to a ray.
enum Step {
    Go,
    Stop,
    /// An isosurface crossing between these two ray parameters.
    Hit(f64, f64),
}

/// The state of one ray.
struct RayState {
    acc: Accumulator,
    proj: Projected,
    err: f32,
    /// Projections and isosurfaces: the largest data error bound of the bricks sampled so far.
    bound: f32,
    /// Isosurfaces: a lower bound of `|v − iso|` over the samples so far (taken or skipped).
    iso_gap: f32,
    /// Isosurface: the previous sample (its t, and whether it was at or above the isovalue).
    prev: Option<(f64, bool)>,
    /// Pre-integration: the sample that opens the next segment.
    pending: Option<Pending>,
    /// Towards the eye (for shading).
    view: [f32; 3],
}

/// A pre-integrated segment's front sample: its value, the lattice steps to the next sample,
/// its stride (`2^j`) and its gradient (with shading).
#[derive(Clone, Copy)]
struct Pending {
    v: f32,
    w: u32,
    j: usize,
    g: Option<[f32; 3]>,
}

impl<'a> Ctx<'a> {
    fn new(
        store: &'a Store,
        plan: &'a FramePlan,
        bricks: &'a [Vec<Arc<Brick>>],
        relevance: &'a Relevance<'a>,
        t: &'a FrameTables,
        tf: &'a TransferFunction,
        opts: &'a RenderOptions,
    ) -> Ctx<'a> {
        let layout = store.layout();
        let grid = layout.grid();
        let levels = layout.level_count();
        Ctx {
            plan,
            bricks,
            relevance,
            macro_vis: (0..plan.nodes.len())
                .map(|_| std::sync::OnceLock::new())
                .collect(),
            t,
            tf,
            opts,
            layout,
            bounds: Aabb::of_grid(grid),
            dt: opts.step * brickvol_frame::finest_voxel(store),
            tops: (0..levels)
                .map(|l| {
                    layout
                        .level(l)
                        .expect("level")
                        .dims
                        .map(|d| d.saturating_sub(1) as f64)
                })
                .collect(),
            level_voxel: (0..levels)
                .map(|l| std::array::from_fn(|a| grid.spacing[a] * Layout::scale(l)))
                .collect(),
            apron0: layout.apron() == 0,
        }
    }

    /// Per macro-cell of node `n`'s brick, 0 where it can show anything, else its Chebyshev
    /// distance in cells to the nearest cell that can (capped at 255; the brick's border counts
    /// as far): the `2d − 1` cells wide cube around an invisible cell at distance `d` is empty.
    fn macro_skip(&self, n: usize, brick: &Brick) -> &[u8] {
        &self.macro_hidden(n, brick).0
    }

    /// [`Ctx::macro_skip`] with the largest maximum of the brick's macro-cells that cannot show
    /// anything (−∞ if none): what an isosurface's error estimate knows of the samples skipped.
    fn macro_hidden(&self, n: usize, brick: &Brick) -> &(Vec<u8>, f32) {
        self.macro_vis[n].get_or_init(|| {
            let m = brick.macro_cells();
            let hidden_max = m
                .min
                .iter()
                .zip(&m.max)
                .filter(|&(&lo, &hi)| !self.relevance.may_show(lo, hi))
                .map(|(_, &hi)| hi)
                .fold(f32::NEG_INFINITY, f32::max);
            (self.relevance.skip_distances(m), hidden_max)
        })
    }

    /// Level-`l` position clamped into the level, relative to a payload origin, in f32.
    #[inline]
    fn local(&self, l: usize, q: [f64; 3], origin: [i64; 3]) -> [f32; 3] {
        let top = self.tops[l];
        std::array::from_fn(|a| (q[a].max(0.0).min(top[a]) - origin[a] as f64) as f32)
    }

    /// A sample of `brick` (at its level) at level-0 position `p0`.
    fn sample_brick<'s, T: Scalar>(
        &self,
        store: &'s Store,
        lane: &mut Lane<'s, T>,
        brick: &Brick,
        p0: [f64; 3],
    ) -> Result<f32, RenderError> {
        let l = brick.key().level as usize;
        let q = Layout::level0_to_level(l, p0);
        let Some(view) = brick.view::<T>() else {
            return Ok(f32::NAN);
        };
        let p = self.local(l, q, view.origin());
        if self.apron0 {
            let top = (view.edge() - 1) as f32;
            if p.iter().any(|&c| c < 0.0 || c > top) {
                if lane.accessors[l].is_none() {
                    lane.accessors[l] = Some(Accessor::new(store, l)?);
                }
                let acc = lane.accessors[l].as_mut().expect("made above");
                return Ok(acc.sample(q)?);
            }
        }
        Ok(view.sample(p))
    }

    /// The sampled field at level-0 position `p0` (its seam blend included) with the RMS data
    /// error of what it came from; `None` where no brick is drawn.
    fn sample_at<'s, T: Scalar>(
        &self,
        store: &'s Store,
        lane: &mut Lane<'s, T>,
        p0: [f64; 3],
    ) -> Result<Option<(f32, f32)>, RenderError> {
        let plan = self.plan;
        let m = plan.min_level;
        let q = Layout::level0_to_level(m, p0);
        let qm: [f64; 3] = std::array::from_fn(|a| q[a].max(0.0).min(plan.top[a]));
        let c = plan.cell_of(qm);
        let n = plan.cells[c] as usize;
        let (node, chain) = (&plan.nodes[n], &self.bricks[n]);
        let Some(first) = chain.first() else {
            return Ok(None);
        };
        let band = plan.band_of.get(c).copied().unwrap_or(u32::MAX);
        if band == u32::MAX {
            return Ok(Some((
                self.sample_brick(store, lane, first, p0)?,
                node.sigma[0],
            )));
        }
        let band = &plan.bands[band as usize];
        let lambda = plan.lambda(band, qm);
        let rel = (lambda - band.own).max(0.0);
        let j = (rel.floor() as usize).min(chain.len() - 1);
        let f = rel - j as f32;
        let v0 = self.sample_brick(store, lane, &chain[j], p0)?;
        if f > 0.0 && j + 1 < chain.len() {
            let v1 = self.sample_brick(store, lane, &chain[j + 1], p0)?;
            Ok(Some((
                blend(v0, v1, f),
                node.sigma[j].max(node.sigma[j + 1]),
            )))
        } else {
            Ok(Some((v0, node.sigma[j])))
        }
    }

    /// Central-difference gradient of the sampled field at `p0` in world units, with steps of one
    /// voxel of `level`; where a neighbouring position has nothing drawn, `brick` (clamped) serves.
    fn gradient_at<'s, T: Scalar>(
        &self,
        store: &'s Store,
        lane: &mut Lane<'s, T>,
        p0: [f64; 3],
        brick: &Brick,
        direct: bool,
    ) -> Result<[f32; 3], RenderError> {
        let l = brick.key().level as usize;
        let s = Layout::scale(l);
        let mut g = [0f32; 3];
        // With `direct` (a brick drawn alone, without a seam band), points inside its payload
        // come from it; the others, and every point in a band, from the sampled field.
        let payload = |p: [f64; 3]| -> bool {
            let Some(v) = brick.view::<T>() else {
                return false;
            };
            let q = Layout::level0_to_level(l, p);
            let top = (v.edge() - 1) as f64;
            (0..3).all(|a| {
                let c = q[a].max(0.0).min(self.tops[l][a]) - v.origin()[a] as f64;
                (0.0..=top).contains(&c)
            })
        };
        for a in 0..3 {
            let mut v = [0f32; 2];
            for (k, sign) in [(0, -1.0), (1, 1.0)] {
                let mut p = p0;
                p[a] += sign * s;
                v[k] = if direct && !self.apron0 && payload(p) {
                    self.sample_brick(store, lane, brick, p)?
                } else {
                    match self.sample_at(store, lane, p)? {
                        Some((x, _)) => x,
                        None => self.sample_brick(store, lane, brick, p)?,
                    }
                };
            }
            g[a] = (v[1] - v[0]) * 0.5 / self.level_voxel[l][a] as f32;
        }
        Ok(g)
    }

    /// Central-difference gradients (world units) of the batch's samples `k < n` with `want[k]`,
    /// into `grads`: six points each through `bv` in one batch, or across bricks (the sampled
    /// field) next to the payload's edge.
    #[allow(clippy::too_many_arguments)]
    fn batch_gradients<'s, T: Scalar>(
        &self,
        store: &'s Store,
        lane: &mut Lane<'s, T>,
        bv: &brickvol_store::BrickView<'_, T>,
        brick: &Brick,
        n: usize,
        want: &[bool; BATCH],
        dt: f64,
        p0_at: &dyn Fn(f64) -> [f64; 3],
        grads: &mut [[f32; 3]; BATCH],
    ) -> Result<(), RenderError> {
        let l = brick.key().level as usize;
        let inner = (bv.edge() as f32 - 2.0).max(1.0);
        let (mut inside, mut m) = ([0u8; BATCH], 0usize);
        for k in (0..n).filter(|&k| want[k]) {
            let p = lane.pos[k];
            if p.iter().all(|&c| (1.0..=inner).contains(&c)) {
                for a in 0..3 {
                    let (mut lo, mut hi) = (p, p);
                    lo[a] -= 1.0;
                    hi[a] += 1.0;
                    lane.gpos[6 * m + 2 * a] = lo;
                    lane.gpos[6 * m + 2 * a + 1] = hi;
                }
                inside[m] = k as u8;
                m += 1;
            } else {
                let t = lane.idx[k] as f64 * dt;
                grads[k] = self.gradient_at(store, lane, p0_at(t), brick, true)?;
            }
        }
        let (gpos, gvals) = (&lane.gpos, &mut lane.gvals);
        bv.sample_many(&gpos[..6 * m], &mut gvals[..6 * m]);
        for (j, &k) in inside[..m].iter().enumerate() {
            grads[k as usize] = std::array::from_fn(|a| {
                (lane.gvals[6 * j + 2 * a + 1] - lane.gvals[6 * j + 2 * a]) * 0.5
                    / self.level_voxel[l][a] as f32
            });
        }
        Ok(())
    }

    /// The level-`min_level` ray parameter where `q = o + d·t` leaves cell `c` (open to infinity
    /// on the sides where the cell is at the level's border, since clamped positions belong to it).
    /// `inv_d` is `1/d` per axis (infinite along an axis the ray runs parallel to).
    fn exit(&self, c: [usize; 3], o: [f64; 3], inv_d: [f64; 3]) -> f64 {
        let (b, g) = (self.plan.brick, self.plan.grid);
        let mut t = f64::INFINITY;
        for a in 0..3 {
            let ta = if inv_d[a] > 0.0 && inv_d[a].is_finite() && c[a] + 1 < g[a] {
                ((c[a] + 1) as f64 * b - o[a]) * inv_d[a]
            } else if inv_d[a] < 0.0 && inv_d[a].is_finite() && c[a] > 0 {
                (c[a] as f64 * b - o[a]) * inv_d[a]
            } else {
                f64::INFINITY
            };
            t = t.min(ta);
        }
        t
    }

    /// Pre-integration: composites the pending segment up to a sample of value `back` (`None`:
    /// it ends in empty space or with the ray, and its front sample stands alone); whether early
    /// ray termination stops the ray.
    #[inline]
    fn close_segment(&self, st: &mut RayState, back: Option<f32>) -> bool {
        let (Some(p), Some(tables)) = (st.pending.take(), &self.t.preint) else {
            return false;
        };
        let (mut rgb, a) = match (back, tables.get(p.j).and_then(Option::as_ref)) {
            (Some(b), Some(t)) if p.w as u64 == 1u64 << p.j => t.lookup_straight(p.v, b),
            _ => {
                let (c, a) = self.t.classify().classify(p.v);
                (c, 1.0 - (1.0 - a).powi(p.w as i32))
            }
        };
        if a <= 0.0 {
            return false;
        }
        if let (Some(sh), Some(g)) = (&self.opts.shading, p.g) {
            rgb = sh.shade(rgb, g, st.view, self.t.min_gradient);
        }
        st.acc.add(rgb, a);
        self.opts.ert > 0.0 && st.acc.saturated(self.opts.ert)
    }

    /// Takes one sample into the ray; `grad` computes the gradient (world units) when shading
    /// needs it.
    #[inline]
    fn take(
        &self,
        st: &mut RayState,
        v: f32,
        sigma: f32,
        t: f64,
        view: [f32; 3],
        grad: impl FnOnce() -> Result<[f32; 3], RenderError>,
    ) -> Result<Step, RenderError> {
        match self.opts.mode {
            Mode::Dvr if self.t.preint.is_some() => {
                if v.is_nan() {
                    self.close_segment(st, None);
                    return Ok(Step::Go);
                }
                if self.close_segment(st, Some(v)) {
                    return Ok(Step::Stop);
                }
                let g = match &self.opts.shading {
                    Some(_) => Some(grad()?),
                    None => None,
                };
                st.pending = Some(Pending { v, w: 1, j: 0, g });
                Ok(Step::Go)
            }
            Mode::Dvr if let Some(c2) = &self.t.table2d => {
                let g = grad()?;
                let gm = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
                let (mut rgb, alpha) = c2.classify(0, v, gm);
                if alpha > 0.0 {
                    if let Some(sh) = &self.opts.shading {
                        rgb = sh.shade(rgb, g, view, self.t.min_gradient);
                    }
                    st.err += first_order(1.0 - st.acc.alpha, c2.slope(0, v, gm), sigma);
                    st.acc.add(rgb, alpha);
                    if self.opts.ert > 0.0 && st.acc.saturated(self.opts.ert) {
                        return Ok(Step::Stop);
                    }
                }
                Ok(Step::Go)
            }
            Mode::Dvr => {
                let (mut rgb, alpha) = self.t.classify().classify(v);
                if alpha > 0.0 {
                    if let Some(sh) = &self.opts.shading {
                        rgb = sh.shade(rgb, grad()?, view, self.t.min_gradient);
                    }
                    st.err += first_order(1.0 - st.acc.alpha, self.t.classify().slope(v), sigma);
                    st.acc.add(rgb, alpha);
                    if self.opts.ert > 0.0 && st.acc.saturated(self.opts.ert) {
                        return Ok(Step::Stop);
                    }
                }
                Ok(Step::Go)
            }
            Mode::Iso => {
                if v.is_nan() {
                    st.prev = None;
                    return Ok(Step::Go);
                }
                let inside = v >= self.opts.iso;
                st.iso_gap = st.iso_gap.min((v - self.opts.iso).abs());
                let step = match st.prev {
                    _ if !inside => Step::Go,
                    Some((tp, false)) => Step::Hit(tp, t),
                    Some((_, true)) => Step::Go,
                    None => Step::Hit(t, t),
                };
                st.prev = Some((t, inside));
                Ok(step)
            }
            _ => {
                // NaN samples take no part in a projection.
                if !v.is_nan() {
                    st.proj.add(v);
                }
                Ok(Step::Go)
            }
        }
    }

    /// Casts one ray: its pixel (RGB over the background, and the volume's opacity).
    fn cast<'s, T: Scalar>(
        &self,
        store: &'s Store,
        lane: &mut Lane<'s, T>,
        ray: &crate::Ray,
        counts: &mut RayCounts,
    ) -> Result<[f32; 4], RenderError> {
        let opts = self.opts;
        let mut st = RayState {
            acc: Accumulator::default(),
            proj: Projected::default(),
            err: 0.0,
            bound: 0.0,
            iso_gap: f32::INFINITY,
            prev: None,
            pending: None,
            view: (-ray.dir).to_array(),
        };
        let span = self
            .bounds
            .clip(ray)
            .and_then(|(t0, t1)| lattice_range(t0, t1, self.dt));
        if let Some((first, last)) = span {
            counts.rays += 1;
            self.march(store, lane, ray, first, last, &mut st, counts)?;
            // The last segment ends with the ray.
            self.close_segment(&mut st, None);
        }
        let projected = st.proj.value(opts.mode);
        if let Some(v) = projected {
            // The projected value's colour, with its opacity, over the background.
            let c = self.tf.eval(v);
            st.acc.rgb = [c[0] * c[3], c[1] * c[3], c[2] * c[3]];
            st.acc.alpha = c[3];
        }
        st.err = match opts.mode {
            // First order; a ray's colour is off by at most 1 (NaN: unknown, so 1).
            Mode::Dvr => {
                if st.err.is_nan() {
                    1.0
                } else {
                    st.err.min(1.0)
                }
            }
            _ if st.bound == 0.0 => 0.0,
            // Every sample within `bound` of level 0's at the same position, so the projected
            // value is too (the maximum, the minimum and the mean of such samples move by at most
            // as much): its pixel lies within the colours of the values that near it.
            Mode::Mip | Mode::MinIp | Mode::Average => match projected {
                // An unbounded error (±Inf data below) leaves the pixel unknown: 1. So does a
                // range the colours cannot be told of (NaN), which `f32::max` would drop.
                Some(v) if !v.is_nan() && st.bound.is_finite() => {
                    let e = st.bound;
                    let r = self.tf.colour_range(v - e, v + e, opts.background);
                    if r.iter().any(|c| c.is_nan()) {
                        1.0
                    } else {
                        r.iter().fold(0f32, |m, &c| m.max(c)).min(1.0)
                    }
                }
                // No number here at this level; level 0 may hold some.
                _ => 1.0,
            },
            // Level 0 may cross where a sample came within the bound of the isovalue, and where
            // this ray crossed its hit point and normal may differ: the pixel may change
            // entirely.
            Mode::Iso => {
                if st.acc.alpha > 0.0 || st.iso_gap <= st.bound {
                    1.0
                } else {
                    0.0
                }
            }
        };
        counts.err2 += f64::from(st.err) * f64::from(st.err);
        counts.err_max = counts.err_max.max(st.err);
        let c = st.acc.over(opts.background);
        Ok([c[0], c[1], c[2], st.acc.alpha])
    }

    #[allow(clippy::too_many_arguments)]
    fn march<'s, T: Scalar>(
        &self,
        store: &'s Store,
        lane: &mut Lane<'s, T>,
        ray: &crate::Ray,
        first: u64,
        last: u64,
        st: &mut RayState,
        counts: &mut RayCounts,
    ) -> Result<(), RenderError> {
        let plan = self.plan;
        let m = plan.min_level;
        let dt = f64::from(self.dt);
        let o0 = self
            .layout
            .world_to_level0(ray.origin.as_dvec3().to_array());
        let spacing = self.layout.grid().spacing;
        let d0: [f64; 3] = std::array::from_fn(|a| f64::from(ray.dir[a]) / spacing[a]);
        // The ray in level-l voxel coordinates: q_l(t) = o + d·t.
        // 1/d once a ray; a level's d is d0 / 2^l, so its reciprocal is 2^l / d0 (exact scaling).
        let inv_d0: [f64; 3] = d0.map(|v| 1.0 / v);
        let level_ray = |l: usize| -> ([f64; 3], [f64; 3], [f64; 3]) {
            let s = Layout::scale(l);
            let r = 1.0 / s;
            (
                Layout::level0_to_level(l, o0),
                d0.map(|v| v * r),
                inv_d0.map(|v| v * s),
            )
        };
        let (om, dm, inv_dm) = level_ray(m);
        let inv_dt = 1.0 / dt;
        let view = (-ray.dir).to_array();
        let p0_at = |t: f64| -> [f64; 3] { std::array::from_fn(|a| o0[a] + d0[a] * t) };
        let mut i = first;
        while i <= last {
            let t = i as f64 * dt;
            let qm: [f64; 3] =
                std::array::from_fn(|a| (om[a] + dm[a] * t).max(0.0).min(plan.top[a]));
            let c = plan.cell_of(qm);
            let t_exit = self.exit(plan.cell_coords(c), om, inv_dm);
            let end = if t_exit.is_finite() {
                ceil_index(t_exit * inv_dt).clamp(i + 1, last + 1)
            } else {
                last + 1
            };
            let n = plan.cells[c] as usize;
            let (node, chain) = (&plan.nodes[n], &self.bricks[n]);
            // A maximum (minimum) projection skips what cannot raise (lower) the ray's value:
            // the range of the coarsest brick sampled here holds every sample of the others.
            let projected_out = plan.ess
                && matches!(self.opts.mode, Mode::Mip | Mode::MinIp)
                && node
                    .chain
                    .last()
                    .and_then(|k| store.record(*k))
                    .is_some_and(|r| st.proj.cannot_change(self.opts.mode, r.min, r.max));
            if chain.is_empty() || (plan.ess && !node.visible) || projected_out {
                counts.skipped += end - i;
                if self.close_segment(st, None) {
                    return Ok(());
                }
                if self.opts.mode == Mode::Iso {
                    // As if the skipped samples (all below the isovalue) had been taken.
                    st.prev = Some(((end - 1) as f64 * dt, false));
                }
                i = end;
                continue;
            }
            let banded = plan.band_of.get(c).is_some_and(|&b| b != u32::MAX);
            st.bound = st.bound.max(node.bound);
            let mut hit = None;
            if banded || self.apron0 {
                // Sample by sample through the seam blend.
                while i < end {
                    let t = i as f64 * dt;
                    let p0 = p0_at(t);
                    counts.samples += 1;
                    i += 1;
                    let Some((v, sigma)) = self.sample_at(store, lane, p0)? else {
                        continue;
                    };
                    let brick = &chain[0];
                    match self.take(st, v, sigma, t, view, || {
                        self.gradient_at(store, lane, p0, brick, false)
                    })? {
                        Step::Go => {}
                        Step::Stop => return Ok(()),
                        Step::Hit(a, b) => {
                            hit = Some((a, b));
                            break;
                        }
                    }
                }
            } else {
                // One brick for the whole run: batches through its view.
                let brick = &chain[0];
                let sigma = node.sigma[0];
                let l = brick.key().level as usize;
                let Some(bv) = brick.view::<T>() else {
                    return Err(RenderError::Invalid(
                        "a brick of another type (a bug)".into(),
                    ));
                };
                let origin = bv.origin();
                let (o, d, inv_d) = level_ray(l);
                let inner = (bv.edge() as f32 - 2.0).max(1.0);
                // DVR in a coarser brick takes every 2^(l − m)-th lattice sample (the step per
                // voxel of its level stays the same), each standing for the lattice steps up to
                // the next one, with the opacity corrected for that length: the path through
                // the run is conserved and every sample is still on the global lattice.
                let dvr = self.opts.mode == Mode::Dvr;
                let stride_log = if dvr {
                    (l - m).min(self.t.strides.len() - 1)
                } else {
                    0
                };
                let stride = 1u64 << stride_log;
                // Macro-cells of the brick that cannot show anything are crossed unsampled,
                // resuming at the first lattice sample (a stride multiple) past the cell.
                // Pre-integration also needs to know where empty cells are without skipping.
                let skip = if plan.ess || self.t.preint.is_some() {
                    let (dist, hidden_max) = self.macro_hidden(plan.cells[c] as usize, brick);
                    Some((brick.macro_cells(), dist.as_slice(), *hidden_max))
                } else {
                    None
                };

                let ol: [f64; 3] = std::array::from_fn(|a| o[a] - origin[a] as f64);
                let mut visible_until = 0u64;
                'run: while i < end {
                    let mut n = 0;
                    let mut j = i;
                    lane.empty = [false; BATCH];
                    while n < BATCH && j < end {
                        let t = j as f64 * dt;
                        let q: [f64; 3] = std::array::from_fn(|a| o[a] + d[a] * t);
                        let p = self.local(l, q, origin);
                        if let Some((mc, dist, hidden_max)) = skip
                            && j >= visible_until
                        {
                            let cell = mc.cell_of(p);
                            let at = mc.index(cell);
                            let mut r = dist[at];
                            if r == 0
                                && st
                                    .proj
                                    .cannot_change(self.opts.mode, mc.min[at], mc.max[at])
                            {
                                // Leave this cell only: the ray's value may change later.
                                r = 1;
                            }
                            if r == 0 {
                                // Samples before this cell's exit need no check.
                                let exit = macro_exit(cell, 0, ol, inv_d);
                                visible_until = ceil_index(exit * inv_dt).max(j + 1);
                            } else if !plan.ess {
                                // Sampled all the same, marked empty (pre-integration).
                                lane.empty[n] = true;
                            } else {
                                if n > 0 {
                                    // Composite what is gathered first (in order).
                                    break;
                                }
                                let exit = macro_exit(cell, r as usize - 1, ol, inv_d);
                                let mut next = ceil_index(exit * inv_dt).max(j + 1);
                                // Up to a stride multiple (a power of two).
                                next = ((next + stride - 1) & !(stride - 1)).min(end);
                                counts.skipped += next - j;
                                if self.close_segment(st, None) {
                                    return Ok(());
                                }
                                if self.opts.mode == Mode::Iso {
                                    st.prev = Some(((next - 1) as f64 * dt, false));
                                    // Every skipped sample lies at or below `hidden_max`.
                                    st.iso_gap = st.iso_gap.min(self.opts.iso - hidden_max);
                                }
                                j = next;
                                i = next;
                                continue;
                            }
                        }
                        let next = ((j / stride + 1) * stride).min(end);
                        if !lane.empty[n] {
                            lane.empty[n] = !node.visible;
                        }
                        lane.pos[n] = p;
                        lane.idx[n] = j;
                        lane.wt[n] = (next - j) as u32;
                        counts.merged += next - j - 1;
                        j = next;
                        n += 1;
                    }
                    if n == 0 {
                        continue 'run;
                    }
                    let (pos, vals) = (&lane.pos, &mut lane.vals);
                    bv.sample_many(&pos[..n], &mut vals[..n]);
                    if matches!(self.opts.mode, Mode::Mip | Mode::MinIp | Mode::Average) {
                        // Projections: fold the batch (NaN takes no part).
                        for &v in &lane.vals[..n] {
                            if !v.is_nan() {
                                st.proj.add(v);
                            }
                        }
                        counts.samples += n as u64;
                        i = j;
                        continue 'run;
                    }
                    if self.opts.mode == Mode::Dvr
                        && (self.t.table2d.is_some() || self.t.preint.is_some())
                    {
                        // 2D: every sample's gradient first (one batch of six points each, or
                        // across bricks next to the payload's edge), then classify and composite.
                        let mut grads = [[0f32; 3]; BATCH];
                        let need = self.t.table2d.is_some() || self.opts.shading.is_some();
                        self.batch_gradients(
                            store,
                            lane,
                            &bv,
                            brick,
                            n,
                            &[need; BATCH],
                            dt,
                            &p0_at,
                            &mut grads,
                        )?;
                        if self.t.preint.is_some() {
                            for (k, &g) in grads.iter().enumerate().take(n) {
                                counts.samples += 1;
                                let v = lane.vals[k];
                                let stop = if lane.empty[k] || v.is_nan() {
                                    self.close_segment(st, None)
                                } else {
                                    let stop = self.close_segment(st, Some(v));
                                    st.pending = Some(Pending {
                                        v,
                                        w: lane.wt[k],
                                        j: stride_log,
                                        g: self.opts.shading.map(|_| g),
                                    });
                                    stop
                                };
                                if stop {
                                    return Ok(());
                                }
                            }
                            i = j;
                            continue 'run;
                        }
                        let c2 = self.t.table2d.as_ref().expect("2D or pre-integrated");
                        for (k, &g) in grads.iter().enumerate().take(n) {
                            counts.samples += 1;
                            let (v, w) = (lane.vals[k], lane.wt[k]);
                            let gm = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
                            let (mut rgb, a) = if w as u64 == stride {
                                c2.classify(stride_log, v, gm)
                            } else {
                                let (c, a) = c2.classify(0, v, gm);
                                (c, 1.0 - (1.0 - a).powi(w as i32))
                            };
                            if a > 0.0 {
                                if let Some(sh) = &self.opts.shading {
                                    rgb = sh.shade(rgb, g, view, self.t.min_gradient);
                                }
                                st.err += first_order(
                                    1.0 - st.acc.alpha,
                                    c2.slope(0, v, gm) * w as f32,
                                    sigma,
                                );
                                st.acc.add(rgb, a);
                                if self.opts.ert > 0.0 && st.acc.saturated(self.opts.ert) {
                                    return Ok(());
                                }
                            }
                        }
                        i = j;
                        continue 'run;
                    }
                    if self.opts.mode == Mode::Dvr {
                        // Classify the batch, then the gradients of its visible samples in one
                        // batch of six points each, then composite in order.
                        let mut rgba = [[0f32; 4]; BATCH];
                        let table = &self.t.strides[stride_log];
                        for (k, out) in rgba.iter_mut().enumerate().take(n) {
                            let w = lane.wt[k];
                            let (c, a) = if w as u64 == stride {
                                table.classify(lane.vals[k])
                            } else {
                                // A partial stride at the run's start or end.
                                let (c, a) = self.t.classify().classify(lane.vals[k]);
                                (c, 1.0 - (1.0 - a).powi(w as i32))
                            };
                            *out = [c[0], c[1], c[2], a];
                        }
                        if let Some(sh) = &self.opts.shading {
                            let want: [bool; BATCH] = std::array::from_fn(|k| rgba[k][3] > 0.0);
                            let mut grads = [[0f32; 3]; BATCH];
                            self.batch_gradients(
                                store, lane, &bv, brick, n, &want, dt, &p0_at, &mut grads,
                            )?;
                            for (k, out) in rgba.iter_mut().enumerate().take(n) {
                                if want[k] {
                                    let c = [out[0], out[1], out[2]];
                                    let c = sh.shade(c, grads[k], view, self.t.min_gradient);
                                    out[..3].copy_from_slice(&c);
                                }
                            }
                        }
                        for (k, c) in rgba[..n].iter().enumerate() {
                            counts.samples += 1;
                            if c[3] > 0.0 {
                                st.err += first_order(
                                    1.0 - st.acc.alpha,
                                    self.t.classify().slope(lane.vals[k]) * lane.wt[k] as f32,
                                    sigma,
                                );
                                st.acc.add([c[0], c[1], c[2]], c[3]);
                                if self.opts.ert > 0.0 && st.acc.saturated(self.opts.ert) {
                                    return Ok(());
                                }
                            }
                        }
                        i = j;
                        continue 'run;
                    }
                    for k in 0..n {
                        let (v, p) = (lane.vals[k], lane.pos[k]);
                        let t = lane.idx[k] as f64 * dt;
                        counts.samples += 1;
                        let step = self.take(st, v, sigma, t, view, || {
                            if p.iter().all(|&c| (1.0..=inner).contains(&c)) {
                                let g = bv.gradient(p);
                                Ok(std::array::from_fn(|a| {
                                    g[a] / self.level_voxel[l][a] as f32
                                }))
                            } else {
                                self.gradient_at(store, lane, p0_at(t), brick, true)
                            }
                        })?;
                        match step {
                            Step::Go => {}
                            Step::Stop => return Ok(()),
                            Step::Hit(a, b) => {
                                i = lane.idx[k] + 1;
                                hit = Some((a, b));
                                break 'run;
                            }
                        }
                    }
                    i = j;
                }
            }
            if let Some((a, b)) = hit {
                self.refine_hit(store, lane, st, a, b, &p0_at, view, counts)?;
                return Ok(());
            }
        }
        Ok(())
    }

    /// Bisection of an isosurface crossing between ray parameters `a` (below) and `b` (at or
    /// above), then the shaded surface colour.
    #[allow(clippy::too_many_arguments)]
    fn refine_hit<'s, T: Scalar>(
        &self,
        store: &'s Store,
        lane: &mut Lane<'s, T>,
        st: &mut RayState,
        mut a: f64,
        mut b: f64,
        p0_at: &dyn Fn(f64) -> [f64; 3],
        view: [f32; 3],
        counts: &mut RayCounts,
    ) -> Result<(), RenderError> {
        let iso = self.opts.iso;
        for _ in 0..if a < b { 12 } else { 0 } {
            let mid = 0.5 * (a + b);
            counts.samples += 1;
            match self.sample_at(store, lane, p0_at(mid))? {
                Some((v, _)) if v >= iso => b = mid,
                _ => a = mid,
            }
        }
        let p0 = p0_at(b);
        let c = self.tf.eval(iso);
        let mut rgb = [c[0], c[1], c[2]];
        if let Some(sh) = &self.opts.shading {
            let plan = self.plan;
            let m = plan.min_level;
            let q = Layout::level0_to_level(m, p0);
            let qm: [f64; 3] = std::array::from_fn(|k| q[k].max(0.0).min(plan.top[k]));
            if let Some(brick) = self.bricks[plan.cells[plan.cell_of(qm)] as usize].first() {
                let g = self.gradient_at(store, lane, p0, brick, false)?;
                rgb = sh.shade(rgb, g, view, self.t.min_gradient);
            }
        }
        st.acc = Accumulator::default();
        st.acc.add(rgb, 1.0);
        Ok(())
    }
}

/// The ray parameter where `p(t) = o + d·t` (payload-local; `inv_d = 1/d`) leaves the cube of
/// macro-cells within Chebyshev distance `r` of cell `c`.
#[inline]
fn macro_exit(c: [usize; 3], r: usize, o: [f64; 3], inv_d: [f64; 3]) -> f64 {
    let m = brickvol_store::MACRO_CELL as f64;
    let mut t = f64::INFINITY;
    for a in 0..3 {
        let ta = if inv_d[a] > 0.0 && inv_d[a].is_finite() {
            ((c[a] + r + 1) as f64 * m - o[a]) * inv_d[a]
        } else if inv_d[a] < 0.0 && inv_d[a].is_finite() {
            (c[a].saturating_sub(r) as f64 * m - o[a]) * inv_d[a]
        } else {
            f64::INFINITY
        };
        t = t.min(ta);
    }
    t
}

/// A sample's first-order error term `T · s · σ` (transmittance `T`, the slope `s` times the
/// steps it stands for, the data's RMS error `σ`): infinite where `σ` is not finite and something
/// behind can still show (data with ±Inf or NaN at a coarse level: the value may be anything, so
/// the ray's estimate saturates), never NaN.
#[inline]
fn first_order(transmittance: f32, slope: f32, sigma: f32) -> f32 {
    if sigma.is_finite() {
        transmittance * slope * sigma
    } else if transmittance > 0.0 {
        f32::INFINITY
    } else {
        0.0
    }
}

/// The seam blend `v0 + (v1 − v0)·f` of two levels' samples, with the kernel's rule where it is
/// not finite (`brickvol_store`'s `kernel.rs`): in f64 when both are finite, else the nearer
/// level's sample (`v1` from `f ≥ 0.5`), so `Inf − Inf` makes no NaN.
#[inline]
fn blend(v0: f32, v1: f32, f: f32) -> f32 {
    let v = v0 + (v1 - v0) * f;
    if v.is_finite() {
        v
    } else if v0.is_finite() && v1.is_finite() {
        (f64::from(v0) + (f64::from(v1) - f64::from(v0)) * f64::from(f)) as f32
    } else if f >= 0.5 {
        v1
    } else {
        v0
    }
}

/// `ceil(x)` as a lattice index (0 for negative or NaN `x`), without a libm call.
#[inline]
fn ceil_index(x: f64) -> u64 {
    if x.is_nan() || x <= 0.0 {
        return 0;
    }
    let t = x as u64;
    if (t as f64) < x { t + 1 } else { t }
}

/// Interleaves the bits of x and y (x in bit 0): the order tiles are handed out in.
fn morton2(x: u32, y: u32) -> u64 {
    fn spread(v: u32) -> u64 {
        let mut x = u64::from(v);
        x = (x | x << 16) & 0x0000_ffff_0000_ffff;
        x = (x | x << 8) & 0x00ff_00ff_00ff_00ff;
        x = (x | x << 4) & 0x0f0f_0f0f_0f0f_0f0f;
        x = (x | x << 2) & 0x3333_3333_3333_3333;
        x = (x | x << 1) & 0x5555_5555_5555_5555;
        x
    }
    spread(x) | spread(y) << 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use brickvol_frame::PlanOptions;
    use brickvol_store::{BuildOptions, NoProgress, build};
    use brickvol_volume::{Grid, MemoryReader};
    use glam::Vec3;

    /// The streaming priority is exact below the top level: level-0 bricks whose distances differ
    /// by an eighth of a unit (far less than a float `tier · 1e9 + distance` resolves: its ulp is
    /// 256 at 3e9) load nearest first, after every coarser tier, though requested farthest first.
    #[test]
    fn deeper_levels_load_nearest_first() {
        let n = 64usize;
        let values: Vec<u16> = (0..n * n * n).map(|i| (i % 1000) as u16).collect();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("p.bvol");
        let mut r = MemoryReader::new(Grid::new([n; 3]), &values);
        let opts = BuildOptions {
            brick: 8,
            ..Default::default()
        };
        build(&mut r, &out, &opts, &NoProgress).unwrap();
        let store = Arc::new(Store::open(&out).unwrap());
        let layout = store.layout();
        let top = layout.level_count() - 1;
        assert!(top >= 3, "{top}");
        let fine: Vec<(BrickKey, f32)> = (0..16u32)
            .rev()
            .map(|i| {
                (
                    BrickKey::new(0, [i % 8, i / 8, 0]),
                    1000.0 + i as f32 * 0.125,
                )
            })
            .collect();
        let coarse = [
            (BrickKey::new(1, [0, 0, 0]), 5000.0f32),
            (BrickKey::new(top as u32, [0, 0, 0]), 9000.0),
        ];
        let p = Prefetcher::new(store.clone(), 1).unwrap();
        p.begin_frame();
        // One batch under one lock: the single decode thread starts only after all are queued.
        p.request_batch(
            fine.iter()
                .chain(&coarse)
                .map(|&(k, d)| (k, brickvol_frame::load_priority(layout, k, d))),
        );
        p.wait_idle();
        let done = p.completed();
        let mut want = vec![coarse[1].0, coarse[0].0];
        want.extend(fine.iter().rev().map(|&(k, _)| k));
        assert_eq!(done, want, "coarse tiers first, then level 0 nearest first");
    }

    /// Where a cut mixes levels, the sampled field has no jump: along lines through the volume,
    /// a step of `h` voxels changes the sample by about the field's slope times `h`, while the
    /// levels themselves differ by far more than that where they meet.
    #[test]
    fn mixed_levels_meet_without_a_jump() {
        let n = 48usize;
        let f = |x: f32, y: f32, z: f32| {
            0.25 * ((x - 20.0).powi(2) + (y - 24.0).powi(2) + 0.5 * (z - 30.0).powi(2))
        };
        let values: Vec<f32> = (0..n * n * n)
            .map(|i| f((i % n) as f32, (i / n % n) as f32, (i / n / n) as f32))
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("q.bvol");
        let mut r = MemoryReader::new(Grid::new([n; 3]), &values);
        let opts = BuildOptions {
            brick: 8,
            ..Default::default()
        };
        build(&mut r, &out, &opts, &NoProgress).unwrap();
        let store = Store::open(&out).unwrap();
        let tf = TransferFunction::preset("grey", [0.0, 700.0]).unwrap();
        // Near a corner, with room for a few dozen bricks: fine there, coarse far away.
        let cam = Camera::look_at(
            Vec3::new(-6.0, -6.0, -6.0),
            Vec3::splat(24.0),
            Vec3::Z,
            brickvol_frame::Projection::Perspective { fov_y_deg: 60.0 },
            [64, 64],
        )
        .unwrap();
        let payload = (store.layout().payload_voxels() * 4 + 64) as u64;
        let all = Relevance::Projects {
            floor: None,
            ceiling: None,
        };
        let mut plan = FramePlan::new(
            &store,
            &cam,
            &all,
            None,
            &tf,
            &PlanOptions {
                min_level: 0,
                tolerance: 0.0,
                ess: true,
                budget: 40 * payload,
            },
        );
        assert!(plan.budget_limited);
        plan.resolve(&store, &|_| true);
        let bricks: Vec<Vec<Arc<Brick>>> = plan
            .nodes
            .iter()
            .map(|n| n.chain.iter().map(|&k| store.brick(k).unwrap()).collect())
            .collect();
        let levels: HashSet<usize> = plan.nodes.iter().filter_map(|n| n.draw_level()).collect();
        assert!(levels.len() >= 3, "levels {levels:?}");
        assert!(!plan.bands.is_empty());
        let ropts = RenderOptions::default();
        let tables = FrameTables::new(&store, &tf, &ropts);
        let ctx = Ctx::new(&store, &plan, &bricks, &all, &tables, &tf, &ropts);
        let mut lane = Lane::<f32>::new(store.level_count());
        let mut fine = Accessor::<f32>::new(&store, 0).unwrap();
        // |∇f| ≤ 0.5·sqrt(28² + 24² + (0.5·30)²) < 20 per voxel at every level.
        let (h, slope) = (1e-3f64, 20.0f32);
        let (mut worst, mut off_fine) = (0f32, 0f32);
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..12 {
            let a: [f64; 3] = std::array::from_fn(|_| rnd() * 47.0);
            let b: [f64; 3] = std::array::from_fn(|_| rnd() * 47.0);
            let len = (0..3).map(|k| (b[k] - a[k]).powi(2)).sum::<f64>().sqrt();
            let steps = (len / h) as usize;
            let at = |s: usize| -> [f64; 3] {
                std::array::from_fn(|k| a[k] + (b[k] - a[k]) * (s as f64 * h / len))
            };
            let mut prev = ctx.sample_at(&store, &mut lane, at(0)).unwrap().unwrap().0;
            for s in 1..steps {
                let p = at(s);
                let v = ctx.sample_at(&store, &mut lane, p).unwrap().unwrap().0;
                worst = worst.max((v - prev).abs());
                if s % 97 == 0 {
                    off_fine = off_fine.max((v - fine.sample(p).unwrap()).abs());
                }
                prev = v;
            }
        }
        let bound = 2.0 * slope * h as f32 + 1e-3;
        assert!(worst <= bound, "largest step {worst} > {bound}");
        // The coarse levels are really in use and differ from level 0 by many steps' worth.
        assert!(off_fine > 50.0 * bound, "coarse vs fine {off_fine}");
    }
}
