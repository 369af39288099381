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
}

impl Brick {
    pub(crate) fn new(place: BrickPlace, scalar: ScalarType, data: BrickData) -> Brick {
        Brick {
            place,
            scalar,
            data,
        }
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
            BrickData::Uniform(_) => 64,
            BrickData::Voxels(b) => b.len() + 64,
        }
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
