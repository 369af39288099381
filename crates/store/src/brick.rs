//! Decoded bricks ([`Brick`], shared through the cache) and the typed views kernels work on
//! ([`BrickView`]).
//!
//! A view is a payload slice of `(B + 2A)³` voxels (x fastest) with its place in the level: the
//! level voxel coordinate of payload voxel (0, 0, 0) ([`BrickView::origin`]) and the payload-local
//! box of the brick's core. Sampling takes payload-local coordinates (`p_level − origin`), in f32,
//! and never fails: positions outside the payload are clamped into it.

use brickvol_volume::{Scalar, ScalarType};

use crate::buf::AlignedBuf;
use crate::kernel;
use crate::layout::{BrickKey, Layout};

/// The voxels of a decoded brick.
#[derive(Debug)]
pub(crate) enum BrickData {
    /// Every voxel has this value (no payload stored). An f32 holds every u8/u16/i16 value exactly
    /// and, for f32 stores, the voxel's exact bits (signalling NaNs included).
    Uniform(f32),
    Voxels(AlignedBuf),
}

/// Where a brick sits: its key, payload edge, payload origin and core box (payload-local).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BrickPlace {
    /// The brick.
    pub key: BrickKey,
    /// Voxels per payload edge, `B + 2A`.
    pub edge: usize,
    /// Level voxel coordinate of payload voxel (0, 0, 0): `B·c − A` per axis.
    pub origin: [i64; 3],
    /// Payload-local box `[core_lo, core_hi)` of the core (shorter than `B` at the level's far
    /// border).
    pub core_lo: [usize; 3],
    /// See `core_lo`.
    pub core_hi: [usize; 3],
    /// Payload-local upper bound (exclusive) of the lower corners of the cells this brick owns:
    /// lower corner in the core, upper corner in the payload and inside the level.
    pub cells_hi: [usize; 3],
}

impl BrickPlace {
    /// The place of `key` in `layout`; `None` when the brick does not exist.
    pub fn new(layout: &Layout, key: BrickKey) -> Option<BrickPlace> {
        let dims = layout.level(key.level as usize)?.dims;
        if !layout.contains(key) {
            return None;
        }
        let (edge, a) = (layout.payload_edge(), layout.apron());
        let origin = layout.payload_origin(key);
        let core = layout.core(key);
        let core_lo = [a; 3];
        let core_hi: [usize; 3] = std::array::from_fn(|i| a + core.hi[i] - core.lo[i]);
        let cells_hi = std::array::from_fn(|i| {
            // Lower corners up to dims − 2 (level), edge − 2 (payload) and the core's end; a
            // one-voxel axis has the one degenerate cell at 0.
            let level_last = (dims[i].max(2) - 2) as i64 - origin[i];
            let hi = core_hi[i].min(edge - 1) as i64;
            (level_last + 1).clamp(core_lo[i] as i64, hi) as usize
        });
        Some(BrickPlace {
            key,
            edge,
            origin,
            core_lo,
            core_hi,
            cells_hi,
        })
    }
}

/// A decoded brick, shared through the cache as `Arc<Brick>`: an evicted brick stays valid for
/// whoever still holds it.
#[derive(Debug)]
pub struct Brick {
    place: BrickPlace,
    scalar: ScalarType,
    data: BrickData,
    /// Computed on first use and kept with the brick.
    macro_cells: std::sync::OnceLock<MacroCells>,
}

/// Voxels per edge of a macro-cell.
pub const MACRO_CELL: usize = 8;

/// The value ranges of a brick's macro-cells: cell `c` along an axis holds the payload-local
/// voxels `[8c, 8c + 8]` (both ends, so every trilinear sample at a local coordinate in
/// `[8c, 8c + 8)` has its 8 corners inside), clamped to the payload. NaN voxels are left out
/// (a NaN corner makes a sample NaN, which every user treats as empty); a cell of only NaN has
/// `min > max`. Empty-space skipping inside a decoded brick (a ray crosses a cell whose range
/// cannot show anything without sampling it) and active-cell culling inside a brick use them.
#[derive(Clone, Debug, PartialEq)]
pub struct MacroCells {
    /// Cells per axis.
    pub cells: [usize; 3],
    /// Per cell (x fastest), the smallest value.
    pub min: Vec<f32>,
    /// Per cell, the largest value.
    pub max: Vec<f32>,
}

