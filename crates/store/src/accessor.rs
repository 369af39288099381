//! `Accessor`: a per-thread cursor for sampling one level across bricks, remembering its last brick
//! (the OpenVDB ValueAccessor idea), so runs of samples inside a brick take no lock.

use std::marker::PhantomData;
use std::sync::Arc;

use brickvol_volume::Scalar;

use crate::brick::Brick;
use crate::error::{Result, StoreError};
use crate::kernel::{interp, lerp, non_finite};
use crate::layout::BrickKey;
use crate::store::Store;

const MEMO: usize = 8;

/// Samples level `level` of a store of voxel type `T` in that level's voxel coordinates (voxel
/// centres at integers), clamped to `[0, dims − 1]` on every axis: edge values extend outward.
///
/// Results equal those computed on the unbricked level bit for bit: positions are clamped in level
/// coordinates, the corners are `floor(p)` and `floor(p) + 1` (the same voxel at the last one), the
/// weights `p − floor(p)` in f32, and the interpolation is [`crate::lerp`] along x, then y, then z.
/// Every corner comes from a payload that holds it: the current brick's, or for a cell that
/// straddles two bricks without an apron, each corner's own brick. A sample whose value is not
/// finite follows the kernel's rule (`kernel.rs`: the f64 interpolation of finite corners, else
/// the nearest corner: ±Inf and NaN voxels are nearest-neighbour cubes).
pub struct Accessor<'s, T> {
    store: &'s Store,
    level: u32,
    dims: [usize; 3],
    top: [f64; 3],
    brick: usize,
    edge: usize,
    /// The last brick used, with the level-coordinate box `[lo, hi]` of its payload voxels.
    cur: Option<Arc<Brick>>,
    /// Recently used bricks, direct-mapped by brick coordinate: samples that alternate between a
    /// few bricks (gradients across a face, marching-cubes neighbours, random points in a small
    /// region) find them here without the shared cache's lock. Holds at most `MEMO` bricks.
    memo: [Option<Arc<Brick>>; MEMO],
    lo: [i64; 3],
    hi: [i64; 3],
    _t: PhantomData<T>,
}

impl<'s, T: Scalar> Accessor<'s, T> {
    /// An accessor of `level`; fails when the level does not exist or `T` is not the store's type.
    pub fn new(store: &'s Store, level: usize) -> Result<Self> {
        if T::TYPE != store.scalar() {
            return Err(StoreError::WrongType {
                store: store.scalar(),
                requested: T::TYPE,
            });
        }
        let dims = store.level(level)?.dims;
        let layout = store.layout();
        Ok(Accessor {
            store,
            level: level as u32,
            dims,
            top: dims.map(|d| (d - 1) as f64),
            brick: layout.brick(),
            edge: layout.payload_edge(),
            cur: None,
            memo: Default::default(),
            lo: [0; 3],
            hi: [-1; 3],
            _t: PhantomData,
        })
    }

    /// Voxels of the level along x, y, z.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Makes the brick whose core holds level voxel `v` (inside the level) current.
    #[cold]
    fn load(&mut self, v: [i64; 3]) -> Result<()> {
        let c = v.map(|x| (x as usize / self.brick) as u32);
        let key = BrickKey::new(self.level, c);
        let slot = (c[0].wrapping_mul(0x9e37_79b1)
            ^ c[1].wrapping_mul(0x85eb_ca77)
            ^ c[2].wrapping_mul(0xc2b2_ae3d)) as usize
            % MEMO;
        let b = match &self.memo[slot] {
            Some(b) if b.key() == key => b.clone(),
            _ => {
                let b = self.store.brick(key)?;
                self.memo[slot] = Some(b.clone());
                b
            }
        };
        let o = b.place().origin;
        self.lo = o;
        self.hi = o.map(|x| x + self.edge as i64 - 1);
        self.cur = Some(b);
        Ok(())
    }

