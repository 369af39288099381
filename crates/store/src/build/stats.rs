//! Statistics gathered while slices stream: the level-0 histogram and value range, and the
//! per-brick footprint min/max, error bound and RMS of the coarse levels.

use super::*;

/// Histogram key: the value itself for u8 and u16, the value + 2^15 for i16 (the bits with the
/// sign bit flipped), an order-preserving 16-bit key for f32. Straight from the bits, no float
/// round trip: it is counted for every level-0 voxel.
#[inline]
pub(super) fn hist_key<T: Scalar>(v: T) -> usize {
    let b = bytemuck::bytes_of(&v);
    match T::TYPE {
        ScalarType::U8 => b[0] as usize,
        ScalarType::U16 => u16::from_ne_bytes([b[0], b[1]]) as usize,
        ScalarType::I16 => (u16::from_ne_bytes([b[0], b[1]]) ^ 0x8000) as usize,
        ScalarType::F32 => {
            let bits = u32::from_ne_bytes([b[0], b[1], b[2], b[3]]);
            let ordered = if bits & 0x8000_0000 != 0 {
                !bits
            } else {
                bits | 0x8000_0000
            };
            (ordered >> 16) as usize
        }
    }
}

/// Lower value of a histogram key's bucket (inverse of [`hist_key`]).
pub(super) fn key_value<T: Scalar>(k: usize) -> f64 {
    match T::TYPE {
        ScalarType::U8 | ScalarType::U16 => k as f64,
        ScalarType::I16 => k as f64 - 32768.0,
        ScalarType::F32 => {
            let ordered = (k as u32) << 16;
            let bits = if ordered & 0x8000_0000 != 0 {
                ordered & 0x7fff_ffff
            } else {
                !ordered
            };
            f32::from_bits(bits) as f64
        }
    }
}

pub(super) fn rebin_histogram<T: Scalar>(fine: &[u64], vmin: f64, vmax: f64) -> Histogram {
    let mut counts = vec![0u64; 256];
    let exact = T::TYPE != ScalarType::F32;
    if vmin <= vmax {
        let width = (vmax - vmin).max(f64::MIN_POSITIVE);
        for (k, &c) in fine.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let v = key_value::<T>(k).clamp(vmin, vmax);
            if !v.is_finite() {
                continue;
            }
            let bin = (((v - vmin) / width) * 256.0).floor().clamp(0.0, 255.0) as usize;
            counts[bin] += c;
        }
    }
    Histogram {
        min: if vmin.is_finite() { vmin } else { 0.0 },
        max: if vmax.is_finite() { vmax } else { 0.0 },
        counts,
        exact,
    }
}

/// Value range, NaN/Inf counts and the fine histogram of level 0, gathered slice by slice on the
/// reader thread (it overlaps the workers' downsampling and encoding).
pub(super) struct Level0Stats {
    /// Two interleaved halves of 65536 bins (see [`count_keys`]).
    pub(super) hist: Vec<u64>,
    pub(super) nan: u64,
    pub(super) inf: u64,
    pub(super) vmin: f64,
    pub(super) vmax: f64,
    /// Seconds spent counting.
    pub(super) seconds: f64,
}

impl Level0Stats {
    pub(super) fn new() -> Self {
        Level0Stats {
            hist: vec![0; 2 * 65536],
            nan: 0,
            inf: 0,
            vmin: f64::INFINITY,
            vmax: f64::NEG_INFINITY,
            seconds: 0.0,
        }
    }

    /// Counts one slice (the caller adds the time to `seconds`).
    pub(super) fn add<T: Scalar>(&mut self, slice: &[T]) {
        let table = &mut self.hist;
        // Integers: no NaN or Inf, and the value range comes from the histogram at the end.
        match T::TYPE {
            ScalarType::U8 | ScalarType::U16 | ScalarType::I16 => count_keys(slice, table),
            ScalarType::F32 => {
                for &v in slice {
                    if v.is_nan() {
                        self.nan += 1;
                        continue;
                    }
                    let f = v.to_f64();
                    if f.is_infinite() {
                        self.inf += 1;
                        continue;
                    }
                    self.vmin = self.vmin.min(f);
                    self.vmax = self.vmax.max(f);
                    table[hist_key(v)] += 1;
                }
            }
        }
    }