impl MacroCells {
    /// The cell holding payload-local point `p` (clamped into the payload).
    #[inline]
    pub fn cell_of(&self, p: [f32; 3]) -> [usize; 3] {
        std::array::from_fn(|a| ((p[a].max(0.0) as usize) / MACRO_CELL).min(self.cells[a] - 1))
    }

    /// The dense index of cell `c`.
    #[inline]
    pub fn index(&self, c: [usize; 3]) -> usize {
        (c[2] * self.cells[1] + c[1]) * self.cells[0] + c[0]
    }

    fn of<T: Scalar>(view: &BrickView<'_, T>) -> MacroCells {
        let e = view.edge();
        let n = (e.saturating_sub(1)).div_ceil(MACRO_CELL).max(1);
        let cells = [n; 3];
        let count = n * n * n;
        if let Some(v) = view.uniform_value() {
            let v = v.to_f32();
            let (lo, hi) = if v.is_nan() {
                (f32::INFINITY, f32::NEG_INFINITY)
            } else {
                (v, v)
            };
            return MacroCells {
                cells,
                min: vec![lo; count],
                max: vec![hi; count],
            };
        }
        let s = view.voxels().expect("not uniform");
        let (mut min, mut max) = (vec![f32::INFINITY; count], vec![f32::NEG_INFINITY; count]);
        // Per row, the range of each cell's x span, then folded into the cells of (y, z).
        let mut row_lo = vec![f32::INFINITY; n];
        let mut row_hi = vec![f32::NEG_INFINITY; n];
        for k in 0..e {
            for j in 0..e {
                let row = &s[(k * e + j) * e..(k * e + j + 1) * e];
                for c in 0..n {
                    let (a, b) = (c * MACRO_CELL, (c * MACRO_CELL + MACRO_CELL).min(e - 1));
                    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                    if T::TYPE == brickvol_volume::ScalarType::F32 {
                        for v in &row[a..=b] {
                            let v = v.to_f32();
                            // NaN fails both comparisons and is left out.
                            if v < lo {
                                lo = v;
                            }
                            if v > hi {
                                hi = v;
                            }
                        }
                    } else {
                        // Integers have no NaN: branch-free min and max.
                        for v in &row[a..=b] {
                            let v = v.to_f32();
                            lo = lo.min(v);
                            hi = hi.max(v);
                        }
                    }
                    row_lo[c] = lo;
                    row_hi[c] = hi;
                }
                // Row j belongs to cell j/8, and to the cell below when it is that cell's top.
                let cells_of = |i: usize| {
                    let c = (i / MACRO_CELL).min(n - 1);
                    let below = (i.is_multiple_of(MACRO_CELL) && i > 0).then(|| i / MACRO_CELL - 1);
                    std::iter::once(c).chain(below)
                };
                for cz in cells_of(k) {
                    for cy in cells_of(j) {
                        let base = (cz * n + cy) * n;
                        for c in 0..n {
                            let m = &mut min[base + c];
                            if row_lo[c] < *m {
                                *m = row_lo[c];
                            }
                            let m = &mut max[base + c];
                            if row_hi[c] > *m {
                                *m = row_hi[c];
                            }
                        }
                    }
                }
            }
        }
        MacroCells { cells, min, max }
    }
}

impl Brick {
    pub(crate) fn new(place: BrickPlace, scalar: ScalarType, data: BrickData) -> Brick {
        Brick {
            place,
            scalar,
            data,
            macro_cells: std::sync::OnceLock::new(),
        }
    }

    /// The ranges of this brick's macro-cells, computed from its voxels on the first call and
    /// kept with it.
    pub fn macro_cells(&self) -> &MacroCells {
        self.macro_cells.get_or_init(|| {
            brickvol_volume::with_scalar!(self.scalar, T => {
                MacroCells::of(&self.view::<T>().expect("the brick's own type"))
            })
        })
    }

    /// The brick's key.
    pub fn key(&self) -> BrickKey {
        self.place.key
    }

