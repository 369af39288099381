//! Multiplanar reformatting (MPR): a plane through one level of a store, sampled on a pixel grid.
//!
//! A [`Plane`] is a point and a normal in **world units** (the grid's spacing and origin: a
//! normal of `(1, 0, 1)` is 45° in millimetres, whatever the voxels' shape). [`SliceFrame::new`]
//! lays a pixel grid on it and [`slice`] samples the store there.
//!
//! **In-plane axes.** Columns run along `u`, rows along `v` (row 0 at the top of an image is the
//! lowest `v`). Both come from world axes, so that a plane's image does not spin as its normal
//! tilts: let `k` be the normal's dominant axis (largest `|n_k|`; ties go to z, then y), and
//! `(a_u, a_v)` the world axes `(y, z)`, `(x, z)`, `(x, y)` for `k` = x, y, z. Then `u` is `a_u`
//! projected into the plane and normalised, and `v` is `a_v` projected into the plane, made
//! orthogonal to `u` (Gram–Schmidt) and normalised. For an axis-aligned normal this is exactly the
//! axis-slice convention (x-slice: u = y, v = z; y-slice: u = x, v = z; z-slice: u = x, v = y);
//! neither projection can vanish (`|n_k| ≥ 1/√3`); `u`, `v` change continuously with the normal
//! except where its dominant axis changes; and a plane and its flipped normal give the same image
//! ([`SliceFrame::normal`] is the normal with its dominant component made positive). `(u, v, n)`
//! is right-handed for x- and z-dominant normals and left-handed for y-dominant ones, the price of
//! showing z up the rows of coronal slices as the axis slices always have.
//!
//! **Oriented stores.** For a store that knows its orientation ([`SliceOptions::orientation`]) the
//! in-plane axes are anatomical, as radiologists read slices and as `render` shows the patient:
//! for a normal mostly along the patient's long axis (axial) `u` runs to the patient's left and `v`
//! to the back (the right on the image's left, the front up); mostly front–back (coronal) `u` to
//! the left and `v` to the feet (the head up); mostly left–right (sagittal) `u` to the back and
//! `v` to the feet (the front on the left, the head up). The same projection and Gram–Schmidt
//! steps follow, from those signed world axes. `brickvol slice` and the viewer pass the store's
//! orientation, LPS when it has none, so their slices match the 3D views (z up the rows of a
//! coronal or sagittal slice of an unoriented store); `None` keeps the world-axis rule above, which
//! `brickvol contour` uses so that its coordinates are the layer's own.
//!
//! **Extent and pixels.** The image is the bounding rectangle, in `(u, v)`, of the plane's
//! intersection with the level's voxel-centre box (from voxel `0` to voxel `dims − 1` of that
//! level, in world units); pixel `(0, 0)` is its `(u_min, v_min)` corner and pixels are
//! [`SliceOptions::pixel`] apart (by default the level's smallest voxel spacing along both axes,
//! so pixels are square and no voxel is skipped). Pixels of the rectangle outside the box are NaN
//! (no value; drawn as the background, black). The number of pixels is checked before anything
//! is allocated: at most [`crate::MAX_PIXELS`].
//!
//! **Values** are the level's trilinear interpolant ([`brickvol_store::Accessor`]), in level
//! voxel coordinates computed from each pixel's own indices (never accumulated). A coordinate
//! within 10⁻⁶ voxel of an integer is taken as that integer, and a pixel on a voxel centre reads
//! that voxel (not a trilinear blend with weight 0, which a NaN neighbour would poison): an
//! axis-aligned plane through a voxel layer, with pixels one voxel apart, gives exactly the
//! voxel values. Finite voxels always give finite samples, even neighbours near ±3.4e38 of
//! opposite signs whose f32 difference overflows: the store's kernel blends those in f64 (its
//! rule for samples that are not finite), so isolines across such a boundary exist, as on an
//! axis slice.
//!
//! **Out of core.** Only the bricks the samples touch are decoded (the accessor loads them on
//! first use through the store's cache): an axis slice decodes one layer of bricks.
//! [`Slice::bricks_decoded`] reports how many.
//!
//! Window/level, colormaps and drawing isolines over the image are in the `colormap` part:
//! [`Window`], [`Colormap`], [`Slice::to_grey8`], [`Slice::to_rgb8`], [`draw_polyline`].

use brickvol_store::{Accessor, Layout, Store, StoreError};
use brickvol_volume::{Direction, Orientation, Scalar, ScalarType};
use rayon::prelude::*;

use crate::{IsolineError, MAX_PIXELS, Polyline};

mod colormap;

pub use colormap::{BACKGROUND, Colormap, Window, draw_polyline};

/// A plane in world units: the points `x` with `normal · (x − point) = 0`. The normal need not be
/// of unit length; [`SliceFrame::new`] checks both.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Plane {
    /// A point of the plane (world units).
    pub point: [f64; 3],
    /// The normal (world units; any non-zero length).
    pub normal: [f64; 3],
}

/// How a plane is sampled.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SliceOptions {
    /// The level sampled (0 = finest).
    pub level: usize,
    /// World units between pixel centres along `u` and `v`; `None`: the level's smallest voxel
    /// spacing along both (square pixels). An axis slice with one pixel per voxel passes the
    /// level's spacing along its two axes ([`SliceFrame::voxel_pixels`]).
    pub pixel: Option<[f64; 2]>,
    /// The store's orientation ([`brickvol_store::Store::orientation`]): with one, the in-plane
    /// axes are anatomical (see the module documentation); `None`, the world-axis rule.
    pub orientation: Option<Orientation>,
}

