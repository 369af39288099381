#![allow(clippy::needless_range_loop)] // corners and edges are numbered
//! Every cube configuration with randomized values: no cracks between neighbouring cells, faces
//! cut as the asymptotic decider says, and inside each cell the topology of the trilinear
//! interpolant (MC33), checked against a brute-force flood fill.

use std::collections::{BTreeSet, HashMap};

use brickvol_iso::{IsoOptions, Mesh, Method, isosurface_grid};
use brickvol_volume::Grid;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Values in [−1, 1], an exact 0 now and then (a value equal to the isovalue).
    fn value(&mut self) -> f32 {
        if self.next() < 0.03 {
            0.0
        } else {
            (self.next() * 2.0 - 1.0) as f32
        }
    }
}

fn extract(v: &[f32], dims: [usize; 3], method: Method) -> Mesh {
    let o = IsoOptions {
        iso: 0.0,
        method,
        ..Default::default()
    };
    isosurface_grid(v, &Grid::new(dims), &o).unwrap().0
}

/// Undirected edge use counts.
fn edge_uses(m: &Mesh) -> HashMap<(u32, u32), u32> {
    let mut uses = HashMap::new();
    for t in &m.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *uses.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    uses
}

/// Boundary edges that do not lie on the grid's outer faces: cracks.
fn cracks(m: &Mesh, dims: [usize; 3]) -> usize {
    let on_face = |p: [f32; 3], q: [f32; 3]| {
        (0..3).any(|a| {
            let top = (dims[a] - 1) as f32;
            (p[a] == 0.0 && q[a] == 0.0) || (p[a] == top && q[a] == top)
        })
    };
    edge_uses(m)
        .iter()
        .filter(|&(&(a, b), &n)| {
            n == 1 && !on_face(m.positions[a as usize], m.positions[b as usize])
        })
        .count()
}

fn case_of(v: &[f32], dims: [usize; 3], c: [usize; 3]) -> u8 {
    let mut case = 0;
    for n in 0..8 {
        let p = [c[0] + (n & 1), c[1] + (n >> 1 & 1), c[2] + (n >> 2 & 1)];
        if v[(p[2] * dims[1] + p[1]) * dims[0] + p[0]] >= 0.0 {
            case |= 1 << n;
        }
    }
    case
}

/// All 256 configurations appear among random 5³ grids; with MC33 and tetrahedra no edge inside
/// the grid is left open, none has more than two triangles, and neighbours wind oppositely. The
/// 1987 choice leaves cracks in the same grids (the test sees them).
#[test]
fn no_cracks_between_cells_in_any_configuration() {
    let dims = [5, 5, 5];
    let mut rng = Rng(1);
    let mut seen = [false; 256];
    let mut classic_cracks = 0;
    for _ in 0..400 {
        let v: Vec<f32> = (0..125).map(|_| rng.value()).collect();
        for z in 0..4 {
            for y in 0..4 {
                for x in 0..4 {
                    seen[case_of(&v, dims, [x, y, z]) as usize] = true;
                }
            }
        }
        for method in [Method::Mc33, Method::Tetra] {
            let m = extract(&v, dims, method);
            let t = m.topology();
            assert_eq!(
                (t.non_manifold_edges, t.misoriented_edges, t.degenerate),
                (0, 0, 0),
                "{method:?} {t:?}"
            );
            assert_eq!(cracks(&m, dims), 0, "{method:?}");
        }
        classic_cracks += cracks(&extract(&v, dims, Method::McClassic), dims);
    }
    assert!(
        seen.iter().all(|&s| s),
        "configurations not seen: {:?}",
        (0..256).filter(|&c| !seen[c]).collect::<Vec<_>>()
    );
    assert!(
        classic_cracks > 0,
        "the 1987 table should leave holes in random grids"
    );
}

/// The lattice edge a vertex lies on, from its position: (lower point, axis).
fn lattice_edge(p: [f32; 3]) -> ([i64; 3], usize) {
    let axis = (0..3)
        .find(|&a| p[a].fract() != 0.0)
        .expect("a vertex inside an edge");
    (p.map(|x| x.floor() as i64), axis)
}

