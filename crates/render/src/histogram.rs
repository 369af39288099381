//! Value × gradient-magnitude histograms of one store level, for designing 2D transfer functions
//! (Kindlmann & Durkin 1998: materials sit at the bottom, boundaries arch above them).
//!
//! The level is read brick by brick through the store's cache (never a whole level at once), on
//! the current rayon pool, and every voxel of the level is counted once: each brick counts its
//! core voxels only. A voxel's gradient is the central difference of its neighbours along each
//! axis, divided by the level's voxel spacing in world units (`spacing · 2^level`): data units per
//! world unit, as [`crate::TransferFunction2D`] expects, and equal to the ray caster's
//! central-difference gradient at a voxel centre inside the level. At the level's border, where a
//! clamped central difference would halve a ramp's slope, the difference is one-sided (exact for a
//! linear field); along an axis of one voxel the component is 0. Neighbours come from the brick's
//! apron, or with apron 0 from the next brick through an [`Accessor`].
//!
//! Values and gradients are computed in f64: the differences and squares of finite f32 values
//! (up to ±3.4e38, whose squares overflow f32) stay finite, so every finite voxel whose
//! neighbours are finite is binned. A voxel whose value or gradient is not finite (NaN or ±Inf
//! voxels, or such neighbours) is not binned but counted in [`Histogram2D::skipped`]. A store
//! with no finite voxel at all is [`HistogramError::NoFiniteValue`], which counts its +Inf, −Inf
//! and NaN voxels.

use brickvol_store::{Accessor, BrickKey, Store, StoreError};
use brickvol_volume::{Scalar, ScalarType};
use rayon::prelude::*;

/// A value × gradient-magnitude histogram of one level (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram2D {
    /// The level counted.
    pub level: usize,
    /// Bins along value and along gradient magnitude.
    pub bins: [usize; 2],
    /// The value axis: bin `i` holds `[lo + i·w, lo + (i+1)·w)` with `w = (hi − lo) / bins[0]`,
    /// the last bin closed at `hi`.
    pub value_range: [f64; 2],
    /// The gradient-magnitude axis in data units per world unit, `[0, max]` unless asked otherwise.
    pub gradient_range: [f64; 2],
    /// `bins[1]` rows of `bins[0]` counts: the count of value bin `i` and gradient bin `j` is at
    /// `j · bins[0] + i` (row 0 is the flattest).
    pub counts: Vec<u64>,
    /// Voxels binned (the sum of `counts`).
    pub counted: u64,
    /// Voxels not binned: a value or a gradient that is not finite.
    pub skipped: u64,
    /// Binned voxels outside the ranges, counted in the nearest edge bin.
    pub clamped: u64,
}

impl Histogram2D {
    /// The count of value bin `i`, gradient bin `j`.
    pub fn count(&self, i: usize, j: usize) -> u64 {
        self.counts[j * self.bins[0] + i]
    }

    /// Every voxel of the level: binned or skipped.
    pub fn voxels(&self) -> u64 {
        self.counted + self.skipped
    }

    /// The largest count of a bin.
    pub fn max_count(&self) -> u64 {
        self.counts.iter().copied().max().unwrap_or(0)
    }

    /// The marginal histogram over values (summed over gradients).
    pub fn value_marginal(&self) -> Vec<u64> {
        let mut m = vec![0u64; self.bins[0]];
        for row in self.counts.chunks(self.bins[0]) {
            for (a, &c) in m.iter_mut().zip(row) {
                *a += c;
            }
        }
        m
    }
}

/// What to count (see [`histogram_2d_with`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram2DOptions {
    /// The level (0 = finest); [`coarse_level`] picks one of a given size.
    pub level: usize,
    /// Bins along value and along gradient magnitude (each ≥ 1, at most 2^22 in all).
    pub bins: [usize; 2],
    /// The value axis; `None`: the store's value range.
    pub value_range: Option<[f64; 2]>,
    /// The top of the gradient axis (its bottom is 0); `None`: the level's largest finite gradient,
    /// found in a first pass over the bricks.
    pub gradient_max: Option<f64>,
}

