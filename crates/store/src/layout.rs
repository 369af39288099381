//! Level geometry: the one owner of level, brick and apron arithmetic.
//!
//! Three coordinate spaces meet here:
//! - **level-l voxel coordinates**: voxel centres of level `l` at integers `0..dims_l`;
//! - **level-0 voxel coordinates**: level-l voxel `i` covers level-0 voxels `2^l·i .. 2^l·(i+1)` and
//!   sits at their centre, `2^l·i + (2^l − 1)/2` (the box filter's centre of mass for a full block;
//!   a truncated block at an odd border keeps the same formula, so the transform is affine);
//! - **world coordinates**: `origin + spacing · p0` for a level-0 coordinate `p0` (voxel centres, as
//!   [`brickvol_volume::Grid::world`]).
//!
//! A brick `(l, x, y, z)` has its *core* `[B·c, B·(c+1)) ∩ [0, dims_l)` per axis and its *payload*
//! the core widened by the apron `A` on every side, `B·c − A .. B·(c+1) + A`: always `(B + 2A)³`
//! voxels in the file, where positions outside the level repeat the nearest edge voxel (clamped).
//! Payload voxel `(0, 0, 0)` is level voxel [`Layout::payload_origin`] (negative at the low border).
//! The octree is implicit: the parent of `(l, c)` is `(l + 1, c / 2)`.

use brickvol_volume::{Grid, Region};
use serde::Serialize;

/// A brick's identity: level and brick coordinate in that level's brick grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct BrickKey {
    /// The level, 0 = finest.
    pub level: u32,
    /// Brick coordinates in the level's brick grid.
    pub coord: [u32; 3],
}

impl BrickKey {
    /// The brick at `coord` of `level`.
    pub fn new(level: u32, coord: [u32; 3]) -> Self {
        BrickKey { level, coord }
    }

    /// The brick one level coarser whose core covers this one's (it exists when level + 1 does:
    /// see [`Layout::parent`]).
    pub fn parent(&self) -> BrickKey {
        BrickKey::new(self.level + 1, self.coord.map(|c| c / 2))
    }
}

impl std::fmt::Display for BrickKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [x, y, z] = self.coord;
        write!(f, "level {} brick ({x},{y},{z})", self.level)
    }
}

/// Voxel and brick counts of one level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LevelShape {
    /// Voxels along x, y, z: `ceil(dims_{l−1} / 2)`.
    pub dims: [usize; 3],
    /// Bricks along x, y, z: `ceil(dims / B)`.
    pub bricks: [usize; 3],
}

impl LevelShape {
    /// Number of bricks of the level.
    pub fn brick_count(&self) -> usize {
        self.bricks.iter().product()
    }

    /// Position of brick `coord` in the level's dense table (x fastest), if it exists.
    pub fn dense_index(&self, coord: [u32; 3]) -> Option<usize> {
        let c = coord.map(|v| v as usize);
        (0..3)
            .all(|a| c[a] < self.bricks[a])
            .then(|| (c[2] * self.bricks[1] + c[1]) * self.bricks[0] + c[0])
    }

    /// Brick coordinate of dense index `i` (inverse of [`LevelShape::dense_index`]).
    pub fn coord_of(&self, i: usize) -> [u32; 3] {
        let [bx, by, _] = self.bricks;
        [
            (i % bx) as u32,
            (i / bx % by) as u32,
            (i / (bx * by)) as u32,
        ]
    }
}

/// Level dims and brick grids, from the finest level down to the first that fits one brick (or
/// `max_levels` levels).
pub fn level_shapes(dims: [usize; 3], brick: usize, max_levels: Option<usize>) -> Vec<LevelShape> {
    let mut out = Vec::new();
    let mut d = dims;
    loop {
        let bricks = d.map(|v| v.div_ceil(brick.max(1)));
        out.push(LevelShape { dims: d, bricks });
        if bricks == [1, 1, 1] || max_levels.is_some_and(|m| out.len() >= m) {
            break;
        }
        d = d.map(|v| v.div_ceil(2));
    }
    out
}

