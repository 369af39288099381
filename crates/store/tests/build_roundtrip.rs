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
                    nv.push(round_to::<T>(if n == 0 {
                        f64::NAN
                    } else {
                        sum / n as f64
                    }));
                }
            }
        }
        out.push((nd, nv));
    }
    out
}

/// The mean as the type holds it, rounded here (not with the production function): integers to
/// the nearest, ties away from zero (2.5 → 3, −2.5 → −3), within the type's range; f32 by IEEE
/// round to nearest.
fn round_to<T: Scalar>(m: f64) -> T {
    if T::TYPE == brickvol_volume::ScalarType::F32 || m.is_nan() {
        return T::from_f64(m);
    }
    let r = if m >= 0.0 {
        (m + 0.5).floor()
    } else {
        (m - 0.5).ceil()
    };
    // An exact integer in range: any conversion gives it.
    T::from_f64(r)
}

/// The grid of points where |T_l − T_0| can peak over brick `key`'s bound region, in level-0
/// coordinates per axis: the level-0 voxel centres and the level-l nodes inside the region (the
/// difference is multilinear between them, so its maximum is at one of these points).
fn breakpoints(l: usize, lo: usize, hi: usize, d0: usize) -> Vec<f64> {
    let s = (1usize << l) as f64;
    let node = |j: usize| j as f64 * s + (s - 1.0) / 2.0;
    let (a, b) = (node(lo), node(hi));
    let mut out: Vec<f64> = (lo..=hi).map(node).collect();
    out.extend((a.ceil() as usize..=b.floor() as usize).map(|x| x as f64));
    // T_0 is constant beyond the last voxel: its clamp point is a breakpoint too.
    if a <= (d0 - 1) as f64 && (d0 - 1) as f64 <= b {
        out.push((d0 - 1) as f64);
    }
    out.sort_by(f64::total_cmp);
    out.dedup();
    out
}

fn check_store<T: Scalar>(dims: [usize; 3], values: &[T], brick: usize, apron: usize) {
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
                    // The bound: finite unless the footprint of the region it covers (the payload,
                    // and with apron 0 the cell into the next brick) holds ±Inf (NaN when the brick
                    // is all NaN), 0 where that footprint is flat, at most its value range (the
                    // hull bound never exceeds it), and at least |T_l − T_0| at every breakpoint
                    // of the region.
                    if rec.is_all_nan() {
                        assert!(rec.error_max.is_nan(), "all-NaN level {l} brick {c:?}");
                        continue;
                    }
                    if l == 0 {
                        assert_eq!(rec.error_max, 0.0, "level 0 brick {c:?}");
                        continue;
                    }
                    let key = BrickKey::new(l as u32, [bx as u32, by as u32, bz as u32]);
                    let (pay, core) = (store.layout().payload(key), store.layout().core(key));
                    // Nodes of the covered cells: a payload of one voxel at the far end of an
                    // axis takes the cell that ends at it.
                    let span: [(usize, usize); 3] = std::array::from_fn(|a| {
                        let lo = if dl[a] > 1 {
                            pay.lo[a].min(dl[a] - 2)
                        } else {
                            0
                        };
                        (lo, (pay.hi[a] - 1).max(core.hi[a].min(dl[a] - 1)))
                    });
                    let (mut rmin, mut rmax, mut rinf) = (f64::INFINITY, f64::NEG_INFINITY, false);
                    for z in span[2].0 << l..((span[2].1 + 1) << l).min(d0[2]) {
                        for y in span[1].0 << l..((span[1].1 + 1) << l).min(d0[1]) {
                            for x in span[0].0 << l..((span[0].1 + 1) << l).min(d0[0]) {
                                let val = v0[(z * d0[1] + y) * d0[0] + x].to_f64();
                                rinf |= val.is_infinite();
                                if val.is_finite() {
                                    rmin = rmin.min(val);
                                    rmax = rmax.max(val);
                                }
                            }
                        }
                    }
                    let bound = rec.error_max as f64;
                    if rinf {
                        assert!(!bound.is_nan(), "level {l} brick {c:?}: NaN bound");
                        continue;
                    }
                    assert!(
                        bound.is_finite() && bound >= 0.0,
                        "level {l} brick {c:?}: {bound}"
                    );
                    assert!(
                        bound <= (rmax - rmin).max(0.0),
                        "level {l} brick {c:?}: bound {bound} above the range [{rmin}, {rmax}] of its region"
                    );
                    let axes: [Vec<f64>; 3] =
                        std::array::from_fn(|a| breakpoints(l, span[a].0, span[a].1, d0[a]));
                    let mut worst = 0.0f64;
                    for &z in &axes[2] {
                        for &y in &axes[1] {
                            for &x in &axes[0] {
                                let p = [x, y, z];
                                let pl: [f64; 3] =
                                    std::array::from_fn(|a| (p[a] - (f - 1.0) / 2.0) / f);
                                let err = (trilinear(*dl, vl, pl) - trilinear(*d0, v0, p)).abs();
                                // The bound covers points whose interpolants are defined.
                                if err.is_finite() {
                                    worst = worst.max(err);
                                }
                            }
                        }
                    }
                    assert!(
                        worst <= bound + 1e-9 * mx.abs().max(1.0),
                        "level {l} brick {c:?}: error {worst} exceeds the bound {bound}"
                    );
                    if rmin == rmax {
                        assert_eq!(bound, 0.0, "flat level {l} brick {c:?}");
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
    );
    check_store::<u16>(
        dims,
        &f.iter()
            .map(|v| u16::from_f64(*v * 500.0))
            .collect::<Vec<_>>(),
        8,
        2,
    );
    check_store::<i16>(
        dims,
        &f.iter()
            .map(|v| i16::from_f64(*v * 40.0 - 1000.0))
            .collect::<Vec<_>>(),
        4,
        1,
    );
    check_store::<f32>(
        dims,
        &f.iter().map(|v| *v as f32 * 0.01).collect::<Vec<_>>(),
        8,
        0,
    );
}

