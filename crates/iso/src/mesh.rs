//! [`Mesh`]: an indexed triangle mesh in world units, and what can be measured on it: area,
//! enclosed volume, and its topology ([`Topology`]: Euler characteristic, boundary and
//! non-manifold edges, consistent orientation).

/// An indexed triangle mesh: positions in world units, one unit normal per vertex (pointing out of
/// the region `value ≥ iso`, down the gradient), and triangles wound counter-clockwise seen from
/// outside, so the right-hand normal of every triangle points out as well.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Unit vertex normals (zero where the gradient vanishes).
    pub normals: Vec<[f32; 3]>,
    /// Vertex indices, three per triangle.
    pub triangles: Vec<[u32; 3]>,
}

/// What [`Mesh::topology`] finds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Topology {
    /// Vertices used by some triangle.
    pub vertices: usize,
    /// Distinct undirected edges.
    pub edges: usize,
    /// Triangles.
    pub faces: usize,
    /// V − E + F over the used vertices.
    pub euler: i64,
    /// Edges of exactly one triangle (0 on a closed surface).
    pub boundary_edges: usize,
    /// Edges of three or more triangles (0 on a manifold).
    pub non_manifold_edges: usize,
    /// Directed edges that occur twice: two triangles on one edge wound the same way
    /// (0 when the orientation is consistent).
    pub misoriented_edges: usize,
    /// Triangles with two equal indices.
    pub degenerate: usize,
}

impl Topology {
    /// The topology of `triangles` over `vertices` vertices: directed and undirected edges
    /// counted by sorting (in parallel), so a mesh of tens of millions of triangles takes a
    /// few seconds and 16 bytes a triangle.
    pub fn of(vertices: usize, triangles: &[[u32; 3]]) -> Topology {
        use rayon::prelude::*;
        let degenerate = triangles
            .par_iter()
            .filter(|t| t[0] == t[1] || t[1] == t[2] || t[0] == t[2])
            .count();
        let mut directed: Vec<u64> = triangles
            .par_iter()
            .filter(|t| !(t[0] == t[1] || t[1] == t[2] || t[0] == t[2]))
            .flat_map_iter(|t| {
                (0..3).map(move |k| u64::from(t[k]) << 32 | u64::from(t[(k + 1) % 3]))
            })
            .collect();
        directed.par_sort_unstable();
        // A directed edge twice: two triangles on one edge wound the same way.
        let misoriented = directed.par_windows(2).filter(|w| w[0] == w[1]).count();
        let mut undirected = directed;
        undirected.par_iter_mut().for_each(|d| {
            let (a, b) = (*d >> 32, *d & 0xffff_ffff);
            *d = a.min(b) << 32 | a.max(b);
        });
        undirected.par_sort_unstable();
        let (mut edges, mut boundary, mut non_manifold) = (0, 0, 0);
        let mut used = vec![false; vertices];
        let mut i = 0;
        while i < undirected.len() {
            let mut j = i + 1;
            while j < undirected.len() && undirected[j] == undirected[i] {
                j += 1;
            }
            edges += 1;
            match j - i {
                1 => boundary += 1,
                2 => {}
                _ => non_manifold += 1,
            }
            let e = undirected[i];
            for v in [e >> 32, e & 0xffff_ffff] {
                if let Some(u) = used.get_mut(v as usize) {
                    *u = true;
                }
            }
            i = j;
        }
        let faces = triangles.len() - degenerate;
        let vertices = used.iter().filter(|&&u| u).count();
        Topology {
            vertices,
            edges,
            faces,
            euler: vertices as i64 - edges as i64 + faces as i64,
            boundary_edges: boundary,
            non_manifold_edges: non_manifold,
            misoriented_edges: misoriented,
            degenerate,
        }
    }

    /// Every edge is shared by exactly two triangles, wound oppositely: a closed, oriented
    /// 2-manifold (possibly with pinched vertices, which edges do not see). No triangle at all is
    /// no closed surface.
    pub fn is_closed_manifold(&self) -> bool {
        self.faces > 0
            && self.boundary_edges == 0
            && self.non_manifold_edges == 0
            && self.misoriented_edges == 0
            && self.degenerate == 0
    }

    /// No triangle at all (not even a degenerate one): no surface, which is neither closed nor
    /// open (an empty mesh has 0 boundary edges without being closed).
    pub fn is_empty(&self) -> bool {
        self.faces == 0 && self.degenerate == 0
    }
}