/// On every interior face, the surface's cut is the marching-squares contour with the asymptotic
/// decider, computed here from the classic formula `(ad − bc) / (a + d − b − c)`.
#[test]
fn faces_are_cut_as_the_asymptotic_decider_says() {
    let dims = [4, 4, 4];
    let mut rng = Rng(2);
    let mut saddles = 0;
    for _ in 0..300 {
        let v: Vec<f32> = (0..64).map(|_| rng.value()).collect();
        let val = |p: [i64; 3]| v[((p[2] * 4 + p[1]) * 4 + p[0]) as usize];
        let m = extract(&v, dims, Method::Mc33);
        for axis in 0..3 {
            let (u, w) = ((axis + 1) % 3, (axis + 2) % 3);
            for c in 1..3 {
                // Segments of the mesh in the plane p[axis] = c.
                let mut got = BTreeSet::new();
                for t in &m.triangles {
                    for k in 0..3 {
                        let (a, b) = (
                            m.positions[t[k] as usize],
                            m.positions[t[(k + 1) % 3] as usize],
                        );
                        if a[axis] == c as f32 && b[axis] == c as f32 {
                            let (ea, eb) = (lattice_edge(a), lattice_edge(b));
                            got.insert((ea.min(eb), ea.max(eb)));
                        }
                    }
                }
                let mut want = BTreeSet::new();
                for j in 0..3 {
                    for i in 0..3 {
                        let at = |du: i64, dw: i64| {
                            let mut p = [0i64; 3];
                            p[axis] = c as i64;
                            p[u] = i + du;
                            p[w] = j + dw;
                            p
                        };
                        let q = [at(0, 0), at(1, 0), at(1, 1), at(0, 1)];
                        let f = q.map(val);
                        let inside = f.map(|x| x >= 0.0);
                        // Square edges k: q[k] → q[k+1].
                        let edge = |k: usize| {
                            let (p, r) = (q[k], q[(k + 1) % 4]);
                            let lo: [i64; 3] = std::array::from_fn(|a| p[a].min(r[a]));
                            let ax = (0..3).find(|&a| p[a] != r[a]).unwrap();
                            (lo, ax)
                        };
                        let crossing: Vec<usize> = (0..4)
                            .filter(|&k| inside[k] != inside[(k + 1) % 4])
                            .collect();
                        let mut seg = |a: usize, b: usize| {
                            let (ea, eb) = (edge(a), edge(b));
                            want.insert((ea.min(eb), ea.max(eb)));
                        };
                        match crossing.len() {
                            2 => seg(crossing[0], crossing[1]),
                            4 => {
                                saddles += 1;
                                let (a, b, cc, d) =
                                    (f[0] as f64, f[1] as f64, f[2] as f64, f[3] as f64);
                                let s = (a * cc - b * d) / (a + cc - b - d);
                                // Corner k sits between edges k − 1 and k. The inside corners are
                                // joined when the saddle is inside: the outside corners are cut off.
                                let cut_off_inside = s < 0.0;
                                for k in 0..4 {
                                    if inside[k] == cut_off_inside {
                                        seg((k + 3) % 4, k);
                                    }
                                }
                            }
                            _ => {}
                        }
                    }
                }
                assert_eq!(got, want, "plane {axis}={c}");
            }
        }
    }
    assert!(saddles > 100, "{saddles} saddle faces checked");
}

