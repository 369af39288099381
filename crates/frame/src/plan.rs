//! A frame's working set: which brick draws each part of the volume, at which level, and what
//! must be resident for it — found from the index alone (records and per-brick histograms), before
//! any voxel is read.
//!
//! **The cut.** From the coarsest level down, a brick is refined while it is in view, can show
//! something under the transfer function, lies above the finest allowed level, and either the
//! pixel tolerance is 0 or one of its voxels projects to more than `tolerance` pixels and its
//! transfer-function-space error estimate is not 0. Refinement goes largest projected voxel first
//! and stops where the bricks drawn would not fit in `budget` bytes (the frame is then
//! *budget-limited*: coarser than asked, never over the cache).
//!
//! The estimate (Ljung, Lundström & Ynnerman 2004) weighs the transfer function's opacity slope by
//! the brick's histogram of level-0 values, scaled by the level's RMS data error:
//! `σ_l · sqrt(Σ_j p_j · L_j²)` with `p_j` the share of bin `j` and `L_j` the opacity Lipschitz
//! constant over it. It is 0 exactly where the data are flat at this level (`σ_l = 0`) or every
//! populated bin lies where the function is constant: there a coarse brick classifies as its
//! level-0 voxels do. The stored worst-case bounds (`error_max`) are valid but vacuous for this
//! use and are not consulted.
//!
//! **No seams.** Bricks of different levels meet without a jump in the sampled field: a sample
//! takes a real-valued level `λ(p) = max(r_own, max_n r_n · (1 − d_n(p) / W))` over the visible
//! neighbour cells `n` (relative levels `r`, L∞ distance `d_n` to the neighbour's box, band
//! `W = B/2` voxels), and interpolates between the samples of the two levels around `λ` from its
//! own brick's ancestors. `λ` is continuous (a maximum of continuous functions, each 0 beyond one
//! cell), equals the brick's own level away from coarser neighbours, and reaches the neighbour's
//! level on the shared face, where both sides sample the same level of one continuous interpolant.
//! This is an equivalent of Ljung et al. 2006's interblock interpolation that needs only the
//! ancestors a coarse-first streamer loads anyway.

use brickvol_store::{
    Brick, BrickKey, BrickRecord, Layout, MacroCells, Store, box_distance, refine,
};
use glam::Vec3;
use std::cmp::Ordering;
use std::collections::HashSet;

use crate::classify::{Classifier, Columns2D};
use crate::{Camera, FrameStats, Mode, RenderOptions, TransferFunction};

/// What the cut is asked to do.
pub struct PlanOptions {
    /// The finest level drawn.
    pub min_level: usize,
    /// Pixels a voxel may project to before its brick is refined (0: always the finest level).
    pub tolerance: f32,
    /// Invisible bricks are left out (not loaded, not sampled).
    pub ess: bool,
    /// Bytes the drawn bricks may take.
    pub budget: u64,
}

/// How a brick's values can matter to a frame: what empty-space skipping asks of a brick's (or a
/// macro-cell's) `[min, max]`, per mode. Plain data, for every backend.
pub enum Relevance<'a> {
    /// DVR with a 1D transfer function: some value of the range classifies to a non-zero
    /// opacity (through the renderer's table, so skipping changes no pixel).
    Visible(&'a Classifier),
    /// DVR with a 2D transfer function: some value of the range is visible at some gradient, by
    /// columns made once per frame (conservative; the exact bound costs a pass over every widget
    /// per query).
    Visible2D(Columns2D),
    /// Isosurfaces: the range can hold the surface or its inside (values ≥ the isovalue).
    Reaches(f32),
    /// Projections: the range holds a number (NaN takes no part) above the transfer function's
    /// opacity floor for MIP (below its ceiling for MinIP); without either, any number. Exact:
    /// where the ray's maximum is at most the floor it is transparent however large, and where it
    /// is above, a region at most the floor does not hold it.
    Projects {
        /// MIP: values at most this are transparent.
        floor: Option<f32>,
        /// MinIP: values at least this are transparent.
        ceiling: Option<f32>,
    },
}

