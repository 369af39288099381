//! Mixed-level isosurfaces: closed and crack-free across levels, equal to the single-level
//! surface on a uniform cut, close to the level-0 surface.

use std::collections::BTreeSet;

use brickvol_iso::{
    IsoOptions, IsoStats, LodSelect, Mesh, hausdorff, isosurface, isosurface_lod_into, lod_cut,
};
use brickvol_store::{BuildOptions, NoProgress, Store, build};
use brickvol_volume::{Grid, MemoryReader};

mod common;
use common::{field, store_of};

fn lod(store: &Store, iso: f32, select: LodSelect, normals: bool) -> (Mesh, IsoStats) {
    let cut = lod_cut(store, iso, select);
    let mut mesh = Mesh::default();
    let options = IsoOptions {
        iso,
        normals,
        ..Default::default()
    };
    let stats = isosurface_lod_into(store, &cut, &options, &mut mesh, &|_, _| {}).unwrap();
    (mesh, stats)
}

/// Levels with polygonised bricks.
fn levels_used(stats: &IsoStats) -> usize {
    stats.lod_leaves.iter().filter(|&&n| n > 0).count()
}

/// Signed distance to a sphere of radius `r` about `c`, positive inside.
fn ball(dims: [usize; 3], c: [f64; 3], r: f64) -> Vec<f32> {
    field(dims, |p| {
        (r - ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()) as f32
    })
}

/// A sphere crossing bricks of three levels (fine near a focus point, coarser away from it) is
/// one closed, consistently oriented surface of Euler characteristic 2: no crack where levels
/// meet. For brick edges 8 and 16, aprons 0, 1 and 2, dims that are not multiples of the brick,
/// anisotropic spacing and several focus points.
#[test]
fn mixed_levels_join_without_cracks() {
    let cases: [([usize; 3], usize, usize, [f64; 3]); 6] = [
        ([64, 64, 64], 8, 1, [1.0, 1.0, 1.0]),
        ([64, 64, 64], 8, 0, [1.0, 1.0, 1.0]),
        ([70, 61, 57], 8, 2, [1.0, 1.0, 1.0]),
        ([70, 61, 57], 8, 1, [0.5, 0.5, 0.5]),
        ([96, 90, 80], 16, 1, [1.0, 1.0, 1.0]),
        ([83, 77, 91], 8, 1, [1.0, 0.7, 1.3]),
    ];
    for (dims, brick, apron, spacing) in cases {
        let c = dims.map(|d| (d as f64 - 1.0) / 2.0 + 0.3);
        let r = dims.iter().copied().min().unwrap() as f64 * 0.36;
        let v = ball(dims, c, r);
        let mut grid = Grid::new(dims);
        grid.spacing = spacing;
        let (_d, store) = store_of(grid, &v, brick, apron);
        // Focus points: a corner of the volume, the sphere's top, a point outside it.
        let foci = [
            [0.0, 0.0, 0.0],
            [c[0], c[1], c[2] + r],
            [dims[0] as f64, c[1], -5.0],
        ];
        for (fi, f) in foci.iter().enumerate() {
            let point = grid.world(*f);
            let radius = brick as f64 * spacing[0] * 1.5;
            let (mesh, stats) = lod(&store, 0.0, LodSelect::Focus { point, radius }, true);
            let what = format!("dims {dims:?} brick {brick} apron {apron} focus {fi}");
            assert!(
                levels_used(&stats) >= 2,
                "{what}: one level only: {:?}",
                stats.lod_leaves
            );
            let topo = mesh.topology();
            assert!(topo.is_closed_manifold(), "{what}: {topo:?}");
            assert_eq!(topo.euler, 2, "{what}: {topo:?}");
            assert_eq!(topo.degenerate, 0, "{what}: {topo:?}");
            // Every vertex near the true sphere: within one coarse voxel.
            let coarsest = stats.lod_leaves.iter().rposition(|&n| n > 0).unwrap();
            let tol = (1u64 << coarsest) as f64;
            for p in &mesh.positions {
                let q: [f64; 3] = std::array::from_fn(|a| f64::from(p[a]) / spacing[a]);
                let d =
                    ((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2)).sqrt();
                assert!(
                    (d - r).abs() <= tol,
                    "{what}: vertex {p:?} {} from the sphere",
                    d - r
                );
            }
            // The area lies between the level-0 surface's and the coarsest level's (uniform
            // cuts of the same lattice), which differ by the coarse level's smoothing.
            let a0 = lod(&store, 0.0, LodSelect::Level(0), false).0.area();
            let ac = lod(&store, 0.0, LodSelect::Level(coarsest), false).0.area();
            let (lo, hi) = (a0.min(ac), a0.max(ac));
            assert!(
                mesh.area() >= lo * 0.995 && mesh.area() <= hi * 1.005,
                "{what}: area {} outside [{lo}, {hi}]",
                mesh.area()
            );
            assert!(mesh.volume() > 0.0, "{what}: inside out");
            // Normals point out of the ball (down the gradient of r − |p − c|).
            let outward = mesh
                .positions
                .iter()
                .zip(&mesh.normals)
                .filter(|(p, n)| {
                    let q: [f64; 3] = std::array::from_fn(|a| f64::from(p[a]) / spacing[a] - c[a]);
                    (0..3).map(|a| q[a] * f64::from(n[a])).sum::<f64>() > 0.0
                })
                .count();
            assert!(
                outward * 100 >= mesh.positions.len() * 99,
                "{what}: normals"
            );
        }
    }
}

