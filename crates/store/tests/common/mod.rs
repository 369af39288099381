//! Shared fixtures of the store's integration tests.
#![allow(dead_code)]

use brickvol_store::{BuildOptions, NoProgress, Store, build};
use brickvol_volume::{Grid, MemoryReader, Scalar};
use proptest::test_runner::{Config, RngSeed};

/// The proptest configuration of the store's tests: `cases` cases from a fixed seed (so a run is
/// repeatable; set `PROPTEST_RNG_SEED` to explore others), and no regressions file written into
/// the source tree (a failure prints its case; add it to a `past_failures` test by hand).
pub fn proptest_config(cases: u32) -> Config {
    let base = Config::default();
    Config {
        cases,
        failure_persistence: None,
        rng_seed: match base.rng_seed {
            RngSeed::Random => RngSeed::Fixed(0x6272_6963_6b76_6f6c),
            fixed => fixed,
        },
        ..base
    }
}

pub fn build_store<T: Scalar>(
    dir: &std::path::Path,
    dims: [usize; 3],
    values: &[T],
    opts: &BuildOptions,
) -> Store {
    let out = dir.join("v.bvol");
    let mut reader = MemoryReader::new(Grid::new(dims), values);
    build(&mut reader, &out, opts, &NoProgress).expect("build");
    Store::open(&out).expect("open")
}

pub fn trilinear<T: Scalar>(d: [usize; 3], v: &[T], p: [f64; 3]) -> f64 {
    let mut i0 = [0usize; 3];
    let mut i1 = [0usize; 3];
    let mut t = [0f64; 3];
    for a in 0..3 {
        let c = p[a].clamp(0.0, (d[a] - 1) as f64);
        let f = c.floor();
        i0[a] = f as usize;
        i1[a] = (i0[a] + 1).min(d[a] - 1);
        t[a] = c - f;
    }
    let at = |x: usize, y: usize, z: usize| v[(z * d[1] + y) * d[0] + x].to_f64();
    let mut acc = 0.0;
    for (cz, wz) in [(i0[2], 1.0 - t[2]), (i1[2], t[2])] {
        for (cy, wy) in [(i0[1], 1.0 - t[1]), (i1[1], t[1])] {
            for (cx, wx) in [(i0[0], 1.0 - t[0]), (i1[0], t[0])] {
                let w = wx * wy * wz;
                if w != 0.0 {
                    acc += w * at(cx, cy, cz);
                }
            }
        }
    }
    acc
}

/// The unbricked trilinear sample of the documented accessor arithmetic: clamp in level
/// coordinates (NaN → 0), corners floor(p) and floor(p) + 1 (the same at the last voxel), weights
/// in f32, `a + (b − a)·t` along x, then y, then z.
pub fn trilinear_f32<T: Scalar>(d: [usize; 3], v: &[T], p: [f64; 3]) -> f32 {
    let mut i0 = [0usize; 3];
    let mut i1 = [0usize; 3];
    let mut t = [0f32; 3];
    for a in 0..3 {
        let top = (d[a] - 1) as f64;
        let c = if p[a].is_nan() {
            0.0
        } else {
            p[a].clamp(0.0, top)
        };
        let f = c.floor();
        i0[a] = f as usize;
        i1[a] = if f < top { i0[a] + 1 } else { i0[a] };
        t[a] = (c - f) as f32;
    }
    let at = |x: usize, y: usize, z: usize| v[(z * d[1] + y) * d[0] + x].to_f32();
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let x = |y: usize, z: usize| lerp(at(i0[0], y, z), at(i1[0], y, z), t[0]);
    let y = |z: usize| lerp(x(i0[1], z), x(i1[1], z), t[1]);
    lerp(y(i0[2]), y(i1[2]), t[2])
}

/// Bitwise equality of f32 results, with every NaN equal to every NaN.
pub fn same_f32(a: f32, b: f32) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// A smooth field plus hashed noise, so bricks are neither uniform nor random.
pub fn field(dims: [usize; 3], seed: u64, amp: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(dims.iter().product());
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let mut h = (x as u64)
                    ^ (y as u64) << 20
                    ^ (z as u64) << 40
                    ^ seed.wrapping_mul(0x9e3779b97f4a7c15);
                h = h.wrapping_mul(0xbf58476d1ce4e5b9);
                h ^= h >> 31;
                let noise = (h % 1000) as f64 / 1000.0 - 0.5;
                out.push(
                    60.0 + 40.0
                        * ((x as f64) * 0.3).sin()
                        * ((y as f64) * 0.2 + z as f64 * 0.1).cos()
                        + amp * noise,
                );
            }
        }
    }
    out
}
