//! The trilinear interpolation kernel every sampler of the store uses, with an SSE2 path for 8- and
//! 16-bit voxels.
//!
//! The arithmetic is fixed: the 8 corners as f32, `lerp(a, b, t) = a + (b − a)·t` along x (four
//! pairs), then y (two), then z. The SSE2 path computes the same IEEE operations four lanes at a
//! time, so its results are bit-identical to the scalar path (Rust never contracts to FMA).
//!
//! The SSE2 path reads each x pair of corners with one unaligned load. Where the caller clamps x at
//! the payload's last voxel (`dx = 0`, which it does only with `t_x = 0`), the load still reads
//! the next voxel: `a + (b − a)·0 = a` for any finite `b`, which integer voxels always are.
//!
//! # Non-finite values
//! Where the f32 arithmetic gives a result that is not finite — a corner is ±Inf or NaN (with
//! weight 0 too: `Inf − Inf` and `NaN · 0` are NaN), or finite corners near ±`f32::MAX` overflow
//! their difference — the sample is, instead:
//! - with all eight corners finite, the same trilinear interpolation in f64, rounded to f32
//!   (finite: a convex combination of finite values);
//! - otherwise the value of the **nearest corner** (per axis the upper corner where its weight is
//!   ≥ 0.5, the lower one below): ±Inf voxels show as nearest-neighbour cubes of ±Inf, and NaN
//!   stays "no data" in the cube around a NaN voxel, while a sample nearest to a finite voxel
//!   takes that voxel's value.
//!
//! The check is on the result (one `is_finite` per f32 sample; integer voxels are always finite
//! and never take it), so finite data interpolate exactly as before, and the SSE2 path (integer
//! voxels only) is untouched. Every sampler of the store (brick views, their batches, the
//! accessor across bricks) follows this rule, so bricked and unbricked samples stay equal.
//!
//! This module and `mmap.rs` hold the store's only `unsafe`: unaligned loads behind one bounds
//! check, SSE2 intrinsics (always present on x86_64) and float-to-int conversions of clamped values.
#![allow(unsafe_code)]

use brickvol_volume::{Scalar, ScalarType};

/// `a + (b − a)·t`: exact at `t = 0` for finite values and wherever `a == b`.
#[inline(always)]
pub fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// Trilinear interpolation of the cell whose corner `(0,0,0)` is `s[base]`, with per-axis strides
/// `dx ∈ {0, 1}`, `dy`, `dz` (0 on an axis clamped at the payload's edge, where the weight must be
/// 0) and weights `t`. Panics if a corner lies outside `s`.
#[inline(always)]
pub(crate) fn interp<T: Scalar>(
    s: &[T],
    base: usize,
    [dx, dy, dz]: [usize; 3],
    t: [f32; 3],
) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if T::TYPE != ScalarType::F32 && base + dz + dy + 1 < s.len() {
        return sse2::interp_pairs(s, base, dy, dz, t);
    }
    let v = |o: usize| s[base + o].to_f32();
    let c00 = lerp(v(0), v(dx), t[0]);
    let c10 = lerp(v(dy), v(dy + dx), t[0]);
    let c01 = lerp(v(dz), v(dz + dx), t[0]);
    let c11 = lerp(v(dz + dy), v(dz + dy + dx), t[0]);
    let r = lerp(lerp(c00, c10, t[1]), lerp(c01, c11, t[1]), t[2]);
    if T::TYPE == ScalarType::F32 && !r.is_finite() {
        let corners =
            std::array::from_fn(|n| v((n & 1) * dx + (n >> 1 & 1) * dy + (n >> 2 & 1) * dz));
        return non_finite(&corners, t);
    }
    r
}

/// A sample whose f32 trilinear value is not finite, from its eight corners (`n`: bit 0 the x
/// corner, bit 1 y, bit 2 z) and weights: the f64 interpolation where every corner is finite,
/// else the nearest corner (see the module documentation).
#[cold]
#[inline(never)]
pub(crate) fn non_finite(v: &[f32; 8], t: [f32; 3]) -> f32 {
    if v.iter().all(|c| c.is_finite()) {
        let l = |a: f64, b: f64, t: f32| a + (b - a) * f64::from(t);
        let x: [f64; 4] =
            std::array::from_fn(|k| l(f64::from(v[2 * k]), f64::from(v[2 * k + 1]), t[0]));
        let y0 = l(x[0], x[1], t[1]);
        let y1 = l(x[2], x[3], t[1]);
        return l(y0, y1, t[2]) as f32;
    }
    let n =
        usize::from(t[0] >= 0.5) | usize::from(t[1] >= 0.5) << 1 | usize::from(t[2] >= 0.5) << 2;
    v[n]
}