impl Relevance<'_> {
    /// Whether values in `[lo, hi]` can show anything.
    #[inline]
    pub fn may_show(&self, lo: f32, hi: f32) -> bool {
        match self {
            Relevance::Visible(c) => c.may_be_visible(lo, hi),
            Relevance::Visible2D(c) => c.may_show(lo, hi),
            Relevance::Reaches(iso) => !(lo.is_nan() || hi.is_nan() || lo > hi) && hi >= *iso,
            Relevance::Projects { floor, ceiling } => {
                !(lo.is_nan() || hi.is_nan() || lo > hi)
                    && floor.is_none_or(|f| hi > f)
                    && ceiling.is_none_or(|c| lo < c)
            }
        }
    }

    /// Per macro-cell of a brick (`cells`, x fastest), 0 where it can show anything, else its
    /// Chebyshev distance in cells to the nearest cell that can (capped at 255; the brick's border
    /// counts as far): the `2d − 1` cells wide cube around an invisible cell at distance `d` is
    /// empty, so a ray crosses it unsampled. Both renderers skip by it.
    pub fn skip_distances(&self, cells: &MacroCells) -> Vec<u8> {
        let mut d: Vec<u8> = cells
            .min
            .iter()
            .zip(&cells.max)
            .map(|(&lo, &hi)| if self.may_show(lo, hi) { 0 } else { 255 })
            .collect();
        chessboard_distance(&mut d, cells.cells);
        d
    }

    /// The relevance of a frame of `opts` under `tf`, with the 1D classification `classify` of
    /// its step (DVR) and the store's value `range` (2D transfer functions).
    pub fn of_frame<'a>(
        opts: &RenderOptions,
        tf: &TransferFunction,
        classify: &'a Classifier,
        range: Option<[f64; 2]>,
    ) -> Relevance<'a> {
        match opts.mode {
            Mode::Dvr => match &opts.tf2d {
                Some(t) => Relevance::Visible2D(Columns2D::new(t, range)),
                None => Relevance::Visible(classify),
            },
            Mode::Iso => Relevance::Reaches(opts.iso),
            Mode::Mip => Relevance::Projects {
                floor: tf.opacity_floor(),
                ceiling: None,
            },
            Mode::MinIp => Relevance::Projects {
                floor: None,
                ceiling: tf.opacity_ceiling(),
            },
            // The average takes every number.
            Mode::Average => Relevance::Projects {
                floor: None,
                ceiling: None,
            },
        }
    }
}

/// In place: cells at 0 stay 0, the others become their Chebyshev distance (in cells) to the
/// nearest 0 (at most 255; a grid without a 0 is all 255). Two raster passes over the 26
/// neighbours.
fn chessboard_distance(d: &mut [u8], n: [usize; 3]) {
    let at = |x: usize, y: usize, z: usize| (z * n[1] + y) * n[0] + x;
    for pass in 0..2 {
        let order: Vec<usize> = if pass == 0 {
            (0..d.len()).collect()
        } else {
            (0..d.len()).rev().collect()
        };
        for i in order {
            if d[i] == 0 {
                continue;
            }
            let (x, y, z) = (i % n[0], i / n[0] % n[1], i / n[0] / n[1]);
            let mut best = d[i];
            for dz in -1i64..=1 {
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (a, b, c) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                        if a < 0
                            || b < 0
                            || c < 0
                            || a >= n[0] as i64
                            || b >= n[1] as i64
                            || c >= n[2] as i64
                        {
                            continue;
                        }
                        let v = d[at(a as usize, b as usize, c as usize)];
                        best = best.min(v.saturating_add(1));
                    }
                }
            }
            d[i] = best;
        }
    }
}

/// Where a backend holds bricks' voxels (the CPU renderer: decoded bricks in the store's cache;
/// the GPU renderer: slots of its brick pool). The plan asks only whether a brick can be drawn
/// now, so it never knows which renderer it feeds.
pub trait Residency {
    /// Whether `key`'s voxels can be drawn now.
    fn is_resident(&self, key: BrickKey) -> bool;
}