    /// Where the brick sits in its level.
    pub fn place(&self) -> &BrickPlace {
        &self.place
    }

    /// The store's voxel type.
    pub fn scalar(&self) -> ScalarType {
        self.scalar
    }

    /// Bytes this brick keeps resident (what the cache budget counts).
    pub fn resident_bytes(&self) -> usize {
        match &self.data {
            BrickData::Uniform(_) => Self::UNIFORM_BYTES,
            BrickData::Voxels(_) => Self::payload_resident_bytes(self.place.edge, self.scalar),
        }
    }

    /// What a uniform brick keeps resident.
    pub const UNIFORM_BYTES: usize = 64;

    /// What a brick with a payload of edge `edge` keeps resident: its voxels, and its macro-cell
    /// ranges (two f32 a cell, counted from the start so the budget does not move when they are
    /// computed).
    pub fn payload_resident_bytes(edge: usize, scalar: ScalarType) -> usize {
        let cells = (edge.saturating_sub(1)).div_ceil(MACRO_CELL).max(1).pow(3);
        edge.pow(3) * scalar.size() + 64 + 8 * cells
    }

    /// The value of a uniform brick (no payload stored), as stored: integers exactly, f32 bits
    /// as they are.
    pub fn uniform_value(&self) -> Option<f32> {
        match self.data {
            BrickData::Uniform(v) => Some(v),
            BrickData::Voxels(_) => None,
        }
    }

    /// The decoded payload bytes (native order, x fastest); `None` for a uniform brick.
    pub fn payload_bytes(&self) -> Option<&[u8]> {
        match &self.data {
            BrickData::Uniform(_) => None,
            BrickData::Voxels(b) => Some(b.bytes()),
        }
    }

    /// The typed view of this brick; `None` when `T` is not the store's type.
    #[inline]
    pub fn view<T: Scalar>(&self) -> Option<BrickView<'_, T>> {
        if T::TYPE != self.scalar {
            return None;
        }
        let voxels = match &self.data {
            BrickData::Uniform(v) => Voxels::Uniform(uniform_voxel::<T>(*v)),
            BrickData::Voxels(b) => Voxels::Slice(b.cast()),
        };
        Some(BrickView {
            voxels,
            place: self.place,
            top: (self.place.edge - 1) as f32,
        })
    }
}

/// The voxel of a uniform brick in the store's type: the f32 bits themselves for f32 stores, the
/// (exactly representable) integer otherwise.
pub(crate) fn uniform_voxel<T: Scalar>(v: f32) -> T {
    if T::TYPE == ScalarType::F32 {
        bytemuck::cast_slice::<f32, T>(std::slice::from_ref(&v))[0]
    } else {
        T::from_f64(v as f64)
    }
}

#[derive(Clone, Copy, Debug)]
enum Voxels<'a, T> {
    Uniform(T),
    Slice(&'a [T]),
}

/// A typed, borrowed view of one brick's payload for kernels: ray casting, marching cubes, scans.
///
/// Coordinates are payload-local (level coordinate − [`BrickView::origin`]); every method is
/// infallible and clamps positions into the payload. Within the payload, samples equal those of the
/// unbricked level (the apron holds the neighbours' voxels, and clamped copies of the edge at the
/// level's border).
#[derive(Clone, Copy, Debug)]
pub struct BrickView<'a, T> {
    voxels: Voxels<'a, T>,
    place: BrickPlace,
    /// `edge − 1` as f32, the clamp of [`BrickView::sample`].
    top: f32,
}

impl<'a, T: Scalar> BrickView<'a, T> {
    /// A view of `voxels` (a caller-owned payload, e.g. filled by
    /// [`crate::Store::decode_into`]) placed at `place`. Panics when the length is not `edge³`.
    pub fn new(voxels: &'a [T], place: BrickPlace) -> Self {
        assert_eq!(
            voxels.len(),
            place.edge.pow(3),
            "a payload holds edge³ voxels"
        );
        BrickView {
            voxels: Voxels::Slice(voxels),
            top: (place.edge - 1) as f32,
            place,
        }
    }