/// A torus across levels keeps its genus (Euler characteristic 0).
#[test]
fn a_torus_across_levels_keeps_its_genus() {
    let dims = [72, 72, 40];
    let (cx, cy, cz, big, small) = (35.7, 36.2, 19.6, 20.0, 8.0);
    let v = field(dims, |p| {
        let q = ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt() - big;
        (small - (q * q + (p[2] - cz).powi(2)).sqrt()) as f32
    });
    let (_d, store) = store_of(Grid::new(dims), &v, 8, 1);
    for radius in [6.0, 14.0, 30.0] {
        let select = LodSelect::Focus {
            point: [0.0, 0.0, 0.0],
            radius,
        };
        let (mesh, stats) = lod(&store, 0.0, select, false);
        assert!(levels_used(&stats) >= 2, "{:?}", stats.lod_leaves);
        let topo = mesh.topology();
        assert!(topo.is_closed_manifold(), "radius {radius}: {topo:?}");
        assert_eq!(topo.euler, 0, "radius {radius}: {topo:?}");
    }
}

/// Every triangle as its corner positions (bits), rotated to start at the smallest.
fn triangle_set(m: &Mesh) -> BTreeSet<[[u32; 3]; 3]> {
    m.triangles
        .iter()
        .map(|t| {
            let c = t.map(|i| m.positions[i as usize].map(f32::to_bits));
            let r = (0..3).min_by_key(|&k| c[k]).unwrap();
            [c[r], c[(r + 1) % 3], c[(r + 2) % 3]]
        })
        .collect()
}

/// The cut of level 0 everywhere is the level-0 surface: the same triangles at the same
/// positions, and the same vertex count (no duplicates). Mixed levels change nothing where
/// there is one level.
#[test]
fn the_uniform_cut_of_level_0_is_the_level_0_surface() {
    let dims = [45, 38, 41];
    // Noise: every kind of cell, MC33 tunnels and ambiguous faces among them.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let v = field(dims, |_| {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    });
    for apron in [0, 1] {
        let (_d, store) = store_of(Grid::new(dims), &v, 8, apron);
        for iso in [0.5f32, 0.8] {
            let single = IsoOptions {
                iso,
                normals: false,
                ..Default::default()
            };
            let (a, sa) = isosurface(&store, &single).unwrap();
            let (b, sb) = lod(&store, iso, LodSelect::Level(0), false);
            assert!(sa.cells.tunnels > 0);
            assert_eq!(
                a.positions.len(),
                b.positions.len(),
                "apron {apron} iso {iso}"
            );
            assert_eq!(
                triangle_set(&a),
                triangle_set(&b),
                "apron {apron} iso {iso}"
            );
            assert_eq!(sa.cells.tunnels, sb.cells.tunnels);
        }
    }
}