/// What went wrong counting.
#[derive(Debug, thiserror::Error)]
pub enum HistogramError {
    /// An option is out of range.
    #[error("histogram: {0}")]
    Invalid(String),
    /// The store holds no finite value (its value range is empty): nothing to count. Level 0's
    /// voxels by kind.
    #[error(
        "the store holds no finite value: of its {voxels} voxels, {pos_inf} are +Inf, {neg_inf} \
         −Inf and {nan} NaN; there is nothing to count"
    )]
    NoFiniteValue {
        /// Level 0's voxels.
        voxels: u64,
        /// Those that are +Inf.
        pos_inf: u64,
        /// Those that are −Inf.
        neg_inf: u64,
        /// Those that are NaN.
        nan: u64,
    },
    /// The store could not deliver a brick.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// The finest level with at most `max_voxels` voxels (the coarsest level when none is that small):
/// a level small enough to scan in a moment that still resolves the boundaries a 2D transfer
/// function is designed for. 2^24 voxels (a 256³ level) is a good default.
pub fn coarse_level(store: &Store, max_voxels: u64) -> usize {
    let levels = store.layout().levels();
    levels
        .iter()
        .position(|l| l.dims.iter().map(|&d| d as u64).product::<u64>() <= max_voxels)
        .unwrap_or(levels.len() - 1)
}

/// The value × gradient-magnitude histogram of `level` with `bins_v × bins_g` bins over the
/// store's value range and the gradients `[0, largest]` (two passes over the level's bricks).
pub fn histogram_2d(
    store: &Store,
    level: usize,
    bins_v: usize,
    bins_g: usize,
) -> Result<Histogram2D, HistogramError> {
    histogram_2d_with(
        store,
        &Histogram2DOptions {
            level,
            bins: [bins_v, bins_g],
            value_range: None,
            gradient_max: None,
        },
    )
}

/// The value × gradient-magnitude histogram of `opts.level` (see [`Histogram2DOptions`]). A value
/// range of one value is widened to `[v − 0.5, v + 0.5]`, a gradient maximum of 0 (a constant
/// level) to 1.
pub fn histogram_2d_with(
    store: &Store,
    opts: &Histogram2DOptions,
) -> Result<Histogram2D, HistogramError> {
    let [bv, bg] = opts.bins;
    if bv == 0 || bg == 0 || bv.checked_mul(bg).is_none_or(|n| n > 1 << 22) {
        return Err(HistogramError::Invalid(format!(
            "{bv} × {bg} bins: give at least 1 along each axis and at most 2^22 in all (e.g. \
             256 × 128)"
        )));
    }
    if opts.level >= store.level_count() {
        return Err(HistogramError::Invalid(format!(
            "level {}: the store has levels 0..={}",
            opts.level,
            store.level_count() - 1
        )));
    }
    let [mut vlo, mut vhi] = match opts.value_range.or(store.manifest().value_range) {
        Some(r) => r,
        None => return Err(no_finite_value(store)?),
    };
    if !(vlo.is_finite() && vhi.is_finite() && vlo <= vhi) {
        return Err(HistogramError::Invalid(format!(
            "value range [{vlo}, {vhi}]: give two finite values, lo ≤ hi"
        )));
    }
    if vlo == vhi {
        (vlo, vhi) = (vlo - 0.5, vhi + 0.5);
    }
    if let Some(g) = opts.gradient_max
        && !(g.is_finite() && g > 0.0)
    {
        return Err(HistogramError::Invalid(format!(
            "gradient maximum {g}: give a positive finite number (data units per world unit)"
        )));
    }
    match store.scalar() {
        ScalarType::U8 => count::<u8>(store, opts, [vlo, vhi]),
        ScalarType::U16 => count::<u16>(store, opts, [vlo, vhi]),
        ScalarType::I16 => count::<i16>(store, opts, [vlo, vhi]),
        ScalarType::F32 => count::<f32>(store, opts, [vlo, vhi]),
    }
}