/// The geometry of a store: the level-0 grid, brick edge `B`, apron `A` and the level shapes.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    grid: Grid,
    brick: usize,
    apron: usize,
    levels: Vec<LevelShape>,
}

impl Layout {
    /// The layout of `grid` (level 0) in bricks of `brick` voxels with `apron`, down to one brick
    /// or `max_levels` levels. The caller validates `brick` and `apron` (see
    /// [`crate::format::check_brick_layout`]).
    pub fn new(grid: Grid, brick: usize, apron: usize, max_levels: Option<usize>) -> Layout {
        Layout {
            grid,
            brick,
            apron,
            levels: level_shapes(grid.dims, brick, max_levels),
        }
    }

    /// The level-0 grid (dims, spacing, origin).
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// Brick edge `B` in voxels.
    pub fn brick(&self) -> usize {
        self.brick
    }

    /// Apron `A`: voxels of the neighbours on every side of a payload.
    pub fn apron(&self) -> usize {
        self.apron
    }

    /// Voxels per payload edge, `B + 2A`.
    pub fn payload_edge(&self) -> usize {
        payload_edge(self.brick, self.apron)
    }

    /// Voxels of one payload, `(B + 2A)³`.
    pub fn payload_voxels(&self) -> usize {
        self.payload_edge().pow(3)
    }

    /// Number of levels.
    pub fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// All level shapes, finest first.
    pub fn levels(&self) -> &[LevelShape] {
        &self.levels
    }

    /// Level `l`'s shape, if it exists.
    pub fn level(&self, l: usize) -> Option<&LevelShape> {
        self.levels.get(l)
    }

    /// Whether the brick exists in this layout.
    pub fn contains(&self, key: BrickKey) -> bool {
        self.level(key.level as usize)
            .is_some_and(|s| s.dense_index(key.coord).is_some())
    }

    /// `2^l`: level-0 voxels per level-l voxel along each axis.
    pub fn scale(l: usize) -> f64 {
        (l as f64).exp2()
    }

    /// A level-l voxel coordinate as a level-0 voxel coordinate: `2^l·p + (2^l − 1)/2`.
    pub fn level_to_level0(l: usize, p: [f64; 3]) -> [f64; 3] {
        let s = Self::scale(l);
        p.map(|v| v * s + (s - 1.0) * 0.5)
    }

    /// A level-0 voxel coordinate as a level-l voxel coordinate (inverse of
    /// [`Layout::level_to_level0`]).
    pub fn level0_to_level(l: usize, p: [f64; 3]) -> [f64; 3] {
        let s = Self::scale(l);
        p.map(|v| (v - (s - 1.0) * 0.5) / s)
    }

    /// World position of a level-0 voxel coordinate.
    pub fn level0_to_world(&self, p: [f64; 3]) -> [f64; 3] {
        self.grid.world(p)
    }