impl<F: Fn(BrickKey) -> bool> Residency for F {
    fn is_resident(&self, key: BrickKey) -> bool {
        self(key)
    }
}

/// A brick of the cut.
pub struct Node {
    /// The brick the level of detail chose.
    pub key: BrickKey,
    /// Whether the transfer function can show anything in it.
    pub visible: bool,
    /// Outside the view.
    pub culled: bool,
    /// Bytes its brick keeps resident.
    pub bytes: u64,
    /// Distance from the eye to its box (world units), for request order.
    pub distance: f32,
    /// Its voxels' projected size in pixels.
    pub projected: f32,
    /// The transfer-function-space error estimate (opacity per reference step).
    pub estimate: f32,
    /// Resolved for drawing: `chain[0]` the brick drawn (the chosen one, or while it loads its
    /// nearest resident ancestor), `chain[j]` the next resident ancestor above `chain[j − 1]`
    /// (for seam bands).
    pub chain: Vec<BrickKey>,
    /// RMS data error (against level 0) of each brick of `chain`.
    pub sigma: Vec<f32>,
    /// The largest guaranteed data error bound (`error_max`, against level 0's interpolant) of
    /// the bricks of `chain` (0 where they are level 0; infinite where the data are not finite).
    pub bound: f32,
}

impl Node {
    /// Whether this node is drawn at all (with `ess` off invisible bricks are sampled too).
    pub fn drawn(&self, ess: bool) -> bool {
        !self.culled && (self.visible || !ess)
    }

    /// The level drawn (after residency), if any brick is.
    pub fn draw_level(&self) -> Option<usize> {
        self.chain.first().map(|k| k.level as usize)
    }
}

/// The bricks a frame loads, with their priorities (smaller is served sooner).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoadOrder {
    /// The coarsest-level bricks over everything drawn: with these resident no part of the
    /// volume is missing.
    pub coarse: Vec<(BrickKey, u64)>,
    /// Every brick a complete frame draws (the cut's bricks and the ancestors its seams sample).
    pub needed: Vec<(BrickKey, u64)>,
}

/// Coarse first, then front to back: what a request queue serves first is smallest. The key is
/// exact (the level's tier, then the distance's bits), so the nearest brick comes first at every
/// level.
pub fn load_priority(layout: &Layout, key: BrickKey, distance: f32) -> u64 {
    let top = layout.level_count() - 1;
    brickvol_store::priority_key((top - key.level as usize) as u32, distance)
}

/// A seam band: the coarser visible neighbours of a cell.
pub struct Band {
    /// The cell's own relative level.
    pub own: f32,
    /// Neighbour boxes `[lo, hi]` in level-`min_level` voxel coordinates with their relative
    /// levels (only those above `own`).
    pub neighbours: Vec<([f64; 3], [f64; 3], f32)>,
    /// The largest neighbour level.
    pub max: f32,
}

/// The working set of one frame.
pub struct FramePlan {
    /// The finest level drawn.
    pub min_level: usize,
    /// Brick edge B, and 1/B.
    pub brick: f64,
    /// See `brick`.
    pub inv_brick: f64,
    /// Cells (bricks of `min_level`) per axis.
    pub grid: [usize; 3],
    /// `dims − 1` of `min_level`: where sample positions clamp.
    pub top: [f64; 3],
    /// Per cell (x fastest), the node drawing it.
    pub cells: Vec<u32>,
    /// The bricks of the cut.
    pub nodes: Vec<Node>,
    /// Per cell, its band in `bands` or `u32::MAX`.
    pub band_of: Vec<u32>,
    /// The seam bands (after [`FramePlan::resolve`]).
    pub bands: Vec<Band>,
    /// Half-width of the seam band in level-`min_level` voxels.
    pub band_width: f64,
    /// The cut stopped refining to stay within the budget.
    pub budget_limited: bool,
    /// Empty-space skipping: invisible bricks are left out.
    pub ess: bool,
}