/// Trilinear sample at payload-local `p` of a payload of edge `e` (`top = e − 1`), clamped into
/// `[0, top]` per axis (NaN → 0). Corners `floor(p)` and `floor(p) + 1`, the same voxel at the
/// last one.
#[inline(always)]
pub(crate) fn sample<T: Scalar>(s: &[T], e: usize, top: f32, p: [f32; 3]) -> f32 {
    // max/min (not clamp) so that NaN becomes 0.
    let c = [
        p[0].max(0.0).min(top),
        p[1].max(0.0).min(top),
        p[2].max(0.0).min(top),
    ];
    // SAFETY: every c is finite and in [0, top], top < 2^31: the conversions are exact floors.
    let f: [usize; 3] = unsafe {
        [
            c[0].to_int_unchecked::<i32>() as usize,
            c[1].to_int_unchecked::<i32>() as usize,
            c[2].to_int_unchecked::<i32>() as usize,
        ]
    };
    #[cfg(target_arch = "x86_64")]
    if T::TYPE != ScalarType::F32 && c[1] < top && c[2] < top {
        // Integers: at x = top take the cell below with weight 1, `a + (b − a)·1 = b` exactly
        // (integer values are exact in f32), so every sample has a full x pair in the payload.
        let fx = f[0].min(e - 2);
        let t = [c[0] - fx as f32, c[1] - f[1] as f32, c[2] - f[2] as f32];
        return sse2::interp_pairs(s, (f[2] * e + f[1]) * e + fx, e, e * e, t);
    }
    let t = [c[0] - f[0] as f32, c[1] - f[1] as f32, c[2] - f[2] as f32];
    let base = (f[2] * e + f[1]) * e + f[0];
    let step = [
        (f[0] + 1 < e) as usize,
        (f[1] + 1 < e) as usize * e,
        (f[2] + 1 < e) as usize * e * e,
    ];
    interp(s, base, step, t)
}

/// [`sample`] at every point of `ps` into `out` (equal lengths), bit for bit: 8- and 16-bit
/// voxels four points at a time in SSE2 lanes (clamps, floors, weights and the three lerps of
/// four samples per instruction), points whose cell touches the payload's far y or z face and
/// f32 voxels one at a time.
pub(crate) fn sample_many<T: Scalar>(
    s: &[T],
    e: usize,
    top: f32,
    ps: &[[f32; 3]],
    out: &mut [f32],
) {
    assert_eq!(ps.len(), out.len(), "one output per point");
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if T::TYPE != ScalarType::F32 && e >= 2 {
        assert!(s.len() >= e * e * e, "a payload holds edge³ voxels");
        for (p, o) in ps.chunks_exact(4).zip(out.chunks_exact_mut(4)) {
            let (p, o): (&[[f32; 3]; 4], &mut [f32; 4]) =
                (p.try_into().expect("4"), o.try_into().expect("4"));
            if !sse2::sample4(s, e, top, p, o) {
                for (o, &p) in o.iter_mut().zip(p) {
                    *o = sample(s, e, top, p);
                }
            }
        }
        done = ps.len() / 4 * 4;
    }
    for (o, &p) in out[done..].iter_mut().zip(&ps[done..]) {
        *o = sample(s, e, top, p);
    }
}

#[cfg(target_arch = "x86_64")]
mod sse2 {
    use std::arch::x86_64::*;

    use brickvol_volume::{Scalar, ScalarType};

    use super::lerp;

    /// Voxels `p[0]` and `p[1]` of an 8- or 16-bit type in one 32-bit lane (low voxel in the low
    /// bits).
    ///
    /// # Safety
    /// `p` and `p + 1` are readable; `T` is not f32.
    #[inline(always)]
    unsafe fn load_pair<T: Scalar>(p: *const T) -> i32 {
        // SAFETY: the caller's; unaligned reads of plain integers.
        unsafe {
            match T::TYPE {
                ScalarType::U8 => p.cast::<u16>().read_unaligned() as i32,
                _ => p.cast::<i32>().read_unaligned(),
            }
        }
    }