#[test]
fn one_voxel_and_one_slice_volumes() {
    check_store::<i16>([1, 1, 1], &[-5i16], 8, 1);
    let dims = [17, 9, 1];
    let f = field(dims, 2, 20.0);
    check_store::<f32>(dims, &f.iter().map(|v| *v as f32).collect::<Vec<_>>(), 4, 1);
    let dims = [1, 1, 40];
    let f = field(dims, 3, 20.0);
    check_store::<u16>(
        dims,
        &f.iter().map(|v| u16::from_f64(*v)).collect::<Vec<_>>(),
        4,
        2,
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
    check_store(dims, &u, 4, 1);
    // NaN voxels are ignored by min/max and by the mean; an all-NaN brick keeps NaN.
    let mut f: Vec<f32> = field(dims, 4, 10.0).iter().map(|v| *v as f32).collect();
    for (i, v) in f.iter_mut().enumerate() {
        if i % 11 == 0 {
            *v = f32::NAN;
        }
    }
    check_store(dims, &f, 4, 1);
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

fn random_i16_case(dims: [usize; 3], brick_log: u32, apron: usize, seed: u64, amp: f64) {
    let brick = 1usize << brick_log;
    let apron = apron.min(brick / 2);
    let f = field(dims, seed, amp);
    let v: Vec<i16> = f.iter().map(|v| i16::from_f64(*v * 10.0)).collect();
    check_store::<i16>(dims, &v, brick, apron);
}

/// NaN in a box that grows with `hole` (up to whole bricks and cells), a sprinkle of NaN and maybe
/// one of ±Inf.
fn random_f32_case(dims: [usize; 3], apron: usize, seed: u64, hole: usize, infinities: bool) {
    let [dx, dy, dz] = dims;
    let f = field(dims, seed, 50.0);
    let side = [0usize, 2, 5, 9][hole];
    let corner = [
        (seed as usize) % dx,
        (seed as usize / 7) % dy,
        (seed as usize / 49) % dz,
    ];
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
                if h.is_multiple_of(2) {
                    f32::INFINITY
                } else {
                    f32::NEG_INFINITY
                }
            } else {
                x as f32
            }
        })
        .collect();
    check_store::<f32>(dims, &v, 4, apron);
}

/// Cases proptest once shrank failures to (they were in a regressions file; now they always run).
#[test]
fn past_failures() {
    random_i16_case([17, 1, 5], 2, 0, 74, 108.35374106927736);
    random_i16_case([1, 9, 9], 2, 0, 0, 86.55644355850491);
    random_f32_case([5, 7, 5], 0, 896, 2, false);
    random_f32_case([4, 15, 5], 0, 652, 2, false);
    random_f32_case([5, 4, 17], 0, 205, 0, true);
}