/// A split's priority: the larger projected voxel first (a total order, so NaN has a place).
struct ByProjected(f32);
impl PartialEq for ByProjected {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for ByProjected {}
impl PartialOrd for ByProjected {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for ByProjected {
    fn cmp(&self, o: &Self) -> Ordering {
        self.0.total_cmp(&o.0)
    }
}

/// The world box a brick's samples can come from ([`Layout::sample_box`]), in the camera's f32.
fn world_box(layout: &Layout, key: BrickKey) -> (Vec3, Vec3) {
    let (lo, hi) = layout.sample_box(key);
    let (wl, wh) = (layout.level0_to_world(lo), layout.level0_to_world(hi));
    let v = |p: [f64; 3]| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32);
    (v(wl).min(v(wh)), v(wl).max(v(wh)))
}

/// Per histogram bin, the transfer function's opacity Lipschitz constant over it.
pub fn bin_slopes(store: &Store, tf: &TransferFunction) -> Option<Vec<f64>> {
    let h = store.brick_histograms()?;
    Some(
        (0..h.bins())
            .map(|j| {
                let (lo, hi) = h.bin_edges(j);
                tf.lipschitz(lo as f32, hi as f32)
            })
            .collect(),
    )
}

impl FramePlan {
    /// The cut for this camera, relevance and options (no brick resolved yet).
    pub fn new(
        store: &Store,
        cam: &Camera,
        relevance: &Relevance,
        slopes: Option<&[f64]>,
        tf: &TransferFunction,
        opts: &PlanOptions,
    ) -> FramePlan {
        let layout = store.layout();
        let grid = layout.grid();
        let max_spacing = grid.spacing.iter().copied().fold(0.0, f64::max) as f32;
        let payload_bytes =
            Brick::payload_resident_bytes(layout.payload_edge(), store.scalar()) as u64;
        let apron0 = layout.apron() == 0;
        let eye = cam.eye().to_array();
        let m = opts.min_level.min(layout.level_count() - 1);

        let record = |k: BrickKey| -> &BrickRecord { store.record(k).expect("keys of the layout") };
        let make = |key: BrickKey| -> Node {
            let rec = record(key);
            let mut visible = relevance.may_show(rec.min, rec.max);
            if apron0 && !visible {
                // A sample's cell reaches into the next brick along each axis.
                visible = (1..8u32).any(|n| {
                    let c: [u32; 3] = std::array::from_fn(|a| key.coord[a] + (n >> a & 1));
                    let k = BrickKey::new(key.level, c);
                    layout.contains(k) && {
                        let r = record(k);
                        relevance.may_show(r.min, r.max)
                    }
                });
            }
            let (lo, hi) = world_box(layout, key);
            let culled = !cam.may_see(lo, hi);
            let distance = box_distance(eye, lo.to_array(), hi.to_array(), [1.0; 3]);
            let voxel = Layout::scale(key.level as usize) as f32 * max_spacing;
            let projected = voxel / cam.pixel_size_at(distance).max(f32::MIN_POSITIVE);
            let sigma = f64::from(rec.error_rms);
            let estimate = if sigma == 0.0 {
                0.0
            } else {
                match (slopes, store.histogram(key)) {
                    (Some(sl), Some(row)) => {
                        let total: f64 = row.iter().map(|&c| f64::from(c)).sum();
                        if total <= 0.0 {
                            0.0
                        } else {
                            let s2: f64 = row
                                .iter()
                                .zip(sl)
                                .map(|(&c, &l)| if c > 0.0 { f64::from(c) * l * l } else { 0.0 })
                                .sum();
                            (sigma * (s2 / total).sqrt()) as f32
                        }
                    }
                    _ => (sigma * tf.lipschitz(rec.min, rec.max)) as f32,
                }
            };
            let bytes = if rec.is_uniform() {
                Brick::UNIFORM_BYTES as u64
            } else {
                payload_bytes
            };
            Node {
                key,
                visible,
                culled,
                bytes,
                distance,
                projected,
                estimate,
                chain: Vec::new(),
                sigma: Vec::new(),
                bound: 0.0,
            }
        };
        let cost = |n: &Node| if n.drawn(opts.ess) { n.bytes } else { 0 };
        let splits = |n: &Node| {
            n.key.level as usize > m
                && n.drawn(opts.ess)
                && (opts.tolerance <= 0.0 || (n.projected > opts.tolerance && n.estimate > 0.0))
        };

        // Largest projected voxel first, each split admitted only within the budget.
        let tree = refine(
            layout,
            make,
            |_, n| splits(n).then_some(ByProjected(n.projected)),
            cost,
            opts.budget,
        );
        let budget_limited = tree.refused() > 0;
        let nodes: Vec<Node> = tree.into_leaves().map(|(_, n)| n).collect();

        let shape = *layout.level(m).expect("level exists");
        let cellgrid = shape.bricks;
        let mut cells = vec![u32::MAX; cellgrid.iter().product()];
        for (i, n) in nodes.iter().enumerate() {
            let k = 1usize << (n.key.level as usize - m);
            let lo: [usize; 3] = std::array::from_fn(|a| n.key.coord[a] as usize * k);
            let hi: [usize; 3] = std::array::from_fn(|a| (lo[a] + k).min(cellgrid[a]));
            for z in lo[2]..hi[2] {
                for y in lo[1]..hi[1] {
                    for x in lo[0]..hi[0] {
                        cells[(z * cellgrid[1] + y) * cellgrid[0] + x] = i as u32;
                    }
                }
            }
        }
        debug_assert!(
            cells.iter().all(|&c| c != u32::MAX),
            "the cut covers the level"
        );
        FramePlan {
            min_level: m,
            brick: layout.brick() as f64,
            inv_brick: 1.0 / layout.brick() as f64,
            grid: cellgrid,
            top: shape.dims.map(|d| d.saturating_sub(1) as f64),
            cells,
            nodes,
            band_of: Vec::new(),
            bands: Vec::new(),
            band_width: (layout.brick() as f64 * 0.5).max(0.5),
            budget_limited,
            ess: opts.ess,
        }
    }

