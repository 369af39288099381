//! Distances between meshes: the sampled Hausdorff distance a coarse surface is reported with
//! against the finest one. Nearest triangles are found through a uniform grid of triangle
//! lists, searched in growing shells until no unsearched cell can hold a closer one.

use rayon::prelude::*;

use crate::mesh::{Mesh, dot, sub};

/// Nearest-point queries against one mesh.
pub struct MeshDistance<'m> {
    mesh: &'m Mesh,
    lo: [f64; 3],
    cell: f64,
    dims: [usize; 3],
    starts: Vec<u32>,
    items: Vec<u32>,
}

/// A sampled Hausdorff distance: from every vertex of each mesh to the other mesh.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Hausdorff {
    /// The larger of the two one-sided maxima (world units).
    pub max: f64,
    /// The largest distance from a vertex of the first mesh to the second.
    pub a_to_b: f64,
    /// The largest distance from a vertex of the second mesh to the first.
    pub b_to_a: f64,
    /// The mean over both sets of vertices.
    pub mean: f64,
}

impl<'m> MeshDistance<'m> {
    /// Indexes `mesh` (which must have triangles for queries to be finite).
    pub fn new(mesh: &'m Mesh) -> MeshDistance<'m> {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in &mesh.positions {
            for a in 0..3 {
                lo[a] = lo[a].min(f64::from(p[a]));
                hi[a] = hi[a].max(f64::from(p[a]));
            }
        }
        let n = mesh.triangles.len().max(1);
        let extent = (0..3)
            .map(|a| (hi[a] - lo[a]).max(0.0))
            .fold(0.0, f64::max)
            .max(1e-9);
        // About two triangles a cell on a surface: cells of the order of the edge length.
        let cell = (extent / (n as f64).sqrt() * 1.5).max(extent / 1024.0);
        let dims: [usize; 3] =
            std::array::from_fn(|a| (((hi[a] - lo[a]).max(0.0) / cell) as usize + 1).min(4096));
        let index = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
        let cell_of = |v: f64, a: usize| (((v - lo[a]) / cell) as usize).min(dims[a] - 1);
        let total = dims.iter().product::<usize>();
        let mut counts = vec![0u32; total + 1];
        let range = |t: &[u32; 3]| -> ([usize; 3], [usize; 3]) {
            let ps = t.map(|i| mesh.positions[i as usize].map(f64::from));
            let l: [usize; 3] = std::array::from_fn(|a| {
                cell_of(ps.iter().map(|p| p[a]).fold(f64::INFINITY, f64::min), a)
            });
            let h: [usize; 3] = std::array::from_fn(|a| {
                cell_of(ps.iter().map(|p| p[a]).fold(f64::NEG_INFINITY, f64::max), a)
            });
            (l, h)
        };
        let each = |t: &[u32; 3], f: &mut dyn FnMut(usize)| {
            let (l, h) = range(t);
            for z in l[2]..=h[2] {
                for y in l[1]..=h[1] {
                    for x in l[0]..=h[0] {
                        f(index([x, y, z]));
                    }
                }
            }
        };
        for t in &mesh.triangles {
            each(t, &mut |c| counts[c + 1] += 1);
        }
        for i in 0..total {
            counts[i + 1] += counts[i];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; counts[total] as usize];
        for (ti, t) in mesh.triangles.iter().enumerate() {
            each(t, &mut |c| {
                items[fill[c] as usize] = ti as u32;
                fill[c] += 1;
            });
        }
        MeshDistance {
            mesh,
            lo,
            cell,
            dims,
            starts: counts,
            items,
        }
    }

    /// The distance from `p` to the nearest point of the mesh (infinite for an empty mesh).
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        if self.mesh.triangles.is_empty() {
            return f64::INFINITY;
        }
        let d = self.dims;
        let c: [i64; 3] = std::array::from_fn(|a| {
            (((p[a] - self.lo[a]) / self.cell).floor() as i64).clamp(0, d[a] as i64 - 1)
        });
        let mut best = f64::INFINITY;
        let max_ring = d.iter().copied().max().unwrap_or(1) as i64;
        for k in 0..=max_ring {
            for z in c[2] - k..=c[2] + k {
                for y in c[1] - k..=c[1] + k {
                    for x in c[0] - k..=c[0] + k {
                        let on_shell =
                            (x - c[0]).abs() == k || (y - c[1]).abs() == k || (z - c[2]).abs() == k;
                        if !on_shell
                            || x < 0
                            || y < 0
                            || z < 0
                            || x >= d[0] as i64
                            || y >= d[1] as i64
                            || z >= d[2] as i64
                        {
                            continue;
                        }
                        let i = (z as usize * d[1] + y as usize) * d[0] + x as usize;
                        for &t in &self.items[self.starts[i] as usize..self.starts[i + 1] as usize]
                        {
                            let tri = self.mesh.triangles[t as usize]
                                .map(|v| self.mesh.positions[v as usize].map(f64::from));
                            best = best.min(point_triangle(p, tri));
                        }
                    }
                }
            }
            // A cell outside shell k is at least k cells from p's cell: nothing there is
            // nearer than k·cell (p in its cell; a p outside the grid is clamped into the
            // border cell, which only moves it closer to the rest).
            if best.is_finite() && best <= k as f64 * self.cell {
                break;
            }
        }
        best
    }
}

