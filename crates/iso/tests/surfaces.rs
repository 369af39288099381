//! Isosurfaces against analytic answers, the unbricked reference, and the hard cases.

use std::collections::BTreeSet;

use brickvol_iso::{IsoOptions, Mesh, Method, isosurface, isosurface_grid};
mod common;
use common::{field, store_of};

use brickvol_volume::Grid;

const METHODS: [Method; 3] = [Method::Mc33, Method::McClassic, Method::Tetra];

fn opts(iso: f32, method: Method) -> IsoOptions {
    IsoOptions {
        iso,
        method,
        ..Default::default()
    }
}

/// Every triangle as its three corner positions (bits), rotated to start at the smallest, with
/// the normals of its corners: equal sets mean equal surfaces whatever the numbering.
fn triangle_set(m: &Mesh) -> BTreeSet<[[u32; 6]; 3]> {
    m.triangles
        .iter()
        .map(|t| {
            let c = t.map(|i| {
                let (p, n) = (m.positions[i as usize], m.normals[i as usize]);
                [p[0], p[1], p[2], n[0], n[1], n[2]].map(f32::to_bits)
            });
            let r = (0..3).min_by_key(|&k| c[k]).unwrap();
            [c[r], c[(r + 1) % 3], c[(r + 2) % 3]]
        })
        .collect()
}

/// Sphere of radius r about the centre, positive inside: the inside (value ≥ 0) is the ball.
fn ball(dims: [usize; 3], r: f64) -> Vec<f32> {
    let c = dims.map(|n| (n as f64 - 1.0) / 2.0);
    field(dims, |p| {
        (r - ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()) as f32
    })
}

/// Sphere and torus: area and enclosed volume converge about as h², every vertex lies within
/// half a voxel of the true surface (far closer in fact), the Euler characteristic is 2 and 0,
/// every edge has two triangles wound oppositely, normals point out: for every method.
#[test]
fn sphere_and_torus_converge_and_are_closed() {
    for method in METHODS {
        let mut errs = Vec::new();
        for n in [16usize, 32, 64] {
            let dims = [n, n, n];
            let r = 0.35 * (n - 1) as f64;
            let v = ball(dims, r);
            let (m, _) = isosurface_grid(&v, &Grid::new(dims), &opts(0.0, method)).unwrap();
            let t = m.topology();
            assert!(t.is_closed_manifold(), "{method:?} n={n}: {t:?}");
            assert_eq!(t.euler, 2, "{method:?} n={n}");
            let c = (n as f64 - 1.0) / 2.0;
            let worst = m
                .positions
                .iter()
                .map(|p| {
                    ((p.map(|x| x as f64 - c))
                        .iter()
                        .map(|x| x * x)
                        .sum::<f64>()
                        .sqrt()
                        - r)
                        .abs()
                })
                .fold(0.0, f64::max);
            assert!(worst < 0.5, "{method:?} n={n}: a vertex {worst} voxels off");
            let area = 4.0 * std::f64::consts::PI * r * r;
            let vol = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
            let (ea, ev) = (
                (m.area() - area).abs() / area,
                (m.volume() - vol).abs() / vol,
            );
            assert!(m.volume() > 0.0, "outward winding");
            // Normals point away from the centre.
            let outward = m
                .positions
                .iter()
                .zip(&m.normals)
                .filter(|(p, nr)| {
                    let d: Vec<f64> = p.iter().map(|&x| x as f64 - c).collect();
                    d.iter()
                        .zip(nr.iter())
                        .map(|(a, &b)| a * b as f64)
                        .sum::<f64>()
                        > 0.0
                })
                .count();
            assert_eq!(outward, m.positions.len(), "{method:?} n={n}");
            errs.push((ea, ev));
        }
        for w in errs.windows(2) {
            // Doubling the resolution divides the error by about 4 (h²); 2.5 leaves room for the
            // constant's wobble at 16³.
            assert!(
                w[1].0 < w[0].0 / 2.5 && w[1].1 < w[0].1 / 2.5,
                "{method:?}: {errs:?}"
            );
        }
        assert!(errs[2].0 < 0.01 && errs[2].1 < 0.01, "{method:?}: {errs:?}");
    }
}