    /// Level-0 voxel coordinate of a world position.
    pub fn world_to_level0(&self, w: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|a| (w[a] - self.grid.origin[a]) / self.grid.spacing[a])
    }

    /// World position of a level-l voxel coordinate.
    pub fn level_to_world(&self, l: usize, p: [f64; 3]) -> [f64; 3] {
        self.level0_to_world(Self::level_to_level0(l, p))
    }

    /// Level-l voxel coordinate of a world position.
    pub fn world_to_level(&self, l: usize, w: [f64; 3]) -> [f64; 3] {
        Self::level0_to_level(l, self.world_to_level0(w))
    }

    /// The grid of level `l` in world units: its dims, `spacing · 2^l`, and the world position of
    /// its voxel (0, 0, 0). `None` when the level does not exist.
    pub fn level_grid(&self, l: usize) -> Option<Grid> {
        let shape = self.level(l)?;
        let s = Self::scale(l);
        Some(Grid {
            dims: shape.dims,
            spacing: self.grid.spacing.map(|v| v * s),
            origin: self.level_to_world(l, [0.0; 3]),
        })
    }

    /// The world grid of `region` of level `l` (what an extracted sub-volume holds).
    pub fn region_grid(&self, l: usize, region: Region) -> Option<Grid> {
        let g = self.level_grid(l)?;
        let lo = region.lo.map(|v| v as f64);
        Some(Grid {
            dims: region.dims(),
            spacing: g.spacing,
            origin: self.level_to_world(l, lo),
        })
    }

    /// The brick whose core holds level-l voxel `v`, if the voxel is inside the level.
    pub fn brick_of(&self, l: usize, v: [usize; 3]) -> Option<BrickKey> {
        let shape = self.level(l)?;
        (0..3)
            .all(|a| v[a] < shape.dims[a])
            .then(|| BrickKey::new(l as u32, v.map(|x| (x / self.brick) as u32)))
    }

    /// The brick whose core holds the level-l point `p` (level voxel coordinates, clamped into the
    /// level; NaN counts as 0): where a sample at `p` starts.
    pub fn brick_at(&self, l: usize, p: [f64; 3]) -> Option<BrickKey> {
        let dims = self.level(l)?.dims;
        let v: [usize; 3] =
            std::array::from_fn(|a| p[a].max(0.0).min((dims[a] - 1) as f64) as usize);
        self.brick_of(l, v)
    }

    /// The level voxels a brick's core covers (its share of a partition of the level).
    pub fn core(&self, key: BrickKey) -> Region {
        let d = self.dims_of(key);
        let b = self.brick;
        Region::new(
            std::array::from_fn(|a| (key.coord[a] as usize * b).min(d[a])),
            std::array::from_fn(|a| ((key.coord[a] as usize + 1) * b).min(d[a])),
        )
    }

    /// The level voxels a brick's payload holds: the core widened by the apron, clamped to the level.
    pub fn payload(&self, key: BrickKey) -> Region {
        let d = self.dims_of(key);
        let r: [(usize, usize); 3] = std::array::from_fn(|a| {
            payload_range(key.coord[a] as usize, self.brick, self.apron, d[a])
        });
        Region::new(r.map(|v| v.0), r.map(|v| v.1))
    }

    /// The level voxel coordinate of payload voxel (0, 0, 0): `B·c − A` (negative at the low border,
    /// where the payload repeats the edge voxel).
    pub fn payload_origin(&self, key: BrickKey) -> [i64; 3] {
        key.coord
            .map(|c| c as i64 * self.brick as i64 - self.apron as i64)
    }

    /// Level-0 voxels under a level-l region.
    pub fn footprint(&self, l: usize, region: Region) -> Region {
        let d0 = self.grid.dims;
        Region::new(
            std::array::from_fn(|a| (region.lo[a] << l).min(d0[a])),
            std::array::from_fn(|a| (region.hi[a] << l).min(d0[a])),
        )
    }

    /// The parent brick one level coarser, if that level exists.
    pub fn parent(&self, key: BrickKey) -> Option<BrickKey> {
        let p = key.parent();
        self.contains(p).then_some(p)
    }

    /// The (up to 8) bricks one level finer whose cores partition this brick's core; empty at
    /// level 0.
    pub fn children(&self, key: BrickKey) -> impl Iterator<Item = BrickKey> + '_ {
        let finer = key.level.checked_sub(1);
        (0..8u32).filter_map(move |n| {
            let l = finer?;
            let c = std::array::from_fn(|a| 2 * key.coord[a] + (n >> a & 1));
            let k = BrickKey::new(l, c);
            self.contains(k).then_some(k)
        })
    }

    /// The brick of the same level `step` bricks away (a face, edge or corner neighbour for a
    /// step of [`Layout::NEIGHBOURS`]), if it exists.
    pub fn neighbor(&self, key: BrickKey, step: [i32; 3]) -> Option<BrickKey> {
        let mut c = key.coord;
        for a in 0..3 {
            c[a] = c[a].checked_add_signed(step[a])?;
        }
        let k = BrickKey::new(key.level, c);
        self.contains(k).then_some(k)
    }

    /// The steps to the 26 bricks that touch a brick by a face, an edge or a corner (z slowest,
    /// x fastest, each from −1 to 1).
    pub const NEIGHBOURS: [[i32; 3]; 26] = {
        let mut t = [[0i32; 3]; 26];
        let (mut n, mut i) = (0, 0);
        while i < 27 {
            let d = [i % 3 - 1, i / 3 % 3 - 1, i / 9 - 1];
            if !(d[0] == 0 && d[1] == 0 && d[2] == 0) {
                t[n] = d;
                n += 1;
            }
            i += 1;
        }
        t
    };

    /// The brick of `level` whose core covers this one's (the brick itself at its own level), if
    /// the brick and the level exist.
    pub fn ancestor(&self, key: BrickKey, level: usize) -> Option<BrickKey> {
        let up = (level as u32).checked_sub(key.level)?;
        let a = BrickKey::new(
            level as u32,
            key.coord.map(|c| c.checked_shr(up).unwrap_or(0)),
        );
        (self.contains(key) && self.contains(a)).then_some(a)
    }

    /// The level-0 box `[lo, hi]` a brick's samples can come from: its core's level-0 footprint
    /// grown by one of its voxels (a sample between its first voxel and the previous brick's last
    /// still reads it), within the volume's voxel-centre box `[0, dims − 1]`.
    pub fn sample_box(&self, key: BrickKey) -> ([f64; 3], [f64; 3]) {
        let core = self.core(key);
        let s = Self::scale(key.level as usize);
        let top = self.grid.dims.map(|d| d.saturating_sub(1) as f64);
        let lo = std::array::from_fn(|a| (core.lo[a] as f64 * s - 0.5 - s).clamp(0.0, top[a]));
        let hi = std::array::from_fn(|a| (core.hi[a] as f64 * s - 0.5 + s).clamp(0.0, top[a]));
        (lo, hi)
    }

    /// The level-0 box `[lo, hi]` a brick spans on the vertex-nested lattice of its level (the
    /// level-0 points at multiples of `2^l`, as mixed-level isosurfaces polygonise it): from its
    /// core's first level-0 voxel to the next brick's first, or the volume's last voxel.
    pub fn lattice_box(&self, key: BrickKey) -> ([i64; 3], [i64; 3]) {
        let extent = (self.brick as i64) << key.level;
        let d0 = self.grid.dims;
        let lo: [i64; 3] = std::array::from_fn(|a| i64::from(key.coord[a]) * extent);
        let hi = std::array::from_fn(|a| (lo[a] + extent).min(d0[a] as i64 - 1));
        (lo, hi)
    }

    /// The world distance from world point `w` to the level-0 box `[lo, hi]` (0 inside): the gap
    /// along each axis in level-0 voxels, times the spacing ([`box_distance`]).
    pub fn distance(&self, w: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> f64 {
        box_distance(self.world_to_level0(w), lo, hi, self.grid.spacing)
    }

    /// Every brick of level `l` in dense order (x fastest); empty when the level does not exist.
    pub fn bricks(&self, l: usize) -> impl Iterator<Item = BrickKey> + '_ {
        let shape = self.level(l).copied();
        let n = shape.map_or(0, |s| s.brick_count());
        (0..n).map(move |i| BrickKey::new(l as u32, shape.expect("level exists").coord_of(i)))
    }

    /// Level-0 voxels under level-l voxel `j` along `axis` (`2^l`, fewer at the far border).
    pub(crate) fn footprint_count(&self, l: usize, axis: usize, j: usize) -> usize {
        footprint_len(l, j, self.grid.dims[axis])
    }

    fn dims_of(&self, key: BrickKey) -> [usize; 3] {
        self.level(key.level as usize).map_or([0; 3], |s| s.dims)
    }
}

