//! Build → open → read back: level 0 bit for bit, coarser levels against an independent box filter,
//! min/max and the error bound against brute force over random volumes.

mod common;

use brickvol_store::{BrickKey, BuildOptions};
use brickvol_volume::{Region, Scalar};
use common::{build_store, field, trilinear};
use proptest::prelude::*;

/// Independent reference: level l+1 voxel = mean of the existing 2×2×2 children (edge replicated),
/// rounded to the type.
fn reference_pyramid<T: Scalar>(
    dims: [usize; 3],
    values: &[T],
    levels: usize,
) -> Vec<([usize; 3], Vec<T>)> {
    let mut out = vec![(dims, values.to_vec())];
    for _ in 1..levels {
        let (d, v) = out.last().unwrap();
        let nd = d.map(|x| x.div_ceil(2));
        let mut nv = Vec::with_capacity(nd.iter().product());
        for z in 0..nd[2] {
            for y in 0..nd[1] {
                for x in 0..nd[0] {
                    let (mut sum, mut n) = (0.0, 0);
                    for cz in [2 * z, 2 * z + 1] {
                        for cy in [2 * y, 2 * y + 1] {
                            for cx in [2 * x, 2 * x + 1] {
                                if cx < d[0] && cy < d[1] && cz < d[2] {
                                    let val = v[(cz * d[1] + cy) * d[0] + cx];
                                    if !val.is_nan() {
                                        sum += val.to_f64();
                                        n += 1;
                                    }
                                }
                            }
                        }
                    }
                    nv.push(T::from_f64(if n == 0 { f64::NAN } else { sum / n as f64 }));
                }
            }
        }
        out.push((nd, nv));
    }
    out
}