#[test]
fn torus_has_euler_characteristic_zero() {
    for method in METHODS {
        for n in [24usize, 48] {
            let dims = [n, n, n / 2];
            let c = dims.map(|d| (d as f64 - 1.0) / 2.0);
            let (big, small) = (0.3 * (n - 1) as f64, 0.12 * (n - 1) as f64);
            let v = field(dims, |p| {
                let q = ((p[0] - c[0]).hypot(p[1] - c[1])) - big;
                (small - q.hypot(p[2] - c[2])) as f32
            });
            let (m, _) = isosurface_grid(&v, &Grid::new(dims), &opts(0.0, method)).unwrap();
            let t = m.topology();
            assert!(t.is_closed_manifold(), "{method:?}: {t:?}");
            assert_eq!(t.euler, 0, "{method:?}");
            let area = 4.0 * std::f64::consts::PI.powi(2) * big * small;
            assert!(
                (m.area() - area).abs() / area < 0.03,
                "{method:?} n={n}: {} vs {area}",
                m.area()
            );
        }
    }
}

/// The store's surface at level 0 is the unbricked one: same vertices (positions and normals,
/// bit for bit), same triangles, no duplicate vertex, for bricks of 8, 32 and 64 and aprons 0,
/// 1 and 2, on dims that are no multiple of any brick.
#[test]
fn bricked_equals_unbricked() {
    let dims = [70, 45, 37];
    let grid = Grid::new(dims)
        .with_spacing([0.5, 0.75, 1.25])
        .with_origin([-3.0, 2.0, 10.0]);
    // A lumpy surface touching many bricks, with u16 values.
    let v: Vec<u16> = field(dims, |p| {
        let s = (p[0] * 0.21).sin() * (p[1] * 0.17).cos() + (p[2] * 0.13).sin();
        (1000.0 + 400.0 * s + p[0] * 3.0) as u16
    });
    for method in METHODS {
        let o = opts(1100.0, method);
        let (reference, _) = isosurface_grid(&v, &grid, &o).unwrap();
        let want = triangle_set(&reference);
        assert!(reference.triangles.len() > 1000);
        for brick in [8usize, 32, 64] {
            for apron in [0usize, 1, 2] {
                let (_d, store) = store_of(grid, &v, brick, apron);
                let (m, stats) = isosurface(&store, &o).unwrap();
                assert_eq!(
                    m.positions.len(),
                    reference.positions.len(),
                    "{method:?} B={brick} A={apron}: vertices"
                );
                assert_eq!(triangle_set(&m), want, "{method:?} B={brick} A={apron}");
                let unique: BTreeSet<[u32; 3]> =
                    m.positions.iter().map(|p| p.map(f32::to_bits)).collect();
                assert_eq!(unique.len(), m.positions.len(), "duplicate vertices");
                assert_eq!(stats.triangles, m.triangles.len());
                // The area summed as the batches were merged equals the mesh's own (this surface
                // is open: its volume depends on the point it is taken about).
                assert!(
                    (stats.area - m.area()).abs() <= 1e-6 * m.area(),
                    "{} {}",
                    stats.area,
                    m.area()
                );
                assert!(stats.bricks_visited <= stats.bricks_total);
            }
        }
    }
}

/// Culling reads only what can cross: a ball in one corner of a big volume leaves most bricks
/// unvisited, and the surface is still closed. With apron 2 every central difference a vertex
/// needs is in its brick's payload, so nothing else is decoded (with apron 1, a vertex on a
/// brick's upper face reads one voxel of the neighbour above for its normal).
#[test]
fn inactive_bricks_are_never_visited() {
    let dims = [96, 96, 96];
    let v: Vec<f32> = field(dims, |p| {
        (10.0 - ((p[0] - 20.0).powi(2) + (p[1] - 20.0).powi(2) + (p[2] - 20.0).powi(2)).sqrt())
            as f32
    });
    let (_d, store) = store_of(Grid::new(dims), &v, 16, 2);
    let (m, s) = isosurface(&store, &opts(0.0, Method::Mc33)).unwrap();
    assert!(m.topology().is_closed_manifold());
    // Closed: the volume summed as the mesh was made is the mesh's own, about any point.
    assert!(
        (s.volume - m.volume()).abs() <= 1e-6 * m.volume(),
        "{} {}",
        s.volume,
        m.volume()
    );
    assert_eq!(s.bricks_total, 216);
    assert!(s.bricks_visited <= 27, "{s:?}");
    assert_eq!(s.bricks_visited + s.bricks_skipped, s.bricks_total);
    assert!(
        s.cells.cells_trimmed > 0,
        "macro-cells trim runs inside active bricks"
    );
    let misses = store.cache().stats().misses;
    assert_eq!(
        misses, s.bricks_visited,
        "only the active bricks are decoded"
    );
}

