//! The CPU ray caster: direct volume rendering of one store level, every pixel's ray clipped to the
//! volume's box and sampled on its global lattice through an [`Accessor`].
//!
//! Empty-space skipping decides from the index alone: a brick whose value range the transfer
//! function (as the renderer classifies, through its table) maps to zero opacity is crossed without
//! sampling, jumping to the lattice sample where the ray leaves it. Every sample taken is one the
//! full renderer takes, so the image is bit for bit the same (`ess: false` gives the reference).
//! Level of detail, macro-cells, marching on brick views and streaming come next (issue 6).

use brickvol_store::{Accessor, Store, StoreError};
use brickvol_volume::{Scalar, ScalarType};
use rayon::prelude::*;

use crate::{
    Aabb, Camera, TransferFunction, composite::Accumulator, correct_opacity, lattice_range,
};

/// What a ray computes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Mode {
    /// Direct volume rendering: emission–absorption under the transfer function.
    #[default]
    Dvr,
    /// Maximum intensity projection: the largest sample value, mapped by the transfer function.
    Mip,
    /// Minimum intensity projection: the smallest sample value.
    MinIp,
    /// The mean sample value (an X-ray-like average).
    Average,
}

/// Blinn–Phong coefficients: a sample of colour `c` with unit normal `n` (the negated gradient,
/// in world units) lit by a headlight along the view `v` becomes
/// `c · (ambient + diffuse · |n·v|) + specular · |n·v|^shininess` (two-sided; the half vector of a
/// headlight is the view). Where the gradient vanishes (below `1e-6` of the value range per
/// voxel) there is no normal and the sample keeps its colour `c` (the fallback).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shading {
    /// Ambient weight.
    pub ambient: f32,
    /// Diffuse weight (`ambient + diffuse = 1` keeps a surface facing the light at its colour).
    pub diffuse: f32,
    /// Specular weight.
    pub specular: f32,
    /// Specular exponent.
    pub shininess: f32,
}

impl Default for Shading {
    fn default() -> Self {
        Shading {
            ambient: 0.3,
            diffuse: 0.7,
            specular: 0.2,
            shininess: 32.0,
        }
    }
}

impl Shading {
    /// The shaded colour of `c` for gradient `g` (world units) seen along unit `view`;
    /// `min_gradient` is the magnitude below which there is no normal.
    #[inline]
    pub fn shade(&self, c: [f32; 3], g: [f32; 3], view: [f32; 3], min_gradient: f32) -> [f32; 3] {
        let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        if len.is_nan() || len <= min_gradient {
            return c;
        }
        let ndv = ((g[0] * view[0] + g[1] * view[1] + g[2] * view[2]) / len)
            .abs()
            .min(1.0);
        let k = self.ambient + self.diffuse * ndv;
        let spec = self.specular * ndv.powf(self.shininess);
        [c[0] * k + spec, c[1] * k + spec, c[2] * k + spec].map(|v| v.min(1.0))
    }
}

/// How to render.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// What each ray computes.
    pub mode: Mode,
    /// Blinn–Phong shading of DVR samples from central-difference gradients, with a headlight
    /// (see [`Shading`]); `None` renders unshaded colours.
    pub shading: Option<Shading>,
    /// The store level to sample (0 = finest).
    pub level: usize,
    /// The ray step in level-0 voxels of the finest spacing; the transfer function's opacities are
    /// per one such voxel and are corrected for the step.
    pub step: f32,
    /// Early ray termination at accumulated opacity ≥ 1 − ε (0 = off); ε bounds the per-channel
    /// error it causes.
    pub ert: f32,
    /// Straight RGB behind the volume.
    pub background: [f32; 3],
    /// Empty-space skipping: lattice samples in bricks whose value range the transfer function
    /// maps to zero opacity are not taken (the image is bit for bit the same). DVR only: the
    /// projections take every sample.
    pub ess: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            mode: Mode::Dvr,
            shading: Some(Shading::default()),
            level: 0,
            step: 0.5,
            ert: 0.002,
            background: [0.0; 3],
            ess: true,
        }
    }
}

/// A rendered frame: straight RGB over the background (in [0, 1]) and the volume's opacity, row
/// by row from the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width · height` pixels, RGB over the background and the opacity of the volume.
    pub pixels: Vec<[f32; 4]>,
}

impl Image {
    /// 8-bit RGB (the background is composited), for PNG.
    pub fn to_rgb8(&self) -> Vec<u8> {
        self.pixels
            .iter()
            .flat_map(|p| {
                let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
                [q(p[0]), q(p[1]), q(p[2])]
            })
            .collect()
    }
}