proptest! {
    #![proptest_config(common::proptest_config(24))]
    #[test]
    fn random_volumes_keep_every_invariant(
        dx in 1usize..28, dy in 1usize..20, dz in 1usize..24,
        brick_log in 2u32..4, apron in 0usize..3, seed in 0u64..1000, amp in 0.0f64..200.0,
    ) {
        random_i16_case([dx, dy, dz], brick_log, apron, seed, amp);
    }

    #[test]
    fn random_f32_volumes_with_nan_holes_keep_every_invariant(
        dx in 1usize..20, dy in 1usize..16, dz in 1usize..20,
        apron in 0usize..3, seed in 0u64..1000, hole in 0usize..4, infinities in any::<bool>(),
    ) {
        random_f32_case([dx, dy, dz], apron, seed, hole, infinities);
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
            check_store(dims, &v, 4, 0);
        }
    }
}

/// `Filter::Max`: every coarse voxel is the maximum of its existing children (NaN left out).
#[test]
fn max_filter_keeps_the_largest_child() {
    let dims = [13, 10, 7];
    let f = field(dims, 5, 60.0);
    let v: Vec<i16> = f.iter().map(|x| i16::from_f64(x * 7.0 - 300.0)).collect();
    let dir = tempfile::tempdir().unwrap();
    let store = build_store(
        dir.path(),
        dims,
        &v,
        &BuildOptions {
            brick: 4,
            filter: brickvol_store::Filter::Max,
            ..Default::default()
        },
    );
    assert_eq!(store.manifest().filter, brickvol_store::Filter::Max);
    let (mut d, mut level) = (dims, v.clone());
    for l in 1..store.level_count() {
        let nd = d.map(|x| x.div_ceil(2));
        let got: Vec<i16> = store.read_region(l, Region::whole(nd)).unwrap();
        let mut want = Vec::with_capacity(got.len());
        for z in 0..nd[2] {
            for y in 0..nd[1] {
                for x in 0..nd[0] {
                    let mut m = i16::MIN;
                    for c in 0..8 {
                        let p = [2 * x + (c & 1), 2 * y + (c >> 1 & 1), 2 * z + (c >> 2)];
                        if (0..3).all(|a| p[a] < d[a]) {
                            m = m.max(level[(p[2] * d[1] + p[1]) * d[0] + p[0]]);
                        }
                    }
                    want.push(m);
                }
            }
        }
        assert_eq!(got, want, "level {l}");
        (d, level) = (nd, want);
    }
}

/// Without the byte shuffle the store reads back the same, no payload is flagged shuffled, and
/// the same volume and options give byte-identical files for any thread count.
#[test]
fn no_shuffle_and_any_thread_count() {
    let dims = [40, 33, 29];
    let v: Vec<u16> = field(dims, 9, 900.0)
        .iter()
        .map(|x| u16::from_f64(x * 30.0))
        .collect();
    let files = |opts: &BuildOptions| {
        let dir = tempfile::tempdir().unwrap();
        let store = build_store(dir.path(), dims, &v, opts);
        let back: Vec<u16> = store.read_region(0, Region::whole(dims)).unwrap();
        assert_eq!(back, v);
        let shuffled = store
            .records()
            .iter()
            .filter(|r| r.flags & brickvol_store::format::flags::SHUFFLED != 0)
            .count();
        let bytes: Vec<Vec<u8>> = ["index.bin", "data.bin", "histograms.bin"]
            .iter()
            .map(|f| std::fs::read(store.path().join(f)).unwrap())
            .collect();
        (shuffled, bytes, store.manifest().shuffle)
    };
    let base = BuildOptions {
        brick: 8,
        ..Default::default()
    };
    let (n, plain, flag) = files(&BuildOptions {
        shuffle: false,
        ..base.clone()
    });
    assert_eq!((n, flag), (0, false));
    let (n1, one, _) = files(&BuildOptions {
        threads: Some(1),
        ..base.clone()
    });
    assert!(n1 > 0);
    assert_ne!(plain[1], one[1], "shuffle changes the payload bytes");
    for t in [2, 3] {
        let (_, many, _) = files(&BuildOptions {
            threads: Some(t),
            ..base.clone()
        });
        assert!(many == one, "{t} threads build other bytes than 1");
    }
}