fn check_store<T: Scalar>(
    dims: [usize; 3],
    values: &[T],
    brick: usize,
    apron: usize,
    samples: usize,
) {
    let dir = tempfile::tempdir().unwrap();
    let opts = BuildOptions {
        brick,
        apron,
        ..Default::default()
    };
    let store = build_store(dir.path(), dims, values, &opts);
    // Slab rings kept in scratch files must give the very same store.
    let spilled_dir = tempfile::tempdir().unwrap();
    let spilled = build_store(
        spilled_dir.path(),
        dims,
        values,
        &BuildOptions {
            spill: Some(true),
            ..opts.clone()
        },
    );
    for f in ["index.bin", "data.bin"] {
        assert!(
            std::fs::read(store.path().join(f)).unwrap()
                == std::fs::read(spilled.path().join(f)).unwrap(),
            "{f} differs between the in-memory and the spilled ring for {dims:?}"
        );
    }
    assert!(
        !spilled.path().join("ring0.tmp").exists() && !spilled.path().join("ring1.tmp").exists()
    );
    let levels = store.level_count();
    let reference = reference_pyramid(dims, values, levels);
    for (l, (d, v)) in reference.iter().enumerate() {
        assert_eq!(store.level(l).unwrap().dims, *d);
        let got: Vec<T> = store.read_region(l, Region::whole(*d)).unwrap();
        let same = got
            .iter()
            .zip(v)
            .all(|(a, b)| bytemuck::bytes_of(a) == bytemuck::bytes_of(b));
        assert!(
            same,
            "level {l} of {dims:?} (brick {brick}, apron {apron}) differs from the box-filter reference"
        );
    }
    // Footprint min/max and the error bound, brick by brick.
    let (d0, v0) = &reference[0];
    let mut rng = 0x1234_5678_u64;
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng >> 11) as f64 / (1u64 << 53) as f64
    };
    for (l, (dl, vl)) in reference.iter().enumerate() {
        let info = store.level(l).unwrap().clone();
        let f = (1usize << l) as f64;
        for bz in 0..info.bricks[2] {
            for by in 0..info.bricks[1] {
                for bx in 0..info.bricks[0] {
                    let c = [bx, by, bz];
                    let rec = *store
                        .record(BrickKey::new(l as u32, [bx as u32, by as u32, bz as u32]))
                        .unwrap();
                    // Footprint of the payload in level-0 voxels.
                    let lo: [usize; 3] =
                        std::array::from_fn(|a| (c[a] * brick).saturating_sub(apron) << l);
                    let hi: [usize; 3] = std::array::from_fn(|a| {
                        ((((c[a] + 1) * brick + apron).min(dl[a])) << l).min(d0[a])
                    });
                    let (mut mn, mut mx) = (f64::INFINITY, f64::NEG_INFINITY);
                    let (mut nan, mut inf) = (false, false);
                    for z in lo[2]..hi[2] {
                        for y in lo[1]..hi[1] {
                            for x in lo[0]..hi[0] {
                                let val = v0[(z * d0[1] + y) * d0[0] + x].to_f64();
                                nan |= val.is_nan();
                                inf |= val.is_infinite();
                                if !val.is_nan() {
                                    mn = mn.min(val);
                                    mx = mx.max(val);
                                }
                            }
                        }
                    }
                    assert_eq!(
                        (rec.has_nan(), rec.has_inf(), rec.is_all_nan()),
                        (nan, inf, mn > mx),
                        "NaN/Inf flags of level {l} brick {c:?} ({:#x})",
                        rec.flags
                    );
                    if mn > mx {
                        // Every voxel of the footprint is NaN.
                        assert!(
                            rec.min.is_nan() && rec.max.is_nan(),
                            "all-NaN footprint of level {l} brick {c:?} has range {} {}",
                            rec.min,
                            rec.max
                        );
                    } else {
                        assert_eq!(
                            (rec.min as f64, rec.max as f64),
                            (mn, mx),
                            "footprint min/max of level {l} brick {c:?}"
                        );
                    }
                    // RMS of (level-0 voxel − the level-l voxel over it) over the payload's
                    // footprint; NaN pairs add nothing to the sum but count, infinite ones make it
                    // infinite.
                    if l > 0 {
                        let fl = 1usize << l;
                        let plo: [usize; 3] =
                            std::array::from_fn(|a| (c[a] * brick).saturating_sub(apron));
                        let phi: [usize; 3] =
                            std::array::from_fn(|a| ((c[a] + 1) * brick + apron).min(dl[a]));
                        let (mut sum, mut count) = (0.0f64, 0.0f64);
                        for jz in plo[2]..phi[2] {
                            for jy in plo[1]..phi[1] {
                                for jx in plo[0]..phi[0] {
                                    let cv = vl[(jz * dl[1] + jy) * dl[0] + jx].to_f64();
                                    for z in jz * fl..((jz + 1) * fl).min(d0[2]) {
                                        for y in jy * fl..((jy + 1) * fl).min(d0[1]) {
                                            for x in jx * fl..((jx + 1) * fl).min(d0[0]) {
                                                let v = v0[(z * d0[1] + y) * d0[0] + x].to_f64();
                                                count += 1.0;
                                                if v.is_nan() || cv.is_nan() {
                                                    continue;
                                                }
                                                sum += if v.is_infinite() || cv.is_infinite() {
                                                    f64::INFINITY
                                                } else {
                                                    (v - cv) * (v - cv)
                                                };
                                            }
                                        }
                                    }
                                }
                            }
                        }
                        let rms = if count > 0.0 {
                            (sum / count).sqrt()
                        } else {
                            0.0
                        };
                        let got = rec.error_rms as f64;
                        assert!(
                            if rms.is_infinite() {
                                got == rms
                            } else {
                                (got - rms).abs() <= 1e-4 * rms.max(1e-3)
                            },
                            "level {l} brick {c:?}: RMS {} but brute force gives {rms}",
                            rec.error_rms
                        );
                    }
                    // Random points of the core plus its corners: |T_l − T_0| ≤ error_max.
                    let core: [(f64, f64); 3] = std::array::from_fn(|a| {
                        let lo = (c[a] * brick) as f64;
                        let hi = (((c[a] + 1) * brick).min(dl[a]) - 1) as f64
                            + if (c[a] + 1) * brick < dl[a] { 1.0 } else { 0.0 };
                        (lo, hi)
                    });
                    for s in 0..samples + 8 {
                        let u: [f64; 3] = std::array::from_fn(|a| {
                            let (lo, hi) = core[a];
                            if s < 8 {
                                if (s >> a) & 1 == 0 { lo } else { hi }
                            } else {
                                lo + next() * (hi - lo)
                            }
                        });
                        let p: [f64; 3] = std::array::from_fn(|a| {
                            ((u[a] + 0.5) * f - 0.5).clamp(0.0, (d0[a] - 1) as f64)
                        });
                        let ul: [f64; 3] = std::array::from_fn(|a| (p[a] + 0.5) / f - 0.5);
                        // Clamping to level 0 (odd sizes) can move a point back into the
                        // previous brick's core; that brick's samples cover it.
                        if (0..3).any(|a| ul[a] < core[a].0 - 1e-9 || ul[a] > core[a].1 + 1e-9) {
                            continue;
                        }
                        let err = (trilinear(*dl, vl, ul) - trilinear(*d0, v0, p)).abs();
                        if err.is_nan() || rec.error_max.is_nan() {
                            // The bound covers points whose interpolants are defined (no NaN corner);
                            // an all-NaN brick has none (NaN), though a corner point may still hit
                            // a defined voxel of the next brick.
                            continue;
                        }
                        assert!(
                            err <= rec.error_max as f64 + 1e-9 * mx.abs().max(1.0),
                            "level {l} brick {c:?}: error {err} at {p:?} exceeds the bound {}",
                            rec.error_max
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn every_type_round_trips_with_odd_dims() {
    let dims = [19, 13, 23];
    let f = field(dims, 1, 30.0);
    check_store::<u8>(
        dims,
        &f.iter().map(|v| u8::from_f64(*v)).collect::<Vec<_>>(),
        8,
        1,
        4,
    );
    check_store::<u16>(
        dims,
        &f.iter()
            .map(|v| u16::from_f64(*v * 500.0))
            .collect::<Vec<_>>(),
        8,
        2,
        4,
    );
    check_store::<i16>(
        dims,
        &f.iter()
            .map(|v| i16::from_f64(*v * 40.0 - 1000.0))
            .collect::<Vec<_>>(),
        4,
        1,
        4,
    );
    check_store::<f32>(
        dims,
        &f.iter().map(|v| *v as f32 * 0.01).collect::<Vec<_>>(),
        8,
        0,
        4,
    );
}

#[test]
fn one_voxel_and_one_slice_volumes() {
    check_store::<i16>([1, 1, 1], &[-5i16], 8, 1, 2);
    let dims = [17, 9, 1];
    let f = field(dims, 2, 20.0);
    check_store::<f32>(
        dims,
        &f.iter().map(|v| *v as f32).collect::<Vec<_>>(),
        4,
        1,
        4,
    );
    let dims = [1, 1, 40];
    let f = field(dims, 3, 20.0);
    check_store::<u16>(
        dims,
        &f.iter().map(|v| u16::from_f64(*v)).collect::<Vec<_>>(),
        4,
        2,
        4,
    );
}

#[test]
fn u16_extremes_and_nan_inf() {
    let dims = [12, 10, 9];
    let n = dims.iter().product::<usize>();
    let u: Vec<u16> = (0..n)
        .map(|i| {
            if i % 7 == 0 {
                65535
            } else if i % 5 == 0 {
                0
            } else {
                (i * 37 % 65536) as u16
            }
        })
        .collect();
    check_store(dims, &u, 4, 1, 4);
    // NaN voxels are ignored by min/max and by the mean; an all-NaN brick keeps NaN.
    let mut f: Vec<f32> = field(dims, 4, 10.0).iter().map(|v| *v as f32).collect();
    for (i, v) in f.iter_mut().enumerate() {
        if i % 11 == 0 {
            *v = f32::NAN;
        }
    }
    check_store(dims, &f, 4, 1, 0);
    let dir = tempfile::tempdir().unwrap();
    let mut g = f.clone();
    g[3] = f32::INFINITY;
    let store = build_store(
        dir.path(),
        dims,
        &g,
        &BuildOptions {
            brick: 4,
            ..Default::default()
        },
    );
    assert_eq!(
        store.manifest().nan_voxels,
        f.iter().filter(|v| v.is_nan()).count() as u64
    );
    assert_eq!(store.manifest().inf_voxels, 1);
    let back: Vec<f32> = store.read_region(0, Region::whole(dims)).unwrap();
    assert!(back.iter().zip(&g).all(|(a, b)| a.to_bits() == b.to_bits()));
}

#[test]
fn uniform_bricks_have_no_payload() {
    let dims = [16, 16, 16];
    let mut v = vec![7u8; 16 * 16 * 16];
    v[0] = 9;
    let dir = tempfile::tempdir().unwrap();
    let store = build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick: 4,
            apron: 1,
            ..Default::default()
        },
    );
    let l0 = store.level(0).unwrap();
    // Only the bricks whose payload (core ± 1) touches voxel 0 hold data.
    assert_eq!(l0.records - l0.uniform_bricks, 1);
    let back: Vec<u8> = store.read_region(0, Region::whole(dims)).unwrap();
    assert_eq!(back, v);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]
    #[test]
    fn random_volumes_keep_every_invariant(
        dx in 1usize..28, dy in 1usize..20, dz in 1usize..24,
        brick_log in 2u32..4, apron in 0usize..3, seed in 0u64..1000, amp in 0.0f64..200.0,
    ) {
        let dims = [dx, dy, dz];
        let brick = 1usize << brick_log;
        let apron = apron.min(brick / 2);
        let f = field(dims, seed, amp);
        check_store::<i16>(dims, &f.iter().map(|v| i16::from_f64(*v * 10.0)).collect::<Vec<_>>(), brick, apron, 6);
    }

    #[test]
    fn random_f32_volumes_with_nan_holes_keep_every_invariant(
        dx in 1usize..20, dy in 1usize..16, dz in 1usize..20,
        apron in 0usize..3, seed in 0u64..1000, hole in 0usize..4, infinities in any::<bool>(),
    ) {
        // NaN in a box that grows with `hole` (up to whole bricks and cells), a sprinkle of NaN
        // and maybe one of ±Inf.
        let dims = [dx, dy, dz];
        let f = field(dims, seed, 50.0);
        let side = [0usize, 2, 5, 9][hole];
        let corner = [(seed as usize) % dx, (seed as usize / 7) % dy, (seed as usize / 49) % dz];
        let v: Vec<f32> = f
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let p = [i % dx, i / dx % dy, i / (dx * dy)];
                let in_box = (0..3).all(|a| p[a] >= corner[a] && p[a] < corner[a] + side);
                let h = i as u64 * 2654435761 + seed;
                if in_box || h.is_multiple_of(23) {
                    f32::NAN
                } else if infinities && h.is_multiple_of(97) {
                    if h.is_multiple_of(2) { f32::INFINITY } else { f32::NEG_INFINITY }
                } else {
                    x as f32
                }
            })
            .collect();
        check_store::<f32>(dims, &v, 4, apron, 6);
    }
}

#[test]
fn without_apron_the_bound_covers_the_cell_into_the_next_brick() {
    // A step on a brick boundary of level 1, along each axis in turn: with apron 0 the cell between
    // two bricks holds all of the error, and it must count toward a brick's bound (the one whose
    // core it starts in). Along z the row must wait for the next row's first slice to see it.
    let dims = [24, 20, 24];
    for axis in 0..3 {
        for step in [8usize, 16] {
            let v: Vec<i16> = (0..dims.iter().product::<usize>())
                .map(|i| {
                    let p = [i % dims[0], i / dims[0] % dims[1], i / (dims[0] * dims[1])];
                    if p[axis] < step { 0 } else { 1000 }
                })
                .collect();
            check_store(dims, &v, 4, 0, 40);
        }
    }
}