/// The distance from `p` to triangle `t` (closest point by region, Ericson 2005 §5.1.5).
pub fn point_triangle(p: [f64; 3], [a, b, c]: [[f64; 3]; 3]) -> f64 {
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    let dist = |q: [f64; 3]| crate::mesh::norm(sub(p, q));
    if d1 <= 0.0 && d2 <= 0.0 {
        return dist(a);
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return dist(b);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return dist(std::array::from_fn(|i| a[i] + v * ab[i]));
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return dist(c);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return dist(std::array::from_fn(|i| a[i] + w * ac[i]));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return dist(std::array::from_fn(|i| b[i] + w * (c[i] - b[i])));
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    dist(std::array::from_fn(|i| a[i] + ab[i] * v + ac[i] * w))
}

/// The Hausdorff distance between `a` and `b` sampled at their vertices, in parallel.
pub fn hausdorff(a: &Mesh, b: &Mesh) -> Hausdorff {
    let (da, db) = (MeshDistance::new(a), MeshDistance::new(b));
    let one = |from: &Mesh, to: &MeshDistance<'_>| -> (f64, f64) {
        from.positions
            .par_iter()
            .map(|p| {
                let d = to.distance(p.map(f64::from));
                (d, d)
            })
            .reduce(|| (0.0, 0.0), |x, y| (x.0.max(y.0), x.1 + y.1))
    };
    let (ab, sa) = one(a, &db);
    let (ba, sb) = one(b, &da);
    let n = (a.positions.len() + b.positions.len()).max(1) as f64;
    Hausdorff {
        max: ab.max(ba),
        a_to_b: ab,
        b_to_a: ba,
        mean: (sa + sb) / n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_to_a_triangle_by_region() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert_eq!(point_triangle([0.2, 0.2, 3.0], t), 3.0);
        assert_eq!(point_triangle([-1.0, 0.0, 0.0], t), 1.0);
        assert!((point_triangle([1.0, 1.0, 0.0], t) - 0.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(point_triangle([0.5, -2.0, 0.0], t), 2.0);
    }

    #[test]
    fn grid_search_equals_brute_force() {
        // A bumpy strip of triangles, queried at random points near and far.
        let mut m = Mesh::default();
        for j in 0..20 {
            for i in 0..40 {
                let h = |x: f64, y: f64| ((x * 0.7).sin() * (y * 0.4).cos()) as f32;
                m.positions
                    .push([i as f32 * 0.5, j as f32 * 0.5, h(i as f64, j as f64)]);
            }
        }
        for j in 0..19u32 {
            for i in 0..39u32 {
                let v = j * 40 + i;
                m.triangles.push([v, v + 1, v + 41]);
                m.triangles.push([v, v + 41, v + 40]);
            }
        }
        let d = MeshDistance::new(&m);
        let mut seed = 3u64;
        for _ in 0..300 {
            let mut r = || {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                (seed >> 11) as f64 / (1u64 << 53) as f64
            };
            let p = [r() * 30.0 - 5.0, r() * 14.0 - 2.0, r() * 8.0 - 4.0];
            let brute = m
                .triangles
                .iter()
                .map(|t| point_triangle(p, t.map(|v| m.positions[v as usize].map(f64::from))))
                .fold(f64::INFINITY, f64::min);
            assert!((d.distance(p) - brute).abs() < 1e-12, "{p:?}");
        }
    }
}