/// Values equal to the isovalue, plateaus at it, integer extremes: no NaN, no zero-area
/// triangle, closed where the surface is closed.
#[test]
fn values_equal_to_the_isovalue_and_plateaus() {
    // A stepped pyramid of integers: many voxels exactly at every level; plateaus everywhere.
    let dims = [24, 24, 24];
    let v: Vec<u16> = field(dims, |p| {
        let d = (p[0] - 11.5)
            .abs()
            .max((p[1] - 11.5).abs())
            .max((p[2] - 11.5).abs());
        (12.0 - d).max(0.0).floor() as u16
    });
    for method in METHODS {
        for iso in [1.0f32, 3.0, 3.5, 11.0] {
            let (m, _) = isosurface_grid(&v, &Grid::new(dims), &opts(iso, method)).unwrap();
            assert!(!m.triangles.is_empty());
            for t in 0..m.triangles.len() {
                assert!(
                    m.triangle_area(t) > 0.0,
                    "{method:?} iso {iso}: zero-area triangle"
                );
            }
            assert!(m.positions.iter().flatten().all(|x| x.is_finite()));
            assert!(m.normals.iter().flatten().all(|x| x.is_finite()));
            let t = m.topology();
            assert!(t.is_closed_manifold(), "{method:?} iso {iso}: {t:?}");
        }
    }
    // u16 extremes: 0 and 65535 with the isovalue at the exact min (nothing is below it: no
    // surface) and the exact max (the surface wraps the 65535 voxels).
    let ext: Vec<u16> = field(dims, |p| {
        if (p[0] - 12.0).abs() < 4.0 && (p[1] - 12.0).abs() < 4.0 && (p[2] - 12.0).abs() < 4.0 {
            65535
        } else {
            0
        }
    });
    let (m, _) = isosurface_grid(&ext, &Grid::new(dims), &opts(0.0, Method::Mc33)).unwrap();
    assert!(m.triangles.is_empty());
    let (m, _) = isosurface_grid(&ext, &Grid::new(dims), &opts(65535.0, Method::Mc33)).unwrap();
    assert!(m.topology().is_closed_manifold() && m.topology().euler == 2);
    let (_d, store) = store_of(Grid::new(dims), &ext, 8, 1);
    let (sm, s) = isosurface(&store, &opts(65535.0, Method::Mc33)).unwrap();
    assert_eq!(triangle_set(&sm), triangle_set(&m));
    let (_, s0) = isosurface(&store, &opts(0.0, Method::Mc33)).unwrap();
    assert_eq!(
        (s0.bricks_visited, s0.triangles),
        (0, 0),
        "the min crosses nothing"
    );
    assert!(s.bricks_visited > 0);
}

/// Without an apron, a brick whose cells (with its upper neighbours' first voxels) reach up to
/// exactly the isovalue still crosses it: its voxels at the isovalue are inside (value ≥ iso) and
/// the ones below outside. Spikes of 7 in a field of 0 (one inside brick (1, 1, 1), one on the
/// first voxel of brick (2, 0, 0), which brick (1, 0, 0)'s cells reach) and a 9 in brick
/// (0, 0, 0): at iso 7 every spike is wrapped, as in the unbricked volume and with culling off.
#[test]
fn apron_0_keeps_bricks_whose_max_is_the_isovalue() {
    let dims = [24, 24, 24];
    let v: Vec<u16> = field(dims, |p| match p.map(|c| c as usize) {
        [11, 12, 13] | [16, 4, 4] => 7,
        [2, 2, 2] => 9,
        _ => 0,
    });
    let grid = Grid::new(dims);
    for method in METHODS {
        let o = opts(7.0, method);
        let (reference, _) = isosurface_grid(&v, &grid, &o).unwrap();
        let t = reference.topology();
        assert!(
            t.is_closed_manifold() && t.euler == 6,
            "three spheres: {t:?}"
        );
        let (_d, store) = store_of(grid, &v, 8, 0);
        let (m, s) = isosurface(&store, &o).unwrap();
        assert_eq!(
            triangle_set(&m),
            triangle_set(&reference),
            "{method:?}: culled with apron 0 ({} of {} bricks visited)",
            s.bricks_visited,
            s.bricks_total
        );
        let (full, _) = isosurface(&store, &IsoOptions { cull: false, ..o }).unwrap();
        assert_eq!(triangle_set(&full), triangle_set(&m), "{method:?}");
        assert!(s.bricks_visited < s.bricks_total, "{s:?}");
    }
}