/// A float that distances to boxes are measured in: `f64` for the layout's geometry, `f32` for a
/// renderer's camera (which must keep its own rounding: a split order depends on it).
pub trait Real:
    Copy
    + PartialOrd
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
{
    /// 0.
    const ZERO: Self;
    /// The square root.
    fn sqrt(self) -> Self;
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    fn sqrt(self) -> f32 {
        f32::sqrt(self)
    }
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    fn sqrt(self) -> f64 {
        f64::sqrt(self)
    }
}

/// The distance from `p` to the box `[lo, hi]` (0 inside): each axis's gap times its `scale`
/// (1 where the box is in the point's units), summed in x, y, z order. A NaN gap counts as 0.
pub fn box_distance<R: Real>(p: [R; 3], lo: [R; 3], hi: [R; 3], scale: [R; 3]) -> R {
    let larger = |a: R, b: R| if a > b { a } else { b };
    let mut d2 = R::ZERO;
    for a in 0..3 {
        let d = larger(larger(lo[a] - p[a], p[a] - hi[a]), R::ZERO) * scale[a];
        d2 = d2 + d * d;
    }
    d2.sqrt()
}

/// Interleaves the low 21 bits of x, y, z (x in bit 0): the order of records inside a level.
pub fn morton3(c: [u32; 3]) -> u64 {
    fn spread(v: u32) -> u64 {
        let mut x = (v as u64) & 0x1f_ffff;
        x = (x | x << 32) & 0x1f00000000ffff;
        x = (x | x << 16) & 0x1f0000ff0000ff;
        x = (x | x << 8) & 0x100f00f00f00f00f;
        x = (x | x << 4) & 0x10c30c30c30c30c3;
        x = (x | x << 2) & 0x1249249249249249;
        x
    }
    spread(c[0]) | spread(c[1]) << 1 | spread(c[2]) << 2
}