    /// The 65536-bin histogram (the two halves summed).
    pub(super) fn histogram(&self) -> Vec<u64> {
        let (even, odd) = self.hist.split_at(65536);
        even.iter().zip(odd).map(|(a, b)| a + b).collect()
    }
}

/// Counts the key of every value into a table of two interleaved 65536-bin halves: noisy data
/// hit a few bins over and over, and two halves break the dependency between consecutive
/// increments of the same bin.
fn count_keys<T: Scalar>(values: &[T], table: &mut [u64]) {
    let (even, odd) = table.split_at_mut(65536);
    let mut pairs = values.chunks_exact(2);
    for p in &mut pairs {
        even[hist_key(p[0]) & 0xffff] += 1;
        odd[hist_key(p[1]) & 0xffff] += 1;
    }
    for &v in pairs.remainder() {
        even[hist_key(v) & 0xffff] += 1;
    }
}

/// Folds slice `z` of a level ≥ 1 (values and aux) into the accumulators of the brick rows whose
/// payload contains it: footprint min/max, node and cell error bounds, squared-error sums.
///
/// Per voxel it takes the node bound `max(c − m, M − c)` and the squared-error sum; per cell (this
/// slice and the previous one) the hull bound of the build module's header, separably: a z-pair and
/// x-pair pass in the voxel type, then a y-pair pass. Both reduce each row over every brick
/// column's payload x-range first (one pass over the slice, shared by the brick rows that contain
/// it), then each brick over its payload y-range: plain loops over arrays that vectorize.
pub(super) fn coarse_stats<T: Scalar>(
    lv: &mut Level<T>,
    z: usize,
    slice: &[T],
    aux: &Aux<T>,
    brick: usize,
    apron: usize,
) {
    let [dx, dy, dz] = lv.dims;
    let [nbx, nby, nbz] = lv.bricks;
    let mut sc = std::mem::take(&mut lv.scratch);
    let fz = lv.foot_z(z);
    let foot = &lv.foot;
    // The brick columns' ranges depend only on the level: computed at its first slice.
    if sc.xr.is_empty() {
        sc.xr = (0..nbx)
            .map(|bx| payload_range(bx, brick, apron, dx))
            .collect();
        sc.yr = (0..nby)
            .map(|by| payload_range(by, brick, apron, dy))
            .collect();
        sc.cxr = (0..nbx)
            .map(|bx| cell_range(bx, brick, apron, dx))
            .collect();
        sc.cyr = (0..nby)
            .map(|by| cell_range(by, brick, apron, dy))
            .collect();
        // The level-0 count under a run is separable: (Σ fx over the run) · fy · fz.
        sc.fxsum = sc
            .xr
            .iter()
            .map(|&(x0, x1)| foot[0][x0..x1].iter().sum())
            .collect();
    }
    let (xr, yr, fxsum) = (&sc.xr, &sc.yr, &sc.fxsum);

    // Nodes: one partial accumulator per (row, brick column).
    sc.nodes.resize(dy * nbx, Acc::default());
    sc.nodes
        .par_chunks_mut(nbx)
        .with_min_len(min_rows(dx))
        .enumerate()
        .for_each(|(y, parts)| {
            let fyz = foot[1][y] * fz;
            for ((p, &(x0, x1)), fx) in parts.iter_mut().zip(xr).zip(fxsum) {
                let r = y * dx + x0..y * dx + x1;
                *p = node_run(
                    &slice[r.clone()],
                    &aux.fmin[r.clone()],
                    &aux.fmax[r.clone()],
                    [&aux.s0[r.clone()], &aux.s1[r.clone()], &aux.s2[r]],
                    fx * fyz,
                );
            }
        });
    for r in rows_containing(z, brick, apron, nbz) {
        let accs = row_acc(&mut lv.acc, r, nbx * nby);
        let nodes = &sc.nodes;
        accs.iter_mut().enumerate().for_each(|(bi, acc)| {
            let (bx, by) = (bi % nbx, bi / nbx);
            for y in yr[by].0..yr[by].1 {
                acc.merge(&nodes[y * nbx + bx]);
            }
        });
    }

    // Cells with lower corner z − 1 (or the lone degenerate cell of a one-slice level).
    let (ncx, ncy) = (dx.max(2) - 1, dy.max(2) - 1);
    let cell_z = if z >= 1 {
        Some(z - 1)
    } else if dz == 1 {
        Some(0)
    } else {
        None
    };
    if let Some(cz) = cell_z {
        let (pv, pa): (&[T], &Aux<T>) = if z >= 1 {
            (
                &lv.ring[z - 1 - lv.ring_z0],
                lv.aux_prev.as_ref().expect("previous aux kept"),
            )
        } else {
            (slice, aux)
        };
        // z pair → x pair, per row, in the voxel type: cmin, cmax, mmin, mmax of the four nodes,
        // one array each. NaN values are ignored (an all-NaN hull has cmin NaN); a NaN node's
        // footprint range is empty (+inf, −inf), so it never widens m or M.
        let zero = T::from_f64(0.0);
        for h in &mut sc.hull {
            h.resize(ncx * dy, zero);
        }
        let [h0, h1, h2, h3] = &mut sc.hull;
        h0.par_chunks_mut(ncx)
            .zip(h1.par_chunks_mut(ncx))
            .zip(h2.par_chunks_mut(ncx))
            .zip(h3.par_chunks_mut(ncx))
            .with_min_len(min_rows(dx))
            .enumerate()
            .for_each_init(Vec::new, |zp: &mut Vec<T>, (y, (((o0, o1), o2), o3))| {
                let r = y * dx..(y + 1) * dx;
                zp.resize(4 * dx, zero);
                let (z0, rest) = zp.split_at_mut(dx);
                let (z1, rest) = rest.split_at_mut(dx);
                let (z2, z3) = rest.split_at_mut(dx);
                let pair = |out: &mut [T], a: &[T], b: &[T], f: fn(T, T) -> T| {
                    for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
                        *o = f(a, b);
                    }
                };
                pair(z0, &pv[r.clone()], &slice[r.clone()], T::min_num);
                pair(z1, &pv[r.clone()], &slice[r.clone()], T::max_num);
                pair(z2, &pa.fmin[r.clone()], &aux.fmin[r.clone()], T::min_num);
                pair(z3, &pa.fmax[r.clone()], &aux.fmax[r], T::max_num);
                // x pair: cell cx spans nodes cx and cx + 1 (a one-voxel row has one degenerate cell).
                let sh = if dx > 1 { 1 } else { 0 };
                pair(o0, &z0[..ncx], &z0[sh..sh + ncx], T::min_num);
                pair(o1, &z1[..ncx], &z1[sh..sh + ncx], T::max_num);
                pair(o2, &z2[..ncx], &z2[sh..sh + ncx], T::min_num);
                pair(o3, &z3[..ncx], &z3[sh..sh + ncx], T::max_num);
            });
        // y pair and the bound per cell, reduced per (cell row, brick column) over its payload
        // cells.
        let cxr = &sc.cxr;
        sc.cells.resize(ncy * nbx, 0.0);
        let hull = &sc.hull;
        sc.cells
            .par_chunks_mut(nbx)
            .with_min_len(min_rows(dx))
            .enumerate()
            .for_each(|(cy, out)| {
                let y1 = (cy + 1).min(dy - 1);
                for (o, &(c0, c1)) in out.iter_mut().zip(cxr) {
                    let a: [&[T]; 4] =
                        std::array::from_fn(|i| &hull[i][cy * ncx + c0..cy * ncx + c1]);
                    let b: [&[T]; 4] =
                        std::array::from_fn(|i| &hull[i][y1 * ncx + c0..y1 * ncx + c1]);
                    let mut e = 0.0f64;
                    for k in 0..c1 - c0 {
                        let v = cell_bound(
                            a[0][k].min_num(b[0][k]),
                            a[1][k].max_num(b[1][k]),
                            a[2][k].min_num(b[2][k]),
                            a[3][k].max_num(b[3][k]),
                        );
                        if v > e {
                            e = v;
                        }
                    }
                    *o = e;
                }
            });
        // Only rows next to cz can cover it (their cell ranges reach at most A ≤ B/2 and one
        // cell beyond their core), so the cost per slice does not grow with the level's depth.
        let near = (cz / brick).saturating_sub(2)..(cz / brick + 3).min(nbz);
        for r in near {
            let (lo, hi) = cell_range(r, brick, apron, dz);
            if cz < lo || cz >= hi {
                continue;
            }
            let accs = row_acc(&mut lv.acc, r, nbx * nby);
            let (cells, cyr) = (&sc.cells, &sc.cyr);
            accs.iter_mut().enumerate().for_each(|(bi, acc)| {
                let (bx, by) = (bi % nbx, bi / nbx);
                let (cy0, cy1) = cyr[by];
                for cy in cy0..cy1 {
                    let c = cells[cy * nbx + bx];
                    if c > acc.err {
                        acc.err = c;
                    }
                }
            });
        }
    }
    lv.scratch = sc;
}

