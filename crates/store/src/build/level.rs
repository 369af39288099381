//! Per-level streaming state: slab rings (in memory or spilled to a scratch file), aux planes of
//! footprint statistics, and the push of a slice through stats, downsampling and row emission.

use super::*;

/// Per-voxel facts about the level-0 footprint of a coarse voxel.
pub(super) struct Aux<T> {
    pub(super) fmin: Vec<T>,
    pub(super) fmax: Vec<T>,
    /// Count, sum and sum of squares of the level-0 values under the voxel (NaN excluded).
    pub(super) s0: Vec<f64>,
    pub(super) s1: Vec<f64>,
    pub(super) s2: Vec<f64>,
}

impl<T: Scalar> Aux<T> {
    pub(super) fn resize(&mut self, n: usize) {
        let zero = T::from_f64(0.0);
        self.fmin.resize(n, zero);
        self.fmax.resize(n, zero);
        self.s0.resize(n, 0.0);
        self.s1.resize(n, 0.0);
        self.s2.resize(n, 0.0);
    }

    pub(super) fn new(n: usize) -> Self {
        let zero = T::from_f64(0.0);
        Aux {
            fmin: vec![zero; n],
            fmax: vec![zero; n],
            s0: vec![0.0; n],
            s1: vec![0.0; n],
            s2: vec![0.0; n],
        }
    }
}

/// Per-brick statistics gathered slice by slice for levels ≥ 1.
#[derive(Clone, Copy)]
pub(super) struct Acc {
    pub(super) min: f64,
    pub(super) max: f64,
    pub(super) err: f64,
    pub(super) sq: f64,
    pub(super) count: f64,
    /// Some level-0 voxel of the footprint is NaN.
    pub(super) nan: bool,
}

impl Acc {
    pub(super) fn merge(&mut self, o: &Acc) {
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
        self.err = self.err.max(o.err);
        self.sq += o.sq;
        self.count += o.count;
        self.nan |= o.nan;
    }
}

impl Default for Acc {
    fn default() -> Self {
        Acc {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            err: 0.0,
            sq: 0.0,
            count: 0.0,
            nan: false,
        }
    }
}

pub(super) struct Level<T> {
    pub(super) l: u32,
    pub(super) dims: [usize; 3],
    pub(super) bricks: [usize; 3],
    pub(super) ring: VecDeque<Vec<T>>,
    pub(super) ring_z0: usize,
    pub(super) next_row: usize,
    pub(super) aux_prev: Option<Aux<T>>,
    /// Accumulators of the brick rows touched so far and not yet emitted, by row.
    pub(super) acc: VecDeque<(usize, Vec<Acc>)>,
    /// Count of level-0 voxels under each voxel along x and y (footprint extents); along z see
    /// [`Level::foot_z`] (a table per slice would grow with the volume's depth).
    pub(super) foot: [Vec<f64>; 2],
    /// Level-0 slices.
    pub(super) dz0: usize,
    pub(super) free: Vec<Vec<T>>,
    /// Aux planes no longer needed, for reuse by the downsampling that feeds this level.
    pub(super) aux_free: Vec<Aux<T>>,
    /// For large slices: the slab ring lives in a scratch file and brick rows are read back one
    /// strip of brick rows at a time.
    pub(super) spill: Option<Spill>,
    pub(super) scratch: Scratch<T>,
    pub(super) summary: LevelSummary,
}

impl<T> Level<T> {
    /// Level-0 slices under slice `z` of this level: `2^l`, fewer at the far end.
    pub(super) fn foot_z(&self, z: usize) -> f64 {
        crate::layout::footprint_len(self.l as usize, z, self.dz0) as f64
    }

    /// Frees the streaming buffers (ring, aux planes, scratch) once every slice is through.
    pub(super) fn release_buffers(&mut self) {
        self.ring = VecDeque::new();
        self.free = Vec::new();
        self.aux_prev = None;
        self.aux_free = Vec::new();
        self.acc = VecDeque::new();
        self.scratch = Scratch::default();
        if let Some(sp) = &mut self.spill {
            sp.strip = Vec::new();
        }
    }
}