/// What is wrong with a slice request: what, where, and what would be accepted.
#[derive(Debug, thiserror::Error)]
pub enum SliceError {
    /// The normal is zero, NaN or infinite.
    #[error(
        "slice: the plane normal ({}) is not a direction; give three finite numbers, not all zero (e.g. 0,0,1 for an axial plane)",
        show(.0)
    )]
    BadNormal([f64; 3]),
    /// The point is NaN or infinite.
    #[error("slice: the plane point ({}) is not finite; give three finite world coordinates", show(.0))]
    BadPoint([f64; 3]),
    /// The plane does not meet the level's voxel-centre box.
    #[error(
        "slice: the plane through ({}) with normal ({}) misses the volume: level {level}'s voxel centres span ({}) to ({}) in world units, and the plane passes {} world units from that box; choose a point inside it",
        show(.point), show(.normal), show(.lo), show(.hi), short(*.distance)
    )]
    Misses {
        /// The plane's point.
        point: [f64; 3],
        /// The plane's normal.
        normal: [f64; 3],
        /// The level sampled.
        level: usize,
        /// The low corner of the voxel-centre box.
        lo: [f64; 3],
        /// The high corner.
        hi: [f64; 3],
        /// How far the plane passes from the box.
        distance: f64,
    },
    /// The image would have too many pixels.
    #[error(
        "slice: the image would be {width}×{height} pixels, more than the {max} allowed; sample a coarser level or use larger pixels"
    )]
    TooLarge {
        /// Columns that would be needed.
        width: f64,
        /// Rows that would be needed.
        height: f64,
        /// The most pixels allowed, [`crate::MAX_PIXELS`].
        max: u64,
    },
    /// The pixel size is not positive and finite.
    #[error("slice: pixel size {0:?} must be two positive, finite world lengths")]
    BadPixel([f64; 2]),
    /// A window of zero, negative or non-finite width, or a non-finite centre.
    #[error(
        "slice: window centre {center}, width {width}: the centre must be finite and the width positive"
    )]
    BadWindow {
        /// The centre given.
        center: f64,
        /// The width given.
        width: f64,
    },
    /// The level does not exist.
    #[error("slice: level {level} does not exist; the store has levels 0..={}", .levels - 1)]
    NoSuchLevel {
        /// The level asked for.
        level: usize,
        /// How many levels the store has.
        levels: usize,
    },
    /// An axis slice's axis or index is out of range.
    #[error("slice: index {index} is outside 0..{len} along axis {axis} (0 = x, 1 = y, 2 = z)")]
    Index {
        /// The axis (0, 1, 2); 3 or more is no axis.
        axis: usize,
        /// The index asked for.
        index: usize,
        /// The level's voxels along the axis (0 for no axis).
        len: usize,
    },
    /// The store could not deliver a brick.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// `x,y,z` as the CLI takes them, each number short: its shortest representation, or at most six
/// decimals where that is long (a sum like `2.33875 + 399 · 4.6775` prints as `1868.66125`).
fn show(v: &[f64]) -> String {
    v.iter().map(|&c| short(c)).collect::<Vec<_>>().join(",")
}

fn short(c: f64) -> String {
    let exact = c.to_string();
    if exact.len() <= 12 || !(1e-3..1e12).contains(&c.abs()) {
        return exact;
    }
    let s = format!("{c:.6}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn axpy(a: f64, x: [f64; 3], y: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|k| a * x[k] + y[k])
}

fn normalized(v: [f64; 3]) -> [f64; 3] {
    let len = dot(v, v).sqrt();
    v.map(|c| c / len)
}

/// The in-plane axes `(a_u, a_v)`, each a world axis and its sign, for a normal whose dominant
/// axis is `k`: the world rule without an orientation, the anatomical one with.
fn plane_axes(k: usize, orientation: Option<Orientation>) -> ((usize, f64), (usize, f64)) {
    let Some(o) = orientation else {
        let (a, b) = match k {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        return ((a, 1.0), (b, 1.0));
    };
    let (du, dv) = match o.directions()[k].lps_axis().0 {
        // Sagittal: the front on the left, the head up.
        0 => (Direction::Posterior, Direction::Inferior),
        // Coronal: the patient's right on the left, the head up.
        1 => (Direction::Left, Direction::Inferior),
        // Axial, as radiologists read it: the right on the left, the front up.
        _ => (Direction::Left, Direction::Posterior),
    };
    let signed = |d: Direction| {
        let v = o.toward(d);
        let a = (0..3).find(|&a| v[a] != 0.0).unwrap_or(0);
        (a, v[a])
    };
    (signed(du), signed(dv))
}

impl Plane {
    /// The plane through `point` with `normal`.
    pub fn new(point: [f64; 3], normal: [f64; 3]) -> Plane {
        Plane { point, normal }
    }

    /// The plane of voxel layer `index` along `axis` (0, 1, 2) of `level`: through that layer's
    /// voxel centres, normal to the axis.
    pub fn axis(
        layout: &Layout,
        level: usize,
        axis: usize,
        index: usize,
    ) -> Result<Plane, SliceError> {
        let shape = layout.level(level).ok_or(SliceError::NoSuchLevel {
            level,
            levels: layout.level_count(),
        })?;
        let len = shape.dims.get(axis).copied().unwrap_or(0);
        if index >= len {
            return Err(SliceError::Index { axis, index, len });
        }
        let mut p = [0.0; 3];
        p[axis] = index as f64;
        let mut normal = [0.0; 3];
        normal[axis] = 1.0;
        Ok(Plane {
            point: layout.level_to_world(level, p),
            normal,
        })
    }

    /// The unit in-plane axes and the unit normal by the world-axis rule (see the module
    /// documentation), the normal's dominant component positive.
    pub fn basis(&self) -> Result<Basis, SliceError> {
        self.basis_in(None)
    }

    /// [`Plane::basis`] for a store of `orientation`: anatomical in-plane axes when it is known.
    pub fn basis_in(&self, orientation: Option<Orientation>) -> Result<Basis, SliceError> {
        let n = self.normal;
        let big = n.iter().fold(0.0f64, |m, c| m.max(c.abs()));
        if !(big > 0.0 && big.is_finite()) || n.iter().any(|c| c.is_nan()) {
            return Err(SliceError::BadNormal(n));
        }
        // Scaled first, so that tiny and huge normals normalise without underflow or overflow.
        let mut n = normalized(n.map(|c| c / big));
        let mut k = 2;
        for a in [1, 0] {
            if n[a].abs() > n[k].abs() {
                k = a;
            }
        }
        if n[k] < 0.0 {
            n = n.map(|c| -c);
        }
        let ((au, su), (av, sv)) = plane_axes(k, orientation);
        let e = |a: usize, s: f64| -> [f64; 3] {
            std::array::from_fn(|c| if c == a { s } else { 0.0 })
        };
        let u = normalized(axpy(-n[au] * su, n, e(au, su)));
        let v0 = axpy(-n[av] * sv, n, e(av, sv));
        let v = normalized(axpy(-dot(v0, u), u, v0));
        Ok(Basis { u, v, normal: n })
    }
}

/// A plane's orthonormal frame: in-plane axes `u` (columns) and `v` (rows), and the normal.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Basis {
    /// Unit direction of increasing columns.
    pub u: [f64; 3],
    /// Unit direction of increasing rows.
    pub v: [f64; 3],
    /// Unit normal, its dominant component positive.
    pub normal: [f64; 3],
}

/// The pixel grid of a slice: pixel `(x, y)` (column, row) samples the world point
/// `origin + x · pixel[0] · u + y · pixel[1] · v`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SliceFrame {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// The level sampled.
    pub level: usize,
    /// World position of pixel (0, 0).
    pub origin: [f64; 3],
    /// Unit direction of increasing columns (world).
    pub u: [f64; 3],
    /// Unit direction of increasing rows (world).
    pub v: [f64; 3],
    /// The plane's unit normal, dominant component positive.
    pub normal: [f64; 3],
    /// World units between pixel centres along `u` and `v`.
    pub pixel: [f64; 2],
}