impl Image {
    /// The image as a PFM (portable float map: `PF`, size, `-1` for little-endian, then f32 RGB
    /// rows from the bottom up), for measuring errors without 8-bit rounding.
    pub fn to_pfm(&self) -> Vec<u8> {
        let mut out = format!("PF\n{} {}\n-1.0\n", self.width, self.height).into_bytes();
        out.reserve(self.pixels.len() * 12);
        for row in self.pixels.chunks(self.width.max(1) as usize).rev() {
            for p in row {
                for c in &p[..3] {
                    out.extend_from_slice(&c.to_le_bytes());
                }
            }
        }
        out
    }
}

/// What a frame cost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStats {
    /// Samples taken over all rays.
    pub samples: u64,
    /// Rays that met the volume's box.
    pub rays_in_volume: u64,
    /// Lattice samples not taken because their brick is invisible under the transfer function.
    pub samples_skipped: u64,
}

/// What went wrong rendering.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// An option is out of range.
    #[error("render: {0}")]
    Invalid(String),
    /// The store could not deliver a brick (damaged data, a level that is not there).
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// Renders `store` at `opts.level` under `tf` from `cam`. Rows run in parallel on the current rayon
/// pool; the image does not depend on the number of threads.
pub fn render(
    store: &Store,
    cam: &Camera,
    tf: &TransferFunction,
    opts: &RenderOptions,
) -> Result<(Image, FrameStats), RenderError> {
    match store.scalar() {
        ScalarType::U8 => render_typed::<u8>(store, cam, tf, opts),
        ScalarType::U16 => render_typed::<u16>(store, cam, tf, opts),
        ScalarType::I16 => render_typed::<i16>(store, cam, tf, opts),
        ScalarType::F32 => render_typed::<f32>(store, cam, tf, opts),
    }
}

/// The transfer function as a lookup table over the store's value range (linear between 4096
/// entries; exact away from the table cells holding control points), or exact evaluation where the
/// range is a single value.
struct Classifier<'a> {
    tf: &'a TransferFunction,
    ratio: f32,
    table: Vec<[f32; 4]>,
    lo: f32,
    scale: f32,
}

const TABLE: usize = 4096;

impl<'a> Classifier<'a> {
    fn new(tf: &'a TransferFunction, range: Option<[f64; 2]>, ratio: f32) -> Self {
        let (lo, hi) = range.map_or((0.0, 0.0), |[a, b]| (a as f32, b as f32));
        let table = if lo < hi {
            tf.bake(lo, hi, TABLE, ratio).unwrap_or_default()
        } else {
            Vec::new()
        };
        let scale = if table.is_empty() {
            0.0
        } else {
            (TABLE - 1) as f32 / (hi - lo)
        };
        Classifier {
            tf,
            ratio,
            table,
            lo,
            scale,
        }
    }

    /// Whether any value in `[lo, hi]` (a brick's range, widened by an ulp for interpolation
    /// rounding) can classify to a non-zero opacity here: the table entries whose cells meet the
    /// range, or the exact function.
    fn may_be_visible(&self, lo: f32, hi: f32) -> bool {
        if lo.is_nan() || hi.is_nan() || lo > hi {
            // Empty or NaN range: an all-NaN brick, transparent.
            return false;
        }
        if lo == hi {
            // Every corner of every cell holds this value, and a trilinear sample of equal
            // corners is that value exactly: its classification decides.
            return self.classify(lo).1 > 0.0;
        }
        if self.table.is_empty() {
            let widen = |v: f32| v.abs() * 1e-6 + 1e-30;
            return self.tf.max_opacity(lo - widen(lo), hi + widen(hi)) > 0.0;
        }
        let idx = |v: f32| ((v - self.lo) * self.scale).clamp(0.0, (TABLE - 1) as f32);
        let i0 = (idx(lo).floor() as usize).saturating_sub(1);
        let i1 = (idx(hi).ceil() as usize + 1).min(TABLE - 1);
        self.table[i0..=i1].iter().any(|c| c[3] > 0.0)
    }