/// Feeds slice `z` of level `li` through stats, downsampling and row emission.
pub(super) fn push_slice<T: Scalar>(
    levels: &mut [Level<T>],
    li: usize,
    z: usize,
    slice: Vec<T>,
    aux: Option<Aux<T>>,
    ctx: &mut Ctx,
) -> Result<()> {
    let (brick, apron) = (ctx.opts.brick, ctx.opts.apron);
    let has_next = li + 1 < levels.len();
    let next = {
        let (here, finer_not) = levels.split_at_mut(li + 1);
        let lv = &mut here[li];
        let next_lv = finer_not.first_mut();
        let [dx, dy, dz] = lv.dims;
        if let Some(aux) = &aux {
            let t = Instant::now();
            coarse_stats(lv, z, &slice, aux, brick, apron);
            ctx.phases.coarse_stats += t.elapsed().as_secs_f64();
        }
        debug_assert_eq!(lv.ring_z0 + lv.ring.len(), z);
        if let Some(sp) = &lv.spill {
            sp.write(z, bytemuck::cast_slice(&slice))?;
        }
        lv.ring.push_back(slice);

        // Downsample pairs of slices (or a lone last slice) into the next level.
        let mut produced = None;
        if has_next && (z % 2 == 1 || z + 1 == dz) {
            let cur = &lv.ring[z - lv.ring_z0];
            let prev = if z % 2 == 1 {
                Some(&lv.ring[z - 1 - lv.ring_z0])
            } else {
                None
            };
            let aux_pair = aux
                .as_ref()
                .map(|a| (lv.aux_prev.as_ref().filter(|_| z % 2 == 1), a));
            let t = Instant::now();
            // Reuse the next level's retired slice and aux buffers: no allocation per slice.
            let (out, oa) = match next_lv {
                Some(n) => (n.free.pop().unwrap_or_default(), n.aux_free.pop()),
                None => (Vec::new(), None),
            };
            produced = Some(downsample(
                cur,
                prev,
                aux_pair,
                dx,
                dy,
                ctx.opts.filter,
                out,
                oa,
            ));
            ctx.phases.downsample += t.elapsed().as_secs_f64();
        }
        if aux.is_some()
            && let Some(old) = std::mem::replace(&mut lv.aux_prev, aux)
        {
            lv.aux_free.push(old);
        }

        // Emit every brick row whose slices, and cells, are all here. Cells are folded in one slice
        // late (with their upper corner), so with apron 0 the row also waits for the first slice
        // of the next row: the cell between the two belongs to its bound (see `cell_range`).
        while lv.next_row < lv.bricks[2] && z + 1 >= row_slices(lv.next_row, brick, apron, dz).1 {
            emit_row(lv, ctx)?;
            lv.next_row += 1;
            let keep_from = row_slices(lv.next_row, brick, apron, dz).0;
            while lv.spill.is_none() && lv.ring_z0 < keep_from && lv.ring.len() > 1 {
                let s = lv.ring.pop_front().unwrap();
                lv.free.push(s);
                lv.ring_z0 += 1;
            }
        }
        // A spilled ring keeps only the two newest slices in memory (for downsampling pairs).
        while lv.spill.is_some() && lv.ring.len() > 2 {
            let s = lv.ring.pop_front().unwrap();
            lv.free.push(s);
            lv.ring_z0 += 1;
        }
        produced
    };
    if let Some((slice, aux)) = next {
        push_slice(levels, li + 1, z / 2, slice, Some(aux), ctx)?;
    }
    Ok(())
}