    /// Four lanes of [`load_pair`] split into the low (x) and high (x + 1) voxels, as f32.
    #[inline(always)]
    fn split_pairs<T: Scalar>(v: __m128i) -> (__m128, __m128) {
        // SAFETY: SSE2 is part of x86_64.
        unsafe {
            let (lo, hi) = match T::TYPE {
                ScalarType::U8 => (
                    _mm_and_si128(v, _mm_set1_epi32(0xff)),
                    _mm_srli_epi32::<8>(v),
                ),
                ScalarType::U16 => (
                    _mm_and_si128(v, _mm_set1_epi32(0xffff)),
                    _mm_srli_epi32::<16>(v),
                ),
                ScalarType::I16 => (
                    _mm_srai_epi32::<16>(_mm_slli_epi32::<16>(v)),
                    _mm_srai_epi32::<16>(v),
                ),
                ScalarType::F32 => unreachable!("f32 takes the scalar path"),
            };
            (_mm_cvtepi32_ps(lo), _mm_cvtepi32_ps(hi))
        }
    }

    /// The x pairs of the four cell edges at `base`, `base + dy`, `base + dz`, `base + dy + dz`,
    /// loaded two voxels at a time and split into the low (x) and high (x + 1) voxels.
    #[inline(always)]
    pub(super) fn interp_pairs<T: Scalar>(
        s: &[T],
        base: usize,
        dy: usize,
        dz: usize,
        t: [f32; 3],
    ) -> f32 {
        // One bounds check for all eight corners: the window ends after the last pair.
        let w = &s[base..base + dz + dy + 2];
        let p = w.as_ptr();
        // SAFETY: each read covers elements o and o + 1 with o + 1 ≤ dz + dy + 1 < w.len(); they
        // are unaligned reads of plain integers. SSE2 is part of x86_64.
        unsafe {
            let pair = |o: usize| load_pair(p.add(o));
            let (a, b) =
                split_pairs::<T>(_mm_set_epi32(pair(dz + dy), pair(dz), pair(dy), pair(0)));
            // Lanes: x00, x10, x01, x11 (y, z of the edge).
            let x = _mm_add_ps(a, _mm_mul_ps(_mm_sub_ps(b, a), _mm_set1_ps(t[0])));
            let hi = _mm_shuffle_ps::<0b11_11_01_01>(x, x);
            let y = _mm_add_ps(x, _mm_mul_ps(_mm_sub_ps(hi, x), _mm_set1_ps(t[1])));
            let y0 = _mm_cvtss_f32(y);
            let y1 = _mm_cvtss_f32(_mm_movehl_ps(y, y));
            lerp(y0, y1, t[2])
        }
    }