/// NaN voxels: a cell with a NaN (or infinite) corner emits nothing, so the surface ends at the
/// border of the NaN region with boundary edges there and nowhere else, and no coordinate is NaN.
#[test]
fn nan_voxels_leave_a_hole_and_nothing_else() {
    let dims = [32, 32, 32];
    let mut v = ball(dims, 11.0);
    // A NaN column through the ball (and an infinite one).
    for z in 0..32 {
        for (x, y, val) in [(15usize, 5usize, f32::NAN), (20, 16, f32::INFINITY)] {
            v[(z * 32 + y) * 32 + x] = val;
        }
    }
    for method in METHODS {
        let (m, c) = isosurface_grid(&v, &Grid::new(dims), &opts(0.0, method)).unwrap();
        assert!(c.cells_non_finite > 0);
        assert!(m.positions.iter().flatten().all(|x| x.is_finite()));
        let t = m.topology();
        assert!(
            t.boundary_edges > 0 && t.non_manifold_edges == 0 && t.misoriented_edges == 0,
            "{t:?}"
        );
        // Every boundary vertex is within one voxel of a non-finite column.
        let mut uses = std::collections::HashMap::new();
        for tri in &m.triangles {
            for k in 0..3 {
                let (a, b) = (tri[k].min(tri[(k + 1) % 3]), tri[k].max(tri[(k + 1) % 3]));
                *uses.entry((a, b)).or_insert(0) += 1;
            }
        }
        for ((a, _), n) in uses {
            if n == 1 {
                let p = m.positions[a as usize];
                let near = [(15.0, 5.0), (20.0, 16.0)]
                    .iter()
                    .any(|&(x, y)| (p[0] - x).abs() <= 1.0 && (p[1] - y).abs() <= 1.0);
                assert!(near, "{method:?}: boundary at {p:?}");
            }
        }
        let (_d, store) = store_of(Grid::new(dims), &v, 8, 1);
        let (sm, _) = isosurface(&store, &opts(0.0, method)).unwrap();
        assert_eq!(triangle_set(&sm), triangle_set(&m), "{method:?}");
    }
}

/// A volume one voxel thick has no cells, hence no surface (and no error); anisotropic spacing
/// is honoured in world units.
#[test]
fn thin_volumes_and_anisotropic_spacing() {
    let v = ball([20, 20, 1], 6.0);
    let (m, c) = isosurface_grid(&v, &Grid::new([20, 20, 1]), &opts(0.0, Method::Mc33)).unwrap();
    assert!(m.triangles.is_empty() && c.cells_classified == 0);
    let (_d, store) = store_of(Grid::new([20, 20, 1]), &v, 8, 1);
    let (m, _) = isosurface(&store, &opts(0.0, Method::Mc33)).unwrap();
    assert!(m.triangles.is_empty());

    // An ellipsoid in voxels that is a sphere of radius 12 mm in world units.
    let spacing = [0.33, 0.33, 1.0];
    let dims = [90, 90, 31];
    let c = dims.map(|n| (n as f64 - 1.0) / 2.0);
    let v = field(dims, |p| {
        let w: Vec<f64> = (0..3).map(|a| (p[a] - c[a]) * spacing[a]).collect();
        (12.0 - (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt()) as f32
    });
    let (m, _) = isosurface_grid(
        &v,
        &Grid::new(dims).with_spacing(spacing),
        &opts(0.0, Method::Mc33),
    )
    .unwrap();
    let area = 4.0 * std::f64::consts::PI * 144.0;
    assert!(
        (m.area() - area).abs() / area < 0.01,
        "{} vs {area}",
        m.area()
    );
    assert!(m.topology().is_closed_manifold());
}