/// One next-level slice from one or two slices of this level (and their aux, for levels ≥ 1).
/// Odd sizes replicate the edge: only the children that exist are averaged (the same mean), and
/// only they count toward the footprint sums.
#[allow(clippy::too_many_arguments)]
pub(super) fn downsample<T: Scalar>(
    cur: &[T],
    prev: Option<&Vec<T>>,
    aux: Option<(Option<&Aux<T>>, &Aux<T>)>,
    dx: usize,
    dy: usize,
    filter: Filter,
    mut out: Vec<T>,
    recycled: Option<Aux<T>>,
) -> (Vec<T>, Aux<T>) {
    let (nx, ny) = (dx.div_ceil(2), dy.div_ceil(2));
    // Every element is written below, so recycled contents do not matter.
    out.resize(nx * ny, T::from_f64(0.0));
    let mut oa = recycled.unwrap_or_else(|| Aux::new(0));
    oa.resize(nx * ny);
    let planes: Vec<&[T]> = match prev {
        Some(p) => vec![p.as_slice(), cur],
        None => vec![cur],
    };
    let aux_planes: Vec<&Aux<T>> = match aux {
        Some((Some(p), c)) => vec![p, c],
        Some((None, c)) => vec![c],
        None => Vec::new(),
    };
    let is_float = T::TYPE == ScalarType::F32;
    let mean = filter == Filter::Mean;
    out.par_chunks_mut(nx)
        .zip(oa.fmin.par_chunks_mut(nx))
        .zip(oa.fmax.par_chunks_mut(nx))
        .zip(oa.s0.par_chunks_mut(nx))
        .zip(oa.s1.par_chunks_mut(nx))
        .zip(oa.s2.par_chunks_mut(nx))
        .with_min_len(min_rows(2 * dx))
        .enumerate()
        .for_each_init(
            Fast::default,
            |fast, (oy, (((((row, fmin), fmax), s0), s1), s2))| {
                // Offsets (into a slice) of the 1–4 input rows under this output row.
                let ys: &[usize] = if 2 * oy + 1 < dy {
                    &[2 * oy, 2 * oy + 1]
                } else {
                    &[2 * oy]
                };
                let mut rows: [(usize, usize); 4] = [(0, 0); 4];
                let mut nr = 0;
                for pi in 0..planes.len() {
                    for &y in ys {
                        rows[nr] = (pi, y * dx);
                        nr += 1;
                    }
                }
                let rows = &rows[..nr];
                // Fast path, an integer type with all 8 children present: the four input rows
                // (values at level 0, values and footprint statistics above) are combined per x,
                // then x pairs. Values, their sums and squares in integer lanes (exact, so the
                // f64 planes get the very numbers the f64 sums gave); footprint sums above level 1
                // in f64 in the same order as ever.
                let mut start_ox = 0;
                if nr == 4 && mean && !is_float && aux_planes.len() != 1 {
                    let full = dx / 2;
                    let r: [&[T]; 4] =
                        std::array::from_fn(|k| &planes[rows[k].0][rows[k].1..rows[k].1 + dx]);
                    if aux_planes.is_empty() {
                        // At level 0 the children's values are their footprint: each output
                        // covers 8 level-0 voxels.
                        int_rows::level0::<T>(
                            r,
                            [&mut row[..full], &mut fmin[..full], &mut fmax[..full]],
                            &mut s1[..full],
                            &mut s2[..full],
                            (&mut fast.isum, &mut fast.isq),
                            [&mut fast.min, &mut fast.max],
                        );
                        s0[..full].fill(8.0);
                    } else {
                        let pick = |k: usize| (rows[k].1, aux_planes[rows[k].0]);
                        fast.combine_aux_rows(std::array::from_fn(pick), dx);
                        int_rows::means::<T>(r, &mut row[..full], &mut fast.isum);
                        let f = &*fast;
                        for ox in 0..full {
                            let (i, j) = (2 * ox, 2 * ox + 1);
                            fmin[ox] = f.min[i].min_num(f.min[j]);
                            fmax[ox] = f.max[i].max_num(f.max[j]);
                            s0[ox] = f.count[i] + f.count[j];
                            s1[ox] = f.sum[i] + f.sum[j];
                            s2[ox] = f.sq[i] + f.sq[j];
                        }
                    }
                    start_ox = full;
                }
                // Level 0 of f32, all 8 children present: one pass in x pairs until a NaN.
                if aux_planes.is_empty() && nr == 4 && mean && is_float {
                    let r: [&[T]; 4] =
                        std::array::from_fn(|k| &planes[rows[k].0][rows[k].1..rows[k].1 + dx]);
                    let full = dx / 2;
                    let it = r[0]
                        .chunks_exact(2)
                        .zip(r[1].chunks_exact(2))
                        .zip(r[2].chunks_exact(2))
                        .zip(r[3].chunks_exact(2));
                    for (ox, (((a, b), c), d)) in it.enumerate().take(full) {
                        let v = [a[0], a[1], b[0], b[1], c[0], c[1], d[0], d[1]];
                        if v.iter().any(|x| x.is_nan()) {
                            break;
                        }
                        let f = v.map(|x| x.to_f64());
                        let sum = f.iter().sum::<f64>();
                        row[ox] = T::from_f64(sum * 0.125);
                        fmin[ox] = v.iter().fold(v[0], |m, &x| m.min_num(x));
                        fmax[ox] = v.iter().fold(v[0], |m, &x| m.max_num(x));
                        s0[ox] = 8.0;
                        s1[ox] = sum;
                        s2[ox] = f.iter().map(|x| x * x).sum();
                        start_ox = ox + 1;
                    }
                }
                for ox in start_ox..nx {
                    let x0 = 2 * ox;
                    let nxs = if x0 + 1 < dx { 2 } else { 1 };
                    let (mut sum, mut n) = (0.0f64, 0u32);
                    let (mut lo, mut hi, mut a0, mut a1, mut a2) =
                        (f64::INFINITY, f64::NEG_INFINITY, 0.0f64, 0.0f64, 0.0f64);
                    let mut mx = f64::NEG_INFINITY;
                    // At level 0 → 1 the footprint is the children themselves; above, it is
                    // their aux planes.
                    let level0 = aux_planes.is_empty();
                    for &(pi, off) in rows {
                        for &v in &planes[pi][off + x0..off + x0 + nxs] {
                            if v.is_nan() {
                                continue;
                            }
                            let f = v.to_f64();
                            sum += f;
                            n += 1;
                            mx = mx.max(f);
                            if level0 {
                                lo = lo.min(f);
                                hi = hi.max(f);
                                a2 += f * f;
                            }
                        }
                        if let Some(a) = aux_planes.get(pi) {
                            let r = off + x0..off + x0 + nxs;
                            for ((((mn, mxv), s0v), s1v), s2v) in a.fmin[r.clone()]
                                .iter()
                                .zip(&a.fmax[r.clone()])
                                .zip(&a.s0[r.clone()])
                                .zip(&a.s1[r.clone()])
                                .zip(&a.s2[r])
                            {
                                lo = lo.min(mn.to_f64());
                                hi = hi.max(mxv.to_f64());
                                a0 += s0v;
                                a1 += s1v;
                                a2 += s2v;
                            }
                        }
                    }
                    if level0 {
                        a0 = n as f64;
                        a1 = sum;
                    }
                    let value = if n == 0 {
                        f64::NAN
                    } else if mean {
                        sum / n as f64
                    } else {
                        mx
                    };
                    row[ox] = T::from_f64(value);
                    let nan_or = |v: f64| {
                        if v.is_finite() || (is_float && v.is_infinite()) {
                            v
                        } else {
                            f64::NAN
                        }
                    };
                    fmin[ox] = T::from_f64(nan_or(lo));
                    fmax[ox] = T::from_f64(nan_or(hi));
                    s0[ox] = a0;
                    s1[ox] = a1;
                    s2[ox] = a2;
                }
            },
        );
    (out, oa)
}