    /// A view of a uniform brick of value `v`.
    pub fn uniform(v: T, place: BrickPlace) -> Self {
        BrickView {
            voxels: Voxels::Uniform(v),
            top: (place.edge - 1) as f32,
            place,
        }
    }

    /// Where the brick sits.
    pub fn place(&self) -> &BrickPlace {
        &self.place
    }

    /// Voxels per payload edge.
    pub fn edge(&self) -> usize {
        self.place.edge
    }

    /// Level voxel coordinate of payload voxel (0, 0, 0).
    pub fn origin(&self) -> [i64; 3] {
        self.place.origin
    }

    /// The payload voxels (x fastest), or `None` for a uniform brick.
    pub fn voxels(&self) -> Option<&'a [T]> {
        match self.voxels {
            Voxels::Slice(s) => Some(s),
            Voxels::Uniform(_) => None,
        }
    }

    /// The value of a uniform brick.
    pub fn uniform_value(&self) -> Option<T> {
        match self.voxels {
            Voxels::Uniform(v) => Some(v),
            Voxels::Slice(_) => None,
        }
    }

    /// Payload voxel `(i, j, k)`, clamped into the payload.
    #[inline]
    pub fn voxel(&self, ijk: [usize; 3]) -> T {
        match self.voxels {
            Voxels::Uniform(v) => v,
            Voxels::Slice(s) => {
                let e = self.place.edge;
                let [i, j, k] = ijk.map(|v| v.min(e - 1));
                s[(k * e + j) * e + i]
            }
        }
    }

    /// Row `(j, k)` of the payload along x (`edge` voxels); `None` for a uniform brick.
    pub fn row(&self, j: usize, k: usize) -> Option<&'a [T]> {
        let e = self.place.edge;
        self.voxels()
            .map(|s| &s[(k * e + j) * e..(k * e + j + 1) * e])
    }

    /// Trilinear sample at payload-local `p`, clamped into `[0, edge − 1]` per axis (NaN → 0).
    ///
    /// The 8 corners are `floor(p)` and `floor(p) + 1` (the same index at the last voxel), and the
    /// value is `lerp_z(lerp_y(lerp_x(..)))` with [`crate::lerp`] in f32, the interpolation of
    /// [`crate::Accessor::sample`] too.
    #[inline]
    pub fn sample(&self, p: [f32; 3]) -> f32 {
        match self.voxels {
            Voxels::Uniform(v) => v.to_f32(),
            Voxels::Slice(s) => kernel::sample(s, self.place.edge, self.top, p),
        }
    }

    /// [`BrickView::sample`] at every point of `ps`, into `out`, bit for bit the same values; 8-
    /// and 16-bit voxels four points per SSE2 instruction (a ray caster's steps along a ray, or a
    /// packet of rays). Panics when the lengths differ.
    #[inline]
    pub fn sample_many(&self, ps: &[[f32; 3]], out: &mut [f32]) {
        match self.voxels {
            Voxels::Uniform(v) => {
                assert_eq!(ps.len(), out.len(), "one output per point");
                out.fill(v.to_f32());
            }
            Voxels::Slice(s) => kernel::sample_many(s, self.place.edge, self.top, ps, out),
        }
    }

    /// Central-difference gradient of the trilinear field at payload-local `p`, per voxel of this
    /// level: `(s(p + e_a) − s(p − e_a)) / 2` with the clamped [`BrickView::sample`]. Exact (equal
    /// to the unbricked gradient) where `p ± 1` lies in the payload; clamped beyond.
    #[inline]
    pub fn gradient(&self, p: [f32; 3]) -> [f32; 3] {
        std::array::from_fn(|a| {
            let (mut lo, mut hi) = (p, p);
            lo[a] -= 1.0;
            hi[a] += 1.0;
            (self.sample(hi) - self.sample(lo)) * 0.5
        })
    }

    /// The 8 corner values of the cell with payload-local lower corner `ijk` (clamped into the
    /// payload), as f32, in bit order: corner `n` is at `ijk + (n & 1, n >> 1 & 1, n >> 2 & 1)`.
    #[inline]
    pub fn cell(&self, ijk: [usize; 3]) -> [f32; 8] {
        match self.voxels {
            Voxels::Uniform(v) => [v.to_f32(); 8],
            Voxels::Slice(s) => {
                let e = self.place.edge;
                let c = ijk.map(|v| v.min(e - 1));
                let step: [usize; 3] =
                    std::array::from_fn(|a| if c[a] + 1 < e { [1, e, e * e][a] } else { 0 });
                let base = (c[2] * e + c[1]) * e + c[0];
                std::array::from_fn(|n| {
                    let o = if n & 1 != 0 { step[0] } else { 0 }
                        + if n & 2 != 0 { step[1] } else { 0 }
                        + if n & 4 != 0 { step[2] } else { 0 };
                    s[base + o].to_f32()
                })
            }
        }
    }

    /// The payload-local box `[lo, hi)` of the lower corners of the cells this brick owns: lower
    /// corner in the core, all 8 corners in the payload and in the level. Over all bricks of a
    /// level these cells are disjoint; with apron ≥ 1 they cover every cell of the level. With
    /// apron 0 the cells that straddle a brick face (lower corner at the core's last voxel) are not
    /// in any one payload; kernels take them through [`crate::Accessor`].
    pub fn owned_cells(&self) -> ([usize; 3], [usize; 3]) {
        (self.place.core_lo, self.place.cells_hi)
    }

    /// Calls `f(lower corner in level coordinates, corner values)` for every owned cell (see
    /// [`BrickView::owned_cells`]), x fastest.
    pub fn for_each_cell(&self, mut f: impl FnMut([i64; 3], [f32; 8])) {
        let (lo, hi) = self.owned_cells();
        let o = self.place.origin;
        for k in lo[2]..hi[2] {
            for j in lo[1]..hi[1] {
                for i in lo[0]..hi[0] {
                    f(
                        [i as i64 + o[0], j as i64 + o[1], k as i64 + o[2]],
                        self.cell([i, j, k]),
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every macro-cell's range is the min and max over its voxels `[8c, 8c + 8]` (clamped),
    /// NaN left out, an all-NaN cell empty; every trilinear sample in a cell lies in its range.
    #[test]
    fn macro_cells_hold_the_range_of_every_sample_inside() {
        for edge in [2usize, 9, 10, 17, 66] {
            let n = edge * edge * edge;
            let mut seed = edge as u64;
            let vals: Vec<f32> = (0..n)
                .map(|i| {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    if i % 97 == 5 {
                        f32::NAN
                    } else {
                        (seed >> 40) as f32 / 1000.0
                    }
                })
                .collect();
            let place = BrickPlace {
                key: BrickKey::new(0, [0; 3]),
                edge,
                origin: [0; 3],
                core_lo: [0; 3],
                core_hi: [edge; 3],
                cells_hi: [edge - 1; 3],
            };
            let view = BrickView::new(&vals, place);
            let m = MacroCells::of(&view);
            let nc = (edge - 1).div_ceil(MACRO_CELL).max(1);
            assert_eq!(m.cells, [nc; 3]);
            for cz in 0..nc {
                for cy in 0..nc {
                    for cx in 0..nc {
                        let c = [cx, cy, cz];
                        let span = |a: usize| {
                            c[a] * MACRO_CELL..=(c[a] * MACRO_CELL + MACRO_CELL).min(edge - 1)
                        };
                        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                        for k in span(2) {
                            for j in span(1) {
                                for i in span(0) {
                                    let v = vals[(k * edge + j) * edge + i];
                                    if !v.is_nan() {
                                        lo = lo.min(v);
                                        hi = hi.max(v);
                                    }
                                }
                            }
                        }
                        let at = m.index(c);
                        assert_eq!((m.min[at], m.max[at]), (lo, hi), "edge {edge} cell {c:?}");
                    }
                }
            }
            for _ in 0..2000 {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                let p: [f32; 3] = std::array::from_fn(|a| {
                    ((seed >> (10 + 15 * a)) & 0x7fff) as f32 / 32768.0 * (edge - 1) as f32
                });
                let v = view.sample(p);
                let at = m.index(m.cell_of(p));
                assert!(
                    v.is_nan() || (m.min[at] <= v && v <= m.max[at]),
                    "{p:?} {v}"
                );
            }
        }
    }
}