    #[inline]
    fn classify(&self, v: f32) -> ([f32; 3], f32) {
        if v.is_nan() {
            return ([0.0; 3], 0.0);
        }
        if self.table.is_empty() {
            let c = self.tf.eval(v);
            return ([c[0], c[1], c[2]], correct_opacity(c[3], self.ratio));
        }
        let x = ((v - self.lo) * self.scale).clamp(0.0, (TABLE - 1) as f32);
        let i = (x as usize).min(TABLE - 2);
        let t = x - i as f32;
        let (a, b) = (self.table[i], self.table[i + 1]);
        let c: [f32; 4] = std::array::from_fn(|k| a[k] + (b[k] - a[k]) * t);
        ([c[0], c[1], c[2]], c[3])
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

    /// The projection of `mode`; `None` for DVR or a ray without a number.
    fn value(&self, mode: Mode) -> Option<f32> {
        if self.n == 0 {
            return None;
        }
        match mode {
            Mode::Dvr => None,
            Mode::Mip => Some(self.max),
            Mode::MinIp => Some(self.min),
            Mode::Average => Some((self.sum / self.n as f64) as f32),
        }
    }
}

/// Which bricks of a level can show anything under the transfer function, from the index alone.
struct Skipper {
    visible: Vec<bool>,
    bricks: [usize; 3],
    brick: f64,
    top: [f64; 3],
}

impl Skipper {
    fn new(store: &Store, level: usize, classify: &Classifier) -> Result<Skipper, RenderError> {
        let table = store.level_table(level)?;
        let shape = *table.shape();
        let own: Vec<bool> = table
            .iter()
            .map(|r| classify.may_be_visible(r.min, r.max))
            .collect();
        let [nx, ny, nz] = shape.bricks;
        // A sample's trilinear cell reaches one voxel past its brick's core; an apron of 1 holds
        // that voxel, without one it is in the next brick, whose range then counts too.
        let visible = if store.layout().apron() >= 1 {
            own
        } else {
            let at = |x: usize, y: usize, z: usize| own[(z * ny + y) * nx + x];
            (0..nx * ny * nz)
                .map(|i| {
                    let (x, y, z) = (i % nx, i / nx % ny, i / nx / ny);
                    (0..8).any(|k| {
                        let (a, b, c) = (x + (k & 1), y + (k >> 1 & 1), z + (k >> 2 & 1));
                        a < nx && b < ny && c < nz && at(a, b, c)
                    })
                })
                .collect()
        };
        Ok(Skipper {
            visible,
            bricks: shape.bricks,
            brick: store.layout().brick() as f64,
            top: shape.dims.map(|d| d.saturating_sub(1) as f64),
        })
    }

    /// The brick holding level point `q` once clamped into the level, as the sampler clamps it.
    #[inline]
    fn brick_of(&self, q: [f64; 3]) -> [usize; 3] {
        std::array::from_fn(|a| {
            let c = q[a].max(0.0).min(self.top[a]);
            ((c / self.brick) as usize).min(self.bricks[a] - 1)
        })
    }

    #[inline]
    fn is_visible(&self, c: [usize; 3]) -> bool {
        self.visible[(c[2] * self.bricks[1] + c[1]) * self.bricks[0] + c[0]]
    }