/// Per-thread rows of the integer fast path of [`downsample`]: four input rows combined per x.
pub(super) struct Fast<T> {
    /// Levels ≥ 1: the level-0 count, sum and sum of squares under the children (f64, summed in
    /// a fixed order), and the min and max of their footprints.
    count: Vec<f64>,
    sum: Vec<f64>,
    sq: Vec<f64>,
    min: Vec<T>,
    max: Vec<T>,
    /// Sums of the children's values (and at level 0 of their squares) in integer lanes.
    isum: Vec<i32>,
    isq: Vec<u64>,
}

impl<T> Default for Fast<T> {
    fn default() -> Self {
        Fast {
            count: Vec::new(),
            sum: Vec::new(),
            sq: Vec::new(),
            min: Vec::new(),
            max: Vec::new(),
            isum: Vec::new(),
            isq: Vec::new(),
        }
    }
}

impl<T: Scalar> Fast<T> {
    /// Four rows (offset, aux plane) of a level ≥ 1 combined per x.
    fn combine_aux_rows(&mut self, r: [(usize, &Aux<T>); 4], n: usize) {
        let zero = T::from_f64(0.0);
        for v in [&mut self.count, &mut self.sum, &mut self.sq] {
            v.resize(n, 0.0);
        }
        self.min.resize(n, zero);
        self.max.resize(n, zero);
        let rows = |k: usize| r[k].0..r[k].0 + n;
        let add = |out: &mut [f64], k: usize, a: &[f64]| {
            for (o, &v) in out.iter_mut().zip(&a[rows(k)]) {
                *o = if k == 0 { v } else { *o + v };
            }
        };
        for (k, &(_, a)) in r.iter().enumerate() {
            add(&mut self.count, k, &a.s0);
            add(&mut self.sum, k, &a.s1);
            add(&mut self.sq, k, &a.s2);
            for ((lo, hi), (&m, &mm)) in self
                .min
                .iter_mut()
                .zip(&mut self.max)
                .zip(a.fmin[rows(k)].iter().zip(&a.fmax[rows(k)]))
            {
                (*lo, *hi) = if k == 0 {
                    (m, mm)
                } else {
                    (lo.min_num(m), hi.max_num(mm))
                };
            }
        }
    }
}

/// The mean filter of the integer types in integer lanes: plain loops over arrays that LLVM
/// vectorizes on baseline x86-64 (SSE2). A sum of 8 values of 8 or 16 bits fits an i32, a sum of 8
/// squares a u64; the mean rounds half away from zero, as [`Scalar::from_f64`] does on the exact
/// f64 quotient.
pub(super) mod int_rows {
    use brickvol_volume::{Scalar, ScalarType};

    /// An 8- or 16-bit integer voxel.
    pub(super) trait Lane: bytemuck::Pod + Ord {
        fn wide(self) -> i32;
        /// `v` is in the type's range (a mean of its values).
        fn narrow(v: i32) -> Self;
        fn square(self) -> u64;
    }
    impl Lane for u8 {
        #[inline(always)]
        fn wide(self) -> i32 {
            self as i32
        }
        #[inline(always)]
        fn narrow(v: i32) -> Self {
            v as u8
        }
        #[inline(always)]
        fn square(self) -> u64 {
            (self as u32 * self as u32) as u64
        }
    }
    impl Lane for u16 {
        #[inline(always)]
        fn wide(self) -> i32 {
            self as i32
        }
        #[inline(always)]
        fn narrow(v: i32) -> Self {
            v as u16
        }
        #[inline(always)]
        fn square(self) -> u64 {
            (self as u32 * self as u32) as u64
        }
    }
    impl Lane for i16 {
        #[inline(always)]
        fn wide(self) -> i32 {
            self as i32
        }
        #[inline(always)]
        fn narrow(v: i32) -> Self {
            v as i16
        }
        #[inline(always)]
        fn square(self) -> u64 {
            // At most 2^30: exact in i32, never negative.
            (self as i32 * self as i32) as u32 as u64
        }
    }