    #[inline]
    fn holds(&self, v: [i64; 3]) -> bool {
        (0..3).all(|a| self.lo[a] <= v[a] && v[a] <= self.hi[a])
    }

    /// Voxel `(i, j, k)`, indices clamped into the level.
    pub fn voxel(&mut self, ijk: [i64; 3]) -> Result<T> {
        let v: [i64; 3] = std::array::from_fn(|a| ijk[a].clamp(0, self.dims[a] as i64 - 1));
        if !self.holds(v) {
            self.load(v)?;
        }
        let view = self.view();
        let l: [usize; 3] = std::array::from_fn(|a| (v[a] - self.lo[a]) as usize);
        Ok(view.voxel(l))
    }

    #[inline]
    fn view(&self) -> crate::BrickView<'_, T> {
        self.cur
            .as_ref()
            .expect("a brick is current")
            .view::<T>()
            .expect("type checked at construction")
    }

    /// Trilinear sample at `p` (level voxel coordinates).
    #[inline]
    pub fn sample(&mut self, p: [f64; 3]) -> Result<f32> {
        let mut i0 = [0i64; 3];
        let mut i1 = [0i64; 3];
        let mut t = [0f32; 3];
        for a in 0..3 {
            // max/min (not clamp) so that NaN becomes 0.
            let c = p[a].max(0.0).min(self.top[a]);
            let f = c as i64;
            i0[a] = f;
            i1[a] = if (f as f64) < self.top[a] { f + 1 } else { f };
            t[a] = (c - f as f64) as f32;
        }
        if !(self.holds(i0) && self.holds(i1)) {
            self.load(i0)?;
            if !self.holds(i1) {
                return self.sample_corners(i0, i1, t);
            }
        }
        let view = self.view();
        let Some(s) = view.voxels() else {
            return Ok(view.uniform_value().expect("uniform").to_f32());
        };
        let e = self.edge;
        let l: [usize; 3] = std::array::from_fn(|a| (i0[a] - self.lo[a]) as usize);
        let step = [
            (i1[0] - i0[0]) as usize,
            (i1[1] - i0[1]) as usize * e,
            (i1[2] - i0[2]) as usize * e * e,
        ];
        Ok(interp(s, (l[2] * e + l[1]) * e + l[0], step, t))
    }

    /// A cell whose corners lie in different payloads (apron 0): each corner from its own brick.
    #[cold]
    fn sample_corners(&mut self, i0: [i64; 3], i1: [i64; 3], t: [f32; 3]) -> Result<f32> {
        let mut v = [0f32; 8];
        for (n, out) in v.iter_mut().enumerate() {
            let c = std::array::from_fn(|a| if n >> a & 1 == 0 { i0[a] } else { i1[a] });
            *out = self.voxel(c)?.to_f32();
        }
        let c00 = lerp(v[0], v[1], t[0]);
        let c10 = lerp(v[2], v[3], t[0]);
        let c01 = lerp(v[4], v[5], t[0]);
        let c11 = lerp(v[6], v[7], t[0]);
        let r = lerp(lerp(c00, c10, t[1]), lerp(c01, c11, t[1]), t[2]);
        // The kernel's rule for results that are not finite (`crate::kernel`).
        Ok(if r.is_finite() { r } else { non_finite(&v, t) })
    }

    /// Central-difference gradient of the trilinear field at `p`, per voxel of this level:
    /// `(s(p + e_a) − s(p − e_a)) / 2` with the clamped sampling of [`Accessor::sample`]. Divide by
    /// the level's spacing ([`crate::Layout::level_grid`]) for world units.
    pub fn gradient(&mut self, p: [f64; 3]) -> Result<[f32; 3]> {
        let mut g = [0f32; 3];
        for (a, ga) in g.iter_mut().enumerate() {
            let (mut lo, mut hi) = (p, p);
            lo[a] -= 1.0;
            hi[a] += 1.0;
            *ga = (self.sample(hi)? - self.sample(lo)?) * 0.5;
        }
        Ok(g)
    }
}