    /// The relative level of each node that takes part in seam bands: drawn, visible and (when
    /// `resolved`) with a brick to draw.
    fn relative_levels(&self, resolved: bool) -> Vec<Option<f32>> {
        self.nodes
            .iter()
            .map(|n| {
                if !n.visible || n.culled {
                    return None;
                }
                let l = if resolved {
                    n.draw_level()?
                } else {
                    n.key.level as usize
                };
                Some((l - self.min_level) as f32)
            })
            .collect()
    }

    /// The seam bands of every cell that has a coarser visible neighbour.
    fn bands_for(&self, r: &[Option<f32>]) -> (Vec<u32>, Vec<Band>) {
        let [gx, gy, gz] = self.grid;
        let mut band_of = vec![u32::MAX; self.cells.len()];
        let mut bands = Vec::new();
        let b = self.brick;
        for z in 0..gz {
            for y in 0..gy {
                for x in 0..gx {
                    let i = (z * gy + y) * gx + x;
                    let Some(own) = r[self.cells[i] as usize] else {
                        continue;
                    };
                    let mut neighbours = Vec::new();
                    for dz in -1i64..=1 {
                        for dy in -1i64..=1 {
                            for dx in -1i64..=1 {
                                let c = [x as i64 + dx, y as i64 + dy, z as i64 + dz];
                                if (dx, dy, dz) == (0, 0, 0)
                                    || c.iter()
                                        .zip(self.grid)
                                        .any(|(&v, g)| v < 0 || v >= g as i64)
                                {
                                    continue;
                                }
                                let j = ((c[2] as usize * gy) + c[1] as usize) * gx + c[0] as usize;
                                if let Some(rn) = r[self.cells[j] as usize]
                                    && rn > own
                                {
                                    let lo = c.map(|v| v as f64 * b);
                                    let hi = c.map(|v| (v + 1) as f64 * b);
                                    neighbours.push((lo, hi, rn));
                                }
                            }
                        }
                    }
                    if !neighbours.is_empty() {
                        let max = neighbours.iter().map(|n| n.2).fold(own, f32::max);
                        band_of[i] = bands.len() as u32;
                        bands.push(Band {
                            own,
                            neighbours,
                            max,
                        });
                    }
                }
            }
        }
        (band_of, bands)
    }