/// By tolerance: every brick at the coarsest level whose stored bound allows it. The surface is
/// closed, coarser as the tolerance grows, and its measured distance to the level-0 surface is
/// reported (sampled Hausdorff), here small against the sphere's radius.
#[test]
fn tolerance_cuts_are_closed_and_near_the_level_0_surface() {
    let dims = [80, 80, 80];
    let c = [39.6, 40.2, 39.1];
    // A sphere with ripples on the half x > 40: the bound varies from brick to brick, and
    // levels change where the surface is.
    let v = field(dims, |p| {
        let d = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
        let ripple = if p[0] > 40.0 {
            2.0 * (p[1] * 0.5).sin() * (p[2] * 0.4).cos()
        } else {
            0.0
        };
        (28.0 - d + ripple) as f32
    });
    let (_d, store) = store_of(Grid::new(dims), &v, 8, 1);
    let (fine, _) = isosurface(
        &store,
        &IsoOptions {
            iso: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let mut last_triangles = usize::MAX;
    let mut mixed = false;
    for tol in [0.05, 3.0, 6.0, 10.0, 20.0] {
        let (mesh, stats) = lod(&store, 0.0, LodSelect::Tolerance(tol), true);
        mixed |= levels_used(&stats) >= 2;
        let topo = mesh.topology();
        assert!(topo.is_closed_manifold(), "tolerance {tol}: {topo:?}");
        assert_eq!(topo.euler, 2, "tolerance {tol}");
        assert!(mesh.triangles.len() <= last_triangles);
        last_triangles = mesh.triangles.len();
        let h = hausdorff(&mesh, &fine);
        assert!(h.max < 4.0, "tolerance {tol}: {h:?}");
    }
    assert!(mixed, "no tolerance mixed levels");
}

/// Random smooth fields with many components, handles and saddles, under random focus points:
/// whatever the transition cells meet (ambiguous faces split by a finer leaf, edges split on two
/// sides, corners where three levels' leaves touch), the surface is closed and consistently
/// oriented. The field falls below the isovalue at the volume's border, so any open edge is a crack.
#[test]
fn random_fields_across_levels_are_closed() {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut checked = 0;
    for case in 0..16 {
        let dims = [
            40 + (next() * 30.0) as usize,
            40 + (next() * 30.0) as usize,
            36 + (next() * 30.0) as usize,
        ];
        let waves: Vec<([f64; 3], f64)> = (0..6)
            .map(|_| {
                let k = [next() - 0.5, next() - 0.5, next() - 0.5].map(|x| x * 1.2);
                (k, next() * std::f64::consts::TAU)
            })
            .collect();
        let v = field(dims, |p| {
            let s: f64 = waves
                .iter()
                .map(|(k, ph)| (k[0] * p[0] + k[1] * p[1] + k[2] * p[2] + ph).sin())
                .sum();
            // Below the isovalue within three voxels of the border.
            let border = (0..3)
                .map(|a| p[a].min(dims[a] as f64 - 1.0 - p[a]))
                .fold(f64::INFINITY, f64::min);
            (s * 0.5 - 0.2).min(0.5 * border - 1.5) as f32
        });
        let apron = case % 3;
        let brick = if case % 4 == 3 { 16 } else { 8 };
        let (_d, store) = store_of(Grid::new(dims), &v, brick, apron);
        for _ in 0..3 {
            let point = [
                next() * dims[0] as f64,
                next() * dims[1] as f64,
                next() * dims[2] as f64,
            ];
            let radius = 4.0 + next() * 16.0;
            let (mesh, stats) = lod(&store, 0.0, LodSelect::Focus { point, radius }, false);
            if mesh.triangles.is_empty() {
                continue;
            }
            let topo = mesh.topology();
            assert!(
                topo.boundary_edges == 0
                    && topo.non_manifold_edges == 0
                    && topo.misoriented_edges == 0,
                "case {case} dims {dims:?} apron {apron} focus {point:?} radius {radius}: {topo:?}, \
                 bricks per level {:?}",
                stats.lod_leaves
            );
            checked += (levels_used(&stats) >= 2) as usize;
        }
    }
    assert!(checked >= 20, "only {checked} mixed cuts");
}

/// A surface through the volume's far end, where a coarse leaf's last cell is shorter than its
/// step (dims 70: at level 2 the lattice ends 64, 68, 69), has no crack under focus, level and
/// tolerance cuts: the short cells, the sharing planes beside them and the segments shorter
/// than a step all join. (Coarse levels smooth the sphere out through the far faces, so the
/// surface may end there: an open edge is allowed on the volume's faces and nowhere else.)
#[test]
fn surfaces_through_the_short_last_cells_have_no_crack() {
    let dims = [70, 66, 70];
    // The sphere reaches x = 68.5 (between the last two lattice points of every level) and
    // z = 68.7.
    let c = [40.0, 33.1, 40.2];
    let v = ball(dims, c, 28.5);
    let on_face = |p: [f32; 3]| (0..3).any(|a| p[a] == 0.0 || p[a] == (dims[a] - 1) as f32);
    for apron in [0, 1] {
        let (_d, store) = store_of(Grid::new(dims), &v, 8, apron);
        let selects = [
            LodSelect::Focus {
                point: [0.0, 0.0, 0.0],
                radius: 10.0,
            },
            LodSelect::Focus {
                point: [69.0, 33.0, 40.0],
                radius: 6.0,
            },
            LodSelect::Level(2),
            LodSelect::Tolerance(1.0),
            LodSelect::Tolerance(5.0),
        ];
        for select in selects {
            let (mesh, stats) = lod(&store, 0.0, select, true);
            let what = format!(
                "apron {apron} {select:?}, bricks per level {:?}",
                stats.lod_leaves
            );
            let mut count = std::collections::HashMap::new();
            for t in &mesh.triangles {
                for k in 0..3 {
                    let (a, b) = (t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3]));
                    *count.entry((a, b)).or_insert(0u32) += 1;
                }
            }
            for ((a, b), n) in count {
                let (p, q) = (mesh.positions[a as usize], mesh.positions[b as usize]);
                assert!(n <= 2, "{what}: edge {p:?}-{q:?} in {n} triangles");
                assert!(
                    n == 2 || (on_face(p) && on_face(q)),
                    "{what}: a crack at {p:?}-{q:?}"
                );
            }
            assert_eq!(mesh.topology().misoriented_edges, 0, "{what}");
            let far = mesh.positions.iter().map(|p| p[0]).fold(0.0f32, f32::max);
            assert!(far > 68.0, "{what}: the surface reaches x = {far}");
        }
    }
}

