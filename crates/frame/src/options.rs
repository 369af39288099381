//! What a frame is asked to be and what it reports, for every renderer: the mode, shading and
//! options of a frame, its image, its statistics and its errors. Both renderers (the CPU ray
//! caster of `brickvol-render`, the wgpu one of `brickvol-gpu`) take these and give these, so a
//! scene renders the same way, with the same errors, on either.

use brickvol_store::{Store, StoreError};

/// What a ray computes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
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
    /// The first crossing of [`RenderOptions::iso`] along the ray (a sample at or above it after
    /// one below it, or the first sample when it is already above), refined by bisection on the
    /// interpolated field and shaded, in the transfer function's colour at the isovalue.
    Iso,
}

impl Mode {
    /// Every mode, in the order the CLI lists them.
    pub const ALL: [Mode; 5] = [Mode::Dvr, Mode::Mip, Mode::MinIp, Mode::Average, Mode::Iso];

    /// The mode's name in scenes and on the command line: `dvr`, `mip`, `minip`, `avg`, `iso`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Dvr => "dvr",
            Mode::Mip => "mip",
            Mode::MinIp => "minip",
            Mode::Average => "avg",
            Mode::Iso => "iso",
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Mode, String> {
        Mode::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("mode '{s}': pick one of dvr, mip, minip, avg, iso"))
    }
}

impl serde::Serialize for Mode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Mode {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Mode, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// Blinn–Phong coefficients: a sample of colour `c` with unit normal `n` (the negated gradient,
/// in world units) lit by a headlight along the view `v` becomes
/// `c · (ambient + diffuse · |n·v|) + specular · |n·v|^shininess` (two-sided; the half vector of a
/// headlight is the view). Where the gradient vanishes (below `1e-6` of the transfer function's
/// domain, first to last control point, per voxel; of the store's value range for a one-value
/// function) or is not finite (next to an infinite voxel) there is no normal and the sample keeps
/// its colour `c` (the fallback).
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
        let (mut g, mut len) = (g, (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt());
        if !len.is_finite() {
            // A difference across an infinite voxel (±Inf or NaN) has no direction: unshaded.
            if !g.iter().all(|v| v.is_finite()) {
                return c;
            }
            // Finite but too large to square in f32: the same direction, scaled down.
            let m = g.iter().fold(0f32, |m, v| m.max(v.abs()));
            g = g.map(|v| v / m);
            len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
            if len * m <= min_gradient {
                return c;
            }
        } else if len <= min_gradient {
            return c;
        }
        let ndv = ((g[0] * view[0] + g[1] * view[1] + g[2] * view[2]) / len)
            .abs()
            .min(1.0);
        let k = self.ambient + self.diffuse * ndv;
        // An integral exponent (the usual case) by repeated multiplication, not powf.
        let spec = self.specular
            * if self.shininess.fract() == 0.0 && self.shininess.abs() <= 1024.0 {
                ndv.powi(self.shininess as i32)
            } else {
                ndv.powf(self.shininess)
            };
        [c[0] * k + spec, c[1] * k + spec, c[2] * k + spec].map(|v| v.min(1.0))
    }
}

/// How to render.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// What each ray computes.
    pub mode: Mode,
    /// Blinn–Phong shading of DVR and isosurface samples from central-difference gradients, with a
    /// headlight (see [`Shading`]); `None` renders unshaded colours.
    pub shading: Option<Shading>,
    /// The finest store level drawn (0 = the data).
    pub level: usize,
    /// Level of detail: the pixels a voxel may project to before its brick is refined. 0 draws
    /// every brick at `level`.
    pub tolerance: f32,
    /// The ray step in level-0 voxels of the finest spacing; the transfer function's opacities are
    /// per one such voxel and are corrected for the step.
    pub step: f32,
    /// Early ray termination at accumulated opacity ≥ 1 − ε (0 = off); ε bounds the per-channel
    /// error it causes.
    pub ert: f32,
    /// Straight RGB behind the volume.
    pub background: [f32; 3],
    /// Empty-space skipping: bricks that cannot show anything are neither loaded nor sampled (the
    /// image is bit for bit the same). DVR: zero opacity over the brick's range; isosurfaces: the
    /// brick's maximum below the isovalue; projections: all-NaN bricks.
    pub ess: bool,
    /// The isovalue of [`Mode::Iso`].
    pub iso: f32,
    /// A 2D transfer function over value × gradient magnitude for DVR, instead of the 1D one
    /// (which still colours projections and isosurfaces). Every sample then needs its gradient;
    /// empty-space skipping uses the function's largest opacity over a range's values at any
    /// gradient.
    pub tf2d: Option<crate::TransferFunction2D>,
    /// Pre-integrated classification (Engel, Kraus & Ertl 2001) for DVR with a 1D function: each
    /// segment between consecutive samples takes the integral of the function over the values
    /// between its ends, for quality at large steps. Segments that begin or end in a brick or
    /// macro-cell the function makes invisible are classified as the point sample they start
    /// from (the same with skipping on or off).
    pub preintegrated: bool,
    /// A brick that fails its checks (a damaged payload, a read error) is drawn as missing — from
    /// a coarser ancestor, or not at all — and reported in [`FrameStats::bricks_damaged`] and
    /// [`FrameStats::damage`], instead of failing the frame. For viewers, which show the error
    /// and go on; `render` keeps it off, so that a damaged store is an error there.
    pub damaged_as_missing: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            mode: Mode::Dvr,
            shading: Some(Shading::default()),
            level: 0,
            tolerance: 0.0,
            step: 0.5,
            ert: 0.002,
            background: [0.0; 3],
            ess: true,
            iso: 0.0,
            tf2d: None,
            preintegrated: false,
            damaged_as_missing: false,
        }
    }
}

