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
    lerp(lerp(c00, c10, t[1]), lerp(c01, c11, t[1]), t[2])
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

#[cfg(target_arch = "x86_64")]
mod sse2 {
    use std::arch::x86_64::*;

    use brickvol_volume::{Scalar, ScalarType};

    use super::lerp;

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
            let v = match T::TYPE {
                ScalarType::U8 => {
                    let pair = |o: usize| p.add(o).cast::<u16>().read_unaligned() as i32;
                    let v = _mm_set_epi32(pair(dz + dy), pair(dz), pair(dy), pair(0));
                    let lo = _mm_and_si128(v, _mm_set1_epi32(0xff));
                    (lo, _mm_srli_epi32::<8>(v))
                }
                ScalarType::U16 => {
                    let pair = |o: usize| p.add(o).cast::<i32>().read_unaligned();
                    let v = _mm_set_epi32(pair(dz + dy), pair(dz), pair(dy), pair(0));
                    let lo = _mm_and_si128(v, _mm_set1_epi32(0xffff));
                    (lo, _mm_srli_epi32::<16>(v))
                }
                ScalarType::I16 => {
                    let pair = |o: usize| p.add(o).cast::<i32>().read_unaligned();
                    let v = _mm_set_epi32(pair(dz + dy), pair(dz), pair(dy), pair(0));
                    (
                        _mm_srai_epi32::<16>(_mm_slli_epi32::<16>(v)),
                        _mm_srai_epi32::<16>(v),
                    )
                }
                ScalarType::F32 => unreachable!("f32 takes the scalar path"),
            };
            let a = _mm_cvtepi32_ps(v.0);
            let b = _mm_cvtepi32_ps(v.1);
            // Lanes: x00, x10, x01, x11 (y, z of the edge).
            let x = _mm_add_ps(a, _mm_mul_ps(_mm_sub_ps(b, a), _mm_set1_ps(t[0])));
            let hi = _mm_shuffle_ps::<0b11_11_01_01>(x, x);
            let y = _mm_add_ps(x, _mm_mul_ps(_mm_sub_ps(hi, x), _mm_set1_ps(t[1])));
            let y0 = _mm_cvtss_f32(y);
            let y1 = _mm_cvtss_f32(_mm_movehl_ps(y, y));
            lerp(y0, y1, t[2])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let mut seed = 7u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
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

    #[test]
    fn every_path_equals_the_scalar_formula() {
        check::<u8>(|i| (i * 37 % 256) as u8);
        check::<u16>(|i| (i * 7919 % 65536) as u16);
        check::<i16>(|i| (i as i64 * 7919 % 65536 - 32768) as i16);
        check::<f32>(|i| (i as f32 * 0.37).sin() * 1e3);
    }
}