/// Connected components of `{f ≥ 0}` and `{f < 0}` of the trilinear interpolant of one cell,
/// sampled on `n³` points with 6-connectivity.
fn components(a: &[f32; 8], n: usize) -> (usize, usize) {
    let f = |x: f64, y: f64, z: f64| {
        let l = |p: f64, q: f64, t: f64| p + (q - p) * t;
        let c = a.map(f64::from);
        l(
            l(l(c[0], c[1], x), l(c[2], c[3], x), y),
            l(l(c[4], c[5], x), l(c[6], c[7], x), y),
            z,
        )
    };
    let h = 1.0 / (n - 1) as f64;
    let mut inside = vec![false; n * n * n];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                inside[(k * n + j) * n + i] = f(i as f64 * h, j as f64 * h, k as f64 * h) >= 0.0;
            }
        }
    }
    let mut label = vec![0u32; n * n * n];
    let (mut ins, mut outs) = (0, 0);
    let mut stack = Vec::new();
    for s in 0..n * n * n {
        if label[s] != 0 {
            continue;
        }
        let kind = inside[s];
        if kind {
            ins += 1
        } else {
            outs += 1
        }
        label[s] = 1;
        stack.push(s);
        while let Some(c) = stack.pop() {
            let (i, j, k) = (c % n, c / n % n, c / (n * n));
            let mut go = |d: usize| {
                if label[d] == 0 && inside[d] == kind {
                    label[d] = 1;
                    stack.push(d);
                }
            };
            if i > 0 {
                go(c - 1)
            }
            if i + 1 < n {
                go(c + 1)
            }
            if j > 0 {
                go(c - n)
            }
            if j + 1 < n {
                go(c + n)
            }
            if k > 0 {
                go(c - n * n)
            }
            if k + 1 < n {
                go(c + n * n)
            }
        }
    }
    (ins, outs)
}

/// Surface components of a mesh (triangles sharing a vertex).
fn surface_components(m: &Mesh) -> usize {
    let mut parent: Vec<usize> = (0..m.positions.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for t in &m.triangles {
        for k in 1..3 {
            let (a, b) = (
                find(&mut parent, t[0] as usize),
                find(&mut parent, t[k] as usize),
            );
            parent[a] = b;
        }
    }
    let used: BTreeSet<usize> = m
        .triangles
        .iter()
        .flatten()
        .map(|&i| find(&mut parent, i as usize))
        .collect();
    used.len()
}

/// Inside one cell the surface separates the cell into the regions of the trilinear
/// interpolant: the regions and the surface's components form a tree, so components + 1 =
/// inside regions + outside regions. A tunnel (MC33's interior cases) joins two regions; leaving
/// it out (the classic table, a plain face-loop triangulation) gives one component too many.
/// Cells whose brute-force count changes with the sampling (a feature thinner than a sample) are
/// left out.
#[test]
fn cells_have_the_topology_of_the_trilinear_interpolant() {
    let mut rng = Rng(3);
    let (mut checked, mut tunnels, mut classic_wrong) = (0, 0, 0);
    for _ in 0..3000 {
        let a: [f32; 8] = std::array::from_fn(|_| (rng.next() * 2.0 - 1.0) as f32);
        let (i1, o1) = components(&a, 33);
        let (i2, o2) = components(&a, 65);
        if (i1, o1) != (i2, o2) {
            continue;
        }
        let v: Vec<f32> = a.to_vec();
        let m = extract(&v, [2, 2, 2], Method::Mc33);
        if m.triangles.is_empty() {
            continue;
        }
        checked += 1;
        let s = surface_components(&m);
        assert_eq!(
            s + 1,
            i1 + o1,
            "cell {a:?}: {s} surface components, {i1} inside and {o1} outside regions"
        );
        let with_tunnel = {
            let o = IsoOptions {
                iso: 0.0,
                method: Method::Mc33,
                ..Default::default()
            };
            isosurface_grid(&v, &Grid::new([2, 2, 2]), &o)
                .unwrap()
                .1
                .tunnels
                > 0
        };
        if with_tunnel {
            tunnels += 1;
        }
        let c = extract(&v, [2, 2, 2], Method::McClassic);
        if surface_components(&c) + 1 != i1 + o1 {
            classic_wrong += 1;
        }
    }
    assert!(checked > 2000, "{checked}");
    assert!(tunnels > 10, "{tunnels} tunnels among {checked} cells");
    assert!(classic_wrong > 0);
}