    /// `round(s / 8)`, halves away from zero: the value `from_f64(s · 0.125)` gives.
    #[inline(always)]
    fn mean8(s: i32) -> i32 {
        let sign = s >> 31;
        let a = (s ^ sign) - sign;
        (((a + 4) >> 3) ^ sign) - sign
    }

    /// Level 0 → 1: from the four input rows `r` (2·out.len() voxels used of each), the mean,
    /// min and max of every 2×2×2 block into `out = [value, min, max]`, the sum and the sum of
    /// squares into `s1`, `s2`.
    pub(super) fn level0<T: Scalar>(
        r: [&[T]; 4],
        out: [&mut [T]; 3],
        s1: &mut [f64],
        s2: &mut [f64],
        sums: (&mut Vec<i32>, &mut Vec<u64>),
        extremes: [&mut Vec<T>; 2],
    ) {
        level0_with(r, out, s1, s2, sums, extremes, true)
    }

    /// [`level0`], with or without the SIMD path (the tests compare the two).
    pub(super) fn level0_with<T: Scalar>(
        r: [&[T]; 4],
        out: [&mut [T]; 3],
        s1: &mut [f64],
        s2: &mut [f64],
        (sum, sq): (&mut Vec<i32>, &mut Vec<u64>),
        [mn, mx]: [&mut Vec<T>; 2],
        simd: bool,
    ) {
        #[allow(clippy::too_many_arguments)]
        fn go<I: Lane>(
            r: [&[I]; 4],
            [val, lo, hi]: [&mut [I]; 3],
            s1: &mut [f64],
            s2: &mut [f64],
            sum: &mut Vec<i32>,
            sq: &mut Vec<u64>,
            mn: &mut [I],
            mx: &mut [I],
        ) {
            let n = 2 * val.len();
            let [r0, r1, r2, r3] = r.map(|row| &row[..n]);
            sum.resize(n, 0);
            sq.resize(n, 0);
            // Down the four rows per x (no index arithmetic, so the loops vectorize) …
            let quads = r0.iter().zip(r1).zip(r2.iter().zip(r3));
            for (((&a, &b), (&c, &d)), (s, q)) in
                quads.clone().zip(sum.iter_mut().zip(sq.iter_mut()))
            {
                *s = (a.wide() + b.wide()) + (c.wide() + d.wide());
                *q = (a.square() + b.square()) + (c.square() + d.square());
            }
            for (((&a, &b), (&c, &d)), (lo, hi)) in quads.zip(mn.iter_mut().zip(mx.iter_mut())) {
                *lo = a.min(b).min(c.min(d));
                *hi = a.max(b).max(c.max(d));
            }
            // … then across x pairs.
            let pairs = sum.chunks_exact(2).zip(sq.chunks_exact(2));
            for (((v, s1), s2), (s, q)) in val.iter_mut().zip(s1).zip(s2).zip(pairs) {
                let s = s[0] + s[1];
                *v = I::narrow(mean8(s));
                *s1 = s as f64;
                *s2 = (q[0] + q[1]) as i64 as f64;
            }
            let pairs = mn.chunks_exact(2).zip(mx.chunks_exact(2));
            for ((lo, hi), (m, mm)) in lo.iter_mut().zip(hi.iter_mut()).zip(pairs) {
                *lo = m[0].min(m[1]);
                *hi = mm[0].max(mm[1]);
            }
        }
        let [mut v, mut lo, mut hi] = out;
        let (mut s1, mut s2, mut r) = (s1, s2, r);
        // 16-bit types: four outputs at a time in SSE2 (part of x86_64); the rest below.
        #[cfg(target_arch = "x86_64")]
        if simd && matches!(T::TYPE, ScalarType::U16 | ScalarType::I16) {
            let done = sse2::level0_16(
                r.map(bytemuck::cast_slice),
                T::TYPE == ScalarType::U16,
                [
                    bytemuck::cast_slice_mut(&mut *v),
                    bytemuck::cast_slice_mut(&mut *lo),
                    bytemuck::cast_slice_mut(&mut *hi),
                ],
                s1,
                s2,
            );
            (v, lo, hi) = (&mut v[done..], &mut lo[done..], &mut hi[done..]);
            (s1, s2) = (&mut s1[done..], &mut s2[done..]);
            r = r.map(|row| &row[2 * done..]);
        }
        let n = 2 * v.len();
        let zero = T::from_f64(0.0);
        mn.resize(n, zero);
        mx.resize(n, zero);
        macro_rules! lanes {
            ($i:ty) => {
                go::<$i>(
                    r.map(bytemuck::cast_slice),
                    [
                        bytemuck::cast_slice_mut(v),
                        bytemuck::cast_slice_mut(lo),
                        bytemuck::cast_slice_mut(hi),
                    ],
                    s1,
                    s2,
                    sum,
                    sq,
                    bytemuck::cast_slice_mut(&mut mn[..n]),
                    bytemuck::cast_slice_mut(&mut mx[..n]),
                )
            };
        }

        match T::TYPE {
            ScalarType::U8 => lanes!(u8),
            ScalarType::U16 => lanes!(u16),
            ScalarType::I16 => lanes!(i16),
            ScalarType::F32 => unreachable!("integer types only"),
        }
    }