impl SliceFrame {
    /// The frame of `plane` through `level` of a store of `layout`: validates the plane, the
    /// pixel size and the image size, and finds the plane's extent in the level's voxel-centre
    /// box (see the module documentation).
    pub fn new(
        layout: &Layout,
        plane: &Plane,
        opts: &SliceOptions,
    ) -> Result<SliceFrame, SliceError> {
        let level = opts.level;
        let grid = layout.level_grid(level).ok_or(SliceError::NoSuchLevel {
            level,
            levels: layout.level_count(),
        })?;
        let Basis { u, v, normal: n } = plane.basis_in(opts.orientation)?;
        if plane.point.iter().any(|c| !c.is_finite()) {
            return Err(SliceError::BadPoint(plane.point));
        }
        let smallest = grid.spacing.iter().copied().fold(f64::INFINITY, f64::min);
        let pixel = opts.pixel.unwrap_or([smallest; 2]);
        if !pixel.iter().all(|p| p.is_finite() && *p > 0.0) {
            return Err(SliceError::BadPixel(pixel));
        }
        let a = layout.level_to_world(level, [0.0; 3]);
        let b = layout.level_to_world(level, grid.dims.map(|d| (d - 1) as f64));
        let lo: [f64; 3] = std::array::from_fn(|k| a[k].min(b[k]));
        let hi: [f64; 3] = std::array::from_fn(|k| a[k].max(b[k]));
        let corner = |c: usize| -> [f64; 3] {
            std::array::from_fn(|k| if c >> k & 1 == 0 { lo[k] } else { hi[k] })
        };
        let dist = |p: [f64; 3]| dot(n, std::array::from_fn(|k| p[k] - plane.point[k]));
        let d: [f64; 8] = std::array::from_fn(|c| dist(corner(c)));
        // Distances within this of zero count as on the plane (rounding of the plane's point).
        let extent = dot(
            std::array::from_fn(|k| hi[k] - lo[k]),
            std::array::from_fn(|k| hi[k] - lo[k]),
        )
        .sqrt();
        let tol = 1e-9 * extent.max(smallest);
        let (dmin, dmax) = d
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        if dmin > tol || dmax < -tol {
            return Err(SliceError::Misses {
                point: plane.point,
                normal: plane.normal,
                level,
                lo,
                hi,
                distance: dmin.max(-dmax),
            });
        }
        // The intersection polygon's vertices: corners on the plane, and the crossings of the
        // box's edges (corners differing in one bit) whose ends lie on either side.
        let mut pts: Vec<[f64; 3]> = Vec::with_capacity(12);
        for c in 0..8 {
            if d[c].abs() <= tol {
                pts.push(corner(c));
            }
            for k in 0..3 {
                let c2 = c | 1 << k;
                if c2 != c && (d[c] > tol && d[c2] < -tol || d[c] < -tol && d[c2] > tol) {
                    let t = d[c] / (d[c] - d[c2]);
                    let (p, q) = (corner(c), corner(c2));
                    pts.push(std::array::from_fn(|j| p[j] + (q[j] - p[j]) * t));
                }
            }
        }
        // Coordinates in the plane relative to the box centre's projection onto it.
        let m: [f64; 3] = std::array::from_fn(|k| (lo[k] + hi[k]) / 2.0);
        let centre = axpy(-dist(m), n, m);
        let (mut umin, mut umax, mut vmin, mut vmax) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in &pts {
            let r: [f64; 3] = std::array::from_fn(|k| p[k] - centre[k]);
            let (pu, pv) = (dot(r, u), dot(r, v));
            umin = umin.min(pu);
            umax = umax.max(pu);
            vmin = vmin.min(pv);
            vmax = vmax.max(pv);
        }
        // One pixel per `pixel` of extent, plus the first; the slack absorbs rounding of an
        // extent that is a whole number of pixels.
        let count = |len: f64, p: f64| (len / p + 1e-6).floor() + 1.0;
        let (w, h) = (count(umax - umin, pixel[0]), count(vmax - vmin, pixel[1]));
        // NaN-proof: a count that is not a number does not fit either.
        let fits = w * h <= MAX_PIXELS as f64;
        if !fits {
            return Err(SliceError::TooLarge {
                width: w,
                height: h,
                max: MAX_PIXELS,
            });
        }
        Ok(SliceFrame {
            width: w as usize,
            height: h as usize,
            level,
            origin: axpy(vmin, v, axpy(umin, u, centre)),
            u,
            v,
            normal: n,
            pixel,
        })
    }