/// The largest finite gradient magnitude (data units per world unit) of a level's voxels, with the
/// gradients of [`histogram_2d`]; 0 for a constant level.
pub fn max_gradient(store: &Store, level: usize) -> Result<f64, HistogramError> {
    if level >= store.level_count() {
        return Err(HistogramError::Invalid(format!(
            "level {level}: the store has levels 0..={}",
            store.level_count() - 1
        )));
    }
    Ok(match store.scalar() {
        ScalarType::U8 => max_gradient_typed::<u8>(store, level)?,
        ScalarType::U16 => max_gradient_typed::<u16>(store, level)?,
        ScalarType::I16 => max_gradient_typed::<i16>(store, level)?,
        ScalarType::F32 => max_gradient_typed::<f32>(store, level)?,
    })
}

fn max_gradient_typed<T: Scalar>(store: &Store, level: usize) -> Result<f64, StoreError> {
    scan::<T, f64>(
        store,
        level,
        || 0.0,
        |m, _v, g, _n| {
            if g.is_finite() {
                *m = m.max(g);
            }
        },
        f64::max,
    )
}

/// [`HistogramError::NoFiniteValue`] with level 0's voxels counted by kind (only the float type
/// can hold no finite value).
fn no_finite_value(store: &Store) -> Result<HistogramError, StoreError> {
    let [pos_inf, neg_inf, nan, finite] = match store.scalar() {
        ScalarType::F32 => count_kinds::<f32>(store)?,
        ScalarType::U8 => count_kinds::<u8>(store)?,
        ScalarType::U16 => count_kinds::<u16>(store)?,
        ScalarType::I16 => count_kinds::<i16>(store)?,
    };
    Ok(HistogramError::NoFiniteValue {
        voxels: pos_inf + neg_inf + nan + finite,
        pos_inf,
        neg_inf,
        nan,
    })
}

/// Level 0's voxels that are +Inf, −Inf, NaN and finite, brick by brick (core voxels).
fn count_kinds<T: Scalar>(store: &Store) -> Result<[u64; 4], StoreError> {
    let kind = |v: f64| -> usize {
        if v.is_nan() {
            2
        } else if v == f64::INFINITY {
            0
        } else if v == f64::NEG_INFINITY {
            1
        } else {
            3
        }
    };
    let keys: Vec<BrickKey> = store
        .level_table(0)?
        .iter()
        .map(|r| BrickKey::new(0, r.coord))
        .collect();
    keys.par_iter()
        .try_fold(
            || [0u64; 4],
            |mut c, &key| {
                let brick = store.brick(key)?;
                let view = brick.view::<T>().expect("the store's type");
                let place = *view.place();
                let (lo, hi) = (place.core_lo, place.core_hi);
                if let Some(u) = view.uniform_value() {
                    c[kind(u.to_f64())] += (0..3).map(|a| (hi[a] - lo[a]) as u64).product::<u64>();
                    return Ok(c);
                }
                for k in lo[2]..hi[2] {
                    for j in lo[1]..hi[1] {
                        for i in lo[0]..hi[0] {
                            c[kind(view.voxel([i, j, k]).to_f64())] += 1;
                        }
                    }
                }
                Ok::<_, StoreError>(c)
            },
        )
        .try_reduce(
            || [0u64; 4],
            |a, b| Ok(std::array::from_fn(|i| a[i] + b[i])),
        )
}

