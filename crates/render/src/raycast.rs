//! The baseline CPU ray caster: direct volume rendering of one store level, every pixel's ray
//! clipped to the volume's box and sampled on its global lattice through an [`Accessor`].
//!
//! This is the reference the accelerated renderer (empty-space skipping, level of detail,
//! brick-by-brick marching on views, streaming) will be measured against: it samples everything.

use brickvol_store::{Accessor, Store, StoreError};
use brickvol_volume::{Scalar, ScalarType};
use glam::Vec3;
use rayon::prelude::*;

use crate::{
    Aabb, Camera, TransferFunction, composite::Accumulator, correct_opacity, lattice_range,
};

/// How to render.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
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
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            level: 0,
            step: 0.5,
            ert: 0.002,
            background: [0.0; 3],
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
    /// 8-bit RGBA (opaque: the background is composited), for PNG.
    pub fn to_rgba8(&self) -> Vec<u8> {
        self.pixels
            .iter()
            .flat_map(|p| {
                let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
                [q(p[0]), q(p[1]), q(p[2]), 255]
            })
            .collect()
    }
}

/// What a frame cost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStats {
    /// Samples taken over all rays.
    pub samples: u64,
    /// Rays that met the volume's box.
    pub rays_in_volume: u64,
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
                if let Some((t0, t1)) = bounds.clip(&ray)
                    && let Some((first, last)) = lattice_range(t0, t1, dt)
                {
                    stats.rays_in_volume += 1;
                    for i in first..=last {
                        let p: Vec3 = ray.at(i as f32 * dt);
                        let q = lay.world_to_level(opts.level, p.as_dvec3().to_array());
                        let (rgb, alpha) = classify.classify(acc.sample(q)?);
                        a.add(rgb, alpha);
                        stats.samples += 1;
                        if opts.ert > 0.0 && a.saturated(opts.ert) {
                            break;
                        }
                    }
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