    /// World units per pixel along the two in-plane axes of an axis slice along `axis` (0, 1, 2)
    /// of `level` that put one pixel on each voxel: the level's spacing along those axes (which
    /// are anatomical for a store of known `orientation`).
    pub fn voxel_pixels(
        layout: &Layout,
        level: usize,
        axis: usize,
        orientation: Option<Orientation>,
    ) -> Option<[f64; 2]> {
        let g = layout.level_grid(level)?;
        let ((a, _), (b, _)) = plane_axes(axis.min(2), orientation);
        Some([g.spacing[a], g.spacing[b]])
    }

    /// World position of pixel coordinates `(x, y)` (column, row; integers at pixel centres).
    pub fn world(&self, x: f64, y: f64) -> [f64; 3] {
        axpy(
            y * self.pixel[1],
            self.v,
            axpy(x * self.pixel[0], self.u, self.origin),
        )
    }

    /// `width · height`.
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }
}

/// A sampled slice: values row by row (row 0 first), NaN outside the volume.
#[derive(Clone, Debug, PartialEq)]
pub struct Slice {
    /// Where each pixel lies.
    pub frame: SliceFrame,
    /// `frame.width · frame.height` values in data units, row-major.
    pub values: Vec<f32>,
    /// Bricks decoded through the store's cache while sampling (misses that decoded; other
    /// users of the same store at the same time are counted too).
    pub bricks_decoded: u64,
}

impl Slice {
    /// The value of pixel `(x, y)`.
    pub fn value(&self, x: usize, y: usize) -> f32 {
        self.values[y * self.frame.width + x]
    }

    /// The smallest and largest finite value, if any.
    pub fn finite_range(&self) -> Option<[f32; 2]> {
        self.values
            .iter()
            .filter(|v| v.is_finite())
            .fold(None, |r, &v| match r {
                None => Some([v, v]),
                Some([a, b]) => Some([a.min(v), b.max(v)]),
            })
    }

    /// The isolines of the slice at `iso` ([`crate::isolines`] of its values), in pixel
    /// coordinates; they end where the slice leaves the volume.
    pub fn isolines(&self, iso: f32) -> Result<Vec<Polyline>, IsolineError> {
        crate::isolines(&self.values, self.frame.width, self.frame.height, iso)
    }
}

/// Samples `plane` through `store` at `opts.level` (see the module documentation). Rows run in
/// parallel on the current rayon pool; the values do not depend on the number of threads.
pub fn slice(store: &Store, plane: &Plane, opts: &SliceOptions) -> Result<Slice, SliceError> {
    let frame = SliceFrame::new(store.layout(), plane, opts)?;
    let before = store.cache().stats();
    let values = match store.scalar() {
        ScalarType::U8 => sample::<u8>(store, &frame)?,
        ScalarType::U16 => sample::<u16>(store, &frame)?,
        ScalarType::I16 => sample::<i16>(store, &frame)?,
        ScalarType::F32 => sample::<f32>(store, &frame)?,
    };
    let after = store.cache().stats();
    let decodes = |s: brickvol_store::CacheStats| s.misses - s.shared_decodes;
    Ok(Slice {
        frame,
        values,
        bricks_decoded: decodes(after).saturating_sub(decodes(before)),
    })
}

/// Level coordinates within this of an integer are that integer.
const SNAP: f64 = 1e-6;

fn sample<T: Scalar>(store: &Store, frame: &SliceFrame) -> Result<Vec<f32>, StoreError> {
    let level = frame.level;
    // Fails early, in the store's words, for a wrong type.
    Accessor::<T>::new(store, level)?;
    let lay = store.layout();
    let dims = lay.level(level).expect("checked by the frame").dims;
    // Level coordinates are affine in the pixel's indices: q = q0 + x·qx + y·qy.
    let q0 = lay.world_to_level(level, frame.origin);
    let spacing = lay.level_grid(level).expect("checked by the frame").spacing;
    let qx: [f64; 3] = std::array::from_fn(|k| frame.u[k] * frame.pixel[0] / spacing[k]);
    let qy: [f64; 3] = std::array::from_fn(|k| frame.v[k] * frame.pixel[1] / spacing[k]);
    let mut values = vec![f32::NAN; frame.pixels()];
    values
        .par_chunks_mut(frame.width.max(1))
        .enumerate()
        .try_for_each(|(y, row)| -> Result<(), StoreError> {
            let mut acc = Accessor::<T>::new(store, level)?;
            let y = y as f64;
            for (x, out) in row.iter_mut().enumerate() {
                let x = x as f64;
                let q: [f64; 3] = std::array::from_fn(|k| q0[k] + x * qx[k] + y * qy[k]);
                *out = sample_at(&mut acc, q, dims)?;
            }
            Ok(())
        })?;
    Ok(values)
}