fn count<T: Scalar>(
    store: &Store,
    opts: &Histogram2DOptions,
    [vlo, vhi]: [f64; 2],
) -> Result<Histogram2D, HistogramError> {
    let gmax = match opts.gradient_max {
        Some(g) => g,
        None => max_gradient_typed::<T>(store, opts.level)?,
    };
    let gmax = if gmax > 0.0 { gmax } else { 1.0 };
    let [bv, bg] = opts.bins;
    struct Partial {
        counts: Vec<u64>,
        counted: u64,
        skipped: u64,
        clamped: u64,
    }
    let new = || Partial {
        counts: vec![0; bv * bg],
        counted: 0,
        skipped: 0,
        clamped: 0,
    };
    let (sv, sg) = (bv as f64 / (vhi - vlo), bg as f64 / gmax);
    // The bin of x, and whether x was outside [0, n) before clamping (the top edge itself is in).
    let bin = |t: f64, n: usize, top: bool| -> (usize, bool) {
        if t < 0.0 {
            (0, true)
        } else if t >= n as f64 {
            (n - 1, !top)
        } else {
            (t as usize, false)
        }
    };
    let p = scan::<T, Partial>(
        store,
        opts.level,
        new,
        |p, v, g, n| {
            if !(v.is_finite() && g.is_finite()) {
                p.skipped += n;
                return;
            }
            let (i, ci) = bin((v - vlo) * sv, bv, v == vhi);
            let (j, cj) = bin(g * sg, bg, g == gmax);
            p.counts[j * bv + i] += n;
            p.counted += n;
            if ci || cj {
                p.clamped += n;
            }
        },
        |mut a, b| {
            for (x, y) in a.counts.iter_mut().zip(&b.counts) {
                *x += y;
            }
            a.counted += b.counted;
            a.skipped += b.skipped;
            a.clamped += b.clamped;
            a
        },
    )?;
    Ok(Histogram2D {
        level: opts.level,
        bins: opts.bins,
        value_range: [vlo, vhi],
        gradient_range: [0.0, gmax],
        counts: p.counts,
        counted: p.counted,
        skipped: p.skipped,
        clamped: p.clamped,
    })
}