impl Mesh {
    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    fn corners(&self, t: &[u32; 3]) -> [[f64; 3]; 3] {
        t.map(|i| self.positions[i as usize].map(f64::from))
    }

    /// Total area (world units²), summed in f64.
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = self.corners(t);
                norm(cross(sub(b, a), sub(c, a))) * 0.5
            })
            .fold(0.0, |a, x| a + x)
    }

    /// Twice the area of each triangle (the length of its unnormalised normal), in world units².
    pub fn triangle_area(&self, t: usize) -> f64 {
        let [a, b, c] = self.corners(&self.triangles[t]);
        norm(cross(sub(b, a), sub(c, a))) * 0.5
    }

    /// Signed enclosed volume by the divergence theorem (positive for a closed surface wound
    /// outward), exact for closed meshes; summed relative to the first vertex to keep precision
    /// at large coordinates.
    pub fn volume(&self) -> f64 {
        let Some(o) = self.positions.first().map(|p| p.map(f64::from)) else {
            return 0.0;
        };
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = self.corners(t).map(|p| sub(p, o));
                dot(a, cross(b, c)) / 6.0
            })
            .sum()
    }

    /// Counts edges by how many triangles use them and in which direction.
    pub fn topology(&self) -> Topology {
        Topology::of(self.positions.len(), &self.triangles)
    }

    /// Appends `other`, offsetting its indices.
    pub fn append(&mut self, other: &Mesh) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// The unit normal down the gradient `g` (out of `value ≥ iso`), or zero where `g` is zero or not
/// finite.
pub(crate) fn unit_down(g: [f64; 3]) -> [f32; 3] {
    let n = norm(g);
    if n > 0.0 && n.is_finite() {
        g.map(|x| (-x / n) as f32)
    } else {
        [0.0; 3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube's 12 triangles: area 6, volume 1, Euler 2, closed and oriented.
    fn cube() -> Mesh {
        let positions: Vec<[f32; 3]> = (0..8)
            .map(|n| [(n & 1) as f32, (n >> 1 & 1) as f32, (n >> 2 & 1) as f32])
            .collect();
        // Faces as quads wound counter-clockwise seen from outside.
        let quads = [
            [0, 2, 3, 1], // z = 0, normal −z
            [4, 5, 7, 6], // z = 1
            [0, 1, 5, 4], // y = 0
            [2, 6, 7, 3], // y = 1
            [0, 4, 6, 2], // x = 0
            [1, 3, 7, 5], // x = 1
        ];
        let triangles = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        Mesh {
            normals: vec![[0.0; 3]; 8],
            positions,
            triangles,
        }
    }

    #[test]
    fn a_cube_is_measured_exactly() {
        let m = cube();
        assert!((m.area() - 6.0).abs() < 1e-12);
        assert!((m.volume() - 1.0).abs() < 1e-12);
        let t = m.topology();
        assert_eq!((t.vertices, t.edges, t.faces, t.euler), (8, 18, 12, 2));
        assert!(t.is_closed_manifold());
    }

    #[test]
    fn an_empty_mesh_is_empty_not_closed() {
        let t = Mesh::default().topology();
        assert!(t.is_empty() && !t.is_closed_manifold(), "{t:?}");
        assert_eq!(t, Topology::default());
        let c = cube().topology();
        assert!(!c.is_empty() && c.is_closed_manifold());
        // One degenerate triangle is something (a broken mesh), not nothing.
        let d = Topology::of(3, &[[0, 0, 1]]);
        assert!(!d.is_empty() && !d.is_closed_manifold(), "{d:?}");
    }

    #[test]
    fn topology_sees_holes_flips_and_fins() {
        let mut m = cube();
        m.triangles.pop();
        let t = m.topology();
        assert_eq!(t.boundary_edges, 3);
        assert!(!t.is_closed_manifold());

        let mut m = cube();
        m.triangles[2].swap(1, 2); // on z = 1, which the volume sees (z = 0 holds the origin)
        assert_eq!(m.topology().misoriented_edges, 3);
        assert!((m.volume() - 1.0).abs() > 0.1);

        let mut m = cube();
        m.triangles.push([0, 1, 7]);
        assert!(m.topology().non_manifold_edges > 0 || m.topology().boundary_edges > 0);
    }
}