    /// Every brick a complete frame draws: the chosen bricks, and the ancestors their seam bands
    /// sample, each with the distance of its nearest node.
    pub fn needed(&self, layout: &Layout) -> Vec<(BrickKey, f32)> {
        let r = self.relative_levels(false);
        let (band_of, bands) = self.bands_for(&r);
        let mut above = vec![0usize; self.nodes.len()];
        for (c, &b) in band_of.iter().enumerate() {
            if b != u32::MAX {
                let n = self.cells[c] as usize;
                let band = &bands[b as usize];
                above[n] = above[n].max((band.max - band.own).ceil() as usize);
            }
        }
        let mut seen = HashSet::new();
        let mut out = Vec::new();
        for (n, up) in self.nodes.iter().zip(above) {
            if !n.drawn(self.ess) {
                continue;
            }
            let mut k = Some(n.key);
            for _ in 0..=up {
                let Some(key) = k else { break };
                if seen.insert(key) {
                    out.push((key, n.distance));
                }
                k = layout.parent(key);
            }
        }
        out
    }

    /// What a complete frame loads and in which order: every brick of [`FramePlan::needed`],
    /// and before them the coarsest-level ancestors of what is drawn (a frame with no hole), each
    /// with its exact load priority ([`load_priority`]: coarse first, then front to back).
    pub fn load_order(&self, layout: &Layout) -> LoadOrder {
        let needed = self.needed(layout);
        let top = layout.level_count() - 1;
        let mut coarse = Vec::new();
        let mut seen = HashSet::new();
        for &(k, d) in &needed {
            let a = layout.ancestor(k, top).expect("below the top level");
            if seen.insert(a) {
                coarse.push((a, load_priority(layout, a, d)));
            }
        }
        LoadOrder {
            coarse,
            needed: needed
                .into_iter()
                .map(|(k, d)| (k, load_priority(layout, k, d)))
                .collect(),
        }
    }

    /// Resolves every drawn node to the bricks `residency` holds, walking up to the nearest
    /// resident ancestor where the chosen brick is missing, then computes the seam bands of what
    /// is drawn and the ancestors they sample. Returns the nodes drawn from an ancestor or not at
    /// all. Called again as bricks arrive, the cut stays and only what is drawn changes.
    pub fn resolve(&mut self, store: &Store, residency: &dyn Residency) -> u64 {
        let layout = store.layout();
        let sigma = |k: BrickKey| store.record(k).map_or(0.0, |r| r.error_rms);
        // A bound that is NaN (damaged) counts as unknown: infinite.
        let bound = |k: BrickKey| {
            store.record(k).map_or(f32::INFINITY, |r| {
                if r.error_max.is_nan() {
                    f32::INFINITY
                } else {
                    r.error_max
                }
            })
        };
        let up_to = |key: BrickKey| -> Option<BrickKey> {
            let mut k = Some(key);
            while let Some(key) = k {
                if residency.is_resident(key) {
                    return Some(key);
                }
                k = layout.parent(key);
            }
            None
        };
        let ess = self.ess;
        let mut missing = 0;
        for n in &mut self.nodes {
            n.chain.clear();
            n.sigma.clear();
            n.bound = 0.0;
            if !n.drawn(ess) {
                continue;
            }
            match up_to(n.key) {
                Some(b) => {
                    if b != n.key {
                        missing += 1;
                    }
                    n.sigma.push(sigma(b));
                    n.bound = n.bound.max(bound(b));
                    n.chain.push(b);
                }
                None => missing += 1,
            }
        }
        let r = self.relative_levels(true);
        let (band_of, bands) = self.bands_for(&r);
        for (c, &b) in band_of.iter().enumerate() {
            if b == u32::MAX {
                continue;
            }
            let n = &mut self.nodes[self.cells[c] as usize];
            let band = &bands[b as usize];
            let want = (band.max - band.own).ceil() as usize + 1;
            while n.chain.len() < want {
                let last = *n.chain.last().expect("resolved");
                let Some(parent) = layout.parent(last) else {
                    break;
                };
                let Some(b) = up_to(parent) else { break };
                n.sigma.push(sigma(b));
                n.bound = n.bound.max(bound(b));
                n.chain.push(b);
            }
        }
        self.band_of = band_of;
        self.bands = bands;
        missing
    }