/// Level-0 voxels under level-l voxel `j` of an axis of `d0` level-0 voxels: `2^l`, fewer at the
/// far border.
pub(crate) fn footprint_len(l: usize, j: usize, d0: usize) -> usize {
    (d0 - (j << l).min(d0)).min(1 << l)
}

/// Voxels per payload edge, `B + 2A`.
pub(crate) fn payload_edge(brick: usize, apron: usize) -> usize {
    brick + 2 * apron
}

/// Payload range `[b·B − A, (b+1)·B + A) ∩ [0, d)` along one axis (the build streams axis by axis).
pub(crate) fn payload_range(b: usize, brick: usize, apron: usize, d: usize) -> (usize, usize) {
    (
        (b * brick).saturating_sub(apron).min(d),
        ((b + 1) * brick + apron).min(d),
    )
}

/// Cells (by lower corner) along one axis that brick `b`'s error bound covers: those of its
/// payload, and always those of its core, so with apron 0 also the cell that reaches into the next
/// brick. A one-voxel axis has one degenerate cell.
pub(crate) fn cell_range(b: usize, brick: usize, apron: usize, d: usize) -> (usize, usize) {
    let (lo, hi) = payload_range(b, brick, apron, d);
    let n = d.max(2) - 1;
    let hi = hi
        .saturating_sub(1)
        .max(((b + 1) * brick).min(d.saturating_sub(1)));
    (lo.min(n - 1), hi.max(lo + 1).min(n))
}

/// Brick rows (along one axis, `rows` of them) whose payload range contains voxel `z`: at most
/// three, since `A ≤ B/2`.
pub(crate) fn rows_containing(
    z: usize,
    brick: usize,
    apron: usize,
    rows: usize,
) -> impl Iterator<Item = usize> {
    let lo = (z / brick).saturating_sub(1);
    let hi = (z / brick + 1).min(rows.saturating_sub(1));
    (lo..=hi).filter(move |&r| r * brick <= z + apron && z < (r + 1) * brick + apron)
}