    /// The level-0 kernel for 16-bit voxels in SSE2 lanes, four 2×2×2 blocks (8 voxels of each
    /// of the four rows) at a time: `pmaddwd` sums x pairs of values and of squares, `pminsw` and
    /// `pmaxsw` take the extremes, u16 runs through the same signed lanes biased by −2^15.
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    mod sse2 {
        use std::arch::x86_64::*;

        /// Writes the first `4·k` outputs (the largest such that every slice holds them) and
        /// returns `4·k`. `r` holds the raw bits of u16 (`unsigned`) or i16 voxels; the outputs
        /// `[value, min, max]` too.
        pub(in super::super) fn level0_16(
            r: [&[u16]; 4],
            unsigned: bool,
            [val, lo, hi]: [&mut [u16]; 3],
            s1: &mut [f64],
            s2: &mut [f64],
        ) -> usize {
            let outs = [val.len(), lo.len(), hi.len(), s1.len(), s2.len()];
            let ins = r.iter().map(|row| row.len() / 2).min().unwrap_or(0);
            let blocks = outs.into_iter().min().unwrap_or(0).min(ins) / 4;
            // The bounds every access below stays in, checked once.
            assert!(r.iter().all(|row| row.len() >= 8 * blocks));
            assert!(outs.iter().all(|&n| n >= 4 * blocks));
            // SAFETY: SSE2 is part of x86_64. Block b reads voxels 8b..8b+8 of each row and
            // writes outputs 4b..4b+4 of each output: in bounds by the asserts above. Every load
            // and store is unaligned.
            unsafe {
                let bias = _mm_set1_epi16(if unsigned { i16::MIN } else { 0 });
                let ones = _mm_set1_epi16(1);
                let zero = _mm_setzero_si128();
                let four = _mm_set1_epi32(4);
                // The unsigned sum of 8 voxels is the biased one + 8·2^15, the mean's bias 2^15.
                let sum_bias = _mm_set1_epi32(if unsigned { 8 << 15 } else { 0 });
                let mean_bias = _mm_set1_epi32(if unsigned { 1 << 15 } else { 0 });
                // u64 below 2^52 to f64: or the bits into 2^52's mantissa, subtract 2^52.
                let magic = _mm_set1_epi64x(0x4330_0000_0000_0000);
                let two52 = _mm_set1_pd(4_503_599_627_370_496.0);
                let to_f64 =
                    |q: __m128i| _mm_sub_pd(_mm_castsi128_pd(_mm_or_si128(q, magic)), two52);
                // The low i16 of every i32 lane, sign-extended, packed into the low 64 bits.
                let pack_low = |x: __m128i| {
                    let x = _mm_srai_epi32::<16>(_mm_slli_epi32::<16>(x));
                    _mm_packs_epi32(x, x)
                };
                for b in 0..blocks {
                    let v: [__m128i; 4] = std::array::from_fn(|k| {
                        let p = r[k].as_ptr().add(8 * b).cast::<__m128i>();
                        _mm_xor_si128(_mm_loadu_si128(p), bias)
                    });
                    // Sums of the 8 (biased) voxels of each block, i32.
                    let pair = |k: usize| _mm_madd_epi16(v[k], ones);
                    let sb = _mm_add_epi32(
                        _mm_add_epi32(pair(0), pair(1)),
                        _mm_add_epi32(pair(2), pair(3)),
                    );
                    // Sums of squares: x pairs as u32 (at most 2^31), four rows in u64.
                    let sqp = |k: usize| _mm_madd_epi16(v[k], v[k]);
                    let (mut q01, mut q23) = (zero, zero);
                    for k in 0..4 {
                        q01 = _mm_add_epi64(q01, _mm_unpacklo_epi32(sqp(k), zero));
                        q23 = _mm_add_epi64(q23, _mm_unpackhi_epi32(sqp(k), zero));
                    }
                    // The mean, rounded half away from zero.
                    let st = _mm_add_epi32(sb, sum_bias);
                    let sign = _mm_srai_epi32::<31>(st);
                    let a = _mm_sub_epi32(_mm_xor_si128(st, sign), sign);
                    let m = _mm_srli_epi32::<3>(_mm_add_epi32(a, four));
                    let m = _mm_sub_epi32(_mm_xor_si128(m, sign), sign);
                    let m = _mm_packs_epi32(_mm_sub_epi32(m, mean_bias), zero);
                    _mm_storel_epi64(val.as_mut_ptr().add(4 * b).cast(), _mm_xor_si128(m, bias));
                    // Extremes: down the rows, then of each x pair.
                    let mn = _mm_min_epi16(_mm_min_epi16(v[0], v[1]), _mm_min_epi16(v[2], v[3]));
                    let mx = _mm_max_epi16(_mm_max_epi16(v[0], v[1]), _mm_max_epi16(v[2], v[3]));
                    let mn = pack_low(_mm_min_epi16(mn, _mm_srli_epi32::<16>(mn)));
                    let mx = pack_low(_mm_max_epi16(mx, _mm_srli_epi32::<16>(mx)));
                    _mm_storel_epi64(lo.as_mut_ptr().add(4 * b).cast(), _mm_xor_si128(mn, bias));
                    _mm_storel_epi64(hi.as_mut_ptr().add(4 * b).cast(), _mm_xor_si128(mx, bias));
                    // s1 = the sum; s2 = the sum of squares, for u16 Σ(v' + 2^15)² =
                    // Σv'² + 2^16·Σv' + 8·2^30 (all integers below 2^36: exact in f64).
                    let st_hi = _mm_shuffle_epi32::<0b11_10_11_10>(st);
                    let o1 = s1.as_mut_ptr().add(4 * b);
                    _mm_storeu_pd(o1, _mm_cvtepi32_pd(st));
                    _mm_storeu_pd(o1.add(2), _mm_cvtepi32_pd(st_hi));
                    let (mut q_lo, mut q_hi) = (to_f64(q01), to_f64(q23));
                    if unsigned {
                        let sb_hi = _mm_shuffle_epi32::<0b11_10_11_10>(sb);
                        let k16 = _mm_set1_pd(65536.0);
                        let k33 = _mm_set1_pd(8_589_934_592.0);
                        let lin = |s: __m128i| _mm_add_pd(_mm_mul_pd(_mm_cvtepi32_pd(s), k16), k33);
                        q_lo = _mm_add_pd(q_lo, lin(sb));
                        q_hi = _mm_add_pd(q_hi, lin(sb_hi));
                    }
                    let o2 = s2.as_mut_ptr().add(4 * b);
                    _mm_storeu_pd(o2, q_lo);
                    _mm_storeu_pd(o2.add(2), q_hi);
                }
            }
            4 * blocks
        }
    }