    /// Four samples of [`super::sample`]'s integer path, one per lane; `false` (nothing written)
    /// when a point's cell touches the payload's far y or z face, which the caller samples one at
    /// a time. `s` holds at least `e³` voxels, `e ≥ 2`.
    #[inline(always)]
    pub(super) fn sample4<T: Scalar>(
        s: &[T],
        e: usize,
        top: f32,
        p: &[[f32; 3]; 4],
        out: &mut [f32; 4],
    ) -> bool {
        debug_assert!(e >= 2 && s.len() >= e * e * e);
        // SAFETY: SSE2 is part of x86_64. Every read is checked below to lie in `s`.
        unsafe {
            let (zero, topv) = (_mm_setzero_ps(), _mm_set1_ps(top));
            // max(p, 0) takes 0 for a NaN p (the second operand), then min(·, top): f32::max/min.
            let clamp = |a: usize| {
                let v = _mm_set_ps(p[3][a], p[2][a], p[1][a], p[0][a]);
                _mm_min_ps(_mm_max_ps(v, zero), topv)
            };
            let (cx, cy, cz) = (clamp(0), clamp(1), clamp(2));
            let inside = _mm_and_ps(_mm_cmplt_ps(cy, topv), _mm_cmplt_ps(cz, topv));
            if _mm_movemask_ps(inside) != 0b1111 {
                return false;
            }
            // Floors of values in [0, top] (truncation); x at most e − 2, taking the cell below
            // with weight 1 at x = top, as the one-point path does.
            let fx = _mm_min_ps(
                _mm_cvtepi32_ps(_mm_cvttps_epi32(cx)),
                _mm_set1_ps((e - 2) as f32),
            );
            let fy = _mm_cvtepi32_ps(_mm_cvttps_epi32(cy));
            let fz = _mm_cvtepi32_ps(_mm_cvttps_epi32(cz));
            let (tx, ty, tz) = (_mm_sub_ps(cx, fx), _mm_sub_ps(cy, fy), _mm_sub_ps(cz, fz));
            let ints = |v: __m128| {
                let mut a = [0i32; 4];
                _mm_storeu_si128(a.as_mut_ptr().cast(), _mm_cvttps_epi32(v));
                a
            };
            let (ix, iy, iz) = (ints(fx), ints(fy), ints(fz));
            let base: [usize; 4] =
                std::array::from_fn(|k| (iz[k] as usize * e + iy[k] as usize) * e + ix[k] as usize);
            let (dy, dz) = (e, e * e);
            // The last pair read ends at base + dz + dy + 1 ≤ e³ − 1 (every floor ≤ e − 2).
            let last = base.iter().max().copied().unwrap_or(0) + dz + dy + 1;
            if last >= s.len() {
                return false;
            }
            let ptr = s.as_ptr();
            // Edge `o` of the four cells: lanes are the points, each the x pair (lo, hi).
            let edge = |o: usize| {
                let pair = |k: usize| load_pair(ptr.add(base[k] + o));
                split_pairs::<T>(_mm_set_epi32(pair(3), pair(2), pair(1), pair(0)))
            };
            let lerp4 =
                |a: __m128, b: __m128, t: __m128| _mm_add_ps(a, _mm_mul_ps(_mm_sub_ps(b, a), t));
            let x = |o: usize| {
                let (a, b) = edge(o);
                lerp4(a, b, tx)
            };
            let y0 = lerp4(x(0), x(dy), ty);
            let y1 = lerp4(x(dz), x(dz + dy), ty);
            _mm_storeu_ps(out.as_mut_ptr(), lerp4(y0, y1, tz));
            true
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Uniform f32 in [0, 1) from a xorshift64 stream.
    fn unit_rng(mut seed: u64) -> impl FnMut() -> f32 {
        move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    /// The scalar formula the kernel must reproduce bit for bit.
    fn reference<T: Scalar>(s: &[T], base: usize, st: [usize; 3], t: [f32; 3]) -> f32 {
        let v = |o: usize| s[base + o].to_f32();
        let x = |o: usize| lerp(v(o), v(o + st[0]), t[0]);
        lerp(
            lerp(x(0), x(st[1]), t[1]),
            lerp(x(st[2]), x(st[2] + st[1]), t[1]),
            t[2],
        )
    }

    fn check<T: Scalar>(make: impl Fn(usize) -> T) {
        let e = 6usize;
        let s: Vec<T> = (0..e * e * e).map(make).collect();
        let mut next = unit_rng(7);
        for _ in 0..20000 {
            // Points on a grid of 1/8 voxel, including the payload's faces and beyond.
            let p: [f32; 3] = std::array::from_fn(|_| ((next() * 7.0 - 0.5) * 8.0).round() / 8.0);
            let got = sample(&s, e, (e - 1) as f32, p);
            let c: [f32; 3] = std::array::from_fn(|a| p[a].clamp(0.0, (e - 1) as f32));
            let f: [usize; 3] = c.map(|v| v.floor() as usize);
            let st = [
                (f[0] + 1 < e) as usize,
                (f[1] + 1 < e) as usize * e,
                (f[2] + 1 < e) as usize * e * e,
            ];
            let t = std::array::from_fn(|a| c[a] - f[a] as f32);
            let want = reference(&s, (f[2] * e + f[1]) * e + f[0], st, t);
            assert_eq!(got.to_bits(), want.to_bits(), "{} at {p:?}", T::TYPE);
        }
        assert_eq!(
            sample(&s, e, (e - 1) as f32, [f32::NAN; 3]).to_bits(),
            s[0].to_f32().to_bits()
        );
    }

    /// The batch path equals the one-point path bit for bit, at points inside, on the faces of and
    /// beyond the payload, NaN included, for every length (remainders of 4).
    fn check_many<T: Scalar>(make: impl Fn(usize) -> T) {
        let e = 7usize;
        let s: Vec<T> = (0..e * e * e).map(make).collect();
        let top = (e - 1) as f32;
        let mut next = unit_rng(11);
        for n in [0usize, 1, 3, 4, 5, 8, 13, 400] {
            let ps: Vec<[f32; 3]> = (0..n)
                .map(|i| {
                    if i % 97 == 5 {
                        [f32::NAN, 1.5, -0.0]
                    } else {
                        std::array::from_fn(|_| next() * 8.0 - 0.75)
                    }
                })
                .collect();
            let mut out = vec![f32::NAN; n];
            sample_many(&s, e, top, &ps, &mut out);
            for (p, o) in ps.iter().zip(&out) {
                let want = sample(&s, e, top, *p);
                assert_eq!(o.to_bits(), want.to_bits(), "{} at {p:?}", T::TYPE);
            }
        }
    }

    #[test]
    fn the_batch_path_equals_the_one_point_path() {
        check_many::<u8>(|i| (i * 37 % 256) as u8);
        check_many::<u16>(|i| (i * 7919 % 65536) as u16);
        check_many::<i16>(|i| (i as i64 * 7919 % 65536 - 32768) as i16);
        check_many::<f32>(|i| (i as f32 * 0.37).sin() * 1e3);
    }

    /// Item 12: the rule for samples that are not finite. A payload of 0 with one +Inf, one −Inf
    /// and one NaN voxel: every sample is finite where its nearest corner is, equals that corner
    /// where the interpolation is not finite (±Inf, NaN), and equals the plain formula wherever
    /// that is finite; never NaN unless the nearest voxel is NaN. Finite corners that overflow
    /// (±3.4e38) interpolate in f64. Before, every sample of a cell touching the Inf voxel was NaN
    /// on one side (`Inf − Inf`, `Inf · 0`).
    #[test]
    fn samples_that_are_not_finite_take_the_nearest_voxel() {
        let e = 6usize;
        let at = |x: usize, y: usize, z: usize| (z * e + y) * e + x;
        let mut s = vec![0f32; e * e * e];
        s[at(2, 2, 2)] = f32::INFINITY;
        s[at(3, 2, 2)] = f32::INFINITY;
        s[at(2, 3, 3)] = f32::NEG_INFINITY;
        s[at(4, 4, 4)] = f32::NAN;
        let top = (e - 1) as f32;
        let mut next = unit_rng(3);
        for _ in 0..20000 {
            let p: [f32; 3] = std::array::from_fn(|_| ((next() * 6.0 - 0.5) * 16.0).round() / 16.0);
            let got = sample(&s, e, top, p);
            let c: [f32; 3] = std::array::from_fn(|a| p[a].clamp(0.0, top));
            let f: [usize; 3] = c.map(|v| v.floor() as usize);
            let t: [f32; 3] = std::array::from_fn(|a| c[a] - f[a] as f32);
            let st = [
                (f[0] + 1 < e) as usize,
                (f[1] + 1 < e) as usize * e,
                (f[2] + 1 < e) as usize * e * e,
            ];
            let base = (f[2] * e + f[1]) * e + f[0];
            let plain = reference(&s, base, st, t);
            let near = base
                + usize::from(t[0] >= 0.5) * st[0]
                + usize::from(t[1] >= 0.5) * st[1]
                + usize::from(t[2] >= 0.5) * st[2];
            if plain.is_finite() {
                assert_eq!(got.to_bits(), plain.to_bits(), "at {p:?}");
            } else {
                assert_eq!(
                    got.to_bits(),
                    s[near].to_bits(),
                    "at {p:?}: {got} vs {}",
                    s[near]
                );
            }
            assert_eq!(
                got.is_nan(),
                s[near].is_nan() && !plain.is_finite(),
                "at {p:?}"
            );
            let mut many = [0f32; 1];
            sample_many(&s, e, top, &[p], &mut many);
            assert_eq!(many[0].to_bits(), got.to_bits());
        }
        // On the +Inf pair's voxels and between them: +Inf, not NaN.
        assert_eq!(sample(&s, e, top, [2.0, 2.0, 2.0]), f32::INFINITY);
        assert_eq!(sample(&s, e, top, [2.5, 2.0, 2.0]), f32::INFINITY);
        assert_eq!(sample(&s, e, top, [1.6, 2.0, 2.0]), f32::INFINITY);
        assert_eq!(sample(&s, e, top, [1.4, 2.0, 2.0]), 0.0);
        // Finite corners whose difference overflows f32.
        let big: Vec<f32> = (0..8)
            .map(|i| if i % 2 == 0 { -3.4e38 } else { 3.4e38 })
            .collect();
        let mid = sample(&big, 2, 1.0, [0.5, 0.5, 0.5]);
        assert!(mid.is_finite() && mid.abs() < 1e32, "{mid}");
        assert_eq!(sample(&big, 2, 1.0, [0.0, 0.0, 0.0]), -3.4e38);
        assert_eq!(sample(&big, 2, 1.0, [0.75, 0.0, 0.0]), 0.5 * 3.4e38);
    }

    #[test]
    fn every_path_equals_the_scalar_formula() {
        check::<u8>(|i| (i * 37 % 256) as u8);
        check::<u16>(|i| (i * 7919 % 65536) as u16);
        check::<i16>(|i| (i as i64 * 7919 % 65536 - 32768) as i16);
        check::<f32>(|i| (i as f32 * 0.37).sin() * 1e3);
    }
}