/// A rendered frame: straight RGB over the background (in [0, 1]) and the volume's opacity, row
/// by row from the top.
#[derive(Clone, Debug, Default, PartialEq)]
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

/// What a frame cost, what it drew and how far it may be from the reference.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameStats {
    /// Samples taken over all rays.
    pub samples: u64,
    /// Rays that met the volume's box.
    pub rays_in_volume: u64,
    /// Lattice samples not taken: in bricks left out by empty-space skipping, outside the view,
    /// or with nothing resident to draw.
    pub samples_skipped: u64,
    /// Lattice samples not taken because a coarser brick's longer step stands for them (DVR
    /// takes every `2^(l − level)`-th lattice sample in a brick of level `l`).
    pub samples_merged: u64,
    /// Bricks in the frame's cut (each covers its part of the volume at its level).
    pub bricks_in_cut: u64,
    /// Bricks of the cut that are drawn.
    pub bricks_used: u64,
    /// Bricks of the cut left out because they cannot show anything (empty-space skipping).
    pub bricks_skipped: u64,
    /// Bricks of the cut outside the view.
    pub bricks_culled: u64,
    /// Drawn bricks not resident: drawn from a coarser ancestor, or not at all.
    pub bricks_missing: u64,
    /// Bricks that failed their checks this frame and were drawn as missing
    /// ([`RenderOptions::damaged_as_missing`]); they never arrive, so a frame whose only missing
    /// bricks are damaged is not progressive.
    pub bricks_damaged: u64,
    /// The first damaged brick's error.
    pub damage: Option<String>,
    /// Bricks decoded for this frame.
    pub bricks_decoded: u64,
    /// Stored (compressed) bytes of the bricks decoded for this frame.
    pub bytes_read: u64,
    /// Bytes of the bricks this frame draws (its working set).
    pub working_set_bytes: u64,
    /// Cache lookups that found their brick resident, over all lookups, during this frame.
    pub cache_hit_rate: f64,
    /// Drawn bricks per level (index = level).
    pub bricks_per_level: Vec<u64>,
    /// The estimate of the frame's RMS colour error against the finest level, in [0, 1], finite
    /// in every mode (see the module documentation: first order for DVR, a bound for the
    /// projections and isosurfaces; 0 only where every brick drawn is exact).
    pub error_estimate: f32,
    /// The largest ray's estimate.
    pub error_estimate_max: f32,
    /// The per-channel bound of early ray termination (its ε).
    pub ert_bound: f32,
    /// Something drawn was not resident: a later frame will be finer.
    pub progressive: bool,
    /// The cut was kept coarser than the tolerance asks to fit the cache.
    pub budget_limited: bool,
    /// Seconds choosing the cut, loading bricks, and casting rays.
    pub seconds_plan: f64,
    /// See `seconds_plan`.
    pub seconds_load: f64,
    /// See `seconds_plan`.
    pub seconds_render: f64,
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
    /// The frame was cancelled (a newer one was asked for).
    #[error("render: the frame was cancelled")]
    Cancelled,
}

/// How long a [`Renderer`] frame waits for the bricks it requests.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wait {
    /// Draw what was resident when the frame began.
    Nothing,
    /// Wait for the coarsest level's bricks over what is drawn, so no part of the volume is
    /// missing, then draw the finest of what was resident and those.
    Coarse,
    /// Wait until every brick of the cut is resident: a complete frame.
    Complete,
}

impl RenderOptions {
    /// Checks the options against `store` before any work: a positive finite step, ε in
    /// [0, 1), a finite tolerance ≥ 0, a finite isovalue for [`Mode::Iso`], a level the store has.
    pub fn check(&self, store: &Store) -> Result<(), RenderError> {
        let opts = self;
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
        if !(opts.tolerance >= 0.0 && opts.tolerance.is_finite()) {
            return Err(RenderError::Invalid(format!(
                "level-of-detail tolerance {} px: must be a finite number of pixels ≥ 0 (0 draws the \
             finest level)",
                opts.tolerance
            )));
        }
        if opts.mode == Mode::Iso && !opts.iso.is_finite() {
            return Err(RenderError::Invalid(format!(
                "isovalue {}: must be a finite number",
                opts.iso
            )));
        }
        store.level(opts.level)?;
        Ok(())
    }
}

/// A frame's cancellation: shared between whoever asks for frames (a viewer's UI thread) and the
/// renderer drawing one, which stops at its next check (between tiles) with
/// [`RenderError::Cancelled`].
#[derive(Clone, Debug, Default)]
pub struct Cancel(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Cancel {
    /// A token not cancelled.
    pub fn new() -> Cancel {
        Cancel::default()
    }

    /// Cancels the frames that hold this token.
    pub fn cancel(&self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }

    /// Whether it was cancelled.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// `Err(Cancelled)` once cancelled.
    pub fn check(&self) -> Result<(), RenderError> {
        if self.is_cancelled() {
            Err(RenderError::Cancelled)
        } else {
            Ok(())
        }
    }
}