/// The value at level coordinate `q`: NaN outside the voxel-centre box, the voxel on a voxel
/// centre, the trilinear sample elsewhere.
#[inline]
fn sample_at<T: Scalar>(
    acc: &mut Accessor<'_, T>,
    mut q: [f64; 3],
    dims: [usize; 3],
) -> Result<f32, StoreError> {
    let mut on_voxel = true;
    for k in 0..3 {
        let top = (dims[k] - 1) as f64;
        if !(q[k] >= -SNAP && q[k] <= top + SNAP) {
            return Ok(f32::NAN);
        }
        let r = q[k].round();
        if (q[k] - r).abs() <= SNAP {
            q[k] = r;
        } else {
            on_voxel = false;
        }
        q[k] = q[k].clamp(0.0, top);
    }
    if on_voxel {
        Ok(acc.voxel(q.map(|c| c as i64))?.to_f32())
    } else {
        acc.sample(q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use brickvol_store::{BuildOptions, NoProgress, build};
    use brickvol_volume::{Grid, MemoryReader, Region};

    /// A store of `f(x, y, z)` (level-0 voxel indices) in bricks of 8 with apron 1.
    fn store_of<T: Scalar>(
        dir: &std::path::Path,
        name: &str,
        grid: Grid,
        f: impl Fn(usize, usize, usize) -> T,
    ) -> Store {
        let d = grid.dims;
        let values: Vec<T> = (0..d[0] * d[1] * d[2])
            .map(|i| f(i % d[0], i / d[0] % d[1], i / (d[0] * d[1])))
            .collect();
        let mut reader = MemoryReader::new(grid, &values);
        let out = dir.join(name);
        let opts = BuildOptions {
            brick: 8,
            ..Default::default()
        };
        build(&mut reader, &out, &opts, &NoProgress).unwrap();
        Store::open(&out).unwrap()
    }

    fn close(a: [f64; 3], b: [f64; 3], eps: f64) -> bool {
        (0..3).all(|k| (a[k] - b[k]).abs() <= eps)
    }

    #[test]
    fn axis_normals_follow_the_axis_slice_convention_and_any_normal_is_orthonormal() {
        let want = [
            ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
            ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ];
        for (n, u, v) in want {
            for s in [1.0, -3.0, 1e-300, 1e300] {
                let p = Plane::new([0.0; 3], n.map(|c| c * s));
                let Basis {
                    u: bu,
                    v: bv,
                    normal: bn,
                } = p.basis().unwrap();
                assert_eq!((bu, bv, bn), (u, v, n), "normal {n:?} × {s}");
            }
        }
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for _ in 0..2000 {
            let n = [rnd(), rnd(), rnd()];
            let Basis { u, v, normal: un } = Plane::new([0.0; 3], n).basis().unwrap();
            for (a, b, w) in [
                (u, u, 1.0),
                (v, v, 1.0),
                (un, un, 1.0),
                (u, v, 0.0),
                (u, un, 0.0),
                (v, un, 0.0),
            ] {
                assert!((dot(a, b) - w).abs() < 1e-12, "{n:?}");
            }
            // The flipped normal gives the same axes; u and v lean along their world axes.
            let flipped = Plane::new([0.0; 3], n.map(|c| -c)).basis().unwrap();
            assert_eq!(flipped, Basis { u, v, normal: un });
            let k = (0..3)
                .rev()
                .fold(2, |k, a| if un[a].abs() > un[k].abs() { a } else { k });
            let ((au, _), (av, _)) = plane_axes(k, None);
            assert!(u[au] > 0.5 && v[av] > 0.5, "{n:?}: {u:?} {v:?}");
            // Continuity: a small tilt moves the axes a little.
            let m = [n[0] + 1e-7, n[1] - 1e-7, n[2] + 1e-7];
            let Basis {
                u: mu,
                v: mv,
                normal: mn,
            } = Plane::new([0.0; 3], m).basis().unwrap();
            let km = (0..3)
                .rev()
                .fold(2, |k, a| if mn[a].abs() > mn[k].abs() { a } else { k });
            if km == k {
                assert!(close(mu, u, 1e-5) && close(mv, v, 1e-5), "{n:?}");
            }
        }
        for bad in [[0.0; 3], [f64::NAN, 0.0, 1.0], [f64::INFINITY, 0.0, 0.0]] {
            assert!(matches!(
                Plane::new([0.0; 3], bad).basis(),
                Err(SliceError::BadNormal(_))
            ));
        }
    }

    /// Axis planes through voxel layers, one pixel per voxel, reproduce `read_region` exactly —
    /// anisotropic spacing, an origin, coarser levels, NaN neighbours — and decode one layer of
    /// bricks only.
    #[test]
    fn axis_planes_give_the_voxels() {
        let dir = tempfile::tempdir().unwrap();
        let grid = Grid::new([21, 17, 26])
            .with_spacing([0.33, 0.5, 1.25])
            .with_origin([-100.25, 40.0, 1000.5]);
        let store = store_of::<f32>(dir.path(), "a.bvol", grid, |x, y, z| {
            if (x + 2 * y + 3 * z) % 11 == 0 {
                f32::NAN
            } else {
                (x * 7 + y * 13 + z * 29) as f32 * 0.25 - 40.0
            }
        });
        let lay = store.layout();
        for level in 0..lay.level_count() {
            let d = lay.level(level).unwrap().dims;
            for axis in 0..3 {
                for index in [0, d[axis] / 2, d[axis] - 1] {
                    let plane = Plane::axis(lay, level, axis, index).unwrap();
                    let opts = SliceOptions {
                        level,
                        pixel: SliceFrame::voxel_pixels(lay, level, axis, None),
                        orientation: None,
                    };
                    let s = slice(&store, &plane, &opts).unwrap();
                    let ((ua, _), (va, _)) = plane_axes(axis, None);
                    assert_eq!((s.frame.width, s.frame.height), (d[ua], d[va]));
                    let mut lo = [0; 3];
                    let mut hi = d;
                    lo[axis] = index;
                    hi[axis] = index + 1;
                    let want: Vec<f32> = store.read_region(level, Region::new(lo, hi)).unwrap();
                    let same = s
                        .values
                        .iter()
                        .zip(&want)
                        .all(|(a, b)| a.to_bits() == b.to_bits() || a.is_nan() && b.is_nan());
                    assert!(same, "level {level} axis {axis} index {index}");
                }
            }
        }
    }

    /// With an orientation, the axis slices' axes are anatomical (the right on the left, the head or
    /// the front up), and every pixel still reads the voxel at its world position.
    #[test]
    fn oriented_axis_slices_are_anatomical_and_read_their_voxels() {
        let dir = tempfile::tempdir().unwrap();
        let grid = Grid {
            dims: [5, 6, 7],
            spacing: [1.0, 0.5, 2.0],
            origin: [-3.0, 1.0, 10.0],
        };
        let store = store_of::<u16>(dir.path(), "o.bvol", grid, |x, y, z| {
            (x + 10 * y + 100 * z) as u16
        });
        let lay = store.layout();
        let all: Vec<u16> = store.read_region(0, Region::whole(grid.dims)).unwrap();
        for code in ["LPS", "LPI", "RAS", "ASL", "IRP"] {
            let o = Orientation::parse(code).unwrap();
            for axis in 0..3 {
                let opts = SliceOptions {
                    level: 0,
                    pixel: SliceFrame::voxel_pixels(lay, 0, axis, Some(o)),
                    orientation: Some(o),
                };
                let plane = Plane::axis(lay, 0, axis, 3).unwrap();
                let s = slice(&store, &plane, &opts).unwrap();
                let f = s.frame;
                // Which anatomical directions the image's right and down point to.
                let dir_of = |w: [f64; 3]| o.nearest(w).map(|(d, share)| (d, share == 1.0));
                let (right, down) = (dir_of(f.u).unwrap(), dir_of(f.v).unwrap());
                assert!(right.1 && down.1, "{code} axis {axis}: {:?} {:?}", f.u, f.v);
                let want = match o.directions()[axis].lps_axis().0 {
                    0 => (Direction::Posterior, Direction::Inferior),
                    1 => (Direction::Left, Direction::Inferior),
                    _ => (Direction::Left, Direction::Posterior),
                };
                assert_eq!((right.0, down.0), want, "{code} axis {axis}");
                for r in 0..f.height {
                    for c in 0..f.width {
                        let w: [f64; 3] = std::array::from_fn(|a| {
                            f.origin[a]
                                + c as f64 * f.pixel[0] * f.u[a]
                                + r as f64 * f.pixel[1] * f.v[a]
                        });
                        let i: [usize; 3] = std::array::from_fn(|a| {
                            ((w[a] - grid.origin[a]) / grid.spacing[a]).round() as usize
                        });
                        let voxel = all[i[0] + 5 * (i[1] + 6 * i[2])];
                        assert_eq!(s.values[c + f.width * r], f32::from(voxel), "{code} {axis}");
                    }
                }
            }
        }
    }

    #[test]
    fn an_axis_slice_decodes_only_the_bricks_it_crosses() {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of::<u16>(dir.path(), "b.bvol", Grid::new([32, 32, 32]), |x, y, z| {
            (x + 32 * y + 1024 * z) as u16
        });
        let lay = store.layout();
        // z = 12 lies in the cores of brick row z = 1 (voxels 8..16): 4 × 4 bricks of 64.
        let plane = Plane::axis(lay, 0, 2, 12).unwrap();
        let s = slice(&store, &plane, &SliceOptions::default()).unwrap();
        assert_eq!(s.bricks_decoded, 16);
        let resident: Vec<_> = lay
            .bricks(0)
            .filter(|k| store.cache().contains(k))
            .collect();
        assert_eq!(resident.len(), 16);
        assert!(resident.iter().all(|k| k.coord[2] == 1), "{resident:?}");
        // Sampling it again decodes nothing.
        assert_eq!(
            slice(&store, &plane, &SliceOptions::default())
                .unwrap()
                .bricks_decoded,
            0
        );
        // A plane between two layers reads both.
        let between = Plane::new([0.0, 0.0, 15.5], [0.0, 0.0, 1.0]);
        let s = slice(&store, &between, &SliceOptions::default()).unwrap();
        assert_eq!(s.value(3, 5), (3 + 32 * 5 + 1024 * 15) as f32 + 512.0);
    }

    /// An oblique plane through a field linear in world coordinates (which trilinear
    /// interpolation reproduces), with anisotropic spacing and an origin: every pixel inside the
    /// box has the analytic value at its world position, which lies on the plane; pixels outside
    /// are NaN; the box's corners span the frame.
    #[test]
    fn oblique_planes_sample_the_world_field() {
        let dir = tempfile::tempdir().unwrap();
        let grid = Grid::new([24, 20, 14])
            .with_spacing([0.5, 0.75, 2.0])
            .with_origin([10.0, -5.0, 3.0]);
        let field = |w: [f64; 3]| 2.0 * w[0] - 3.0 * w[1] + 0.5 * w[2];
        let store = store_of::<f32>(dir.path(), "c.bvol", grid, |x, y, z| {
            field(grid.world([x as f64, y as f64, z as f64])) as f32
        });
        let lay = store.layout();
        for (level, point, normal) in [
            (0, [16.0, 2.0, 15.0], [1.0, 0.5, 2.0]),
            (0, [13.0, 0.0, 10.0], [-0.3, 1.0, 0.2]),
            (1, [15.0, 1.5, 14.0], [1.0, 1.0, 1.0]),
            (0, [10.0, -5.0, 3.0], [1.0, 1.0, 1.0]), // through a corner: a single point
        ] {
            let plane = Plane::new(point, normal);
            let opts = SliceOptions {
                level,
                ..Default::default()
            };
            let s = slice(&store, &plane, &opts).unwrap();
            let f = s.frame;
            assert_eq!(f.pixel, [0.5 * (1 << level) as f64; 2]);
            let g = lay.level_grid(level).unwrap();
            let lo = g.origin;
            let hi: [f64; 3] =
                std::array::from_fn(|k| g.origin[k] + g.spacing[k] * (g.dims[k] - 1) as f64);
            let mut inside = 0;
            for y in 0..f.height {
                for x in 0..f.width {
                    let w = f.world(x as f64, y as f64);
                    let off = dot(f.normal, std::array::from_fn(|k| w[k] - point[k]));
                    assert!(off.abs() < 1e-9, "pixel ({x},{y}) is {off} off the plane");
                    let v = s.value(x, y);
                    // The sampler's snapping tolerance, 1e-6 voxel.
                    let tol = |k: usize| 1e-6 * g.spacing[k];
                    let within = (0..3).all(|k| w[k] >= lo[k] - tol(k) && w[k] <= hi[k] + tol(k));
                    if within {
                        inside += 1;
                        let want = field(w);
                        assert!(
                            (f64::from(v) - want).abs() < 1e-3 * (1.0 + want.abs()),
                            "({x},{y}) {v} vs {want}"
                        );
                    } else {
                        assert!(v.is_nan(), "({x},{y}) outside the box has {v}");
                    }
                }
            }
            assert!(inside > 0);
            // The rectangle is the bounding rectangle of the intersection, whose vertices are
            // found here independently: where each box edge (from a corner along one axis)
            // meets the plane.
            let (mut xs, mut ys) = (Vec::new(), Vec::new());
            for c in 0..8usize {
                let p0: [f64; 3] =
                    std::array::from_fn(|k| if c >> k & 1 == 0 { lo[k] } else { hi[k] });
                for k in 0..3 {
                    if c >> k & 1 == 1 || normal[k] == 0.0 {
                        continue;
                    }
                    let off = dot(normal, std::array::from_fn(|j| point[j] - p0[j])) / normal[k];
                    if (-1e-9..=hi[k] - lo[k] + 1e-9).contains(&off) {
                        let mut q = p0;
                        q[k] += off;
                        let r: [f64; 3] = std::array::from_fn(|j| q[j] - f.origin[j]);
                        xs.push(dot(r, f.u) / f.pixel[0]);
                        ys.push(dot(r, f.v) / f.pixel[1]);
                    }
                }
            }
            let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
            let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            assert!(min(&xs).abs() < 1e-6 && min(&ys).abs() < 1e-6, "{f:?}");
            let (w, h) = (f.width as f64, f.height as f64);
            assert!((w - 1.0 - 1e-6..w).contains(&max(&xs)), "{f:?} {xs:?}");
            assert!((h - 1.0 - 1e-6..h).contains(&max(&ys)), "{f:?} {ys:?}");
        }
    }

    /// With isotropic spacing, a plane given by point and normal on a voxel layer is the axis
    /// slice: same size, same values.
    #[test]
    fn plane_on_a_layer_equals_the_axis_slice() {
        let dir = tempfile::tempdir().unwrap();
        let grid = Grid::new([19, 14, 9]).with_origin([1.0, 2.0, 3.0]);
        let store = store_of::<u8>(dir.path(), "d.bvol", grid, |x, y, z| {
            (x * 3 + y * 5 + z * 7) as u8
        });
        let lay = store.layout();
        for level in 0..2 {
            for axis in 0..3 {
                let a = Plane::axis(lay, level, axis, 2).unwrap();
                let by_axis = slice(
                    &store,
                    &a,
                    &SliceOptions {
                        level,
                        pixel: SliceFrame::voxel_pixels(lay, level, axis, None),
                        orientation: None,
                    },
                )
                .unwrap();
                let mut n = [0.0; 3];
                n[axis] = -2.0;
                let b = Plane::new(a.point, n);
                let by_plane = slice(
                    &store,
                    &b,
                    &SliceOptions {
                        level,
                        ..Default::default()
                    },
                )
                .unwrap();
                assert_eq!(by_axis.values, by_plane.values, "level {level} axis {axis}");
                assert_eq!(by_axis.frame.width, by_plane.frame.width);
            }
        }
    }

    #[test]
    fn bad_requests_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of::<u8>(dir.path(), "e.bvol", Grid::new([10, 10, 10]), |x, _, _| {
            x as u8
        });
        let lay = store.layout();
        let o = SliceOptions::default();
        let err = |p: Plane, o: &SliceOptions| slice(&store, &p, o).unwrap_err();
        let e = err(Plane::new([5.0; 3], [0.0; 3]), &o);
        assert!(matches!(e, SliceError::BadNormal(_)), "{e}");
        assert!(e.to_string().contains("0,0,1"), "{e}");
        let e = err(Plane::new([f64::NAN, 0.0, 0.0], [0.0, 0.0, 1.0]), &o);
        assert!(matches!(e, SliceError::BadPoint(_)), "{e}");
        let e = err(Plane::new([0.0, 0.0, 9.5], [0.0, 0.0, 1.0]), &o);
        let SliceError::Misses { distance, .. } = e else {
            panic!("{e}")
        };
        assert!((distance - 0.5).abs() < 1e-12);
        let e = err(Plane::new([30.0, 30.0, 30.0], [1.0, 1.0, 1.0]), &o);
        assert!(
            e.to_string().contains("misses the volume")
                && e.to_string().contains("(0,0,0) to (9,9,9)"),
            "{e}"
        );
        assert_eq!(short(2.33875 + 399.0 * 4.6775), "1868.66125");
        assert_eq!(show(&[-0.5, 1e-9, 3.0]), "-0.5,0.000000001,3");
        // The far face itself is inside (closed box).
        assert!(slice(&store, &Plane::new([0.0, 0.0, 9.0], [0.0, 0.0, 1.0]), &o).is_ok());
        let tiny = SliceOptions {
            level: 0,
            pixel: Some([1e-4, 1e-4]),
            orientation: None,
        };
        let e = err(Plane::new([5.0; 3], [0.0, 0.0, 1.0]), &tiny);
        assert!(matches!(e, SliceError::TooLarge { .. }), "{e}");
        for p in [[0.0, 1.0], [f64::NAN, 1.0], [1.0, f64::INFINITY]] {
            let e = err(
                Plane::new([5.0; 3], [0.0, 0.0, 1.0]),
                &SliceOptions {
                    level: 0,
                    pixel: Some(p),
                    orientation: None,
                },
            );
            assert!(matches!(e, SliceError::BadPixel(_)), "{e}");
        }
        let e = err(
            Plane::new([5.0; 3], [0.0, 0.0, 1.0]),
            &SliceOptions {
                level: 9,
                ..Default::default()
            },
        );
        assert!(
            matches!(
                e,
                SliceError::NoSuchLevel {
                    level: 9,
                    levels: 2
                }
            ),
            "{e}"
        );
        assert!(matches!(
            Plane::axis(lay, 0, 2, 10),
            Err(SliceError::Index { len: 10, .. })
        ));
        assert!(matches!(
            Plane::axis(lay, 0, 3, 0),
            Err(SliceError::Index { len: 0, .. })
        ));
    }

    /// Halves of −3.4e38 and +3.4e38 (x < 8 and x ≥ 8): every oblique plane's pixels are finite
    /// and its isolines at 0 lie on the boundary, x = 7.5, as the axis slice's do. In f32 the
    /// blend across the boundary overflowed to +Inf (and to NaN at weight 0), and marching squares
    /// drew nothing through cells with such corners.
    #[test]
    fn oblique_planes_across_a_huge_boundary_have_its_isolines() {
        let dir = tempfile::tempdir().unwrap();
        let big = 3.4e38f32;
        let store = store_of::<f32>(dir.path(), "h.bvol", Grid::new([16, 16, 16]), |x, _, _| {
            if x < 8 { -big } else { big }
        });
        let on_boundary = |s: &Slice| {
            let lines = s.isolines(0.0).unwrap();
            assert!(!lines.is_empty(), "no isoline at 0 in {:?}", s.frame);
            for l in &lines {
                for p in &l.points {
                    let w = s.frame.world(f64::from(p[0]), f64::from(p[1]));
                    assert!(
                        (7.0..=8.0).contains(&w[0]),
                        "isoline point {w:?} off x = 7.5"
                    );
                }
            }
            lines.iter().map(Polyline::segments).sum::<usize>()
        };
        let axis = slice(
            &store,
            &Plane::axis(store.layout(), 0, 2, 8).unwrap(),
            &SliceOptions::default(),
        )
        .unwrap();
        assert!(on_boundary(&axis) > 0);
        for normal in [
            [0.0, 1.0, 1.0],
            [1.0, 2.0, 3.0],
            [0.3, 0.0, 1.0],
            [1.0, 1.0, 1.0],
        ] {
            let s = slice(
                &store,
                &Plane::new([7.3, 7.5, 7.5], normal),
                &SliceOptions::default(),
            )
            .unwrap();
            let mut inside = 0;
            for y in 0..s.frame.height {
                for x in 0..s.frame.width {
                    let w = s.frame.world(x as f64, y as f64);
                    let v = s.value(x, y);
                    if (0..3).all(|k| (-1e-6..=15.0 + 1e-6).contains(&w[k])) {
                        inside += 1;
                        assert!(v.is_finite() && v.abs() <= big, "{normal:?} ({x},{y}): {v}");
                        if w[0] <= 7.0 - 1e-6 {
                            assert_eq!(v, -big, "{normal:?} ({x},{y}) at x = {}", w[0]);
                        } else if w[0] >= 8.0 + 1e-6 {
                            assert_eq!(v, big, "{normal:?} ({x},{y}) at x = {}", w[0]);
                        }
                    }
                }
            }
            assert!(inside > 0);
            assert!(on_boundary(&s) > 0, "{normal:?}");
        }
    }

    /// A one-voxel-thick volume and a 1×1×1 volume: the flat box is still sliced.
    #[test]
    fn flat_and_single_voxel_volumes() {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of::<u8>(dir.path(), "f.bvol", Grid::new([6, 5, 1]), |x, y, _| {
            (x + 10 * y) as u8
        });
        let s = slice(
            &store,
            &Plane::new([0.0; 3], [0.0, 0.0, 1.0]),
            &SliceOptions::default(),
        )
        .unwrap();
        assert_eq!((s.frame.width, s.frame.height), (6, 5));
        assert_eq!(s.value(4, 3), 34.0);
        // An oblique plane meets the flat box along a line: one row.
        let s = slice(
            &store,
            &Plane::new([2.0, 2.0, 0.0], [0.0, 1.0, 1.0]),
            &SliceOptions::default(),
        )
        .unwrap();
        assert_eq!(s.frame.height, 1);
        assert_eq!(s.frame.width, 6);
        assert_eq!(s.value(5, 0), 25.0);
        let one = store_of::<u8>(dir.path(), "g.bvol", Grid::new([1, 1, 1]), |_, _, _| 42);
        let s = slice(
            &one,
            &Plane::new([0.0; 3], [1.0, 2.0, 3.0]),
            &SliceOptions::default(),
        )
        .unwrap();
        assert_eq!(s.values, [42.0]);
    }
}