/// Odd stores never panic, and their surfaces stay edge-manifold and consistently oriented with
/// finite vertices (NaN voxels and the volume's faces may leave them open): tiny and
/// one-voxel-thick volumes, a single brick, dims one past a brick multiple (a degenerate last
/// brick), NaN voxels, a flat slab, and a store cut short of one top brick (several bricks at the
/// top level).
#[test]
fn odd_stores_never_panic_and_stay_manifold() {
    let cases: [([usize; 3], usize, Option<usize>); 7] = [
        ([1, 1, 1], 8, None),
        ([2, 2, 2], 8, None),
        ([9, 9, 1], 8, None),
        ([8, 8, 8], 8, None),
        ([17, 33, 9], 8, None),
        ([65, 40, 40], 16, None),
        ([70, 60, 50], 8, Some(2)),
    ];
    for (dims, brick, max_levels) in cases {
        let c = dims.map(|d| (d as f64 - 1.0) / 2.0);
        let r = dims.iter().copied().max().unwrap() as f64 * 0.3;
        let mut v = ball(dims, c, r);
        // A NaN column, and a flat slab (uniform bricks when large enough).
        for (i, x) in v.iter_mut().enumerate() {
            if i % dims[0] == 3 && (i / dims[0]) % 7 == 2 {
                *x = f32::NAN;
            }
            if i / (dims[0] * dims[1]) == 0 && dims[2] > 4 {
                *x = -5.0;
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("v.bvol");
        let mut reader = MemoryReader::new(Grid::new(dims), &v);
        let options = BuildOptions {
            brick,
            max_levels,
            ..Default::default()
        };
        build(&mut reader, &out, &options, &NoProgress).unwrap();
        let store = Store::open(&out).unwrap();
        for select in [
            LodSelect::Level(0),
            LodSelect::Level(5),
            LodSelect::Tolerance(0.5),
            LodSelect::Focus {
                point: [0.0; 3],
                radius: 4.0,
            },
        ] {
            let (mesh, _) = lod(&store, 0.0, select, true);
            let topo = mesh.topology();
            let what = format!("dims {dims:?} brick {brick} levels {max_levels:?} {select:?}");
            assert_eq!(topo.non_manifold_edges, 0, "{what}: {topo:?}");
            assert_eq!(topo.misoriented_edges, 0, "{what}: {topo:?}");
            assert!(
                mesh.positions.iter().flatten().all(|x| x.is_finite()),
                "{what}: a vertex not finite"
            );
        }
    }
}
