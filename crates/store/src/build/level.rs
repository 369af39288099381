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
    /// Count of level-0 voxels under each voxel along each axis (footprint extents).
    pub(super) foot: [Vec<f64>; 3],
    pub(super) free: Vec<Vec<T>>,
    /// Aux planes no longer needed, for reuse by the downsampling that feeds this level.
    pub(super) aux_free: Vec<Aux<T>>,
    /// For large slices: the slab ring lives in a scratch file and brick rows are read back one
    /// strip of brick rows at a time.
    pub(super) spill: Option<Spill>,
    pub(super) scratch: Scratch<T>,
    pub(super) summary: LevelSummary,
}

/// Rows of brick rows whose payload z-range `[rB − A, (r+1)B + A)` contains `z`.
pub(super) fn rows_containing(
    z: usize,
    b: usize,
    a: usize,
    rows: usize,
) -> impl Iterator<Item = usize> {
    let lo = (z / b).saturating_sub(1);
    let hi = (z / b + 1).min(rows.saturating_sub(1));
    (lo..=hi).filter(move |&r| r * b <= z + a && z < (r + 1) * b + a)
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
        while lv.next_row < lv.bricks[2]
            && z + 1 >= ((lv.next_row + 1) * brick + apron.max(1)).min(dz)
        {
            emit_row(lv, ctx)?;
            lv.next_row += 1;
            let keep_from = (lv.next_row * brick).saturating_sub(apron + 1);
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
                // then x pairs; exact in f64, so the order does not matter.
                let mut start_ox = 0;
                if nr == 4 && mean && !is_float && aux_planes.len() != 1 {
                    if aux_planes.is_empty() {
                        fast.combine_rows(std::array::from_fn(|k| {
                            &planes[rows[k].0][rows[k].1..rows[k].1 + dx]
                        }));
                    } else {
                        let pick = |k: usize| (rows[k].1, aux_planes[rows[k].0], planes[rows[k].0]);
                        fast.combine_aux_rows(std::array::from_fn(pick), dx);
                    }
                    let full = dx / 2;
                    let f = &*fast;
                    // At level 0 the children's values are their footprint sums, and each output
                    // covers 8 level-0 voxels.
                    let (vsum, counts) = if aux_planes.is_empty() {
                        s0[..full].fill(8.0);
                        (&f.sum, None)
                    } else {
                        (&f.vsum, Some(&f.count))
                    };
                    for ox in 0..full {
                        let (i, j) = (2 * ox, 2 * ox + 1);
                        row[ox] = T::from_f64((vsum[i] + vsum[j]) * 0.125);
                        fmin[ox] = f.min[i].min_num(f.min[j]);
                        fmax[ox] = f.max[i].max_num(f.max[j]);
                        s1[ox] = f.sum[i] + f.sum[j];
                        s2[ox] = f.sq[i] + f.sq[j];
                    }
                    if let Some(c) = counts {
                        for (ox, o) in s0[..full].iter_mut().enumerate() {
                            *o = c[2 * ox] + c[2 * ox + 1];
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

/// Per-thread rows of the integer fast path of [`downsample`]: four input rows combined per x
/// (level-0 count, sum, sum of squares, min and max of their footprints).
pub(super) struct Fast<T> {
    /// Levels ≥ 1 only: the sum of the children's values, and the level-0 count under them.
    vsum: Vec<f64>,
    count: Vec<f64>,
    sum: Vec<f64>,
    sq: Vec<f64>,
    min: Vec<T>,
    max: Vec<T>,
}

impl<T> Default for Fast<T> {
    fn default() -> Self {
        Fast {
            vsum: Vec::new(),
            count: Vec::new(),
            sum: Vec::new(),
            sq: Vec::new(),
            min: Vec::new(),
            max: Vec::new(),
        }
    }
}

impl<T: Scalar> Fast<T> {
    /// Four level-0 rows combined per x.
    fn combine_rows(&mut self, r: [&[T]; 4]) {
        let n = r[0].len();
        let zero = T::from_f64(0.0);
        self.sum.resize(n, 0.0);
        self.sq.resize(n, 0.0);
        self.min.resize(n, zero);
        self.max.resize(n, zero);
        let quads = r[0].iter().zip(r[1]).zip(r[2]).zip(r[3]);
        for ((((((a, b), c), d), s), q), (lo, hi)) in quads
            .zip(&mut self.sum)
            .zip(&mut self.sq)
            .zip(self.min.iter_mut().zip(&mut self.max))
        {
            let f = [a.to_f64(), b.to_f64(), c.to_f64(), d.to_f64()];
            *s = (f[0] + f[1]) + (f[2] + f[3]);
            *q = (f[0] * f[0] + f[1] * f[1]) + (f[2] * f[2] + f[3] * f[3]);
            *lo = a.min_num(*b).min_num(c.min_num(*d));
            *hi = a.max_num(*b).max_num(c.max_num(*d));
        }
    }

    /// Four rows (offset, aux plane, value plane) of a level ≥ 1 combined per x.
    fn combine_aux_rows(&mut self, r: [(usize, &Aux<T>, &[T]); 4], n: usize) {
        let zero = T::from_f64(0.0);
        for v in [&mut self.vsum, &mut self.count, &mut self.sum, &mut self.sq] {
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
        for k in 0..4 {
            let (_, a, vals) = r[k];
            add(&mut self.count, k, &a.s0);
            add(&mut self.sum, k, &a.s1);
            add(&mut self.sq, k, &a.s2);
            for (o, &v) in self.vsum.iter_mut().zip(&vals[rows(k)]) {
                *o = if k == 0 { v.to_f64() } else { *o + v.to_f64() };
            }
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