/// The slices `[first, end)` along one axis that a streaming build keeps for brick row `r`: its
/// payload and the upper corners of its cells (cells are folded in with their upper corner, so
/// with apron 0 the row waits for the first slice of the next row), and the slice below the
/// payload, which the pair passes of the next slice read.
pub(crate) fn row_slices(r: usize, brick: usize, apron: usize, d: usize) -> (usize, usize) {
    let (p0, p1) = payload_range(r, brick, apron, d);
    let (_, c1) = cell_range(r, brick, apron, d);
    (p0.saturating_sub(1), p1.max(c1 + 1).min(d))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streaming_rows_match_payload_and_cell_ranges() {
        for (brick, apron) in [(4, 0), (4, 1), (4, 2), (8, 1), (8, 3)] {
            for d in 1usize..40 {
                let rows = d.div_ceil(brick);
                for z in 0..d {
                    let got: Vec<usize> = rows_containing(z, brick, apron, rows).collect();
                    let want: Vec<usize> = (0..rows)
                        .filter(|&r| {
                            let (lo, hi) = payload_range(r, brick, apron, d);
                            (lo..hi).contains(&z)
                        })
                        .collect();
                    assert_eq!(got, want, "B {brick} A {apron} d {d} z {z}");
                }
                for r in 0..rows {
                    let (first, end) = row_slices(r, brick, apron, d);
                    let (p0, p1) = payload_range(r, brick, apron, d);
                    let (c0, c1) = cell_range(r, brick, apron, d);
                    // Every payload slice and every cell's two slices are kept, nothing past d.
                    assert!(first <= p0 && first <= c0 && p1 <= end && end <= d);
                    assert!(c1 < end || d == 1, "B {brick} A {apron} d {d} r {r}");
                    // The old closed forms.
                    assert_eq!(end, ((r + 1) * brick + apron.max(1)).min(d));
                    assert_eq!(first, (r * brick).saturating_sub(apron + 1));
                }
            }
        }
    }

    fn layout() -> Layout {
        // 20×13×9 in 8³ bricks, apron 1: levels 20×13×9 (3×2×2), 10×7×5 (2×1×1), 5×4×3 (1×1×1).
        Layout::new(
            Grid::new([20, 13, 9]).with_spacing([0.5, 1.0, 2.0]),
            8,
            1,
            None,
        )
    }

    #[test]
    fn level_shapes_end_at_one_brick() {
        let s = level_shapes([512, 512, 1871], 64, None);
        assert_eq!(s[0].dims, [512, 512, 1871]);
        assert_eq!(s[0].bricks, [8, 8, 30]);
        assert_eq!(s.last().unwrap().bricks, [1, 1, 1]);
        assert_eq!(s.len(), 6); // 1871 → 936 → 468 → 234 → 117 → 59
        assert_eq!(level_shapes([1, 1, 1], 64, None).len(), 1);
        assert_eq!(level_shapes([512, 512, 512], 64, Some(2)).len(), 2);
    }

    #[test]
    fn transforms_invert_and_put_coarse_voxels_at_block_centres() {
        let lay = layout();
        // Level-2 voxel 0 covers level-0 voxels 0..4: its centre is 1.5.
        assert_eq!(Layout::level_to_level0(2, [0.0, 1.0, 2.0]), [1.5, 5.5, 9.5]);
        for l in 0..3 {
            let p = [3.25, -1.0, 7.5];
            let back = Layout::level0_to_level(l, Layout::level_to_level0(l, p));
            assert!((0..3).all(|a| (back[a] - p[a]).abs() < 1e-12));
            let w = lay.level_to_world(l, p);
            let back = lay.world_to_level(l, w);
            assert!((0..3).all(|a| (back[a] - p[a]).abs() < 1e-12));
        }
        let g = lay.level_grid(1).unwrap();
        assert_eq!(g.dims, [10, 7, 5]);
        assert_eq!(g.spacing, [1.0, 2.0, 4.0]);
        assert_eq!(g.origin, [0.25, 0.5, 1.0]);
        assert!(lay.level_grid(3).is_none());
        let r = lay
            .region_grid(1, Region::new([2, 0, 1], [4, 7, 5]))
            .unwrap();
        assert_eq!(r.dims, [2, 7, 4]);
        assert_eq!(r.origin, [0.25 + 2.0, 0.5, 1.0 + 4.0]);
    }

    #[test]
    fn regions_of_a_brick() {
        let lay = layout();
        let k = BrickKey::new(0, [2, 1, 0]);
        assert_eq!(lay.core(k), Region::new([16, 8, 0], [20, 13, 8]));
        assert_eq!(lay.payload(k), Region::new([15, 7, 0], [20, 13, 9]));
        assert_eq!(lay.payload_origin(k), [15, 7, -1]);
        assert_eq!(
            lay.brick_of(0, [19, 12, 8]),
            Some(BrickKey::new(0, [2, 1, 1]))
        );
        assert_eq!(lay.brick_of(0, [20, 0, 0]), None);
        assert_eq!(
            lay.brick_at(0, [7.99, -3.0, 1e9]),
            Some(BrickKey::new(0, [0, 0, 1]))
        );
        assert_eq!(
            lay.brick_at(1, [f64::NAN, 9.5, 4.0]),
            Some(BrickKey::new(1, [0, 0, 0]))
        );
        assert_eq!(lay.brick_at(3, [0.0; 3]), None);
        // Level 1 brick (1,0,0): voxels 8..10 of 10 → level-0 voxels 16..20.
        let k1 = BrickKey::new(1, [1, 0, 0]);
        assert_eq!(
            lay.footprint(1, lay.core(k1)),
            Region::new([16, 0, 0], [20, 13, 9])
        );
    }

    #[test]
    fn octree_links() {
        let lay = layout();
        let k = BrickKey::new(0, [2, 1, 1]);
        assert_eq!(lay.parent(k), Some(BrickKey::new(1, [1, 0, 0])));
        assert_eq!(lay.parent(BrickKey::new(2, [0, 0, 0])), None);
        let kids: Vec<_> = lay.children(BrickKey::new(1, [1, 0, 0])).collect();
        // x: 2 only (3 bricks), y: 0, 1, z: 0, 1.
        assert_eq!(kids.len(), 4);
        assert!(
            kids.iter()
                .all(|c| lay.parent(*c) == Some(BrickKey::new(1, [1, 0, 0])))
        );
        assert_eq!(lay.children(BrickKey::new(0, [0, 0, 0])).count(), 0);
        // Every level-0 brick is the child of exactly its parent.
        let all: usize = lay.bricks(1).map(|p| lay.children(p).count()).sum();
        assert_eq!(all, lay.level(0).unwrap().brick_count());
        assert_eq!(
            lay.neighbor(k, [-1, 0, 0]),
            Some(BrickKey::new(0, [1, 1, 1]))
        );
        assert_eq!(lay.neighbor(k, [1, 0, 0]), None);
        assert_eq!(lay.neighbor(BrickKey::new(0, [0, 0, 0]), [0, 0, -1]), None);
        assert_eq!(
            lay.neighbor(k, [-1, -1, -1]),
            Some(BrickKey::new(0, [1, 0, 0]))
        );
        assert_eq!(lay.neighbor(k, [0, 0, 0]), Some(k));
        // The 26 steps are distinct, none is 0, and each axis takes every value.
        let steps: std::collections::HashSet<_> = Layout::NEIGHBOURS.iter().collect();
        assert_eq!(steps.len(), 26);
        assert!(!steps.contains(&[0, 0, 0]));
        assert!(
            Layout::NEIGHBOURS
                .iter()
                .all(|d| d.iter().all(|v| (-1..=1).contains(v)))
        );
        // Ancestors: the brick itself at its level, its parent one up, nothing below or above.
        assert_eq!(lay.ancestor(k, 0), Some(k));
        assert_eq!(lay.ancestor(k, 1), lay.parent(k));
        assert_eq!(lay.ancestor(k, 2), Some(BrickKey::new(2, [0, 0, 0])));
        assert_eq!(lay.ancestor(k, 3), None);
        assert_eq!(lay.ancestor(BrickKey::new(1, [1, 0, 0]), 0), None);
        assert_eq!(lay.ancestor(BrickKey::new(0, [3, 0, 0]), 1), None);
        for (i, key) in lay.bricks(0).enumerate() {
            assert_eq!(lay.level(0).unwrap().dense_index(key.coord), Some(i));
        }
    }

    #[test]
    fn boxes_and_distances() {
        let lay = layout();
        // Level-1 brick (1,0,0): core voxels 8..10 → level-0 16..20, grown by 2, top 19.
        let k1 = BrickKey::new(1, [1, 0, 0]);
        assert_eq!(lay.sample_box(k1), ([13.5, 0.0, 0.0], [19.0, 12.0, 8.0]));
        let k0 = BrickKey::new(0, [1, 1, 0]);
        assert_eq!(lay.sample_box(k0), ([6.5, 6.5, 0.0], [16.5, 12.0, 8.0]));
        // The lattice box ends at the next brick's first voxel, or the last voxel.
        assert_eq!(lay.lattice_box(k0), ([8, 8, 0], [16, 12, 8]));
        assert_eq!(lay.lattice_box(k1), ([16, 0, 0], [19, 12, 8]));
        assert_eq!(
            lay.lattice_box(BrickKey::new(2, [0, 0, 0])),
            ([0, 0, 0], [19, 12, 8])
        );
        // Inside: 0; outside: the gap per axis in world units (spacing 0.5, 1, 2).
        let (lo, hi) = ([8.0, 8.0, 0.0], [16.0, 12.0, 8.0]);
        assert_eq!(
            lay.distance(lay.level0_to_world([10.0, 9.0, 1.0]), lo, hi),
            0.0
        );
        let w = lay.level0_to_world([2.0, 16.0, 8.0]);
        assert_eq!(lay.distance(w, lo, hi), (3.0f64 * 3.0 + 4.0 * 4.0).sqrt());
        // The same in f32 world units, and NaN counts as inside.
        let one = [1.0f32; 3];
        assert_eq!(
            box_distance([0.0, 6.0, 1.0], [3.0, 1.0, 0.0], [4.0, 2.0, 2.0], one),
            5.0
        );
        assert_eq!(box_distance([f32::NAN; 3], [0.0; 3], [1.0; 3], one), 0.0);
    }

    #[test]
    fn morton_interleaves() {
        assert_eq!(morton3([1, 0, 0]), 1);
        assert_eq!(morton3([0, 1, 0]), 2);
        assert_eq!(morton3([0, 0, 1]), 4);
        assert_eq!(morton3([3, 3, 3]), 63);
        assert!(morton3([0, 0, 2]) > morton3([1, 1, 1]));
    }

    #[test]
    fn axis_ranges() {
        assert_eq!(payload_range(0, 8, 1, 20), (0, 9));
        assert_eq!(payload_range(2, 8, 1, 20), (15, 20));
        // Apron 0: the cell from voxel 7 to 8 belongs to brick 0.
        assert_eq!(cell_range(0, 8, 0, 20), (0, 8));
        assert_eq!(cell_range(0, 8, 1, 20), (0, 8));
        assert_eq!(cell_range(0, 8, 0, 1), (0, 1));
    }
}