    /// Levels ≥ 1: the means of the 2×2×2 blocks of the four input rows `r` into `out`.
    pub(super) fn means<T: Scalar>(r: [&[T]; 4], out: &mut [T], sum: &mut Vec<i32>) {
        fn go<I: Lane>(r: [&[I]; 4], val: &mut [I], sum: &mut Vec<i32>) {
            let n = 2 * val.len();
            let r = r.map(|row| &row[..n]);
            sum.resize(n, 0);
            let quads = r[0].iter().zip(r[1]).zip(r[2].iter().zip(r[3]));
            for (((&a, &b), (&c, &d)), s) in quads.zip(sum.iter_mut()) {
                *s = (a.wide() + b.wide()) + (c.wide() + d.wide());
            }
            for (v, s) in val.iter_mut().zip(sum.chunks_exact(2)) {
                *v = I::narrow(mean8(s[0] + s[1]));
            }
        }
        match T::TYPE {
            ScalarType::U8 => go::<u8>(
                r.map(bytemuck::cast_slice),
                bytemuck::cast_slice_mut(out),
                sum,
            ),
            ScalarType::U16 => go::<u16>(
                r.map(bytemuck::cast_slice),
                bytemuck::cast_slice_mut(out),
                sum,
            ),
            ScalarType::I16 => go::<i16>(
                r.map(bytemuck::cast_slice),
                bytemuck::cast_slice_mut(out),
                sum,
            ),
            ScalarType::F32 => unreachable!("integer types only"),
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        /// Both paths of [`level0`] against the f64 formula, on rows of every length up to 40
        /// (SIMD blocks and remainders) with the types' extremes.
        fn check_level0<T: Scalar>(values: &[T]) {
            let mut seed = 0x9e37_79b9_7f4a_7c15u64;
            let mut pick = || {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                values[(seed % values.len() as u64) as usize]
            };
            for n in 0..=20 {
                for _ in 0..50 {
                    let rows: Vec<Vec<T>> = (0..4)
                        .map(|_| (0..2 * n + 1).map(|_| pick()).collect())
                        .collect();
                    let r: [&[T]; 4] = std::array::from_fn(|k| rows[k].as_slice());
                    let mut want = (vec![T::from_f64(0.0); 3 * n], vec![0.0; n], vec![0.0; n]);
                    for ox in 0..n {
                        let v: Vec<T> = (0..8).map(|i| r[i / 2][2 * ox + i % 2]).collect();
                        let sum: f64 = v.iter().map(|x| x.to_f64()).sum();
                        want.0[ox] = T::from_f64(sum * 0.125);
                        want.0[n + ox] = v.iter().copied().fold(v[0], T::min_num);
                        want.0[2 * n + ox] = v.iter().copied().fold(v[0], T::max_num);
                        want.1[ox] = sum;
                        want.2[ox] = v.iter().map(|x| x.to_f64() * x.to_f64()).sum();
                    }
                    for simd in [false, true] {
                        let mut vals = vec![T::from_f64(0.0); 3 * n];
                        let (v, rest) = vals.split_at_mut(n);
                        let (lo, hi) = rest.split_at_mut(n);
                        let (mut s1, mut s2) = (vec![0.0; n], vec![0.0; n]);
                        let (mut a, mut b, mut c, mut d) =
                            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
                        level0_with(
                            r,
                            [v, lo, hi],
                            &mut s1,
                            &mut s2,
                            (&mut a, &mut b),
                            [&mut c, &mut d],
                            simd,
                        );
                        assert_eq!(vals, want.0, "{} n {n} simd {simd}", T::TYPE);
                        assert_eq!(s1, want.1, "{} n {n} simd {simd}", T::TYPE);
                        assert_eq!(s2, want.2, "{} n {n} simd {simd}", T::TYPE);
                    }
                }
            }
        }

        #[test]
        fn level0_kernels_equal_the_f64_formula() {
            check_level0::<i16>(&[
                i16::MIN,
                i16::MIN + 1,
                -1000,
                -5,
                -4,
                -3,
                0,
                1,
                3,
                4,
                999,
                i16::MAX - 1,
                i16::MAX,
            ]);
            check_level0::<u16>(&[0, 1, 3, 4, 5, 1000, 32767, 32768, 32769, 65534, 65535]);
            check_level0::<u8>(&[0, 1, 3, 4, 5, 127, 128, 254, 255]);
            // Uniform extremes: the largest sums of squares.
            check_level0::<i16>(&[i16::MIN]);
            check_level0::<u16>(&[u16::MAX]);
        }

        #[test]
        fn mean8_rounds_as_from_f64() {
            // Every sum of 8 values of each type.
            for s in -8 * 32768..=8 * 32767 {
                assert_eq!(mean8(s), i16::from_f64(s as f64 * 0.125) as i32, "{s}");
            }
            for s in 0..=8 * 65535 {
                assert_eq!(mean8(s), u16::from_f64(s as f64 * 0.125) as i32, "{s}");
            }
        }
    }
}

/// A level's slab ring in a scratch file of `slots` slices (slice z in slot z mod slots), written
/// as slices arrive and read back one brick-row strip at a time: the page cache holds it, not the
/// process, so the build's memory does not grow with the slice size.
pub(super) struct Spill {
    pub(super) file: File,
    pub(super) path: PathBuf,
    pub(super) slots: usize,
    pub(super) slice_bytes: usize,
    pub(super) strip: Vec<T0>,
}

/// The strip buffer is typed per build; `T0` keeps `Spill` free of the type parameter by storing
/// u64 words (any scalar type can be viewed in them).
pub(super) type T0 = u64;

impl Spill {
    pub(super) fn write(&self, z: usize, bytes: &[u8]) -> Result<()> {
        use std::os::unix::fs::FileExt;
        let off = ((z % self.slots) * self.slice_bytes) as u64;
        self.file
            .write_all_at(bytes, off)
            .map_err(|e| StoreError::io(&self.path, e))
    }

    pub(super) fn read(&self, z: usize, offset: usize, dst: &mut [u8]) -> Result<()> {
        use std::os::unix::fs::FileExt;
        let off = ((z % self.slots) * self.slice_bytes + offset) as u64;
        self.file
            .read_exact_at(dst, off)
            .map_err(|e| StoreError::io(&self.path, e))
    }
}

pub(super) fn row_acc(acc: &mut VecDeque<(usize, Vec<Acc>)>, r: usize, n: usize) -> &mut Vec<Acc> {
    if let Some(pos) = acc.iter().position(|(row, _)| *row == r) {
        return &mut acc[pos].1;
    }
    acc.push_back((r, vec![Acc::default(); n]));
    &mut acc.back_mut().unwrap().1
}