/// Calls `f(state, value, gradient magnitude, voxels)` for every voxel of `level` (runs of equal
/// voxels at once: a uniform brick's core), brick by brick in parallel, each thread folding into
/// its own `init()` state, merged with `merge`.
fn scan<T: Scalar, S: Send>(
    store: &Store,
    level: usize,
    init: impl Fn() -> S + Sync + Send,
    f: impl Fn(&mut S, f64, f64, u64) + Sync + Send,
    merge: impl Fn(S, S) -> S + Sync + Send,
) -> Result<S, StoreError> {
    let keys: Vec<BrickKey> = store
        .level_table(level)?
        .iter()
        .map(|r| BrickKey::new(level as u32, r.coord))
        .collect();
    let lay = store.layout();
    let dims = lay.level(level).expect("level checked").dims;
    let h: [f64; 3] =
        std::array::from_fn(|a| lay.grid().spacing[a] * brickvol_store::Layout::scale(level));
    let apron = lay.apron();
    keys.par_iter()
        .try_fold(
            || (init(), None::<Accessor<'_, T>>),
            |(mut s, mut acc), &key| {
                scan_brick::<T>(store, key, dims, h, apron, &mut acc, |v, g, n| {
                    f(&mut s, v, g, n)
                })?;
                Ok::<_, StoreError>((s, acc))
            },
        )
        .map(|r| r.map(|(s, _)| s))
        .try_reduce(&init, |a, b| Ok(merge(a, b)))
}

/// One brick's core voxels with their gradients (see the module documentation).
fn scan_brick<'s, T: Scalar>(
    store: &'s Store,
    key: BrickKey,
    dims: [usize; 3],
    h: [f64; 3],
    apron: usize,
    acc: &mut Option<Accessor<'s, T>>,
    mut f: impl FnMut(f64, f64, u64),
) -> Result<(), StoreError> {
    let brick = store.brick(key)?;
    let view = brick.view::<T>().expect("the store's type");
    let place = *view.place();
    let (lo, hi, e) = (place.core_lo, place.core_hi, place.edge);
    let o = place.origin;
    if let Some(u) = view.uniform_value()
        && apron >= 1
    {
        // Every payload voxel is `u`, and with an apron every neighbour inside the level is in
        // the payload: the gradient is 0 throughout.
        let n = (0..3).map(|a| (hi[a] - lo[a]) as u64).product();
        f(u.to_f64(), 0.0, n);
        return Ok(());
    }
    // Per axis and payload-local coordinate c: the payload-local neighbours (clamped to the level:
    // one-sided at its border) and 1 / their distance in world units (0 on a one-voxel axis).
    let stencil: [Vec<(i64, i64, f64)>; 3] = std::array::from_fn(|a| {
        (0..e as i64)
            .map(|c| {
                let x = o[a] + c;
                let lo = if x > 0 { c - 1 } else { c };
                let hi = if x + 1 < dims[a] as i64 { c + 1 } else { c };
                let inv = if hi > lo {
                    1.0 / ((hi - lo) as f64 * h[a])
                } else {
                    0.0
                };
                (lo, hi, inv)
            })
            .collect()
    });
    let mut neighbour = |p: [i64; 3]| -> Result<f64, StoreError> {
        if p.iter().all(|&c| (0..e as i64).contains(&c)) {
            return Ok(view.voxel(p.map(|c| c as usize)).to_f64());
        }
        // Only with apron 0: the neighbour is in the next brick.
        if acc.is_none() {
            *acc = Some(Accessor::new(store, key.level as usize)?);
        }
        let a = acc.as_mut().expect("just made");
        Ok(a.voxel(std::array::from_fn(|k| o[k] + p[k]))?.to_f64())
    };
    for k in lo[2]..hi[2] {
        for j in lo[1]..hi[1] {
            for i in lo[0]..hi[0] {
                let v = view.voxel([i, j, k]).to_f64();
                let own = [i as i64, j as i64, k as i64];
                let mut g2 = 0.0f64;
                for (a, st) in stencil.iter().enumerate() {
                    let (l, r, inv) = st[own[a] as usize];
                    if inv == 0.0 {
                        continue;
                    }
                    let (mut pl, mut pr) = (own, own);
                    pl[a] = l;
                    pr[a] = r;
                    let d = (neighbour(pr)? - neighbour(pl)?) * inv;
                    g2 += d * d;
                }
                f(v, g2.sqrt(), 1);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use brickvol_store::{BuildOptions, NoProgress, build};
    use brickvol_volume::{Grid, MemoryReader};

    fn store_of<T: Scalar>(
        dir: &std::path::Path,
        grid: Grid,
        values: &[T],
        brick: usize,
        apron: usize,
    ) -> Store {
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let id = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let out = dir.join(format!("v{id}.bvol"));
        let mut r = MemoryReader::new(grid, values);
        let opts = BuildOptions {
            brick,
            apron,
            ..Default::default()
        };
        build(&mut r, &out, &opts, &NoProgress).expect("build");
        Store::open(&out).expect("open")
    }

    /// x + 2y + 3z in voxel indices over `dims`.
    fn ramp(dims: [usize; 3]) -> Vec<u16> {
        let mut v = Vec::with_capacity(dims.iter().product());
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    v.push((x + 2 * y + 3 * z) as u16);
                }
            }
        }
        v
    }

    #[test]
    fn a_ramp_falls_in_one_gradient_bin_at_every_level_and_apron() {
        let dir = tempfile::tempdir().unwrap();
        // Dims a multiple of 4, so that levels 0..2 of the box filter stay exact ramps.
        let dims = [24, 20, 16];
        let spacing = [0.5, 1.0, 2.0];
        let want =
            ((1.0f64 / 0.5).powi(2) + (2.0f64 / 1.0).powi(2) + (3.0f64 / 2.0).powi(2)).sqrt();
        for apron in [0, 1, 2] {
            let store = store_of(
                dir.path(),
                Grid::new(dims).with_spacing(spacing),
                &ramp(dims),
                8,
                apron,
            );
            for level in 0..3 {
                let g = max_gradient(&store, level).unwrap();
                assert!(
                    (g - want).abs() < 1e-4 * want,
                    "apron {apron} level {level}: {g}"
                );
                // A gradient axis putting the slope in the middle of bin 8.
                let h = histogram_2d_with(
                    &store,
                    &Histogram2DOptions {
                        level,
                        bins: [32, 16],
                        value_range: None,
                        gradient_max: Some(want * 16.0 / 8.5),
                    },
                )
                .unwrap();
                let n: u64 = ((dims[0] * dims[1] * dims[2]) >> (3 * level)) as u64;
                assert_eq!(h.voxels(), n, "every voxel once");
                assert_eq!((h.counted, h.skipped, h.clamped), (n, 0, 0));
                assert_eq!(h.counts.iter().sum::<u64>(), n);
                for j in 0..16 {
                    let row: u64 = (0..32).map(|i| h.count(i, j)).sum();
                    assert_eq!(row, if j == 8 { n } else { 0 }, "level {level} row {j}");
                }
                // The default axis ends at the slope itself: the top bin.
                let d = histogram_2d(&store, level, 32, 16).unwrap();
                assert_eq!(d.gradient_range, [0.0, g]);
                assert_eq!((0..32).map(|i| d.count(i, 15)).sum::<u64>(), n);
                // The values: the marginal equals a plain count of the level's voxels.
                let vals: Vec<u16> = store
                    .read_region(
                        level,
                        brickvol_volume::Region::whole(store.layout().level(level).unwrap().dims),
                    )
                    .unwrap();
                let [lo, hi] = d.value_range;
                let mut want_m = vec![0u64; 32];
                for v in vals {
                    let t = ((f64::from(v) - lo) * 32.0 / (hi - lo)) as usize;
                    want_m[t.min(31)] += 1;
                }
                assert_eq!(d.value_marginal(), want_m);
            }
        }
    }

    #[test]
    fn constants_nan_and_bad_options() {
        let dir = tempfile::tempdir().unwrap();
        // A constant volume: one bin, gradient 0, the range widened.
        let store = store_of(dir.path(), Grid::new([9, 5, 3]), &[7u8; 135], 4, 1);
        let h = histogram_2d(&store, 0, 4, 4).unwrap();
        assert_eq!(h.value_range, [6.5, 7.5]);
        assert_eq!(h.gradient_range, [0.0, 1.0]);
        assert_eq!(h.count(2, 0), 135);
        // NaN voxels (and their neighbours' gradients) are skipped, still counted once.
        let mut v: Vec<f32> = (0..10 * 10 * 10).map(|i| (i % 10) as f32).collect();
        v[555] = f32::NAN;
        let store = store_of(dir.path(), Grid::new([10, 10, 10]), &v, 4, 1);
        let h = histogram_2d(&store, 0, 10, 4).unwrap();
        assert_eq!(h.voxels(), 1000);
        assert_eq!(h.skipped, 7, "the NaN voxel and its 6 neighbours");
        // Bad options say what to give.
        let e = histogram_2d(&store, 9, 10, 4).unwrap_err().to_string();
        assert!(e.contains("level 9") && e.contains("0..=2"), "{e}");
        let e = histogram_2d(&store, 0, 0, 4).unwrap_err().to_string();
        assert!(e.contains("at least 1"), "{e}");
        let e = histogram_2d_with(
            &store,
            &Histogram2DOptions {
                level: 0,
                bins: [4, 4],
                value_range: None,
                gradient_max: Some(-1.0),
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("gradient maximum -1"), "{e}");
        assert_eq!(coarse_level(&store, 1000), 0);
        assert_eq!(coarse_level(&store, 999), 1);
        assert_eq!(coarse_level(&store, 27), 2);
        assert_eq!(
            coarse_level(&store, 1),
            2,
            "the coarsest when none is small enough"
        );
    }

    #[test]
    fn finite_values_near_1e30_are_counted_with_finite_gradients() {
        let dir = tempfile::tempdir().unwrap();
        // 16³ values of ±(0.5 … 1.5)·1e30, alternating in sign along x: the differences are
        // finite in f32 (≤ 3e30) but their squares (≤ 9e60) are not.
        let dims = [16usize, 16, 16];
        let v: Vec<f32> = (0..4096)
            .map(|i: usize| {
                let sign = if i.is_multiple_of(2) { 1.0 } else { -1.0 };
                sign * (0.5 + (i % 7) as f32 / 6.0) * 1e30
            })
            .collect();
        for apron in [0, 1] {
            let store = store_of(dir.path(), Grid::new(dims), &v, 8, apron);
            let g = max_gradient(&store, 0).unwrap();
            assert!(g.is_finite() && g > 1e30, "apron {apron}: gradient {g}");
            let h = histogram_2d(&store, 0, 16, 8).unwrap();
            assert_eq!(h.voxels(), 4096);
            assert_eq!(
                (h.counted, h.skipped),
                (4096, 0),
                "apron {apron}: every finite voxel binned"
            );
            assert_eq!(h.counts.iter().sum::<u64>(), 4096);
            assert_eq!(h.gradient_range, [0.0, g]);
        }
    }

    #[test]
    fn a_store_without_finite_values_says_what_it_holds() {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of(
            dir.path(),
            Grid::new([16, 16, 16]),
            &[f32::INFINITY; 4096],
            8,
            1,
        );
        let e = histogram_2d(&store, 0, 4, 4).unwrap_err();
        assert!(
            matches!(
                e,
                HistogramError::NoFiniteValue {
                    voxels: 4096,
                    pos_inf: 4096,
                    neg_inf: 0,
                    nan: 0
                }
            ),
            "{e:?}"
        );
        let m = e.to_string();
        assert!(!m.contains("all NaN"), "{m}");
        assert!(m.contains("4096 are +Inf") && m.contains("0 NaN"), "{m}");
        // Mixed: 1000 NaN, 96 −Inf, the rest +Inf, over bricks with an apron of 0.
        let v: Vec<f32> = (0..4096)
            .map(|i| match i {
                0..1000 => f32::NAN,
                1000..1096 => f32::NEG_INFINITY,
                _ => f32::INFINITY,
            })
            .collect();
        let store = store_of(dir.path(), Grid::new([16, 16, 16]), &v, 8, 0);
        let m = histogram_2d(&store, 0, 4, 4).unwrap_err().to_string();
        assert!(m.contains("3000 are +Inf, 96 −Inf and 1000 NaN"), "{m}");
    }

    #[test]
    fn out_of_range_values_go_to_the_edge_bins() {
        let dir = tempfile::tempdir().unwrap();
        let dims = [16, 8, 8];
        let store = store_of(dir.path(), Grid::new(dims), &ramp(dims), 8, 1);
        let h = histogram_2d_with(
            &store,
            &Histogram2DOptions {
                level: 0,
                bins: [4, 2],
                value_range: Some([10.0, 20.0]),
                gradient_max: Some(1.0),
            },
        )
        .unwrap();
        let n = 16 * 8 * 8;
        assert_eq!(h.counted, n);
        // Every gradient (√14) is above 1; values outside [10, 20] too.
        let inside = ramp(dims)
            .iter()
            .filter(|&&v| (10..=20).contains(&v))
            .count() as u64;
        assert_eq!(h.clamped, n);
        assert_eq!((0..4).map(|i| h.count(i, 1)).sum::<u64>(), n);
        assert!(inside > 0 && inside < n);
    }
}