/// Footprint statistics of one run of voxels along x: min m, max M, the node bound and the
/// squared-error sum against the level-0 values; `count` is the run's level-0 voxel count.
#[inline]
fn node_run<T: Scalar>(c: &[T], m: &[T], mm: &[T], [s0, s1, s2]: [&[f64]; 3], count: f64) -> Acc {
    let (lo, hi) = m.iter().zip(mm).fold((m[0], mm[0]), |(lo, hi), (&a, &b)| {
        (lo.min_num(a), hi.max_num(b))
    });
    let mut err = 0.0f64;
    // Four partial sums, so the adds do not wait on each other.
    let mut sq = [0.0f64; 4];
    if T::TYPE != ScalarType::F32 {
        // Integer voxels: nothing is NaN or infinite (their sums are finite), so the loop needs no
        // branch; the same partial sums in the same order as the general loop below.
        let n = c.len();
        let (m, mm, s0, s1, s2) = (&m[..n], &mm[..n], &s0[..n], &s1[..n], &s2[..n]);
        let node = |k: usize| {
            let cf = c[k].to_f64();
            let e = (cf - m[k].to_f64()).max(mm[k].to_f64() - cf);
            let t = s2[k] - 2.0 * cf * s1[k] + s0[k] * cf * cf;
            (e, t.max(0.0))
        };
        let mut e4 = [0.0f64; 4];
        for k in (0..n / 4 * 4).step_by(4) {
            for j in 0..4 {
                let (e, t) = node(k + j);
                e4[j] = e4[j].max(e);
                sq[j] += t;
            }
        }
        for k in n / 4 * 4..n {
            let (e, t) = node(k);
            e4[0] = e4[0].max(e);
            sq[k & 3] += t;
        }
        err = e4[0].max(e4[1]).max(e4[2].max(e4[3]));
        return Acc {
            min: lo.to_f64(),
            max: hi.to_f64(),
            err,
            sq: (sq[0] + sq[1]) + (sq[2] + sq[3]),
            count,
            nan: false,
        };
    }
    for (k, (((&v, &m), &mm), ((&s0, &s1), &s2))) in c
        .iter()
        .zip(m)
        .zip(mm)
        .zip(s0.iter().zip(s1).zip(s2))
        .enumerate()
    {
        if v.is_nan() {
            continue;
        }
        let cf = v.to_f64();
        let e = (cf - m.to_f64()).max(mm.to_f64() - cf);
        let e = if e.is_nan() { f64::INFINITY } else { e };
        if e > err {
            err = e;
        }
        // Σ (v − c)² over the non-NaN level-0 values v under the voxel; infinite values make it
        // infinite (inf − inf would otherwise give NaN, which max(0) would drop).
        let t = s2 - 2.0 * cf * s1 + s0 * cf * cf;
        sq[k & 3] += if t.is_nan() {
            f64::INFINITY
        } else {
            t.max(0.0)
        };
    }
    // The footprint holds NaN where fewer of its level-0 voxels are numbers than it has.
    let numbers: f64 = if T::TYPE == ScalarType::F32 {
        s0.iter().sum()
    } else {
        count
    };
    Acc {
        min: lo.to_f64(),
        max: hi.to_f64(),
        err,
        sq: (sq[0] + sq[1]) + (sq[2] + sq[3]),
        count,
        nan: numbers < count,
    }
}