    /// The ray parameter where `q(t) = oq + dq·t` leaves brick `c` (its core, open to infinity on
    /// the sides where the brick is at the level's border, since clamped points belong to it).
    fn exit(&self, c: [usize; 3], oq: [f64; 3], dq: [f64; 3]) -> f64 {
        let mut t = f64::INFINITY;
        for a in 0..3 {
            let lo = if c[a] == 0 {
                f64::NEG_INFINITY
            } else {
                c[a] as f64 * self.brick
            };
            let hi = if c[a] + 1 == self.bricks[a] {
                f64::INFINITY
            } else {
                (c[a] + 1) as f64 * self.brick
            };
            let ta = if dq[a] > 0.0 {
                (hi - oq[a]) / dq[a]
            } else if dq[a] < 0.0 {
                (lo - oq[a]) / dq[a]
            } else {
                f64::INFINITY
            };
            t = t.min(ta);
        }
        t
    }
}

fn render_typed<T: Scalar>(
    store: &Store,
    cam: &Camera,
    tf: &TransferFunction,
    opts: &RenderOptions,
) -> Result<(Image, FrameStats), RenderError> {
    if !(opts.step > 0.0 && opts.step.is_finite()) {
        return Err(RenderError::Invalid(format!(
            "step {}: must be a positive number of voxels",
            opts.step
        )));
    }
    if !(0.0..1.0).contains(&opts.ert) {
        return Err(RenderError::Invalid(format!(
            "early ray termination ε {}: must be in [0, 1) (0 turns it off)",
            opts.ert
        )));
    }
    // Fails early, with the store's words, for a level that is not there or a wrong type.
    Accessor::<T>::new(store, opts.level)?;
    let lay = store.layout();
    let grid = lay.grid();
    let bounds = Aabb::of_grid(grid);
    let voxel = grid.spacing.iter().copied().fold(f64::INFINITY, f64::min) as f32;
    let dt = opts.step * voxel;
    let classify = Classifier::new(tf, store.manifest().value_range, opts.step);
    let skipper = if opts.ess && opts.mode == Mode::Dvr {
        Some(Skipper::new(store, opts.level, &classify)?)
    } else {
        None
    };
    // No normal below a millionth of the value range per world unit of the finest voxel.
    let min_gradient = store
        .manifest()
        .value_range
        .map_or(0.0, |[lo, hi]| ((hi - lo) * 1e-6) as f32 / voxel);
    let level_voxel: [f64; 3] =
        std::array::from_fn(|a| grid.spacing[a] * brickvol_store::Layout::scale(opts.level));
    let [w, h] = cam.size();
    let (w, h) = (w as usize, h as usize);
    let mut pixels = vec![[0f32; 4]; w * h];
    let rows: Vec<FrameStats> = pixels
        .par_chunks_mut(w)
        .enumerate()
        .map(|(y, row)| -> Result<FrameStats, RenderError> {
            let mut acc = Accessor::<T>::new(store, opts.level)?;
            let mut stats = FrameStats::default();
            for (x, px) in row.iter_mut().enumerate() {
                let ray = cam.ray(x as f32 + 0.5, y as f32 + 0.5);
                let mut a = Accumulator::default();
                let mut proj = Projected::default();
                if let Some((t0, t1)) = bounds.clip(&ray)
                    && let Some((first, last)) = lattice_range(t0, t1, dt)
                {
                    stats.rays_in_volume += 1;
                    // The ray in level coordinates: q(t) = oq + dq·t.
                    let oq = lay.world_to_level(opts.level, ray.origin.as_dvec3().to_array());
                    let dq: [f64; 3] =
                        std::array::from_fn(|k| f64::from(ray.dir[k]) / level_voxel[k]);
                    // A jump stops this far short of the computed exit (rounding of q and of the
                    // exit), and the samples before the exit are checked one by one.
                    let margin = 1e-3 * f64::from(voxel) + 1e-5 * f64::from(t1.abs());
                    let view = (-ray.dir).to_array();
                    let mut i = first;
                    while i <= last {
                        // From the sample's own t (never accumulated), in f64.
                        let t = i as f64 * f64::from(dt);
                        let q: [f64; 3] = std::array::from_fn(|k| oq[k] + dq[k] * t);
                        if let Some(sk) = &skipper {
                            let c = sk.brick_of(q);
                            if !sk.is_visible(c) {
                                let t_exit = sk.exit(c, oq, dq) - margin;
                                let next = if t_exit.is_finite() {
                                    ((t_exit / f64::from(dt)).floor().max(0.0) as u64)
                                        .saturating_add(1)
                                } else {
                                    last + 1
                                };
                                let next = next.clamp(i + 1, last + 1);
                                stats.samples_skipped += next - i;
                                i = next;
                                continue;
                            }
                        }
                        let v = acc.sample(q)?;
                        stats.samples += 1;
                        i += 1;
                        if opts.mode != Mode::Dvr {
                            // NaN samples take no part in a projection.
                            if !v.is_nan() {
                                proj.add(v);
                            }
                            continue;
                        }
                        let (mut rgb, alpha) = classify.classify(v);
                        if let Some(sh) = &opts.shading
                            && alpha > 0.0
                        {
                            let g = acc.gradient(q)?;
                            let gw: [f32; 3] =
                                std::array::from_fn(|k| g[k] / level_voxel[k] as f32);
                            rgb = sh.shade(rgb, gw, view, min_gradient);
                        }
                        a.add(rgb, alpha);
                        if opts.ert > 0.0 && a.saturated(opts.ert) {
                            break;
                        }
                    }
                }
                if let Some(v) = proj.value(opts.mode) {
                    // The projected value's colour, with its opacity, over the background.
                    let c = tf.eval(v);
                    a.rgb = [c[0] * c[3], c[1] * c[3], c[2] * c[3]];
                    a.alpha = c[3];
                }
                let c = a.over(opts.background);
                *px = [c[0], c[1], c[2], a.alpha];
            }
            Ok(stats)
        })
        .collect::<Result<_, _>>()?;
    let stats = rows.iter().fold(FrameStats::default(), |s, r| FrameStats {
        samples: s.samples + r.samples,
        rays_in_volume: s.rays_in_volume + r.rays_in_volume,
        samples_skipped: s.samples_skipped + r.samples_skipped,
    });
    Ok((
        Image {
            width: w as u32,
            height: h as u32,
            pixels,
        },
        stats,
    ))
}