    /// The cell of a clamped level-`min_level` position.
    #[inline]
    pub fn cell_of(&self, q: [f64; 3]) -> usize {
        // B is a power of two: multiplying by its reciprocal is exact.
        let c: [usize; 3] =
            std::array::from_fn(|a| ((q[a] * self.inv_brick) as usize).min(self.grid[a] - 1));
        (c[2] * self.grid[1] + c[1]) * self.grid[0] + c[0]
    }

    /// The cell coordinates of cell index `i`.
    #[inline]
    pub fn cell_coords(&self, i: usize) -> [usize; 3] {
        [
            i % self.grid[0],
            i / self.grid[0] % self.grid[1],
            i / self.grid[0] / self.grid[1],
        ]
    }

    /// `λ(p)` of a band at clamped level-`min_level` position `q` (relative level).
    #[inline]
    pub fn lambda(&self, band: &Band, q: [f64; 3]) -> f32 {
        let mut l = band.own;
        for (lo, hi, r) in &band.neighbours {
            let d = (0..3)
                .map(|a| (lo[a] - q[a]).max(q[a] - hi[a]).max(0.0))
                .fold(0.0, f64::max);
            let w = (1.0 - d / self.band_width).max(0.0) as f32;
            l = l.max(r * w);
        }
        l
    }
}

impl FrameStats {
    /// The brick counts of a frame over `plan` (resolved): bricks culled, skipped by empty-space
    /// skipping (`ess`) and drawn, drawn bricks per level, and the working set, each drawn node's
    /// `resident(index, node)` bytes (how a backend holds what it draws).
    pub fn count_bricks(
        &mut self,
        plan: &FramePlan,
        ess: bool,
        levels: usize,
        resident: impl Fn(usize, &Node) -> u64,
    ) {
        let mut per_level = vec![0u64; levels];
        for (i, n) in plan.nodes.iter().enumerate() {
            if n.culled {
                self.bricks_culled += 1;
            } else if !n.drawn(ess) {
                self.bricks_skipped += 1;
            } else {
                self.bricks_used += 1;
                if let Some(l) = n.draw_level() {
                    per_level[l] += 1;
                    self.working_set_bytes += resident(i, n);
                }
            }
        }
        self.bricks_per_level = per_level;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The chessboard distance transform equals the brute-force distance to the nearest 0.
    #[test]
    fn chessboard_distance_is_exact() {
        let mut seed = 3u64;
        for (n, density) in [
            ([9usize, 9, 9], 40u64),
            ([5, 7, 3], 10),
            ([9, 9, 9], 2),
            ([4, 4, 4], 0),
        ] {
            let len = n[0] * n[1] * n[2];
            let mut d: Vec<u8> = (0..len)
                .map(|_| {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    if (seed >> 33) % 100 < density { 0 } else { 255 }
                })
                .collect();
            let zeros: Vec<[i64; 3]> = (0..len)
                .filter(|&i| d[i] == 0)
                .map(|i| {
                    [
                        (i % n[0]) as i64,
                        (i / n[0] % n[1]) as i64,
                        (i / n[0] / n[1]) as i64,
                    ]
                })
                .collect();
            chessboard_distance(&mut d, n);
            for (i, &got) in d.iter().enumerate() {
                let p = [
                    (i % n[0]) as i64,
                    (i / n[0] % n[1]) as i64,
                    (i / n[0] / n[1]) as i64,
                ];
                let want = zeros
                    .iter()
                    .map(|z| (0..3).map(|a| (z[a] - p[a]).abs()).max().unwrap())
                    .min()
                    .map_or(255, |v| v.min(255) as u8);
                assert_eq!(got, want, "{n:?} {p:?}");
            }
        }
    }
}