/// The hull bound of one cell from the range of its node values and of their footprints: 0 when
/// every node is NaN, infinite when the bound is not a number (infinite values).
#[inline]
fn cell_bound<T: Scalar>(cmin: T, cmax: T, mmin: T, mmax: T) -> f64 {
    if cmin.is_nan() {
        return 0.0;
    }
    let (cmin, cmax) = (cmin.to_f64(), cmax.to_f64());
    let e = (cmax - mmin.to_f64()).max(mmax.to_f64() - cmin);
    if e.is_nan() { f64::INFINITY } else { e }
}

/// Rows of `row_len` voxels per parallel task: at least 8192 voxels, so the slices of small levels
/// are worked on the calling thread instead of paying a wake-up each.
pub(super) fn min_rows(row_len: usize) -> usize {
    (8192 / row_len.max(1)).max(1)
}

/// Reusable per-level buffers of [`coarse_stats`].
pub(super) struct Scratch<T> {
    /// Node statistics per (row, brick column).
    pub(super) nodes: Vec<Acc>,
    /// z-x hull per (row, cell column): cmin, cmax, mmin, mmax.
    pub(super) hull: [Vec<T>; 4],
    /// Cell bound per (cell row, brick column).
    pub(super) cells: Vec<f64>,
    /// Per brick column and row: payload ranges, cell ranges, and the level-0 footprint width
    /// of each column's payload run.
    pub(super) xr: Vec<(usize, usize)>,
    pub(super) yr: Vec<(usize, usize)>,
    pub(super) cxr: Vec<(usize, usize)>,
    pub(super) cyr: Vec<(usize, usize)>,
    pub(super) fxsum: Vec<f64>,
}

impl<T> Default for Scratch<T> {
    fn default() -> Self {
        Scratch {
            nodes: Vec::new(),
            hull: std::array::from_fn(|_| Vec::new()),
            cells: Vec::new(),
            xr: Vec::new(),
            yr: Vec::new(),
            cxr: Vec::new(),
            cyr: Vec::new(),
            fxsum: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counted_keys_are_the_histogram_keys() {
        // The value range and the rebinned histogram read the counted keys back with key_value,
        // the inverse of hist_key.
        let mut s = Level0Stats::new();
        let v: Vec<i16> = vec![i16::MIN, -1, 0, 1, 1234, i16::MAX];
        s.add(&v);
        let h = s.histogram();
        for &x in &v {
            assert_eq!(h[hist_key(x)], 1, "{x}");
            assert_eq!(key_value::<i16>(hist_key(x)), x as f64);
        }
        let mut s = Level0Stats::new();
        let u: Vec<u16> = vec![0, 7, u16::MAX];
        s.add(&u);
        let h = s.histogram();
        assert!(u.iter().all(|&x| h[hist_key(x)] == 1));
        let mut s = Level0Stats::new();
        s.add(&[0u8, 255, 255]);
        assert_eq!(s.histogram()[255], 2);
    }
}
